//! The experiment manager: the tokio task that runs the queued experiments one at
//! a time.
//!
//! Key decision: the manager owns an experiment's life from queue to score — motor
//! to rest, schedule, scoring, end event, back to monitoring — and learns what the
//! loop did only from the hub's `Lifecycle` messages, so it never reads the loop's
//! rings and never makes the loop wait.

use std::sync::Arc;
use std::time::{Duration, Instant};

use motorlab_fdd::EpisodeLog;
use motorlab_rt::{Command, ExperimentStart};
use serde_json::{Value, json};
use tokio::sync::{mpsc, watch};

use crate::model::ExperimentState;

use super::state::{Current, Daemon, Lifecycle, Mode, Queued};

/// How long the end of an experiment waits for the recorder's count of its
/// samples.
const TALLY_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a real motor may take to come to rest before an experiment fails.
pub const REST_TIMEOUT: Duration = Duration::from_secs(30);

pub(super) async fn manager(
    d: Arc<Daemon>,
    mut lifecycle: mpsc::UnboundedReceiver<Lifecycle>,
    mut shutdown: watch::Receiver<bool>,
) {
    loop {
        let next = {
            let mut live = d.live();
            let loop_dead = live.loop_stop.clone();
            if let Some(reason) = loop_dead {
                // Nothing can run any more: fail what waits.
                let never: Vec<i64> = live.queue.drain(..).map(|q| q.id).collect();
                drop(live);
                for id in never {
                    d.end_unrun(
                        id,
                        ExperimentState::NotRun,
                        &format!("never ran: the loop stopped ({reason})"),
                        None,
                    );
                }
                None
            } else if d.is_stopping() {
                None
            } else {
                live.queue.pop_front()
            }
        };
        match next {
            Some(q) => run_experiment(&d, q, &mut lifecycle).await,
            None => {
                tokio::select! {
                    _ = d.work.notified() => {}
                    _ = shutdown.changed() => return,
                    // Lifecycle events with nothing running are stale; drop them.
                    ev = lifecycle.recv() => if ev.is_none() { return },
                }
                if *shutdown.borrow() {
                    return;
                }
            }
        }
    }
}

