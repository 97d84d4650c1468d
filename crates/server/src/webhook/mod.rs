//! Alarm webhooks: a durable outbox and its delivery worker.
//!
//! Events (`alarm.raised`, `alarm.cleared`, `experiment.finished`) are written to
//! outbox tables in the daemon's SQLite file *before* [`Outbox::enqueue`] returns, one
//! row per subscribed endpoint, so an alarm is never lost to a crash or a receiver
//! that is down. [`run_deliverer`] sends them following the Standard Webhooks
//! specification: a `webhook-id` that stays the same across retries (receivers dedupe
//! on it: delivery is at-least-once), a `webhook-timestamp` of the attempt, and a
//! `webhook-signature` of `v1,` + base64 HMAC-SHA256 over `{id}.{timestamp}.{body}`.
//!
//! # Retry policy
//! - 2xx: delivered.
//! - Network errors, timeouts (the endpoint's `timeout_s`), 408, 429 and 5xx: retried
//!   after an exponential backoff of 1 s, 2 s, 4 s, … capped at 10 min, each delay
//!   scaled by a random factor in [0.75, 1.25) so that many deliveries failing
//!   together do not retry in lockstep. A `Retry-After` header (seconds or HTTP-date)
//!   is honoured: the next attempt is never earlier than it asks (capped at 1 h).
//! - 410 Gone: the endpoint is disabled (persisted, so it stays disabled across
//!   restarts), its pending deliveries are marked `disabled` and new events for it
//!   are recorded as `disabled` without being sent.
//! - Any other status (other 4xx, and 3xx: redirects are not followed, so a signed
//!   alarm never goes to a host the configuration does not name): failed, no retry.
//! - A delivery gives up (state `failed`) after [`MAX_ATTEMPTS`] attempts or once
//!   it is older than [`MAX_AGE_MS`] (24 h), whichever comes first: with the backoff
//!   above both bounds come out at roughly a day, so an overnight outage of the
//!   receiver loses nothing.
//! - A manual [`Outbox::retry`] puts a delivery back to `pending` for an immediate
//!   attempt with the same `webhook-id`; the give-up bounds still count, so replaying
//!   an old delivery makes one attempt.
//!
//! Pending deliveries survive a restart: a new [`Outbox::open`] plus
//! [`run_deliverer`] picks them up at their scheduled time. An attempt the process
//! was making when it was killed is made again.
//!
//! # When the disk is full
//! An event the outbox tables cannot take (a full disk, `[storage] max_bytes`) is
//! not dropped: it waits in memory, in order, and the deliverer writes it (then
//! sends it) as soon as the database takes writes again; events that come meanwhile
//! queue behind it, so the log keeps them in the order they happened, each with the
//! time it happened as its `timestamp`. The wait is counted
//! ([`OutboxStats::unwritten`]) and bounded by [`MAX_UNWRITTEN`] events; only a
//! backlog beyond that, or one still unwritten when the daemon stops, is lost, and
//! then counted ([`OutboxStats::lost`]) and logged.
//!
//! # Layout
//! This file holds the policy, the shared types and errors; `outbox.rs` the tables
//! and [`Outbox`], `deliver.rs` the worker ([`run_deliverer`]), `sign.rs` the
//! signatures ([`sign`], [`verify`]).

mod deliver;
mod outbox;
mod sign;

pub use deliver::run_deliverer;
pub use outbox::Outbox;
pub use sign::{sign, verify};

use deliver::*;
use sign::*;

use std::collections::{HashMap, HashSet};
use std::fmt::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime};

use base64::Engine as _;
use base64::engine::general_purpose::{STANDARD, STANDARD_PAD_INDIFFERENT};
use hmac::{Hmac, KeyInit, Mac};
use motorlab_config::{WEBHOOK_EVENTS, WebhookSection, redact};
use rand::RngExt as _;
use rusqlite::{Connection, OptionalExtension, params};
use serde::Serialize;
use sha2::Sha256;
use tokio::sync::{Notify, watch};
use tokio::task::JoinSet;
use tracing::{debug, info, warn};

