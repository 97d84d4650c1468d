//! Deliveries: the rows of the delivery log, the counters, and what one attempt
//! takes and gives back (a [`Job`], an [`Outcome`]).
//!
//! Key decision: the outbox (which stores) and the worker (which sends) exchange
//! only these plain values, so neither reaches into the other.

use std::time::Duration;

use serde::Serialize;

use super::error::WebhookError;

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

    pub(super) fn parse(s: &str) -> Result<Self, WebhookError> {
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
pub(super) fn new_msg_id() -> String {
    let bits: u128 = rand::random();
    format!("msg_{bits:032x}")
}

/// `ms` since the Unix epoch as RFC 3339 UTC with milliseconds.
pub(super) fn rfc3339_utc(ms: i64) -> String {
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
pub(super) fn civil_from_days(days: i64) -> (i64, i64, i64) {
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

/// A pending delivery the worker may attempt.
#[derive(Debug, Clone)]
pub(super) struct Job {
    pub(super) id: i64,
    pub(super) msg_id: String,
    pub(super) endpoint_id: i64,
    pub(super) body: String,
    pub(super) attempts: u32,
    pub(super) created_ms: i64,
    pub(super) due_ms: i64,
}

/// What one attempt came to.
#[derive(Debug, Clone)]
pub(super) enum Outcome {
    Delivered {
        status: u16,
    },
    Retry {
        status: Option<u16>,
        error: String,
        retry_after: Option<Duration>,
    },
    Failed {
        status: Option<u16>,
        error: String,
    },
    Gone,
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
}
