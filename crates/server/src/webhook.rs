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

use std::collections::{HashMap, HashSet};
use std::fmt::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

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

type HmacSha256 = Hmac<Sha256>;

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

#[derive(Default)]
struct Counters {
    delivered: AtomicU64,
    failed: AtomicU64,
    retried: AtomicU64,
    attempts: AtomicU64,
    disabled_endpoints: AtomicU64,
    unwritten: AtomicU64,
    lost: AtomicU64,
}

/// An event the outbox tables could not take yet, with the time it happened.
struct Unwritten {
    event_type: String,
    at_ms: i64,
    data: serde_json::Value,
}

/// A configured endpoint, with its decoded signing key.
struct Endpoint {
    id: i64,
    url: String,
    key: Vec<u8>,
    events: Vec<String>,
    timeout: Duration,
}

/// The durable webhook outbox. `Send + Sync`: share it in an [`Arc`].
///
/// Its methods are blocking (a short SQLite statement or transaction, with an fsync
/// on writes); the worker runs them on tokio's blocking pool.
pub struct Outbox {
    conn: Mutex<Connection>,
    endpoints: Vec<Endpoint>,
    client: reqwest::Client,
    wake: Notify,
    counters: Counters,
    /// Events the tables could not take yet, oldest first (see the module docs).
    unwritten: Mutex<std::collections::VecDeque<Unwritten>>,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS webhook_endpoints (
    id INTEGER PRIMARY KEY,
    url TEXT NOT NULL UNIQUE,
    created_ms INTEGER NOT NULL,
    disabled_ms INTEGER
);
CREATE TABLE IF NOT EXISTS webhook_deliveries (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    msg_id TEXT NOT NULL,
    endpoint_id INTEGER NOT NULL REFERENCES webhook_endpoints(id),
    event_type TEXT NOT NULL,
    body TEXT NOT NULL,
    state TEXT NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    last_status INTEGER,
    last_error TEXT,
    created_ms INTEGER NOT NULL,
    next_attempt_ms INTEGER,
    last_attempt_ms INTEGER,
    delivered_ms INTEGER
);
CREATE INDEX IF NOT EXISTS webhook_deliveries_due
    ON webhook_deliveries(state, next_attempt_ms);
";

impl Outbox {
    /// Opens (creating if needed) the outbox tables in the SQLite file at `db_path`
    /// and registers `endpoints`, keyed by URL. An endpoint disabled earlier by a 410
    /// stays disabled; endpoints no longer in the configuration stay in the log, and
    /// their pending deliveries are marked failed (there is no secret left to sign
    /// them with).
    pub fn open(db_path: &Path, endpoints: &[WebhookSection]) -> Result<Outbox, WebhookError> {
        let path = db_path.display();
        let mut conn = Connection::open(db_path).map_err(db(format!("opening {path}")))?;
        conn.busy_timeout(BUSY_TIMEOUT)
            .map_err(db("setting busy_timeout"))?;
        // WAL so the recorder's connection and ours share the file; FULL so that an
        // enqueued alarm is on disk when enqueue returns, even across a power cut.
        conn.query_row("PRAGMA journal_mode=WAL", [], |r| r.get::<_, String>(0))
            .map_err(db("setting journal_mode=WAL"))?;
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(db("setting synchronous=FULL"))?;
        conn.execute_batch(SCHEMA)
            .map_err(db("creating the outbox tables"))?;

        let mut registered = Vec::with_capacity(endpoints.len());
        let now = now_ms();
        let tx = conn
            // IMMEDIATE: take the write lock up front. A deferred transaction that
            // reads and then writes fails at once with "database is locked" when
            // another connection (the recorder) wrote meanwhile; the busy timeout
            // only helps a transaction that asks for the lock at its start.
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
            .map_err(db("starting the endpoint registration"))?;
        for section in endpoints {
            if registered.iter().any(|e: &Endpoint| e.url == section.url) {
                return Err(WebhookError::DuplicateEndpoint(section.url.clone()));
            }
            let key = decode_secret(&section.secret).map_err(|e| WebhookError::Config {
                url: section.url.clone(),
                message: e.to_string(),
            })?;
            tx.execute(
                "INSERT INTO webhook_endpoints (url, created_ms) VALUES (?1, ?2)
                 ON CONFLICT(url) DO NOTHING",
                params![section.url, now],
            )
            .map_err(db(format!(
                "registering endpoint {}",
                redact::url(&section.url)
            )))?;
            let id: i64 = tx
                .query_row(
                    "SELECT id FROM webhook_endpoints WHERE url = ?1",
                    params![section.url],
                    |r| r.get(0),
                )
                .map_err(db(format!(
                    "reading endpoint {}",
                    redact::url(&section.url)
                )))?;
            let timeout = Duration::try_from_secs_f64(section.timeout_s)
                .ok()
                .filter(|t| !t.is_zero())
                .ok_or_else(|| WebhookError::Config {
                    url: section.url.clone(),
                    message: format!(
                        "timeout_s = {} is not a positive duration",
                        section.timeout_s
                    ),
                })?;
            registered.push(Endpoint {
                id,
                url: section.url.clone(),
                key,
                events: section.events.clone(),
                timeout,
            });
        }
        let orphaned: Vec<i64> = {
            let mut stmt = tx
                .prepare(
                    "SELECT DISTINCT endpoint_id FROM webhook_deliveries WHERE state = 'pending'",
                )
                .map_err(db("listing pending endpoints"))?;
            let ids = stmt
                .query_map([], |r| r.get::<_, i64>(0))
                .map_err(db("listing pending endpoints"))?
                .collect::<Result<Vec<_>, _>>()
                .map_err(db("listing pending endpoints"))?;
            ids.into_iter()
                .filter(|id| !registered.iter().any(|e| e.id == *id))
                .collect()
        };
        for endpoint_id in orphaned {
            let n = tx
                .execute(
                    "UPDATE webhook_deliveries SET state = 'failed', next_attempt_ms = NULL,
                     last_error = 'endpoint no longer in the configuration'
                     WHERE endpoint_id = ?1 AND state = 'pending'",
                    params![endpoint_id],
                )
                .map_err(db("failing deliveries of removed endpoints"))?;
            warn!(
                endpoint_id,
                deliveries = n,
                "webhook endpoint no longer configured: its pending deliveries are marked failed"
            );
        }
        tx.commit()
            .map_err(db("committing the endpoint registration"))?;

        let client = reqwest::Client::builder()
            // Redirects are not followed: a signed alarm goes only where the
            // configuration says.
            .redirect(reqwest::redirect::Policy::none())
            .user_agent(concat!("motorlab/", env!("CARGO_PKG_VERSION")))
            .build()
            .map_err(|e| WebhookError::Client(error_chain(&e)))?;

        Ok(Outbox {
            conn: Mutex::new(conn),
            endpoints: registered,
            client,
            wake: Notify::new(),
            counters: Counters::default(),
            unwritten: Mutex::new(std::collections::VecDeque::new()),
        })
    }

