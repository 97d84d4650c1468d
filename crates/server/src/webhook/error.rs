//! What can go wrong in the outbox: one error type for the webhook module.
//!
//! Key decision: a leaf; a database failure names what was being done, so a log line
//! says which step of which delivery failed.

use std::fmt::Write as _;

use motorlab_config::{WEBHOOK_EVENTS, redact};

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

pub(super) fn db(what: impl Into<String>) -> impl FnOnce(rusqlite::Error) -> WebhookError {
    move |source| WebhookError::Db {
        what: what.into(),
        source,
    }
}

/// An error and its causes ("error sending request: connection refused").
pub(super) fn error_chain(e: &dyn std::error::Error) -> String {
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