/// Attempts after which a delivery that keeps failing retryably is given up.
pub const MAX_ATTEMPTS: u32 = 150;
/// Age (ms since it was enqueued) after which a failing delivery is given up: 24 h.
pub const MAX_AGE_MS: i64 = 24 * 3600 * 1000;
/// First retry delay; each further retry doubles it.
const BACKOFF_BASE_MS: f64 = 1000.0;
/// Longest backoff delay between two attempts.
const BACKOFF_CAP_MS: f64 = 600_000.0;
/// Longest wait a `Retry-After` header can impose: a receiver asking for more is
/// retried after this, so a misconfigured header cannot park an alarm for days.
const RETRY_AFTER_CAP: Duration = Duration::from_secs(3600);
/// Attempts in flight at once, over all endpoints.
const MAX_IN_FLIGHT: usize = 16;
/// How long the worker sleeps with nothing scheduled before looking again (a safety
/// net only: enqueue and retry wake it at once).
const IDLE_RECHECK: Duration = Duration::from_secs(60);
/// Events kept in memory while the outbox tables cannot be written (a full disk):
/// a day of alarms on a flapping bench is far less; past it the oldest are lost.
pub const MAX_UNWRITTEN: usize = 10_000;
/// How often the worker tries to write the events kept in memory.
const UNWRITTEN_RETRY: Duration = Duration::from_secs(1);
/// On shutdown, in-flight attempts get this long to finish and record their result;
/// any still running are dropped and simply made again after the restart.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(1);
/// How long a statement waits for another connection (the recorder) holding the
/// SQLite write lock.
const BUSY_TIMEOUT: Duration = Duration::from_secs(5);
/// Tries at recording an attempt's result, and the pause after each failed one.
const RECORD_TRIES: u32 = 3;
const RECORD_PAUSE: Duration = Duration::from_secs(1);
/// How much of an error response's body goes into the delivery log.
const ERROR_BODY_CHARS: usize = 200;

/// What went wrong in the outbox.
#[derive(Debug, thiserror::Error)]
pub enum WebhookError {
    /// A database operation on the outbox tables failed.
    #[error("webhook outbox database: {what}: {source}")]
    Db {
        /// What was being done.
        what: String,
        /// The SQLite error.
        #[source]
        source: rusqlite::Error,
    },
    /// A signing secret is not `whsec_` + base64.
    #[error("webhook secret: {0}")]
    Secret(String),
    /// An event type that is not one of [`WEBHOOK_EVENTS`].
    #[error("unknown webhook event type {0:?} (expected one of {events})", events = WEBHOOK_EVENTS.join(", "))]
    UnknownEvent(String),
    /// Two `[[webhooks]]` entries with the same URL (endpoints are keyed by URL).
    #[error("webhook endpoint {} is configured twice", redact::url(.0))]
    DuplicateEndpoint(String),
    /// An endpoint's settings cannot be used.
    #[error("webhook endpoint {}: {message}", redact::url(url))]
    Config {
        /// The endpoint.
        url: String,
        /// What is wrong.
        message: String,
    },
    /// The HTTP client could not be set up.
    #[error("webhook HTTP client: {0}")]
    Client(String),
    /// A message body could not be serialized.
    #[error("webhook body: {0}")]
    Json(#[from] serde_json::Error),
    /// A retry was asked for a delivery whose endpoint was disabled by a 410.
    #[error("webhook endpoint {} is disabled (it answered 410 Gone)", redact::url(.0))]
    EndpointDisabled(String),
    /// A retry was asked for a delivery whose endpoint is no longer configured.
    #[error("webhook endpoint {} is no longer in the configuration", redact::url(.0))]
    EndpointNotConfigured(String),
    /// The outbox tables hold a value this code does not know.
    #[error("webhook outbox database: {0}")]
    Corrupt(String),
    /// A blocking database task of the worker did not complete.
    #[error("webhook worker task: {0}")]
    Task(String),
    /// The event could not be written yet: it waits in memory and is written (and
    /// sent) once the database takes writes again.
    #[error(
        "webhook outbox: the event waits in memory ({waiting} waiting) until the storage takes writes again: {reason}"
    )]
    Deferred {
        /// Events now waiting, this one included.
        waiting: usize,
        /// Why the database refused it.
        reason: String,
    },
}

fn db(what: impl Into<String>) -> impl FnOnce(rusqlite::Error) -> WebhookError {
    move |source| WebhookError::Db {
        what: what.into(),
        source,
    }
}

/// Where a delivery stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DeliveryState {
    /// Waiting for its next attempt.
    Pending,
    /// The endpoint answered 2xx.
    Delivered,
    /// Given up: a non-retryable answer, or the retry bounds ran out.
    Failed,
    /// Not sent because its endpoint was disabled by a 410.
    Disabled,
}