    fn conn(&self) -> MutexGuard<'_, Connection> {
        // A panic while the lock was held cannot leave the connection half-way: an
        // open rusqlite Transaction rolls back when dropped. So a poisoned lock is
        // still safe to use.
        self.conn.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Limits the database file as the recorder's `[storage] max_bytes` does
    /// (SQLite's `max_page_count` holds per connection): past it the outbox's
    /// writes fail as on a full disk, and events wait in memory (see the module
    /// docs). Called again with a larger size, it lifts the limit.
    pub fn limit_bytes(&self, max_bytes: u64) -> Result<(), WebhookError> {
        let conn = self.conn();
        let page: i64 = conn
            .pragma_query_value(None, "page_size", |r| r.get(0))
            .map_err(db("reading the page size"))?;
        let pages = (max_bytes / page.max(512) as u64).max(1);
        conn.pragma_update(
            None,
            "max_page_count",
            i64::try_from(pages).unwrap_or(i64::MAX),
        )
        .map_err(db("setting [storage] max_bytes"))
    }

    fn endpoint(&self, id: i64) -> Option<&Endpoint> {
        self.endpoints.iter().find(|e| e.id == id)
    }

    /// Durably records one message per endpoint subscribed to `event_type` (on disk
    /// before this returns) and wakes the deliverer. The body is
    /// `{"type": event_type, "timestamp": <now, RFC 3339 UTC>, "data": data}`.
    /// Returns the delivery ids (those for a disabled endpoint are recorded as
    /// `disabled` and not sent); empty if no endpoint subscribes to the event, or
    /// if it was written behind earlier events that had been waiting.
    ///
    /// When the database cannot take it (a full disk), the event waits in memory
    /// behind any others waiting, the deliverer writes it once the database takes
    /// writes again, and this answers [`WebhookError::Deferred`] saying so.
    pub fn enqueue(
        &self,
        event_type: &str,
        data: serde_json::Value,
    ) -> Result<Vec<i64>, WebhookError> {
        if !WEBHOOK_EVENTS.contains(&event_type) {
            return Err(WebhookError::UnknownEvent(event_type.to_string()));
        }
        if !self
            .endpoints
            .iter()
            .any(|e| e.events.iter().any(|ev| ev == event_type))
        {
            return Ok(Vec::new());
        }
        let event = Unwritten {
            event_type: event_type.to_string(),
            at_ms: now_ms(),
            data,
        };
        let mut waiting = self.waiting();
        let reason = if waiting.is_empty() {
            match self.write(&event) {
                Ok(ids) => return Ok(ids),
                Err(e @ WebhookError::Db { .. }) => {
                    waiting.push_back(event);
                    e.to_string()
                }
                Err(e) => return Err(e),
            }
        } else {
            // Behind the ones before it: the log keeps the order they happened in.
            waiting.push_back(event);
            match self.write_waiting(&mut waiting) {
                None => return Ok(Vec::new()),
                Some(reason) => reason,
            }
        };
        while waiting.len() > MAX_UNWRITTEN {
            waiting.pop_front();
            self.counters.lost.fetch_add(1, Ordering::Relaxed);
            tracing::error!(
                "webhook outbox: more than {MAX_UNWRITTEN} events wait for the storage; the oldest is lost"
            );
        }
        self.counters
            .unwritten
            .store(waiting.len() as u64, Ordering::Relaxed);
        // The deliverer, maybe asleep for a minute, now looks every second.
        self.wake.notify_one();
        Err(WebhookError::Deferred {
            waiting: waiting.len(),
            reason,
        })
    }

