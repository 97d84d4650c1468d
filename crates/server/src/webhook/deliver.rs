//! The delivery worker: which pending delivery is due, one attempt, how its answer
//! is classified, and when to try again. The policy itself is stated once, in the
//! `webhook` module's docs.

use std::collections::{HashMap, HashSet};
use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant, SystemTime};

use motorlab_config::redact;
use tokio::sync::watch;
use tokio::task::JoinSet;
use tracing::{debug, info, warn};

use super::delivery::*;
use super::error::*;
use super::outbox::*;
use super::policy::*;
use super::sign::*;
use crate::clock::now_ms;

/// Runs `f` on the outbox on tokio's blocking pool: SQLite calls (fsync, or a wait
/// for the recorder's write lock) must not stall the async workers that also serve
/// the WebSocket clients.
pub(super) async fn blocking<T, F>(outbox: &Arc<Outbox>, f: F) -> Result<T, WebhookError>
where
    T: Send + 'static,
    F: FnOnce(&Outbox) -> Result<T, WebhookError> + Send + 'static,
{
    let outbox = Arc::clone(outbox);
    tokio::task::spawn_blocking(move || f(&outbox))
        .await
        .map_err(|e| WebhookError::Task(e.to_string()))?
}

/// The delivery worker: runs until `shutdown` becomes true (or its sender is
/// dropped). Run one per outbox.
///
/// Sends due deliveries, up to 16 at once; [`Outbox::enqueue`] and
/// [`Outbox::retry`] wake it, so a first attempt starts within milliseconds. See the
/// module documentation for the retry policy. On shutdown, attempts in flight get 1 s
/// to finish; any still running then are dropped and made again after a restart.
pub async fn run_deliverer(outbox: Arc<Outbox>, mut shutdown: watch::Receiver<bool>) {
    let mut tasks: JoinSet<()> = JoinSet::new();
    // Which delivery each running task attempts: the row stays `pending` while it is
    // in flight, so the queue reads must skip it.
    let mut running: HashMap<tokio::task::Id, i64> = HashMap::new();
    let mut in_flight: HashSet<i64> = HashSet::new();
    info!(
        endpoints = outbox.endpoints.len(),
        "webhook deliverer started"
    );
    loop {
        if *shutdown.borrow() {
            break;
        }
        // Reap the finished attempts first: each recorded its result before ending.
        while let Some(done) = tasks.try_join_next_with_id() {
            finish(done, &mut running, &mut in_flight);
        }

        // Events that waited for the storage are written first, in order.
        let waiting = if outbox.stats().unwritten > 0 {
            let o = Arc::clone(&outbox);
            tokio::task::spawn_blocking(move || o.write_unwritten())
                .await
                .unwrap_or(1)
        } else {
            0
        };
        let mut wait = match schedule(&outbox, &mut tasks, &mut running, &mut in_flight).await {
            Ok(wait) => wait,
            Err(e) => {
                warn!("webhook deliverer: {e}");
                // The database may be busy or briefly failing: look again soon
                // rather than spinning.
                Some(Duration::from_secs(1))
            }
        };
        if waiting > 0 {
            wait = Some(wait.map_or(UNWRITTEN_RETRY, |w| w.min(UNWRITTEN_RETRY)));
        }
        let sleep = tokio::time::sleep(wait.unwrap_or(IDLE_RECHECK));
        tokio::select! {
            _ = outbox.wake.notified() => {}
            _ = sleep => {}
            Some(done) = tasks.join_next_with_id(), if !tasks.is_empty() => {
                finish(done, &mut running, &mut in_flight);
            }
            changed = shutdown.changed() => {
                if changed.is_err() {
                    break;
                }
            }
        }
    }

    // Shutting down: let the attempts in flight record their result, briefly.
    let drained = tokio::time::timeout(SHUTDOWN_GRACE, async {
        while tasks.join_next().await.is_some() {}
    })
    .await;
    if drained.is_err() {
        warn!(
            in_flight = tasks.len(),
            "webhook deliverer: attempts still in flight at shutdown are dropped (made again after restart)"
        );
        tasks.abort_all();
        while tasks.join_next().await.is_some() {}
    }
    // A last try for the events that waited for the storage; what still cannot be
    // written is lost, and said so.
    let o = Arc::clone(&outbox);
    let left = tokio::task::spawn_blocking(move || o.write_unwritten())
        .await
        .unwrap_or(0);
    if left > 0 {
        outbox
            .counters
            .lost
            .fetch_add(left as u64, Ordering::Relaxed);
        tracing::error!(
            "webhook deliverer: {left} events could not be written to the outbox before the stop (the storage is full): they are lost"
        );
    }
    info!("webhook deliverer stopped");
}

pub(super) fn finish(
    done: Result<(tokio::task::Id, ()), tokio::task::JoinError>,
    running: &mut HashMap<tokio::task::Id, i64>,
    in_flight: &mut HashSet<i64>,
) {
    let task = match done {
        Ok((task, ())) => task,
        Err(e) => {
            warn!("webhook attempt task ended abnormally: {e}");
            e.id()
        }
    };
    if let Some(id) = running.remove(&task) {
        in_flight.remove(&id);
    }
}