impl DeliveryState {
    /// The name stored in the database and shown in the log.
    pub fn as_str(self) -> &'static str {
        match self {
            DeliveryState::Pending => "pending",
            DeliveryState::Delivered => "delivered",
            DeliveryState::Failed => "failed",
            DeliveryState::Disabled => "disabled",
        }
    }

    fn parse(s: &str) -> Result<Self, WebhookError> {
        match s {
            "pending" => Ok(DeliveryState::Pending),
            "delivered" => Ok(DeliveryState::Delivered),
            "failed" => Ok(DeliveryState::Failed),
            "disabled" => Ok(DeliveryState::Disabled),
            other => Err(WebhookError::Corrupt(format!(
                "unknown delivery state {other:?}"
            ))),
        }
    }
}

/// One entry of the delivery log: one message to one endpoint.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Delivery {
    /// Delivery id (for [`Outbox::retry`]).
    pub id: i64,
    /// The message's `webhook-id` header, the same for every attempt.
    pub webhook_id: String,
    /// Endpoint URL, its user info and query values hidden ([`redact::url`]).
    pub url: String,
    /// Event type (`alarm.raised`, …).
    pub event_type: String,
    /// Where it stands.
    pub state: DeliveryState,
    /// Attempts made so far.
    pub attempts: u32,
    /// HTTP status of the last attempt, if it got an answer.
    pub last_status: Option<u16>,
    /// Why the last attempt did not deliver, if it did not.
    pub last_error: Option<String>,
    /// When it was enqueued (ms since the Unix epoch).
    pub created_ms: i64,
    /// When the next attempt is due (pending deliveries only).
    pub next_attempt_ms: Option<i64>,
    /// When the last attempt started.
    pub last_attempt_ms: Option<i64>,
    /// When it was (last) delivered.
    pub delivered_ms: Option<i64>,
}

/// Counters since the outbox was opened (for `/metrics`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct OutboxStats {
    /// Deliveries that got a 2xx.
    pub delivered: u64,
    /// Deliveries given up (non-retryable answer or retry bounds reached).
    pub failed: u64,
    /// Attempts that were retries (every attempt after a delivery's first).
    pub retried: u64,
    /// All attempts made.
    pub attempts: u64,
    /// Endpoints disabled by a 410.
    pub disabled_endpoints: u64,
    /// Events waiting in memory for the database to take writes again.
    pub unwritten: u64,
    /// Events lost: more than [`MAX_UNWRITTEN`] waiting, or still waiting at the
    /// daemon's stop.
    pub lost: u64,
}

/// A new message id: `msg_` + 128 random bits in hex.
fn new_msg_id() -> String {
    let bits: u128 = rand::random();
    format!("msg_{bits:032x}")
}

use crate::clock::now_ms;

/// `ms` since the Unix epoch as RFC 3339 UTC with milliseconds.
fn rfc3339_utc(ms: i64) -> String {
    let secs = ms.div_euclid(1000);
    let milli = ms.rem_euclid(1000);
    let day = secs.div_euclid(86_400);
    let sod = secs.rem_euclid(86_400);
    let (y, m, d) = civil_from_days(day);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{milli:03}Z",
        sod / 3600,
        sod % 3600 / 60,
        sod % 60
    )
}

/// Proleptic Gregorian date of a day count since 1970-01-01 (H. Hinnant's
/// `civil_from_days`), to avoid a date crate for one timestamp format.
fn civil_from_days(days: i64) -> (i64, i64, i64) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_known_dates() {
        assert_eq!(rfc3339_utc(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(rfc3339_utc(951_782_400_123), "2000-02-29T00:00:00.123Z");
        assert_eq!(rfc3339_utc(1_614_265_330_000), "2021-02-25T15:02:10.000Z");
        assert_eq!(rfc3339_utc(-1), "1969-12-31T23:59:59.999Z");
    }

    #[test]
    fn standard_webhooks_test_vector() {
        let sig = sign(
            "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw",
            "msg_p5jXN8AQM9LWM0D4loKWxJek",
            1_614_265_330,
            br#"{"test": 2432232314}"#,
        );
        assert_eq!(
            sig.ok().as_deref(),
            Some("v1,g0hM9SsE+OTPJTGt/tmIKtSyZlE3uFJELVlNIOLJ1OE=")
        );
    }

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