    fn waiting(&self) -> MutexGuard<'_, std::collections::VecDeque<Unwritten>> {
        // Plain data: a panic elsewhere cannot leave it half-changed.
        self.unwritten.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Writes the waiting events in order until one fails: `None` when all are
    /// written, else why the database refused.
    fn write_waiting(&self, waiting: &mut std::collections::VecDeque<Unwritten>) -> Option<String> {
        let mut refused = None;
        while let Some(event) = waiting.front() {
            match self.write(event) {
                Ok(_) => {
                    waiting.pop_front();
                }
                Err(e) => {
                    refused = Some(e.to_string());
                    break;
                }
            }
        }
        self.counters
            .unwritten
            .store(waiting.len() as u64, Ordering::Relaxed);
        refused
    }

    /// Writes the events waiting in memory (see [`Outbox::enqueue`]); returns how
    /// many still wait. The deliverer calls it while some do.
    pub fn write_unwritten(&self) -> usize {
        let mut waiting = self.waiting();
        if !waiting.is_empty() && self.write_waiting(&mut waiting).is_none() {
            info!("webhook outbox: the events that waited for the storage are written");
        }
        waiting.len()
    }

    /// One event's rows, one per subscribed endpoint, in one transaction.
    fn write(&self, event: &Unwritten) -> Result<Vec<i64>, WebhookError> {
        let event_type = event.event_type.as_str();
        let subscribed: Vec<&Endpoint> = self
            .endpoints
            .iter()
            .filter(|e| e.events.iter().any(|ev| ev == event_type))
            .collect();
        let now = event.at_ms;
        #[derive(Serialize)]
        struct Payload<'a> {
            #[serde(rename = "type")]
            type_: &'a str,
            timestamp: String,
            data: &'a serde_json::Value,
        }
        let body = serde_json::to_string(&Payload {
            type_: event_type,
            timestamp: rfc3339_utc(now),
            data: &event.data,
        })?;
        // One message id per event, shared by its endpoints: each endpoint is a
        // separate receiver, and the id is what each one dedupes on.
        let msg_id = new_msg_id();
        let mut ids = Vec::with_capacity(subscribed.len());
        let mut any_pending = false;
        {
            let mut conn = self.conn();
            let tx = conn
                .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
                .map_err(db("starting an enqueue"))?;
            for endpoint in subscribed {
                let disabled: Option<i64> = tx
                    .query_row(
                        "SELECT disabled_ms FROM webhook_endpoints WHERE id = ?1",
                        params![endpoint.id],
                        |r| r.get(0),
                    )
                    .map_err(db(format!(
                        "reading endpoint {}",
                        redact::url(&endpoint.url)
                    )))?;
                let (state, next, error) = match disabled {
                    None => (DeliveryState::Pending, Some(now), None),
                    Some(_) => (
                        DeliveryState::Disabled,
                        None,
                        Some("endpoint disabled (it answered 410 Gone)"),
                    ),
                };
                any_pending |= state == DeliveryState::Pending;
                tx.execute(
                    "INSERT INTO webhook_deliveries
                     (msg_id, endpoint_id, event_type, body, state, created_ms, next_attempt_ms, last_error)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                    params![msg_id, endpoint.id, event_type, body, state.as_str(), now, next, error],
                )
                .map_err(db(format!("enqueueing {event_type} for {}", redact::url(&endpoint.url))))?;
                ids.push(tx.last_insert_rowid());
            }
            tx.commit().map_err(db("committing an enqueue"))?;
        }
        if any_pending {
            // notify_one keeps a permit if the worker is busy, so the wake-up is
            // never lost.
            self.wake.notify_one();
        }
        Ok(ids)
    }

