//! The lab bus's queue in the outbox: each event's row for the bus (`[nats]`),
//! written in the same transaction as its webhook rows, and the bus sender's side
//! of it (what is due, what the stream acknowledged).
//!
//! Key decision: the bus is one more destination of the same durable outbox, not a
//! second log. An event is on disk for the bus before [`Outbox::enqueue`] returns,
//! with the id its webhooks carry (`webhook-id`), which the bus sends as its
//! `Nats-Msg-Id`: the stream stores a resent event once, and a receiver of both
//! sees one event. Rows are sent strictly in their order (`id`), one at a time, so
//! the stream holds a bench's events in the order they happened.

use rusqlite::params;

use super::error::*;
use super::outbox::Outbox;
use crate::clock::now_ms;

/// One event waiting for the bus's acknowledgement.
#[derive(Debug, Clone, PartialEq)]
pub struct BusEvent {
    /// Its row.
    pub id: i64,
    /// The event's id: its webhooks' `webhook-id`, the bus's `Nats-Msg-Id`.
    pub msg_id: String,
    /// `alarm.raised`, `experiment.finished`, …
    pub event_type: String,
    /// The JSON body, as the webhooks get it.
    pub body: String,
}

impl Outbox {
    /// The bus's wake-up: notified when a row for it is written.
    pub fn bus_wake(&self) -> &tokio::sync::Notify {
        &self.bus_wake
    }

    /// The oldest `limit` events the bus has not acknowledged, in order.
    pub fn bus_head(&self, limit: usize) -> Result<Vec<BusEvent>, WebhookError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare(
                "SELECT id, msg_id, event_type, body FROM bus_events
                 WHERE acked_ms IS NULL ORDER BY id LIMIT ?1",
            )
            .map_err(db("reading the bus queue"))?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let rows = stmt
            .query_map(params![limit], |r| {
                Ok(BusEvent {
                    id: r.get(0)?,
                    msg_id: r.get(1)?,
                    event_type: r.get(2)?,
                    body: r.get(3)?,
                })
            })
            .map_err(db("reading the bus queue"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(db("reading the bus queue"))
    }

    /// Records the stream's acknowledgement of event row `id`: its sequence, and
    /// whether the stream had it already (a resend).
    pub fn bus_acked(&self, id: i64, stream_seq: u64, duplicate: bool) -> Result<(), WebhookError> {
        self.conn()
            .execute(
                "UPDATE bus_events SET acked_ms = ?2, stream_seq = ?3, duplicate = ?4,
                 attempts = attempts + 1, last_error = NULL WHERE id = ?1",
                params![
                    id,
                    now_ms(),
                    i64::try_from(stream_seq).unwrap_or(i64::MAX),
                    duplicate
                ],
            )
            .map_err(db(format!(
                "recording the bus's acknowledgement of event {id}"
            )))?;
        Ok(())
    }

    /// Records a failed attempt at event row `id`.
    pub fn bus_attempt_failed(&self, id: i64, error: &str) -> Result<(), WebhookError> {
        self.conn()
            .execute(
                "UPDATE bus_events SET attempts = attempts + 1, last_error = ?2 WHERE id = ?1",
                params![id, error],
            )
            .map_err(db(format!("recording a bus attempt at event {id}")))?;
        Ok(())
    }

    /// Events the bus has not acknowledged yet.
    pub fn bus_pending(&self) -> Result<u64, WebhookError> {
        let n: i64 = self
            .conn()
            .query_row(
                "SELECT COUNT(*) FROM bus_events WHERE acked_ms IS NULL",
                [],
                |r| r.get(0),
            )
            .map_err(db("counting the bus's pending events"))?;
        Ok(u64::try_from(n).unwrap_or(0))
    }

    /// Deletes the rows the bus acknowledged more than `age_ms` ago (the stream
    /// has them); returns how many.
    pub fn bus_prune(&self, age_ms: i64) -> Result<usize, WebhookError> {
        self.conn()
            .execute(
                "DELETE FROM bus_events WHERE acked_ms IS NOT NULL AND acked_ms < ?1",
                params![now_ms().saturating_sub(age_ms)],
            )
            .map_err(db("pruning the bus queue"))
    }
}
