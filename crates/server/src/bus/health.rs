//! How the bus is doing, as `/api/status` and `/metrics` show it: the connection's
//! state, the last thing that went wrong, and what was sent.
//!
//! Key decision: plain atomics and one short-held string, written by the bus's
//! tasks and the client's event callback and only read by the edge, so asking how
//! the bus is doing never waits for the bus.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};

use serde::Serialize;

/// The connection's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum LinkState {
    /// Not connected yet since start-up.
    Connecting = 0,
    /// Connected.
    Connected = 1,
    /// Lost; reconnecting.
    Disconnected = 2,
    /// The server refused the credentials; the client keeps trying (they may be
    /// added to the server), and `last_error` says which keys to check.
    Refused = 3,
}

impl LinkState {
    fn from_u8(v: u8) -> LinkState {
        match v {
            1 => LinkState::Connected,
            2 => LinkState::Disconnected,
            3 => LinkState::Refused,
            _ => LinkState::Connecting,
        }
    }
}

/// The bus's shared health. `Send + Sync`: share it in an `Arc`.
#[derive(Debug)]
pub struct BusHealth {
    /// The server, as it may be shown (no credentials are ever in it).
    pub url: String,
    /// The bench's name on the bus.
    pub bench: String,
    /// The events stream.
    pub stream: String,
    state: AtomicU8,
    since_ms: AtomicU64,
    last_error: Mutex<Option<String>>,
    /// Connections made (the first and every reconnect).
    pub(super) connects: AtomicU64,
    /// Events the stream acknowledged.
    pub(super) events_acked: AtomicU64,
    /// Of those, the ones it already had (a resend after a lost acknowledgement).
    pub(super) events_duplicate: AtomicU64,
    /// Attempts at an event that failed (each retried).
    pub(super) event_failures: AtomicU64,
    /// Status messages sent.
    pub(super) status_sent: AtomicU64,
    /// Samples messages sent.
    pub(super) samples_sent: AtomicU64,
    /// Samples messages not sent because the bus was down or behind.
    pub(super) samples_dropped: AtomicU64,
    /// Whether the events stream was found or made as the bench needs it.
    stream_ready: AtomicBool,
}

/// A snapshot of [`BusHealth`], for `/api/status`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BusStatus {
    /// The server.
    pub url: String,
    /// The bench's name on the bus.
    pub bench: String,
    /// The connection.
    pub state: LinkState,
    /// Since when (Unix ms).
    pub since_unix_ms: u64,
    /// What last went wrong, if anything since the last success.
    pub last_error: Option<String>,
    /// The events stream, and whether it is ready for this bench's events.
    pub stream: String,
    /// See [`BusStatus::stream`].
    pub stream_ready: bool,
    /// Events waiting for the stream's acknowledgement (kept in the database).
    pub pending_events: Option<u64>,
    /// Events the stream acknowledged since start-up.
    pub events_acked: u64,
    /// Of those, resends it already had.
    pub events_duplicate: u64,
    /// Failed attempts since start-up.
    pub event_failures: u64,
    /// Connections made since start-up.
    pub connects: u64,
    /// Status messages sent since start-up.
    pub status_sent: u64,
    /// Samples messages sent since start-up.
    pub samples_sent: u64,
    /// Samples messages dropped since start-up (the bus was down or behind).
    pub samples_dropped: u64,
}

impl BusHealth {
    /// A bus not connected yet.
    pub fn new(url: String, bench: String, stream: String) -> BusHealth {
        BusHealth {
            url,
            bench,
            stream,
            state: AtomicU8::new(LinkState::Connecting as u8),
            since_ms: AtomicU64::new(now_ms()),
            last_error: Mutex::new(None),
            connects: AtomicU64::new(0),
            events_acked: AtomicU64::new(0),
            events_duplicate: AtomicU64::new(0),
            event_failures: AtomicU64::new(0),
            status_sent: AtomicU64::new(0),
            samples_sent: AtomicU64::new(0),
            samples_dropped: AtomicU64::new(0),
            stream_ready: AtomicBool::new(false),
        }
    }

    /// The connection's state.
    pub fn state(&self) -> LinkState {
        LinkState::from_u8(self.state.load(Ordering::Acquire))
    }

    /// Sets the connection's state (a change restarts `since`).
    pub fn set_state(&self, s: LinkState) {
        let v = s as u8;
        if self.state.swap(v, Ordering::AcqRel) != v {
            self.since_ms.store(now_ms(), Ordering::Release);
        }
        if s == LinkState::Connected {
            self.connects.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Whether the link is up.
    pub fn is_connected(&self) -> bool {
        self.state() == LinkState::Connected
    }

    /// Records what went wrong; `None` once things work again. Returns whether it
    /// changed (so each new error is logged once, not at every retry).
    pub fn set_error(&self, e: Option<String>) -> bool {
        let mut last = self.last_error.lock().unwrap_or_else(|p| p.into_inner());
        let changed = *last != e;
        *last = e;
        changed
    }

    /// What went wrong last.
    pub fn last_error(&self) -> Option<String> {
        self.last_error
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Whether the events stream is ready.
    pub fn stream_ready(&self) -> bool {
        self.stream_ready.load(Ordering::Acquire)
    }

    /// Sets [`BusHealth::stream_ready`].
    pub fn set_stream_ready(&self, ready: bool) {
        self.stream_ready.store(ready, Ordering::Release);
    }

    /// A snapshot, with the pending count the caller read from the outbox.
    pub fn snapshot(&self, pending_events: Option<u64>) -> BusStatus {
        let n = |a: &AtomicU64| a.load(Ordering::Relaxed);
        BusStatus {
            url: self.url.clone(),
            bench: self.bench.clone(),
            state: self.state(),
            since_unix_ms: self.since_ms.load(Ordering::Acquire),
            last_error: self.last_error(),
            stream: self.stream.clone(),
            stream_ready: self.stream_ready(),
            pending_events,
            events_acked: n(&self.events_acked),
            events_duplicate: n(&self.events_duplicate),
            event_failures: n(&self.event_failures),
            connects: n(&self.connects),
            status_sent: n(&self.status_sent),
            samples_sent: n(&self.samples_sent),
            samples_dropped: n(&self.samples_dropped),
        }
    }
}

fn now_ms() -> u64 {
    u64::try_from(crate::clock::now_ms()).unwrap_or(0)
}
