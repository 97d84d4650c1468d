//! The delivery log as users read it: its rows, one delivery, a manual retry, the
//! counts for `/api/status` and `/metrics`.
//!
//! Key decision: every URL and error text leaves redacted, also rows recorded before
//! redaction existed, so the log never shows a credential.

use std::sync::atomic::Ordering;

use motorlab_config::redact;
use rusqlite::{OptionalExtension, params};

use super::delivery::*;
use super::error::*;
use super::outbox::Outbox;
use crate::clock::now_ms;

impl Outbox {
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
}

pub(super) const DELIVERY_SELECT: &str =
    "SELECT d.id, d.msg_id, e.url, d.event_type, d.state, d.attempts,
    d.last_status, d.last_error, d.created_ms, d.next_attempt_ms, d.last_attempt_ms, d.delivered_ms
    FROM webhook_deliveries d JOIN webhook_endpoints e ON e.id = d.endpoint_id";

/// Reads a [`DELIVERY_SELECT`] row. The outer Result is SQLite's, the inner one a
/// state string this code does not know.
pub(super) fn delivery_row(
    r: &rusqlite::Row<'_>,
) -> rusqlite::Result<Result<Delivery, WebhookError>> {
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