async fn run_experiment(d: &Daemon, q: Queued, lifecycle: &mut mpsc::UnboundedReceiver<Lifecycle>) {
    let Queued {
        id,
        schedule,
        prepared,
    } = q;
    let voltage_v = prepared.voltage_v();
    let monitor_v = {
        let mut live = d.live();
        live.mode = Mode::Experiment;
        live.current = Some(Current {
            id,
            started: false,
            stop_requested: false,
            episodes: EpisodeLog::new(),
        });
        live.monitor_voltage_v
    };
    d.experiment_frame(id, ExperimentState::Running);
    // The bus's life-cycle event (no webhook takes it: their end event says all;
    // without a bus the outbox keeps nothing of it).
    let data = serde_json::json!({
        "id": id, "state": "running",
        "duration_s": schedule.duration_s, "voltage_v": voltage_v,
    });
    queue_event(d, id, "experiment.started", data).await;
    let outcome = drive(d, id, schedule.duration_s, prepared, lifecycle).await;
    // Every row the hub handed over has been tried once the writer answers: an
    // experiment with a hole is never finished, nor scored as if whole.
    let missing = {
        let recorder = d.recorder.clone();
        tokio::task::spawn_blocking(move || recorder.tally(id, TALLY_TIMEOUT))
            .await
            .ok()
            .flatten()
    };
    let hole = match missing {
        Some((handed, lost)) if lost > 0 => Some(format!(
            "{lost} of {handed} samples could not be recorded ({})",
            d.recorder
                .failing()
                .unwrap_or_else(|| "a write to the database failed".to_string())
        )),
        Some(_) => None,
        None => {
            tracing::warn!(
                "experiment {id}: the recorder did not confirm its samples within {} s",
                TALLY_TIMEOUT.as_secs()
            );
            None
        }
    };
    let mut pending_score: Option<Value> = None;
    let (state, message) = match outcome {
        _ if hole.is_some() => {
            let why = match outcome {
                Outcome::Finished(_) => None,
                Outcome::Stopped(m) | Outcome::Failed(m) => Some(m),
            };
            let hole = hole.unwrap_or_default();
            (
                ExperimentState::Failed,
                Some(why.map_or(hole.clone(), |w| format!("{hole}; {w}"))),
            )
        }
        Outcome::Finished(ticks) => {
            let scoring = {
                let live = d.live();
                let log = live
                    .current
                    .as_ref()
                    .map(|c| c.episodes.clone())
                    .unwrap_or_default();
                drop(live);
                let episodes = log.episodes();
                let settle_s = d.setup.config.scoring.settle_s;
                let score = motorlab_fdd::score(&schedule, d.period_s, episodes, settle_s);
                let mut v = motorlab_run::report::scoring_json(
                    d.period_s, ticks, voltage_v, &schedule, episodes, &score,
                );
                let names: Vec<String> = d.setup.detectors.iter().map(|x| x.name.clone()).collect();
                v["detectors"] = motorlab_run::report::detectors_json(
                    d.period_s, &schedule, &log, &names, settle_s,
                );
                v
            };
            d.recorder.score(id, scoring.clone());
            pending_score = Some(scoring);
            (ExperimentState::Finished, None)
        }
        Outcome::Stopped(msg) => (ExperimentState::Stopped, Some(msg)),
        Outcome::Failed(msg) => (ExperimentState::Failed, Some(msg)),
    };
    d.recorder.ended(id, state, message.clone());
    // Every outcome is an end for the webhooks; only a finished run has a score.
    let data = crate::daemon::closing::experiment_end(
        id,
        state,
        message.as_deref(),
        pending_score.as_ref(),
        None,
    );
    queue_event(d, id, "experiment.finished", data).await;
    // Back to the previous mode: the monitoring voltage (monitoring time counts from
    // the experiment's end, which the hub set when the loop said so).
    let _ = d.command(Command::SetVoltage(monitor_v));
    {
        let mut live = d.live();
        live.current = None;
        if live.mode != Mode::Stopped {
            live.mode = if monitor_v != 0.0 {
                Mode::Monitoring
            } else {
                Mode::Idle
            };
        }
    }
    d.experiment_frame(id, state);
}

enum Outcome {
    Finished(u64),
    Stopped(String),
    Failed(String),
}

fn stop_requested(d: &Daemon) -> bool {
    d.live().current.as_ref().is_some_and(|c| c.stop_requested)
}

