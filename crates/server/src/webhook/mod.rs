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
//! # The lab bus
//! With `[nats]`, the outbox is also the bus's: every event gets a row for it in
//! the same transaction as its webhook rows, with the same id (`bus_queue.rs`;
//! the sender is `crate::bus`). It keeps the order and survives restarts alike.
//!
//! # Layout
//! This file states the policy and declares the parts; `policy.rs` holds its numbers,
//! `error.rs` the error, `delivery.rs` the log's rows and an attempt's job and
//! outcome, `outbox.rs` the tables, the endpoints and [`Outbox::enqueue`], `log.rs`
//! the delivery log's reads, `journal.rs` the worker's side of the tables (what is
//! due, each attempt's record), `deliver.rs` the worker
//! ([`run_deliverer`]), `sign.rs` the signatures ([`sign`], [`verify`]). Each part
//! names what it takes from the others; none reaches back through this file.

mod bus_queue;
mod deliver;
mod delivery;
mod error;
mod journal;
mod log;
mod outbox;
mod policy;
mod sign;

pub use bus_queue::BusEvent;
pub use deliver::run_deliverer;
pub use delivery::{Delivery, DeliveryState, OutboxStats};
pub use error::WebhookError;
pub use outbox::{BUS_ONLY_EVENTS, Outbox};
pub use policy::{MAX_AGE_MS, MAX_ATTEMPTS, MAX_UNWRITTEN};
pub use sign::{sign, verify};