/// Starts the attempts that are due and there is room for; returns how long until
/// the next one is due (None: nothing scheduled).
pub(super) async fn schedule(
    outbox: &Arc<Outbox>,
    tasks: &mut JoinSet<()>,
    running: &mut HashMap<tokio::task::Id, i64>,
    in_flight: &mut HashSet<i64>,
) -> Result<Option<Duration>, WebhookError> {
    // The in-flight rows are still pending and due, so they sort first or among the
    // first: reading MAX_IN_FLIGHT more than are in flight reaches every row that can
    // start now and the earliest one that is not in flight yet.
    let limit = MAX_IN_FLIGHT + in_flight.len();
    let head = blocking(outbox, move |o| o.queue_head(limit)).await?;
    let now = now_ms();
    for job in head {
        if in_flight.contains(&job.id) {
            continue;
        }
        if job.due_ms > now {
            let ms = u64::try_from(job.due_ms - now).unwrap_or(0);
            return Ok(Some(Duration::from_millis(ms)));
        }
        if in_flight.len() >= MAX_IN_FLIGHT {
            // Due but no room: a finishing attempt wakes the loop.
            return Ok(None);
        }
        let Some(endpoint) = outbox.endpoint(job.endpoint_id) else {
            let id = job.id;
            blocking(outbox, move |o| o.fail_unconfigured(id)).await?;
            continue;
        };
        let request = AttemptRequest {
            url: endpoint.url.clone(),
            key: endpoint.key.clone(),
            timeout: endpoint.timeout,
        };
        let id = job.id;
        let handle = tasks.spawn(attempt(Arc::clone(outbox), job, request));
        running.insert(handle.id(), id);
        in_flight.insert(id);
    }
    Ok(None)
}

pub(super) struct AttemptRequest {
    pub(super) url: String,
    pub(super) key: Vec<u8>,
    pub(super) timeout: Duration,
}

/// Makes one attempt and records its outcome.
pub(super) async fn attempt(outbox: Arc<Outbox>, job: Job, request: AttemptRequest) {
    let started_ms = now_ms();
    let timestamp = started_ms.div_euclid(1000);
    outbox.counters.attempts.fetch_add(1, Ordering::Relaxed);
    if job.attempts > 0 {
        outbox.counters.retried.fetch_add(1, Ordering::Relaxed);
    }
    let t0 = Instant::now();
    let outcome = match sign_with_key(&request.key, &job.msg_id, timestamp, job.body.as_bytes()) {
        Ok(signature) => send(&outbox.client, &request, &job, timestamp, signature).await,
        Err(e) => Outcome::Failed {
            status: None,
            error: e.to_string(),
        },
    };
    debug!(
        delivery = job.id,
        url = redact::url(&request.url),
        elapsed_ms = t0.elapsed().as_millis() as u64,
        ?outcome,
        "webhook attempt"
    );
    // If the result cannot be written (database busy or failing), try again a few
    // times before giving up: the row stays pending and due, so an unrecorded
    // attempt is made again (at-least-once), and these pauses keep that from
    // becoming a tight loop of requests to the receiver.
    for round in 1..=RECORD_TRIES {
        let (j, o) = (job.clone(), outcome.clone());
        match blocking(&outbox, move |ob| ob.record(&j, started_ms, o)).await {
            Ok(()) => return,
            Err(e) => {
                warn!(
                    delivery = job.id,
                    round, "webhook attempt result not recorded: {e}"
                );
                tokio::time::sleep(RECORD_PAUSE).await;
            }
        }
    }
    warn!(
        delivery = job.id,
        "webhook attempt result lost: the delivery will be attempted again"
    );
}

pub(super) async fn send(
    client: &reqwest::Client,
    request: &AttemptRequest,
    job: &Job,
    timestamp: i64,
    signature: String,
) -> Outcome {
    let sent = client
        .post(&request.url)
        .timeout(request.timeout)
        .header("content-type", "application/json")
        .header("webhook-id", &job.msg_id)
        .header("webhook-timestamp", timestamp.to_string())
        .header("webhook-signature", signature)
        .body(job.body.clone())
        .send()
        .await;
    classify(sent, request.timeout).await
}

pub(super) async fn classify(
    sent: Result<reqwest::Response, reqwest::Error>,
    timeout: Duration,
) -> Outcome {
    let response = match sent {
        Ok(r) => r,
        Err(e) => {
            let error = if e.is_timeout() {
                format!("timed out after {} s", timeout.as_secs_f64())
            } else {
                error_chain(&e)
            };
            // A request that could not even be built (a malformed URL) will never
            // succeed; everything else (refused, reset, DNS, TLS, timeout) may.
            return if e.is_builder() {
                Outcome::Failed {
                    status: None,
                    error,
                }
            } else {
                Outcome::Retry {
                    status: None,
                    error,
                    retry_after: None,
                }
            };
        }
    };
    let status = response.status();
    let code = status.as_u16();
    if status.is_success() {
        return Outcome::Delivered { status: code };
    }
    if code == 410 {
        return Outcome::Gone;
    }
    let retry_after = response
        .headers()
        .get(reqwest::header::RETRY_AFTER)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| parse_retry_after(v, SystemTime::now()));
    let retryable = code == 408 || code == 429 || status.is_server_error();
    let mut error = format!("HTTP {status}");
    if status.is_redirection() {
        error.push_str(" (redirects are not followed)");
    }
    // A little of the answer helps whoever reads the log; the request timeout also
    // bounds this read.
    let mut response = response;
    if let Ok(Some(chunk)) = response.chunk().await {
        let text: String = String::from_utf8_lossy(&chunk)
            .chars()
            .take(ERROR_BODY_CHARS)
            .collect();
        let text = text.trim();
        if !text.is_empty() {
            let _ = write!(error, ": {text}");
        }
    }
    if retryable {
        Outcome::Retry {
            status: Some(code),
            error,
            retry_after,
        }
    } else {
        Outcome::Failed {
            status: Some(code),
            error,
        }
    }
}
