//! One end event for everything that began: every experiment gets exactly one
//! `experiment.finished` (and one `experiment` frame with its final state), every
//! raised alarm exactly one `alarm.cleared` (webhook and frame), however the daemon
//! stopped.
//!
//! The key decision: **what a stopping daemon leaves open it closes itself, and
//! what a dead one left open the next start closes, marked as closed by the stop
//! (`"closed_by": "shutdown"` or `"restart"`)**, so a receiver never keeps an open
//! incident and a client can tell a real clearing (the residual came back) from a
//! closing. On SIGTERM the queued experiments become `not_run` and the alarms
//! still raised are closed before the streams end. After `kill -9` the next start
//! closes the experiments in the store (see [`crate::store`]) and the alarms whose
//! last webhook event was a raise: the outbox, in the same database, is the durable
//! record of what receivers were told (with no endpoint, nobody was told, and there
//! is nothing to close).

use std::path::Path;

use rusqlite::{Connection, OpenFlags};
use serde_json::{Value, json};

use crate::alarms::AlarmRecord;
use crate::frames::{Alarm, ClosedBy, Raise};
use crate::model::ExperimentState;
use crate::store::Closed;
use crate::webhook::Outbox;

/// The data of an `experiment.finished` event.
pub fn experiment_end(
    id: i64,
    state: ExperimentState,
    message: Option<&str>,
    score: Option<&Value>,
    closed_by: Option<&str>,
) -> Value {
    let mut data = json!({"id": id, "state": state.as_str(), "message": message, "score": score});
    if let (Some(by), Some(o)) = (closed_by, data.as_object_mut()) {
        o.insert("closed_by".to_string(), Value::from(by));
    }
    data
}

/// Queues the end event of each experiment a dead daemon left open.
pub fn close_experiments(outbox: &Outbox, closed: &[Closed]) {
    for c in closed {
        tracing::warn!(
            "experiment {} was left {} by the daemon's last stop: {}",
            c.id,
            if c.state == ExperimentState::NotRun {
                "queued"
            } else {
                "running"
            },
            c.state.as_str()
        );
        let data = experiment_end(c.id, c.state, Some(&c.message), None, Some("restart"));
        if let Err(e) = outbox.enqueue("experiment.finished", data) {
            tracing::error!(
                "experiment {}'s end could not be queued for its webhooks: {e}",
                c.id
            );
        }
    }
}

/// The alarm events' data whose last webhook event was a raise (one per alarm
/// kind), from the outbox in `db`.
pub fn open_alarms(db: &Path) -> Vec<Value> {
    let found = (|| -> rusqlite::Result<Vec<(String, String)>> {
        let conn = Connection::open_with_flags(
            db,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        let mut stmt = conn.prepare(
            "SELECT event_type, body FROM webhook_deliveries
             WHERE event_type IN ('alarm.raised', 'alarm.cleared') ORDER BY id",
        )?;
        stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?
            .collect()
    })();
    let rows = match found {
        Ok(rows) => rows,
        Err(e) => {
            tracing::error!(
                "{}: cannot read the alarms sent before the last stop: {e}",
                db.display()
            );
            return Vec::new();
        }
    };
    // Per kind, the last event told (an event has a row per endpoint: the same).
    let mut last: Vec<(String, Option<Value>)> = Vec::new();
    for (event, body) in rows {
        let Some(data) = serde_json::from_str::<Value>(&body)
            .ok()
            .and_then(|b| b.get("data").cloned())
        else {
            continue;
        };
        let kind = data["kind"].as_str().unwrap_or("").to_string();
        let open = (event == "alarm.raised").then_some(data);
        match last.iter_mut().find(|(k, _)| *k == kind) {
            Some(slot) => slot.1 = open,
            None => last.push((kind, open)),
        }
    }
    last.into_iter().filter_map(|(_, open)| open).collect()
}

/// Queues the closing of each episode a dead daemon left open, as the alarm log
/// closed it at this start (`interrupted`), unless it was raised while alarms were
/// shelved (its receivers never heard of it).
pub fn close_interrupted(outbox: &Outbox, interrupted: &[AlarmRecord], unix_ms: f64) {
    for r in interrupted {
        tracing::warn!(
            "alarm {} ({} raised at tick {}) was still open when the daemon last stopped: interrupted",
            r.id,
            r.kind.as_str(),
            r.raised_tick
        );
        if r.shelved {
            continue;
        }
        let raise = Raise {
            kind: r.kind,
            detector: r.detector,
            tick: r.raised_tick,
            experiment_id: r.experiment_id,
            side: r.side,
            alarm_id: Some(r.id),
            shelved: r.shelved,
        };
        let data = Alarm::closing(raise, ClosedBy::Restart, unix_ms).data();
        if let Err(e) = outbox.enqueue("alarm.cleared", data) {
            tracing::error!("an alarm's closing could not be queued for its webhooks: {e}");
        }
    }
}

/// Queues the closing of each alarm a daemon from before the alarm log left
/// raised, as its outbox tells (the log's episodes carry an `alarm_id` and are
/// closed by [`close_interrupted`]).
pub fn close_alarms(outbox: &Outbox, db: &Path, unix_ms: f64) {
    for raised in open_alarms(db) {
        if raised.get("alarm_id").is_some_and(|id| !id.is_null()) {
            continue;
        }
        // The raise as this daemon's frames have always written it (an older
        // daemon's lacks only fields added since, which are optional).
        let Some(raise) = serde_json::from_value::<Alarm>(raised.clone())
            .ok()
            .and_then(|a| a.raise())
        else {
            tracing::error!("an alarm raise in the outbox cannot be read, not closed: {raised}");
            continue;
        };
        tracing::warn!(
            "the {} alarm raised at tick {} was still raised when the daemon last stopped: closed",
            raised["kind"],
            raise.tick
        );
        let data = Alarm::closing(raise, ClosedBy::Restart, unix_ms).data();
        if let Err(e) = outbox.enqueue("alarm.cleared", data) {
            tracing::error!("an alarm's closing could not be queued for its webhooks: {e}");
        }
    }
}
