//! Retention: monitoring older than `[storage] retain_monitoring_h` is deleted,
//! experiments and the monitoring around every alarm are kept.
//!
//! Key decision: deletion goes a few chunks at a time ([`PASS_CHUNKS`]) in the
//! writer's own thread between its writes, so it never holds the database for
//! long: the hub never waits on it (it never waits on the writer), and readers run
//! beside it (WAL). Whole chunks are the unit: a chunk with an alarm keeps every
//! chunk within `alarm_context_s` of it, so at least the asked-for context is kept
//! (at most a chunk more on each side).

use std::time::Duration;

use rusqlite::{Connection, params};

/// Chunks deleted at most per pass (about 12 MB of a week's monitoring at most).
pub const PASS_CHUNKS: i64 = 64;
/// How often retention looks for work when the last pass found little.
pub const IDLE_EVERY: Duration = Duration::from_secs(60);
/// How soon the next pass comes while old chunks remain.
pub const BUSY_EVERY: Duration = Duration::from_millis(200);

/// What the recording keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Retention {
    /// Monitoring older than this is deleted (ms).
    pub monitoring_ms: f64,
    /// Monitoring this close to an alarm is kept regardless (ms).
    pub alarm_context_ms: f64,
}

impl Retention {
    /// `[storage] retain_monitoring_h` and `alarm_context_s`.
    pub fn new(retain_monitoring_h: f64, alarm_context_s: f64) -> Self {
        Self {
            monitoring_ms: retain_monitoring_h * 3_600_000.0,
            alarm_context_ms: alarm_context_s * 1000.0,
        }
    }
}

impl Default for Retention {
    fn default() -> Self {
        Self::new(
            motorlab_config::DEFAULT_RETAIN_MONITORING_H,
            motorlab_config::DEFAULT_ALARM_CONTEXT_S,
        )
    }
}

/// One pass at `now_ms`: deletes up to [`PASS_CHUNKS`] monitoring chunks that
/// ended before the retention cutoff and lie farther than the context from every
/// chunk with an alarm. How many it deleted.
pub fn pass(conn: &Connection, r: &Retention, now_ms: f64) -> rusqlite::Result<usize> {
    conn.prepare_cached(
        "DELETE FROM chunks WHERE id IN (
             SELECT c.id FROM chunks c
             WHERE c.experiment_id IS NULL AND c.last_unix_ms < ?1
               AND NOT EXISTS (
                   SELECT 1 FROM chunks a INDEXED BY chunks_alarms
                   WHERE a.alarm = 1
                     AND a.first_unix_ms <= c.last_unix_ms + ?2
                     AND a.last_unix_ms >= c.first_unix_ms - ?2)
             ORDER BY c.first_unix_ms LIMIT ?3)",
    )?
    .execute(params![
        now_ms - r.monitoring_ms,
        r.alarm_context_ms,
        PASS_CHUNKS
    ])
}