    /// The delivery log, newest first.
    pub fn deliveries(&self, limit: u32, offset: u32) -> Result<Vec<Delivery>, WebhookError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare(&format!(
                "{DELIVERY_SELECT} ORDER BY d.id DESC LIMIT ?1 OFFSET ?2"
            ))
            .map_err(db("reading the delivery log"))?;
        let rows = stmt
            .query_map(params![limit, offset], delivery_row)
            .map_err(db("reading the delivery log"))?;
        let mut out = Vec::new();
        for row in rows {
            out.push(row.map_err(db("reading the delivery log"))??);
        }
        Ok(out)
    }

    /// One delivery of the log, if it exists.
    pub fn delivery(&self, id: i64) -> Result<Option<Delivery>, WebhookError> {
        let conn = self.conn();
        let row = conn
            .query_row(
                &format!("{DELIVERY_SELECT} WHERE d.id = ?1"),
                params![id],
                delivery_row,
            )
            .optional()
            .map_err(db(format!("reading delivery {id}")))?;
        row.transpose()
    }

    /// Puts one delivery back to pending for an immediate attempt, with the same
    /// `webhook-id`. `Ok(false)` if there is no such delivery; an error if its
    /// endpoint is disabled or no longer configured.
    pub fn retry(&self, id: i64) -> Result<bool, WebhookError> {
        {
            let conn = self.conn();
            let row: Option<(i64, String, Option<i64>)> = conn
                .query_row(
                    "SELECT e.id, e.url, e.disabled_ms FROM webhook_deliveries d
                     JOIN webhook_endpoints e ON e.id = d.endpoint_id WHERE d.id = ?1",
                    params![id],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
                )
                .optional()
                .map_err(db(format!("reading delivery {id}")))?;
            let Some((endpoint_id, url, disabled)) = row else {
                return Ok(false);
            };
            if disabled.is_some() {
                return Err(WebhookError::EndpointDisabled(url));
            }
            if self.endpoint(endpoint_id).is_none() {
                return Err(WebhookError::EndpointNotConfigured(url));
            }
            conn.execute(
                "UPDATE webhook_deliveries SET state = 'pending', next_attempt_ms = ?2 WHERE id = ?1",
                params![id, now_ms()],
            )
            .map_err(db(format!("re-queueing delivery {id}")))?;
        }
        self.wake.notify_one();
        Ok(true)
    }

    /// Deliveries still pending (the queue depth).
    pub fn pending(&self) -> Result<u64, WebhookError> {
        let conn = self.conn();
        let n: i64 = conn
            .query_row(
                "SELECT COUNT(*) FROM webhook_deliveries WHERE state = 'pending'",
                [],
                |r| r.get(0),
            )
            .map_err(db("counting pending deliveries"))?;
        Ok(u64::try_from(n).unwrap_or(0))
    }

    /// Counters since this outbox was opened.
    pub fn stats(&self) -> OutboxStats {
        let c = &self.counters;
        OutboxStats {
            delivered: c.delivered.load(Ordering::Relaxed),
            failed: c.failed.load(Ordering::Relaxed),
            retried: c.retried.load(Ordering::Relaxed),
            attempts: c.attempts.load(Ordering::Relaxed),
            disabled_endpoints: c.disabled_endpoints.load(Ordering::Relaxed),
            unwritten: c.unwritten.load(Ordering::Relaxed),
            lost: c.lost.load(Ordering::Relaxed),
        }
    }

    /// The pending deliveries in order of due time, at most `limit`.
    fn queue_head(&self, limit: usize) -> Result<Vec<Job>, WebhookError> {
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
    fn fail_unconfigured(&self, id: i64) -> Result<(), WebhookError> {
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
    fn record(&self, job: &Job, started_ms: i64, outcome: Outcome) -> Result<(), WebhookError> {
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

const DELIVERY_SELECT: &str = "SELECT d.id, d.msg_id, e.url, d.event_type, d.state, d.attempts,
    d.last_status, d.last_error, d.created_ms, d.next_attempt_ms, d.last_attempt_ms, d.delivered_ms
    FROM webhook_deliveries d JOIN webhook_endpoints e ON e.id = d.endpoint_id";

/// Reads a [`DELIVERY_SELECT`] row. The outer Result is SQLite's, the inner one a
/// state string this code does not know.
fn delivery_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<Result<Delivery, WebhookError>> {
    let state: String = r.get(4)?;
    let state = match DeliveryState::parse(&state) {
        Ok(s) => s,
        Err(e) => return Ok(Err(e)),
    };
    Ok(Ok(Delivery {
        id: r.get(0)?,
        webhook_id: r.get(1)?,
        url: redact::url(&r.get::<_, String>(2)?),
        event_type: r.get(3)?,
        state,
        attempts: r.get(5)?,
        last_status: r.get(6)?,
        // Also rows recorded before errors were redacted.
        last_error: r.get::<_, Option<String>>(7)?.map(|e| redact::text(&e)),
        created_ms: r.get(8)?,
        next_attempt_ms: r.get(9)?,
        last_attempt_ms: r.get(10)?,
        delivered_ms: r.get(11)?,
    }))
}

/// A pending delivery the worker may attempt.
#[derive(Debug, Clone)]
struct Job {
    id: i64,
    msg_id: String,
    endpoint_id: i64,
    body: String,
    attempts: u32,
    created_ms: i64,
    due_ms: i64,
}

/// What one attempt came to.
#[derive(Debug, Clone)]
enum Outcome {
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

/// Runs `f` on the outbox on tokio's blocking pool: SQLite calls (fsync, or a wait
/// for the recorder's write lock) must not stall the async workers that also serve
/// the WebSocket clients.
async fn blocking<T, F>(outbox: &Arc<Outbox>, f: F) -> Result<T, WebhookError>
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

fn finish(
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
async fn schedule(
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

struct AttemptRequest {
    url: String,
    key: Vec<u8>,
    timeout: Duration,
}

/// Makes one attempt and records its outcome.
async fn attempt(outbox: Arc<Outbox>, job: Job, request: AttemptRequest) {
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

async fn send(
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

async fn classify(sent: Result<reqwest::Response, reqwest::Error>, timeout: Duration) -> Outcome {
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

/// The delay before the attempt that follows attempt number `attempts` (1-based):
/// 1 s doubling per attempt, capped at 10 min, times a random factor in
/// [0.75, 1.25).
fn backoff(attempts: u32) -> Duration {
    let exp = attempts.saturating_sub(1).min(30);
    let base = (BACKOFF_BASE_MS * f64::from(1u32 << exp)).min(BACKOFF_CAP_MS);
    let jitter: f64 = rand::rng().random_range(0.75..1.25);
    Duration::from_millis((base * jitter) as u64)
}

/// A `Retry-After` value: delta-seconds, or an HTTP-date (relative to `now`).
fn parse_retry_after(value: &str, now: SystemTime) -> Option<Duration> {
    let value = value.trim();
    if let Ok(s) = value.parse::<u64>() {
        return Some(Duration::from_secs(s));
    }
    let when = httpdate::parse_http_date(value).ok()?;
    Some(when.duration_since(now).unwrap_or(Duration::ZERO))
}

/// An error and its causes ("error sending request: connection refused").
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut source = e.source();
    while let Some(cause) = source {
        let text = cause.to_string();
        if !s.contains(&text) {
            let _ = write!(s, ": {text}");
        }
        source = cause.source();
    }
    // reqwest and hyper print the URL they failed on, user info and query too; this
    // text is stored, served (`last_error`) and logged.
    redact::text(&s)
}

/// The key of a `whsec_…` secret (the prefix is optional, as in the reference
/// implementations).
fn decode_secret(secret: &str) -> Result<Vec<u8>, WebhookError> {
    let b64 = secret.strip_prefix("whsec_").unwrap_or(secret);
    let key = STANDARD_PAD_INDIFFERENT.decode(b64).map_err(|e| {
        WebhookError::Secret(format!("the part after \"whsec_\" is not base64: {e}"))
    })?;
    if key.is_empty() {
        return Err(WebhookError::Secret("the key is empty".to_string()));
    }
    Ok(key)
}

fn mac(key: &[u8], msg_id: &str, timestamp: i64, body: &[u8]) -> Result<HmacSha256, WebhookError> {
    // HMAC takes a key of any length (a long one is hashed first), so this does not
    // fail in practice; the error is mapped rather than unwrapped all the same.
    let mut mac = <HmacSha256 as KeyInit>::new_from_slice(key)
        .map_err(|e| WebhookError::Secret(format!("HMAC key: {e}")))?;
    mac.update(msg_id.as_bytes());
    mac.update(b".");
    mac.update(timestamp.to_string().as_bytes());
    mac.update(b".");
    mac.update(body);
    Ok(mac)
}

fn sign_with_key(
    key: &[u8],
    msg_id: &str,
    timestamp: i64,
    body: &[u8],
) -> Result<String, WebhookError> {
    let tag = mac(key, msg_id, timestamp, body)?.finalize().into_bytes();
    Ok(format!("v1,{}", STANDARD.encode(tag)))
}

/// The Standard Webhooks signature (`v1,<base64>`) of a message: HMAC-SHA256, keyed
/// with the base64-decoded part of `secret` after `whsec_`, over
/// `{msg_id}.{timestamp}.{body}`.
pub fn sign(
    secret: &str,
    msg_id: &str,
    timestamp: i64,
    body: &[u8],
) -> Result<String, WebhookError> {
    let key = decode_secret(secret)?;
    sign_with_key(&key, msg_id, timestamp, body)
}

/// Verifies a message as a receiver would: `timestamp` must lie within
/// `tolerance_s` seconds of `now` (both unix seconds), and one of the
/// space-separated signatures of `signature_header` (several during a key rotation)
/// must be a `v1` signature of `{msg_id}.{timestamp}.{body}`. Compares in constant
/// time.
pub fn verify(
    secret: &str,
    msg_id: &str,
    timestamp: i64,
    body: &[u8],
    signature_header: &str,
    now: i64,
    tolerance_s: i64,
) -> bool {
    if now.abs_diff(timestamp) > tolerance_s.unsigned_abs() {
        return false;
    }
    let Ok(key) = decode_secret(secret) else {
        return false;
    };
    let Ok(mac) = mac(&key, msg_id, timestamp, body) else {
        return false;
    };
    signature_header.split(' ').any(|candidate| {
        let Some(b64) = candidate.strip_prefix("v1,") else {
            return false;
        };
        match STANDARD_PAD_INDIFFERENT.decode(b64) {
            Ok(tag) => mac.clone().verify_slice(&tag).is_ok(),
            Err(_) => false,
        }
    })
}

/// A new message id: `msg_` + 128 random bits in hex.
fn new_msg_id() -> String {
    let bits: u128 = rand::random();
    format!("msg_{bits:032x}")
}

/// Milliseconds since the Unix epoch (0 if the clock is before it).
fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX))
}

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

impl std::fmt::Debug for Outbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outbox")
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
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
        let now = UNIX_EPOCH + Duration::from_secs(1_000_000_000);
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
