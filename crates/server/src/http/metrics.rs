//! `GET /metrics`: the daemon's figures in Prometheus's text format.
//!
//! Key decision: read from the same snapshots as `/api/status` (the loop's status,
//! the recorder's and the outbox's counters), never from the loop itself, so a
//! scrape costs the real-time thread nothing.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};

use crate::daemon::Daemon;

/// `GET /metrics`: Prometheus text format.
pub(super) async fn metrics(State(d): State<Arc<Daemon>>) -> Response {
    use std::fmt::Write as _;
    let st = d.status.snapshot();
    let (alarms, queued, mode_running) = {
        let live = d.live();
        (
            live.alarms_raised,
            live.queue.len(),
            live.loop_stop.is_none(),
        )
    };
    let stats = d.outbox.stats();
    let pending = {
        let outbox = Arc::clone(&d.outbox);
        tokio::task::spawn_blocking(move || outbox.pending().ok())
            .await
            .ok()
            .flatten()
    };
    let mut out = String::new();
    let mut metric = |name: &str, kind: &str, help: &str, samples: &[(&str, f64)]| {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
        for (labels, v) in samples {
            let _ = writeln!(out, "{name}{labels} {v}");
        }
    };
    let s = |ns: u64| ns as f64 / 1e9;
    metric(
        "motorlab_loop_running",
        "gauge",
        "1 while the real-time loop runs.",
        &[("", f64::from(u8::from(st.running && mode_running)))],
    );
    metric(
        "motorlab_storage_samples_lost_total",
        "counter",
        "Sample rows that could not be recorded (disk full, write errors).",
        &[("", d.recorder.samples_lost() as f64)],
    );
    metric(
        "motorlab_storage_write_errors_total",
        "counter",
        "Writes to the database that failed.",
        &[("", d.recorder.write_errors() as f64)],
    );
    metric(
        "motorlab_storage_writable",
        "gauge",
        "1 while the database takes writes, 0 while they fail.",
        &[("", f64::from(u8::from(d.recorder.failing().is_none())))],
    );
    metric(
        "motorlab_loop_period_seconds",
        "gauge",
        "The loop period.",
        &[("", d.period_s)],
    );
    metric(
        "motorlab_loop_ticks_total",
        "counter",
        "Loop ticks executed.",
        &[("", st.ticks as f64)],
    );
    metric(
        "motorlab_loop_overruns_total",
        "counter",
        "Ticks that woke a period or more late.",
        &[("", st.late_ticks as f64)],
    );
    metric(
        "motorlab_loop_missed_periods_total",
        "counter",
        "Sample instants skipped because the loop was late.",
        &[("", st.missed_periods as f64)],
    );
    metric(
        "motorlab_loop_sample_drops_total",
        "counter",
        "Samples dropped because their consumer was behind.",
        &[("", st.sample_drops as f64)],
    );
    metric(
        "motorlab_loop_event_drops_total",
        "counter",
        "Events dropped because their consumer was behind.",
        &[("", st.event_drops as f64)],
    );
    metric(
        "motorlab_loop_wakeup_latency_seconds",
        "summary",
        "How late after its deadline each tick started.",
        &[
            ("{quantile=\"0.5\"}", s(st.latency.p50_ns)),
            ("{quantile=\"0.99\"}", s(st.latency.p99_ns)),
            ("{quantile=\"0.999\"}", s(st.latency.p999_ns)),
            ("{quantile=\"1\"}", s(st.latency.max_ns)),
            ("_count", st.latency.count as f64),
        ],
    );
    metric(
        "motorlab_loop_compute_seconds",
        "summary",
        "Time from wake-up to the end of a tick, card I/O included.",
        &[
            ("{quantile=\"0.5\"}", s(st.compute.p50_ns)),
            ("{quantile=\"0.99\"}", s(st.compute.p99_ns)),
            ("{quantile=\"1\"}", s(st.compute.max_ns)),
            ("_count", st.compute.count as f64),
        ],
    );
    metric(
        "motorlab_output_volts",
        "gauge",
        "The voltage on the motor output.",
        &[("", st.output_v)],
    );
    metric(
        "motorlab_speed_rad_per_second",
        "gauge",
        "The measured speed.",
        &[("", st.speed_rad_s)],
    );
    metric(
        "motorlab_alarms_raised_total",
        "counter",
        "Alarms raised since start-up.",
        &[("", alarms as f64)],
    );
    metric(
        "motorlab_experiments_queued",
        "gauge",
        "Experiments waiting.",
        &[("", queued as f64)],
    );
    metric(
        "motorlab_ws_clients",
        "gauge",
        "WebSocket clients connected.",
        &[("", d.ws_clients.load(Ordering::Relaxed) as f64)],
    );
    metric(
        "motorlab_webhook_deliveries_total",
        "counter",
        "Webhook deliveries by outcome since start-up.",
        &[
            ("{outcome=\"delivered\"}", stats.delivered as f64),
            ("{outcome=\"failed\"}", stats.failed as f64),
        ],
    );
    metric(
        "motorlab_webhook_retries_total",
        "counter",
        "Webhook attempts that will be retried.",
        &[("", stats.retried as f64)],
    );
    metric(
        "motorlab_webhook_events_unwritten",
        "gauge",
        "Webhook events waiting in memory for the storage to take writes again.",
        &[("", stats.unwritten as f64)],
    );
    metric(
        "motorlab_webhook_events_lost_total",
        "counter",
        "Webhook events lost: too many waiting for the storage, or still waiting at a stop.",
        &[("", stats.lost as f64)],
    );
    if let Some(p) = pending {
        metric(
            "motorlab_webhook_pending",
            "gauge",
            "Webhook deliveries waiting.",
            &[("", p as f64)],
        );
    }
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        out,
    )
        .into_response()
}
