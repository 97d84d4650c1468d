//! The worker's side of the outbox: which deliveries are due, and the record of each
//! attempt's outcome (delivered, retried after its backoff, given up, disabled).
//!
//! Key decision: an attempt's outcome is recorded in one transaction with the next
//! schedule, so a crash between the two cannot send a delivery twice as often as
//! the policy says, nor lose its retry.

use std::sync::atomic::Ordering;

use motorlab_config::redact;
use rusqlite::params;
use tracing::warn;

use super::delivery::*;
use super::error::*;
use super::outbox::Outbox;
use super::policy::*;
use crate::clock::now_ms;

impl Outbox {
    /// The pending deliveries in order of due time, at most `limit`.
    pub(super) fn queue_head(&self, limit: usize) -> Result<Vec<Job>, WebhookError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare(
                "SELECT d.id, d.msg_id, d.endpoint_id, d.body, d.attempts, d.created_ms,
                        COALESCE(d.next_attempt_ms, 0)
                 FROM webhook_deliveries d JOIN webhook_endpoints e ON e.id = d.endpoint_id
                 WHERE d.state = 'pending' AND e.disabled_ms IS NULL
                 ORDER BY COALESCE(d.next_attempt_ms, 0), d.id LIMIT ?1",
            )
            .map_err(db("reading the queue"))?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let rows = stmt
            .query_map(params![limit], |r| {
                Ok(Job {
                    id: r.get(0)?,
                    msg_id: r.get(1)?,
                    endpoint_id: r.get(2)?,
                    body: r.get(3)?,
                    attempts: r.get(4)?,
                    created_ms: r.get(5)?,
                    due_ms: r.get(6)?,
                })
            })
            .map_err(db("reading the queue"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(db("reading the queue"))
    }

    /// Marks a delivery whose endpoint vanished from the configuration as failed
    /// (only reachable if the tables were changed behind this outbox's back).
    pub(super) fn fail_unconfigured(&self, id: i64) -> Result<(), WebhookError> {
        self.conn()
            .execute(
                "UPDATE webhook_deliveries SET state = 'failed', next_attempt_ms = NULL,
                 last_error = 'endpoint no longer in the configuration' WHERE id = ?1",
                params![id],
            )
            .map_err(db(format!("failing delivery {id}")))?;
        self.counters.failed.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Records the outcome of one attempt.
    pub(super) fn record(
        &self,
        job: &Job,
        started_ms: i64,
        outcome: Outcome,
    ) -> Result<(), WebhookError> {
        let now = now_ms();
        let attempts = job.attempts.saturating_add(1);
        let mut conn = self.conn();
        match outcome {
            Outcome::Delivered { status } => {
                // Recorded whatever the row's state meanwhile: it did arrive.
                conn.execute(
                    "UPDATE webhook_deliveries SET state = 'delivered', attempts = attempts + 1,
                     last_status = ?2, last_error = NULL, next_attempt_ms = NULL,
                     last_attempt_ms = ?3, delivered_ms = ?4 WHERE id = ?1",
                    params![job.id, status, started_ms, now],
                )
                .map_err(db(format!("recording delivery {}", job.id)))?;
                self.counters.delivered.fetch_add(1, Ordering::Relaxed);
            }
            Outcome::Retry {
                status,
                error,
                retry_after,
            } => {
                let age = now.saturating_sub(job.created_ms);
                let (state, next, error) = if attempts >= MAX_ATTEMPTS || age >= MAX_AGE_MS {
                    let why = format!(
                        "{error}; gave up after {attempts} attempts over {:.1} h",
                        age as f64 / 3_600_000.0
                    );
                    (DeliveryState::Failed, None, why)
                } else {
                    let mut delay = backoff(attempts);
                    if let Some(ra) = retry_after {
                        delay = delay.max(ra.min(RETRY_AFTER_CAP));
                    }
                    let delay_ms = i64::try_from(delay.as_millis()).unwrap_or(i64::MAX);
                    (
                        DeliveryState::Pending,
                        Some(now.saturating_add(delay_ms)),
                        error,
                    )
                };
                // The CASEs leave a delivery alone that something else moved out of
                // `pending` meanwhile (a 410 of a concurrent attempt disabled its
                // endpoint): it must not come back to life.
                let changed = conn
                    .execute(
                        "UPDATE webhook_deliveries SET attempts = attempts + 1, last_status = ?2,
                         last_error = ?3, last_attempt_ms = ?4,
                         next_attempt_ms = CASE WHEN state = 'pending' THEN ?5 ELSE next_attempt_ms END,
                         state = CASE WHEN state = 'pending' THEN ?6 ELSE state END
                         WHERE id = ?1",
                        params![job.id, status, error, started_ms, next, state.as_str()],
                    )
                    .map_err(db(format!("recording delivery {}", job.id)))?;
                if state == DeliveryState::Failed {
                    if changed > 0 {
                        self.counters.failed.fetch_add(1, Ordering::Relaxed);
                    }
                    warn!(
                        delivery = job.id,
                        attempts, "webhook delivery given up: {error}"
                    );
                } else {
                    let in_s = next.map_or(0.0, |n| (n - now) as f64 / 1000.0);
                    warn!(
                        delivery = job.id,
                        attempts, "webhook attempt failed: {error}; next attempt in {in_s:.1} s"
                    );
                }
            }
            Outcome::Failed { status, error } => {
                conn.execute(
                    "UPDATE webhook_deliveries SET attempts = attempts + 1, last_status = ?2,
                     last_error = ?3, last_attempt_ms = ?4,
                     next_attempt_ms = CASE WHEN state = 'pending' THEN NULL ELSE next_attempt_ms END,
                     state = CASE WHEN state = 'pending' THEN 'failed' ELSE state END
                     WHERE id = ?1",
                    params![job.id, status, error, started_ms],
                )
                .map_err(db(format!("recording delivery {}", job.id)))?;
                self.counters.failed.fetch_add(1, Ordering::Relaxed);
                warn!(
                    delivery = job.id,
                    attempts, "webhook delivery failed: {error}"
                );
            }
            Outcome::Gone => {
                let tx = conn
                    // IMMEDIATE: take the write lock up front. A deferred transaction that
                    // reads and then writes fails at once with "database is locked" when
                    // another connection (the recorder) wrote meanwhile; the busy timeout
                    // only helps a transaction that asks for the lock at its start.
                    .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
                    .map_err(db(format!("disabling endpoint of delivery {}", job.id)))?;
                let what = "disabling an endpoint after 410 Gone";
                tx.execute(
                    "UPDATE webhook_deliveries SET state = 'disabled', attempts = attempts + 1,
                     last_status = 410, last_error = 'endpoint answered 410 Gone: disabled',
                     next_attempt_ms = NULL, last_attempt_ms = ?2 WHERE id = ?1",
                    params![job.id, started_ms],
                )
                .map_err(db(what))?;
                let newly = tx
                    .execute(
                        "UPDATE webhook_endpoints SET disabled_ms = ?2
                         WHERE id = ?1 AND disabled_ms IS NULL",
                        params![job.endpoint_id, now],
                    )
                    .map_err(db(what))?;
                let swept = tx
                    .execute(
                        "UPDATE webhook_deliveries SET state = 'disabled', next_attempt_ms = NULL,
                         last_error = 'endpoint disabled (it answered 410 Gone)'
                         WHERE endpoint_id = ?1 AND state = 'pending'",
                        params![job.endpoint_id],
                    )
                    .map_err(db(what))?;
                tx.commit().map_err(db(what))?;
                if newly > 0 {
                    self.counters
                        .disabled_endpoints
                        .fetch_add(1, Ordering::Relaxed);
                    let url = self
                        .endpoint(job.endpoint_id)
                        .map_or_else(|| "?".to_string(), |e| redact::url(&e.url));
                    warn!(
                        url,
                        pending_disabled = swept,
                        "webhook endpoint answered 410 Gone: disabled"
                    );
                }
            }
        }
        Ok(())
    }
}
