//! `GET /metrics`: the daemon's figures in Prometheus's text format.
//!
//! Key decision: read from the same snapshots as `/api/status` (the loop's status,
//! the recorder's and the outbox's counters), never from the loop itself, so a
//! scrape costs the real-time thread nothing.

use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};

use crate::daemon::Daemon;

/// The text exposition format, one metric family at a time.
#[derive(Default)]
struct Exposition(String);

impl Exposition {
    /// A family with its samples: `(labels, value)`, the labels as written after the
    /// name (`""`, `{quantile="0.5"}`, `_count`).
    fn family(&mut self, name: &str, kind: &str, help: &str, samples: &[(&str, f64)]) {
        let _ = writeln!(self.0, "# HELP {name} {help}\n# TYPE {name} {kind}");
        for (labels, v) in samples {
            let _ = writeln!(self.0, "{name}{labels} {v}");
        }
    }

    fn gauge(&mut self, name: &str, help: &str, v: f64) {
        self.family(name, "gauge", help, &[("", v)]);
    }

    fn counter(&mut self, name: &str, help: &str, v: f64) {
        self.family(name, "counter", help, &[("", v)]);
    }
}

/// `GET /metrics`: Prometheus text format.
pub(super) async fn metrics(State(d): State<Arc<Daemon>>) -> Response {
    let st = d.status.snapshot();
    let (alarms, queued, mode_running) = {
        let live = d.live();
        (
            live.alarms_raised,
            live.queue.len(),
            live.loop_stop.is_none(),
        )
    };
    let (alarms_open, alarms_unacknowledged) = d.alarm_log.counts();
    let stats = d.outbox.stats();
    let (pending, bus_pending) = super::status::waiting(&d).await;
    let bus = d.bus.as_ref().map(|b| b.snapshot(bus_pending));
    let flag = |b: bool| f64::from(u8::from(b));
    let s = |ns: u64| ns as f64 / 1e9;
    let rec = &d.recorder;
    let mut m = Exposition::default();
    #[rustfmt::skip]
    {
        m.gauge("motorlab_loop_running", "1 while the real-time loop runs.", flag(st.running && mode_running));
        m.counter("motorlab_storage_samples_lost_total", "Sample rows that could not be recorded (disk full, write errors).", rec.samples_lost() as f64);
        m.counter("motorlab_storage_write_errors_total", "Writes to the database that failed.", rec.write_errors() as f64);
        m.gauge("motorlab_storage_writable", "1 while the database takes writes, 0 while they fail.", flag(rec.failing().is_none()));
        m.gauge("motorlab_loop_period_seconds", "The loop period.", d.period_s);
        m.counter("motorlab_loop_ticks_total", "Loop ticks executed.", st.ticks as f64);
        m.counter("motorlab_loop_overruns_total", "Ticks that woke a period or more late.", st.late_ticks as f64);
        m.counter("motorlab_loop_missed_periods_total", "Sample instants skipped because the loop was late.", st.missed_periods as f64);
        m.counter("motorlab_loop_sample_drops_total", "Samples dropped because their consumer was behind.", st.sample_drops as f64);
        m.counter("motorlab_loop_event_drops_total", "Events dropped because their consumer was behind.", st.event_drops as f64);
        m.family("motorlab_loop_wakeup_latency_seconds", "summary", "How late after its deadline each tick started.", &[
            ("{quantile=\"0.5\"}", s(st.latency.p50_ns)),
            ("{quantile=\"0.99\"}", s(st.latency.p99_ns)),
            ("{quantile=\"0.999\"}", s(st.latency.p999_ns)),
            ("{quantile=\"1\"}", s(st.latency.max_ns)),
            ("_count", st.latency.count as f64),
        ]);
        m.family("motorlab_loop_compute_seconds", "summary", "Time from wake-up to the end of a tick, card I/O included.", &[
            ("{quantile=\"0.5\"}", s(st.compute.p50_ns)),
            ("{quantile=\"0.99\"}", s(st.compute.p99_ns)),
            ("{quantile=\"1\"}", s(st.compute.max_ns)),
            ("_count", st.compute.count as f64),
        ]);
        m.gauge("motorlab_output_volts", "The voltage on the motor output.", st.output_v);
        m.gauge("motorlab_speed_rad_per_second", "The measured speed.", st.speed_rad_s);
        m.counter("motorlab_alarms_raised_total", "Alarms raised since start-up.", alarms as f64);
        m.gauge("motorlab_alarms_open", "Alarm episodes open now (latched ones waiting for an acknowledgement included).", alarms_open as f64);
        m.gauge("motorlab_alarms_unacknowledged", "Alarm episodes no one has acknowledged, open or ended.", alarms_unacknowledged as f64);
        m.gauge("motorlab_alarms_shelved", "1 while alarms are shelved (no alarm webhooks).", flag(d.alarm_log.shelving(crate::clock::now_ms_f64()).is_some()));
        m.gauge("motorlab_experiments_queued", "Experiments waiting.", queued as f64);
        m.gauge("motorlab_ws_clients", "WebSocket clients connected.", d.ws_clients.load(Ordering::Relaxed) as f64);
        m.family("motorlab_webhook_deliveries_total", "counter", "Webhook deliveries by outcome since start-up.", &[
            ("{outcome=\"delivered\"}", stats.delivered as f64),
            ("{outcome=\"failed\"}", stats.failed as f64),
        ]);
        m.counter("motorlab_webhook_retries_total", "Webhook attempts that will be retried.", stats.retried as f64);
        m.gauge("motorlab_webhook_events_unwritten", "Webhook events waiting in memory for the storage to take writes again.", stats.unwritten as f64);
        m.counter("motorlab_webhook_events_lost_total", "Webhook events lost: too many waiting for the storage, or still waiting at a stop.", stats.lost as f64);
        if let Some(p) = pending {
            m.gauge("motorlab_webhook_pending", "Webhook deliveries waiting.", p as f64);
        }
        if let Some(b) = &bus {
            m.gauge("motorlab_bus_connected", "1 while the lab bus (NATS) is connected.", flag(b.state == crate::bus::health::LinkState::Connected));
            m.gauge("motorlab_bus_stream_ready", "1 once the events stream takes this bench's events.", flag(b.stream_ready));
            if let Some(p) = b.pending_events {
                m.gauge("motorlab_bus_events_pending", "Events waiting for the stream's acknowledgement (kept in the database).", p as f64);
            }
            m.counter("motorlab_bus_events_acked_total", "Events the stream acknowledged.", b.events_acked as f64);
            m.counter("motorlab_bus_events_duplicate_total", "Resent events the stream already had.", b.events_duplicate as f64);
            m.counter("motorlab_bus_event_failures_total", "Attempts at an event that failed (each retried).", b.event_failures as f64);
            m.counter("motorlab_bus_connects_total", "Connections to the bus made.", b.connects as f64);
            m.counter("motorlab_bus_status_sent_total", "Status messages sent.", b.status_sent as f64);
            m.family("motorlab_bus_samples_total", "counter", "Samples messages by outcome.", &[
                ("{outcome=\"sent\"}", b.samples_sent as f64),
                ("{outcome=\"dropped\"}", b.samples_dropped as f64),
            ]);
        }
    };
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        m.0,
    )
        .into_response()
}
