//! The bench's status on the bus every `[nats] status_interval_s`: on
//! `<prefix>.<bench>.status` (core NATS, the lab view's heartbeat) and as the
//! bench's value in the `<prefix>_benches` bucket (what a late viewer reads first).
//!
//! Key decision: a status is a snapshot, so one not sent is simply skipped, never
//! queued: while the bus is down nothing is built or buffered, and a viewer sees
//! the bench go stale, which is the truth. A write to the bucket waits at most
//! its own timeout.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use async_nats::jetstream::{self, kv, stream};
use motorlab_config::nats::{NatsSection, Subject};
use tokio::sync::watch;

use super::link::{JS_TIMEOUT, Link};
use super::messages::{BenchStatus, LoopHealth, encode};
use crate::daemon::Daemon;

/// Revisions the bucket keeps per bench.
const HISTORY: i64 = 5;

/// The bucket's backing stream, made by hand: async-nats's `create_key_value`
/// asks for account details a 2.9 server does not send. This is the stream a
/// NATS client makes for a bucket (`KV_<bucket>`, subjects `$KV.<bucket>.>`).
pub(super) fn bucket_stream(n: &NatsSection) -> stream::Config {
    let bucket = n.bucket();
    stream::Config {
        name: format!("KV_{bucket}"),
        description: Some("motorlab: each bench's last status".to_string()),
        subjects: vec![format!("$KV.{bucket}.>")],
        max_messages_per_subject: HISTORY,
        max_message_size: 256 * 1024,
        storage: stream::StorageType::File,
        allow_rollup: true,
        deny_delete: true,
        allow_direct: true,
        discard: stream::DiscardPolicy::New,
        num_replicas: 1,
        ..Default::default()
    }
}

async fn open_bucket(js: &jetstream::Context, n: &NatsSection) -> Result<kv::Store, String> {
    js.get_or_create_stream(bucket_stream(n))
        .await
        .map_err(|e| format!("making bucket {}: {e}", n.bucket()))?;
    js.get_key_value(n.bucket())
        .await
        .map_err(|e| format!("opening bucket {}: {e}", n.bucket()))
}

/// The bench's status now.
pub(super) fn status(d: &Daemon, n: &NatsSection, dashboard_url: &str) -> BenchStatus {
    let st = d.status.snapshot();
    let live = d.live();
    let mut status = BenchStatus {
        type_: "status",
        bench: n.bench.clone(),
        unix_ms: crate::clock::now_ms_f64(),
        interval_s: n.status_interval_s,
        version: d.version,
        dashboard_url: dashboard_url.to_string(),
        mode: live.mode,
        loop_: LoopHealth {
            running: st.running && live.loop_stop.is_none(),
            stop: live.loop_stop.clone(),
            period_s: d.period_s,
            ticks: st.ticks,
            latency_p99_us: st.latency.p99_ns as f64 / 1000.0,
            overruns: st.late_ticks,
            missed_periods: st.missed_periods,
        },
        experiment: live.current.as_ref().map(|c| c.view()),
        queue: live.queue.iter().map(|q| q.id).collect(),
        band: crate::frames::BandLimits {
            lower: live.alarm.band.lower,
            upper: live.alarm.band.upper,
        },
        // Filled below, after the live state's lock is released.
        open_alarms: Vec::new(),
        alarms_raised: live.alarms_raised,
    };
    drop(live);
    status.open_alarms = d.raises_in_force();
    status
}

/// Sends the status every interval until `shutdown`.
pub(super) async fn run(
    d: Arc<Daemon>,
    link: Link,
    dashboard_url: String,
    mut shutdown: watch::Receiver<bool>,
) {
    let Link {
        n,
        client,
        js,
        mut up,
        health,
    } = link;
    let subject = n.subject(Subject::Status);
    let mut bucket: Option<kv::Store> = None;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(n.status_interval_s));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = up.changed() => {
                // Connected again: a status now, not an interval later.
                if !*up.borrow() { continue; }
            }
            _ = shutdown.changed() => return,
        }
        if *shutdown.borrow() {
            return;
        }
        if !*up.borrow() {
            continue;
        }
        let text = encode(&status(&d, &n, &dashboard_url));
        if client
            .publish(subject.clone(), text.clone().into())
            .await
            .is_ok()
        {
            health.status_sent.fetch_add(1, Ordering::Relaxed);
        }
        if bucket.is_none() {
            match open_bucket(&js, &n).await {
                Ok(b) => bucket = Some(b),
                Err(e) => {
                    if health.set_error(Some(e.clone())) {
                        tracing::warn!("lab bus: {e}");
                    }
                }
            }
        }
        if let Some(b) = &bucket {
            let put = tokio::time::timeout(JS_TIMEOUT, b.put(&n.bench, text.into()));
            if let Ok(Err(e)) = put.await {
                let e = format!("writing {} to bucket {}: {e}", n.bench, n.bucket());
                if health.set_error(Some(e.clone())) {
                    tracing::warn!("lab bus: {e}");
                }
                // Deleted, perhaps: made again at the next status.
                bucket = None;
            }
        }
    }
}
