//! `GET /api/health` and `GET /api/status`: what a monitor and the dashboard read.
//!
//! Key decision: health is three states (ok; stopped; degraded: the loop runs but
//! nothing can be recorded) and only `ok` is a 200, so a monitor notices a daemon
//! that watches but cannot record.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

use super::answers::{
    AlarmLogStatus, CardStatus, Health, LoopView, RecorderStatus, Status, StorageStatus,
    WebhookStatus,
};
use crate::daemon::Daemon;

/// `GET /api/health`: 200 `ok`; 503 `stopped` (the loop) or `degraded` (the loop
/// runs, but nothing can be recorded: a monitor must notice, so not a 200).
pub(super) async fn health(State(d): State<Arc<Daemon>>) -> Response {
    let stop = d.live().loop_stop.clone();
    match (stop, d.recorder.failing()) {
        (None, None) => axum::Json(Health::Ok).into_response(),
        (Some(reason), _) => (
            StatusCode::SERVICE_UNAVAILABLE,
            axum::Json(Health::Stopped { reason }),
        )
            .into_response(),
        (None, Some(why)) => (
            StatusCode::SERVICE_UNAVAILABLE,
            axum::Json(Health::Degraded {
                reason: format!(
                    "storage {} cannot be written: {why}",
                    d.store.path().display()
                ),
                samples_lost: d.recorder.samples_lost(),
            }),
        )
            .into_response(),
    }
}

/// The outbox's waiting rows, in one trip to the blocking pool: webhook
/// deliveries, and events for the bus when the daemon has one. `None` for a count
/// the database would not give.
pub(super) async fn waiting(d: &Daemon) -> (Option<u64>, Option<u64>) {
    let outbox = Arc::clone(&d.outbox);
    let bus = d.bus.is_some();
    tokio::task::spawn_blocking(move || {
        let deliveries = outbox.pending().ok();
        let events = if bus { outbox.bus_pending().ok() } else { None };
        (deliveries, events)
    })
    .await
    .unwrap_or((None, None))
}

pub(super) async fn status(State(d): State<Arc<Daemon>>) -> Response {
    let st = d.status.snapshot();
    // The outbox query first, outside the state lock (the hub waits on that lock).
    let (queue_depth, bus_pending) = waiting(&d).await;
    let stats = {
        let d = Arc::clone(&d);
        tokio::task::spawn_blocking(move || d.store.stats().ok())
            .await
            .ok()
            .flatten()
    };
    let bus = d.bus.as_ref().map(|health| health.snapshot(bus_pending));
    let failing = d.recorder.failing();
    let live = d.live();
    let current = live.current.as_ref().map(|c| c.view());
    let us = |ns: u64| ns as f64 / 1000.0;
    axum::Json(Status {
        version: d.version,
        mode: live.mode,
        card: CardStatus {
            kind: d.card.kind,
            board: &d.card.board,
            calibration: &d.card.calibration,
            self_check: &d.self_check,
        },
        loop_: LoopView {
            period_s: d.period_s,
            running: st.running,
            realtime: st.realtime.as_ref().is_some_and(|r| r.is_realtime()),
            realtime_settings: st.realtime.clone(),
            ticks: st.ticks,
            loop_tick: st.loop_tick,
            latency_p99_us: us(st.latency.p99_ns),
            latency_max_us: us(st.latency.max_ns),
            compute_p99_us: us(st.compute.p99_ns),
            compute_max_us: us(st.compute.max_ns),
            overruns: st.late_ticks,
            missed_periods: st.missed_periods,
            sample_drops: st.sample_drops,
            event_drops: st.event_drops,
            output_v: st.output_v,
            speed_rad_s: st.speed_rad_s,
            stop: live.loop_stop.clone(),
        },
        experiment: current,
        queue: live.queue.iter().map(|q| q.id).collect(),
        alarms_raised: live.alarms_raised,
        last_alarm_raised_tick: live.last_raise_tick,
        recorder: RecorderStatus {
            backlog_rows: d.recorder.backlog_rows(),
            backlog_peak_rows: d.recorder.backlog_peak_rows(),
        },
        storage: StorageStatus {
            path: d.store.path(),
            writable: failing.is_none(),
            error: failing.clone(),
            samples_lost: d.recorder.samples_lost(),
            write_errors: d.recorder.write_errors(),
            pending_changes: d.recorder.pending_changes(),
            stats,
            retain_monitoring_h: d.setup.config.storage.retain_monitoring_h,
            alarm_context_s: d.setup.config.storage.alarm_context_s,
        },
        ws_clients: d.ws_clients.load(Ordering::Relaxed),
        webhooks: WebhookStatus {
            queue_depth,
            stats: d.outbox.stats(),
        },
        alarm_log: {
            let (open, unacknowledged) = d.alarm_log.counts();
            AlarmLogStatus {
                open,
                unacknowledged,
                unwritten: d.alarm_log.unwritten().0,
            }
        },
        shelving: d.alarm_log.shelving(crate::clock::now_ms_f64()),
        bus,
    })
    .into_response()
}
