//! The delivery policy's numbers and rules: the give-up bounds, the backoff, and how
//! a `Retry-After` is read. The policy in words is in the `webhook` module's docs.
//!
//! Key decision: one leaf holds every bound, so the outbox (which schedules) and the
//! worker (which attempts) cannot disagree about when to retry or give up.

use std::time::{Duration, SystemTime};

use rand::RngExt as _;

/// Attempts after which a delivery that keeps failing retryably is given up.
pub const MAX_ATTEMPTS: u32 = 150;
/// Age (ms since it was enqueued) after which a failing delivery is given up: 24 h.
pub const MAX_AGE_MS: i64 = 24 * 3600 * 1000;
/// First retry delay; each further retry doubles it.
pub(super) const BACKOFF_BASE_MS: f64 = 1000.0;
/// Longest backoff delay between two attempts.
pub(super) const BACKOFF_CAP_MS: f64 = 600_000.0;
/// Longest wait a `Retry-After` header can impose: a receiver asking for more is
/// retried after this, so a misconfigured header cannot park an alarm for days.
pub(super) const RETRY_AFTER_CAP: Duration = Duration::from_secs(3600);
/// Attempts in flight at once, over all endpoints.
pub(super) const MAX_IN_FLIGHT: usize = 16;
/// How long the worker sleeps with nothing scheduled before looking again (a safety
/// net only: enqueue and retry wake it at once).
pub(super) const IDLE_RECHECK: Duration = Duration::from_secs(60);
/// Events kept in memory while the outbox tables cannot be written (a full disk):
/// a day of alarms on a flapping bench is far less; past it the oldest are lost.
pub const MAX_UNWRITTEN: usize = 10_000;
/// How often the worker tries to write the events kept in memory.
pub(super) const UNWRITTEN_RETRY: Duration = Duration::from_secs(1);
/// On shutdown, in-flight attempts get this long to finish and record their result;
/// any still running are dropped and simply made again after the restart.
pub(super) const SHUTDOWN_GRACE: Duration = Duration::from_secs(1);
/// How long a statement waits for another connection (the recorder) holding the
/// SQLite write lock.
pub(super) const BUSY_TIMEOUT: Duration = Duration::from_secs(5);
/// Tries at recording an attempt's result, and the pause after each failed one.
pub(super) const RECORD_TRIES: u32 = 3;
pub(super) const RECORD_PAUSE: Duration = Duration::from_secs(1);
/// How much of an error response's body goes into the delivery log.
pub(super) const ERROR_BODY_CHARS: usize = 200;

/// The delay before the attempt that follows attempt number `attempts` (1-based):
/// 1 s doubling per attempt, capped at 10 min, times a random factor in
/// [0.75, 1.25).
pub(super) fn backoff(attempts: u32) -> Duration {
    let exp = attempts.saturating_sub(1).min(30);
    let base = (BACKOFF_BASE_MS * f64::from(1u32 << exp)).min(BACKOFF_CAP_MS);
    let jitter: f64 = rand::rng().random_range(0.75..1.25);
    Duration::from_millis((base * jitter) as u64)
}

/// A `Retry-After` value: delta-seconds, or an HTTP-date (relative to `now`).
pub(super) fn parse_retry_after(value: &str, now: SystemTime) -> Option<Duration> {
    let value = value.trim();
    if let Ok(s) = value.parse::<u64>() {
        return Some(Duration::from_secs(s));
    }
    let when = httpdate::parse_http_date(value).ok()?;
    Some(when.duration_since(now).unwrap_or(Duration::ZERO))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retry_after_forms() {
        let now = std::time::UNIX_EPOCH + Duration::from_secs(1_000_000_000);
        assert_eq!(parse_retry_after(" 7 ", now), Some(Duration::from_secs(7)));
        let later = httpdate::fmt_http_date(now + Duration::from_secs(30));
        assert_eq!(
            parse_retry_after(&later, now),
            Some(Duration::from_secs(30))
        );
        let earlier = httpdate::fmt_http_date(now - Duration::from_secs(30));
        assert_eq!(parse_retry_after(&earlier, now), Some(Duration::ZERO));
        assert_eq!(parse_retry_after("soon", now), None);
    }

    #[test]
    fn backoff_grows_and_is_capped() {
        for attempts in 1..=MAX_ATTEMPTS {
            let d = backoff(attempts).as_secs_f64();
            let base = (2f64.powi(attempts as i32 - 1)).min(600.0);
            assert!(
                d >= base * 0.75 - 0.001 && d < base * 1.25,
                "{attempts}: {d}"
            );
        }
    }
}
