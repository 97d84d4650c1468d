//! The bench's events to the lab's JetStream stream: the outbox's bus rows, sent in
//! order, one at a time, each until the stream acknowledges it.
//!
//! Key decision: an event is done only when the stream's acknowledgement is
//! recorded in the database. A publish whose acknowledgement does not come (the
//! bus went down, the acknowledgement was lost, the daemon was killed) is sent
//! again with the same `Nats-Msg-Id`, which the stream stores once within its
//! duplicate window; the next event waits behind it, so the stream keeps a bench's
//! order. Nothing here is on the loop's, the recorder's or a request's path: a bus
//! that is down only makes rows wait on disk.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use async_nats::HeaderMap;
use async_nats::header::NATS_MESSAGE_ID;
use async_nats::jetstream::{self, stream};
use motorlab_config::nats::{NatsSection, Subject};
use tokio::sync::watch;

use super::link::Link;
use crate::webhook::{BusEvent, Outbox};

/// Events read from the database at a time.
const BATCH: usize = 64;
/// The wait after a failed attempt, doubling up to [`RETRY_MAX`].
const RETRY_MIN: Duration = Duration::from_millis(250);
const RETRY_MAX: Duration = Duration::from_secs(5);
/// Acknowledged rows are kept this long (the stream has them), then deleted.
const KEEP_ACKED_MS: i64 = 24 * 3_600_000;

/// The stream's configuration when this daemon creates it.
pub(super) fn stream_config(n: &NatsSection) -> stream::Config {
    stream::Config {
        name: n.stream(),
        description: Some("motorlab: every bench's alarm and experiment events".to_string()),
        subjects: n.stream_subjects(),
        storage: stream::StorageType::File,
        retention: stream::RetentionPolicy::Limits,
        discard: stream::DiscardPolicy::Old,
        max_age: Duration::from_secs_f64(n.stream_max_age_h * 3600.0),
        max_bytes: i64::try_from(n.stream_max_bytes).unwrap_or(i64::MAX),
        duplicate_window: Duration::from_secs_f64(n.duplicate_window_s),
        num_replicas: 1,
        ..Default::default()
    }
}

/// Finds the events stream, or makes it, and checks that it takes this bench's
/// event subjects; the error says what is wrong with it. One request when the
/// stream exists (its info comes with it), two when this daemon makes it; another
/// bench's daemon making it at the same moment is fine (the same configuration).
pub(super) async fn ensure_stream(js: &jetstream::Context, n: &NatsSection) -> Result<(), String> {
    let name = n.stream();
    let stream = js
        .get_or_create_stream(stream_config(n))
        .await
        .map_err(|e| format!("finding or creating stream {name}: {e}"))?;
    let info = &stream.cached_info().config;
    for kind in [Subject::Alarm, Subject::Experiment] {
        let subject = n.subject(kind);
        if !info.subjects.iter().any(|p| subject_matches(p, &subject)) {
            return Err(format!(
                "stream {name} does not take {subject} (its subjects: {}); add {} to it, or give this bench another nats.subject_prefix",
                info.subjects.join(", "),
                n.stream_subjects().join(" and ")
            ));
        }
    }
    Ok(())
}

/// Whether NATS subject pattern `pattern` (`*` one token, `>` the rest) matches
/// `subject`.
pub(super) fn subject_matches(pattern: &str, subject: &str) -> bool {
    let mut p = pattern.split('.');
    let mut s = subject.split('.');
    loop {
        match (p.next(), s.next()) {
            (Some(">"), Some(_)) => return true,
            (Some("*"), Some(_)) => {}
            (Some(a), Some(b)) if a == b => {}
            (None, None) => return true,
            _ => return false,
        }
    }
}

/// The subject of an outbox event type.
pub(super) fn subject_of(n: &NatsSection, event_type: &str) -> String {
    if event_type.starts_with("experiment.") {
        n.subject(Subject::Experiment)
    } else {
        n.subject(Subject::Alarm)
    }
}

