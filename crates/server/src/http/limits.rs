//! The HTTP edge's bounds on what a request may ask for.
//!
//! Key decision: a leaf, like [`super::error`]: the router, the handlers and the
//! OpenAPI document read the same numbers from here, so the document cannot promise
//! one bound while a handler enforces another.

/// Largest request body accepted (bytes).
pub const MAX_BODY: usize = 64 * 1024;
/// Longest experiment accepted (s): one day. Without a bound a huge `duration_s`
/// (schemathesis sent 4e306) overflowed the manager's deadline arithmetic, killed it,
/// and left that experiment running and recording forever with the queue stalled.
/// [`motorlab_fdd::Schedule::validate`] enforces it ([`motorlab_fdd::limits`]).
pub const MAX_DURATION_S: f64 = motorlab_fdd::limits::MAX_DURATION_S;
/// Largest `limit` of the webhook delivery log.
pub const MAX_DELIVERIES_LIMIT: u32 = 500;
/// How long a request may take before it is answered 408.
pub const REQUEST_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(30);

/// The latest instant a range of samples may name (ms since 1970; the year
/// 318,857): far beyond any recording, and every bucket's arithmetic stays finite.
pub const MAX_UNIX_MS: f64 = 1e16;

/// The most buckets a decimated range of samples may ask for.
pub const MAX_POINTS: u32 = 100_000;

/// Longest `by` of an acknowledgement or a shelving (characters).
pub const MAX_BY_CHARS: usize = 64;
/// Longest comment of an acknowledgement, or reason of a shelving (characters).
pub const MAX_COMMENT_CHARS: usize = 1000;
/// Longest shelving (s): a week. Alarms silenced for longer are a configuration
/// to change, not a shelving.
pub const MAX_SHELVE_S: f64 = 7.0 * 24.0 * 3600.0;
/// Largest `limit` of the alarm list.
pub const MAX_ALARMS_LIMIT: u32 = 500;
