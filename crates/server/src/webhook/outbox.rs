//! The outbox: the webhook tables in the daemon's database, the configured
//! endpoints, and the events waiting in memory while the database cannot take them.
//! Every row is on disk before `enqueue` returns.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

use motorlab_config::{WEBHOOK_EVENTS, WebhookSection, redact};
use rusqlite::{Connection, params};
use serde::Serialize;
use tokio::sync::Notify;
use tracing::{info, warn};

use super::delivery::*;
use super::error::*;
use super::policy::*;
use crate::clock::now_ms;

use super::sign::*;

#[derive(Default)]
pub(super) struct Counters {
    pub(super) delivered: AtomicU64,
    pub(super) failed: AtomicU64,
    pub(super) retried: AtomicU64,
    pub(super) attempts: AtomicU64,
    pub(super) disabled_endpoints: AtomicU64,
    pub(super) unwritten: AtomicU64,
    pub(super) lost: AtomicU64,
}

/// An event the outbox tables could not take yet, with the time it happened.
pub(super) struct Unwritten {
    pub(super) event_type: String,
    pub(super) at_ms: i64,
    pub(super) data: serde_json::Value,
}

/// A configured endpoint, with its decoded signing key.
pub(super) struct Endpoint {
    pub(super) id: i64,
    pub(super) url: String,
    pub(super) key: Vec<u8>,
    pub(super) events: Vec<String>,
    /// Only these detectors' alarm events (`None`: every detector's).
    pub(super) detectors: Option<Vec<String>>,
    pub(super) timeout: Duration,
}

impl Endpoint {
    /// Whether this endpoint takes `event_type` with `data`: subscribed to the type,
    /// and for an alarm event (its frame or record names its `detector`) one of its
    /// detectors.
    fn takes(&self, event_type: &str, data: &serde_json::Value) -> bool {
        self.events.iter().any(|ev| ev == event_type)
            && match (&self.detectors, event_type.starts_with("alarm.")) {
                (Some(only), true) => data["detector"]
                    .as_str()
                    .is_some_and(|d| only.iter().any(|o| o == d)),
                _ => true,
            }
    }
}

/// The durable webhook outbox. `Send + Sync`: share it in an [`Arc`].
///
/// Its methods are blocking (a short SQLite statement or transaction, with an fsync
/// on writes); the worker runs them on tokio's blocking pool.
pub struct Outbox {
    pub(super) conn: Mutex<Connection>,
    pub(super) endpoints: Vec<Endpoint>,
    pub(super) client: reqwest::Client,
    pub(super) wake: Notify,
    pub(super) counters: Counters,
    /// Events the tables could not take yet, oldest first (see the module docs).
    pub(super) unwritten: Mutex<std::collections::VecDeque<Unwritten>>,
    /// Events get a row for the lab bus too (`bus_queue.rs`).
    pub(super) bus: bool,
    pub(super) bus_wake: Notify,
}

/// The events only the bus carries (no webhook subscribes to them).
pub const BUS_ONLY_EVENTS: [&str; 1] = ["experiment.started"];

const BUS_SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS bus_events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    msg_id TEXT NOT NULL,
    event_type TEXT NOT NULL,
    body TEXT NOT NULL,
    created_ms INTEGER NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    last_error TEXT,
    acked_ms INTEGER,
    stream_seq INTEGER,
    duplicate INTEGER
);
CREATE INDEX IF NOT EXISTS bus_events_pending ON bus_events(acked_ms, id);
";

pub(super) const SCHEMA: &str = "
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
                detectors: section.detectors.clone(),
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
            bus: false,
            bus_wake: Notify::new(),
        })
    }

    /// From now on every event gets a row for the lab bus as well (`[nats]`), in
    /// the transaction of its webhook rows; creates the bus's table.
    pub fn enable_bus(&mut self) -> Result<(), WebhookError> {
        self.conn()
            .execute_batch(BUS_SCHEMA)
            .map_err(db("creating the bus's queue table"))?;
        self.bus = true;
        Ok(())
    }

    pub(super) fn conn(&self) -> MutexGuard<'_, Connection> {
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

    pub(super) fn endpoint(&self, id: i64) -> Option<&Endpoint> {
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
        if !WEBHOOK_EVENTS.contains(&event_type) && !BUS_ONLY_EVENTS.contains(&event_type) {
            return Err(WebhookError::UnknownEvent(event_type.to_string()));
        }
        if !self.bus && !self.endpoints.iter().any(|e| e.takes(event_type, &data)) {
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

    pub(super) fn waiting(&self) -> MutexGuard<'_, std::collections::VecDeque<Unwritten>> {
        // Plain data: a panic elsewhere cannot leave it half-changed.
        self.unwritten.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Writes the waiting events in order until one fails: `None` when all are
    /// written, else why the database refused.
    pub(super) fn write_waiting(
        &self,
        waiting: &mut std::collections::VecDeque<Unwritten>,
    ) -> Option<String> {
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
    pub(super) fn write(&self, event: &Unwritten) -> Result<Vec<i64>, WebhookError> {
        let event_type = event.event_type.as_str();
        let subscribed: Vec<&Endpoint> = self
            .endpoints
            .iter()
            .filter(|e| e.takes(event_type, &event.data))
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
            if self.bus {
                tx.execute(
                    "INSERT INTO bus_events (msg_id, event_type, body, created_ms)
                     VALUES (?1, ?2, ?3, ?4)",
                    params![msg_id, event_type, body, now],
                )
                .map_err(db(format!("enqueueing {event_type} for the bus")))?;
            }
            tx.commit().map_err(db("committing an enqueue"))?;
        }
        if self.bus {
            self.bus_wake.notify_one();
        }
        if any_pending {
            // notify_one keeps a permit if the worker is busy, so the wake-up is
            // never lost.
            self.wake.notify_one();
        }
        Ok(ids)
    }
}

impl std::fmt::Debug for Outbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outbox")
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}