/// Sends the outbox's bus rows until `shutdown` is true (what is left waits in
/// the database for the next start).
pub(super) async fn run(link: Link, outbox: Arc<Outbox>, mut shutdown: watch::Receiver<bool>) {
    let Link {
        n,
        js,
        mut up,
        health,
        ..
    } = link;
    let mut retry = RETRY_MIN;
    let mut last_prune = tokio::time::Instant::now();
    loop {
        if *shutdown.borrow() {
            return;
        }
        // Connected first: a publish while down would only wait for its timeout.
        if !*up.borrow() {
            tokio::select! {
                _ = up.changed() => {}
                _ = shutdown.changed() => {}
            }
            continue;
        }
        if !health.stream_ready() {
            match ensure_stream(&js, &n).await {
                Ok(()) => {
                    health.set_stream_ready(true);
                    health.set_error(None);
                    retry = RETRY_MIN;
                }
                Err(e) => {
                    if health.set_error(Some(e.clone())) {
                        tracing::error!("lab bus: {e}");
                    }
                    pause(&mut retry, &mut shutdown).await;
                    continue;
                }
            }
        }
        let head = {
            let outbox = Arc::clone(&outbox);
            tokio::task::spawn_blocking(move || outbox.bus_head(BATCH)).await
        };
        let head = match head {
            Ok(Ok(h)) => h,
            Ok(Err(e)) => {
                tracing::error!("lab bus: {e}");
                pause(&mut retry, &mut shutdown).await;
                continue;
            }
            // A panic while reading the queue (a bug): said, and tried again, not
            // a sender that ends without a word.
            Err(e) => {
                tracing::error!("lab bus: reading the queue: {e}");
                pause(&mut retry, &mut shutdown).await;
                continue;
            }
        };
        if head.is_empty() {
            if last_prune.elapsed() > Duration::from_secs(600) {
                last_prune = tokio::time::Instant::now();
                let outbox = Arc::clone(&outbox);
                let _ = tokio::task::spawn_blocking(move || outbox.bus_prune(KEEP_ACKED_MS)).await;
            }
            tokio::select! {
                _ = outbox.bus_wake().notified() => {}
                _ = shutdown.changed() => {}
                _ = up.changed() => {}
                // A wake-up is never lost (notify_one keeps a permit), but a look
                // now and then costs nothing.
                _ = tokio::time::sleep(Duration::from_secs(30)) => {}
            }
            continue;
        }
        for event in head {
            match send(&js, &n, &event).await {
                Ok(ack) => {
                    retry = RETRY_MIN;
                    health.events_acked.fetch_add(1, Ordering::Relaxed);
                    if ack.duplicate {
                        health.events_duplicate.fetch_add(1, Ordering::Relaxed);
                    }
                    let outbox = Arc::clone(&outbox);
                    let (id, seq, dup) = (event.id, ack.sequence, ack.duplicate);
                    let recorded =
                        tokio::task::spawn_blocking(move || outbox.bus_acked(id, seq, dup)).await;
                    if let Ok(Err(e)) = recorded {
                        // Sent again later, and stored once: the id is the same.
                        tracing::error!("lab bus: {e}");
                    }
                }
                Err(e) => {
                    health.event_failures.fetch_add(1, Ordering::Relaxed);
                    let e = format!("publishing {} {}: {e}", event.event_type, event.msg_id);
                    if health.set_error(Some(e.clone())) {
                        tracing::warn!("lab bus: {e}; sending it again");
                    }
                    let outbox = Arc::clone(&outbox);
                    let id = event.id;
                    let _ = tokio::task::spawn_blocking(move || outbox.bus_attempt_failed(id, &e))
                        .await;
                    // The stream may have been deleted: look again before the next.
                    health.set_stream_ready(false);
                    pause(&mut retry, &mut shutdown).await;
                    break;
                }
            }
        }
    }
}

async fn send(
    js: &jetstream::Context,
    n: &NatsSection,
    event: &BusEvent,
) -> Result<jetstream::publish::PublishAck, String> {
    let mut headers = HeaderMap::new();
    headers.insert(NATS_MESSAGE_ID, event.msg_id.as_str());
    headers.insert("motorlab-event", event.event_type.as_str());
    let ack = js
        .publish_with_headers(
            subject_of(n, &event.event_type),
            headers,
            event.body.clone().into(),
        )
        .await
        .map_err(|e| e.to_string())?;
    ack.await.map_err(|e| e.to_string())
}

async fn pause(retry: &mut Duration, shutdown: &mut watch::Receiver<bool>) {
    tokio::select! {
        _ = tokio::time::sleep(*retry) => {}
        _ = shutdown.changed() => {}
    }
    *retry = (*retry * 2).min(RETRY_MAX);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subjects_match_as_nats_matches_them() {
        assert!(subject_matches("motorlab.*.alarm", "motorlab.b1.alarm"));
        assert!(subject_matches("motorlab.>", "motorlab.b1.alarm"));
        assert!(subject_matches("motorlab.b1.alarm", "motorlab.b1.alarm"));
        assert!(!subject_matches(
            "motorlab.*.alarm",
            "motorlab.b1.experiment"
        ));
        assert!(!subject_matches("motorlab.*", "motorlab.b1.alarm"));
        assert!(!subject_matches("other.*.alarm", "motorlab.b1.alarm"));
        assert!(!subject_matches("motorlab.>", "motorlab"));
    }
}