async fn drive(
    d: &Daemon,
    id: i64,
    duration_s: f64,
    prepared: motorlab_rt::Prepared,
    lifecycle: &mut mpsc::UnboundedReceiver<Lifecycle>,
) -> Outcome {
    // The start admission prepared (`motorlab simulate` makes the same one).
    let start = ExperimentStart::prepared(id as u64, prepared);
    // From rest: 0 V first. The simulated card restarts its motor at rest when the
    // experiment starts, so only a real motor has to be waited for.
    if let Err(e) = d.command(Command::SetVoltage(0.0)) {
        return Outcome::Failed(e.to_string());
    }
    if d.card.kind != "sim" {
        let rest = rest_speed_rad_s(d);
        let since = Instant::now();
        let mut still = 0;
        while still < 20 {
            if stop_requested(d) {
                return Outcome::Stopped("stopped while the motor came to rest".to_string());
            }
            if d.live().loop_stop.is_some() {
                return Outcome::Failed("the loop stopped".to_string());
            }
            let speed = d.status.snapshot().speed_rad_s;
            still = if speed.abs() < rest { still + 1 } else { 0 };
            if since.elapsed() > REST_TIMEOUT {
                return Outcome::Failed(format!(
                    "the motor did not come to rest within {} s (still {speed:.3} rad/s)",
                    REST_TIMEOUT.as_secs()
                ));
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
    if stop_requested(d) {
        return Outcome::Stopped("stopped before its schedule started".to_string());
    }
    if let Err(e) = d.command(Command::StartExperiment(start)) {
        return Outcome::Failed(e.to_string());
    }
    // Generous: the schedule's own time, plus slack for a loaded machine. Clamped
    // (the API admits at most a day) so that no duration can overflow the deadline.
    let limit = Duration::from_secs_f64((duration_s * 2.0 + 30.0).clamp(30.0, 3.0 * 86_400.0));
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        let ev = tokio::select! {
            ev = lifecycle.recv() => ev,
            _ = tokio::time::sleep_until(deadline) => {
                let _ = d.command(Command::StopExperiment);
                return Outcome::Failed(format!("no end of the experiment after {} s", limit.as_secs()));
            }
        };
        match ev {
            Some(Lifecycle::Started(x)) if x == id => {
                d.recorder.started(id);
                if let Some(c) = d.live().current.as_mut() {
                    c.started = true;
                }
                // A stop asked while it was starting.
                if stop_requested(d) {
                    let _ = d.command(Command::StopExperiment);
                }
            }
            Some(Lifecycle::Finished(x, ticks)) if x == id => return Outcome::Finished(ticks),
            Some(Lifecycle::Stopped(x, ticks)) if x == id => {
                let why = if d.is_stopping() {
                    "the daemon shut down"
                } else {
                    "stopped on request"
                };
                return Outcome::Stopped(format!("{why} after {ticks} ticks"));
            }
            Some(Lifecycle::Rejected(x, why)) if x == id => return Outcome::Failed(why),
            // Unless a re-arm has replaced the loop since: then the stop is an old
            // loop's, left in the channel (the rest wait does not read it).
            Some(Lifecycle::LoopStopped(why)) if d.live().loop_stop.is_some() => {
                return Outcome::Failed(format!("the loop stopped: {why}"));
            }
            Some(_) => {}
            None => return Outcome::Failed("the daemon is shutting down".to_string()),
        }
    }
}

/// "At rest": 2 % of the model's steady speed at the loop voltage (at least
/// 0.02 rad/s), so tachogenerator noise does not keep a stopped motor "turning".
fn rest_speed_rad_s(d: &Daemon) -> f64 {
    let v = d.setup.config.loop_.voltage_v;
    let steady = d
        .setup
        .design
        .continuous
        .steady_state(v)
        .map_or(1.0, |x| x[1].abs());
    (0.02 * steady).max(0.02)
}

/// The provenance record of an experiment: everything needed to reproduce it.
pub fn provenance(d: &Daemon, schedule: &Value) -> Value {
    json!({
        "software": {"name": "motorlab", "version": d.version},
        "config": d.setup.config,
        "config_file": d.setup.source,
        "card": {"kind": d.card.kind, "board": d.card.board, "calibration": d.card.calibration},
        // A, B, C, Ad, Bd, L, poles and g, as `motorlab model --json` prints them.
        "design": motorlab_run::report::design_json(&d.setup.design),
        "thresholds": motorlab_run::report::alarm_json(&d.live().alarm),
        "schedule": schedule,
    })
}

/// Queues experiment `id`'s event for its webhooks and the bus, on the blocking
/// pool (a SQLite transaction); a failure is logged and the run goes on.
async fn queue_event(d: &Daemon, id: i64, event_type: &'static str, data: serde_json::Value) {
    let outbox = Arc::clone(&d.outbox);
    let e = match tokio::task::spawn_blocking(move || outbox.enqueue(event_type, data)).await {
        Ok(Ok(_)) => return,
        Ok(Err(e)) => e.to_string(),
        Err(e) => e.to_string(),
    };
    tracing::error!("experiment {id}'s {event_type} could not be queued: {e}");
}
