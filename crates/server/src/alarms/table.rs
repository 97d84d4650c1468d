//! The alarm log's tables and every statement on them: `alarms` (one row an
//! episode) and `shelvings` (every shelving, the one in force last).
//!
//! Key decision: **a change writes the whole record** (one upsert by id), so a
//! write the database refused is retried by writing the record's latest version,
//! and no change can be applied twice or out of order.

use rusqlite::{Connection, OptionalExtension, Row, params};

use super::record::{AlarmName, AlarmRecord, BandLimits, ClosedBy, EpisodeState, Shelving};

pub(super) const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS alarms (
    id INTEGER PRIMARY KEY,
    kind TEXT NOT NULL,
    state TEXT NOT NULL,
    side TEXT,
    experiment_id INTEGER,
    band_lower REAL NOT NULL,
    band_upper REAL NOT NULL,
    raised_tick INTEGER NOT NULL,
    raised_unix_ms REAL NOT NULL,
    residual_at_raise REAL,
    peak_abs_r REAL,
    cleared_tick INTEGER,
    cleared_unix_ms REAL,
    closed_by TEXT,
    ended_unix_ms REAL,
    latched INTEGER NOT NULL,
    shelved INTEGER NOT NULL,
    acknowledged_by TEXT,
    acknowledged_unix_ms REAL,
    comment TEXT,
    detector TEXT NOT NULL DEFAULT 'band',
    -- The episode's diagnosis as JSON (AlarmDiagnosis), once made.
    diagnosis TEXT
);
CREATE INDEX IF NOT EXISTS alarms_by_time ON alarms (raised_unix_ms, id);
-- A time range's episodes: those that end in it or later, the open ones last.
CREATE INDEX IF NOT EXISTS alarms_by_end ON alarms (coalesce(ended_unix_ms, 1e300));
-- What the header counts and a bulk acknowledgement takes.
CREATE INDEX IF NOT EXISTS alarms_unacknowledged ON alarms (id) WHERE acknowledged_by IS NULL;
CREATE TABLE IF NOT EXISTS shelvings (
    id INTEGER PRIMARY KEY,
    by TEXT NOT NULL,
    reason TEXT NOT NULL,
    since_unix_ms REAL NOT NULL,
    until_unix_ms REAL NOT NULL,
    -- When and how it ended before its expiry: 'unshelved' or 'replaced'.
    ended_unix_ms REAL,
    ended_how TEXT
);
";

const COLUMNS: &str = "id, kind, state, side, experiment_id, band_lower, band_upper, raised_tick,
    raised_unix_ms, residual_at_raise, peak_abs_r, cleared_tick, cleared_unix_ms, closed_by,
    ended_unix_ms, latched, shelved, acknowledged_by, acknowledged_unix_ms, comment, detector,
    diagnosis";

/// Adds what a later daemon keeps to a table an earlier one made: the `detector`
/// (issue 16; before it, every alarm was the band's or validity's).
pub(super) fn migrate(conn: &Connection) -> rusqlite::Result<()> {
    let has_detector = conn
        .prepare("SELECT 1 FROM pragma_table_info('alarms') WHERE name = 'detector'")?
        .exists([])?;
    if !has_detector {
        conn.execute_batch(
            "BEGIN;
             ALTER TABLE alarms ADD COLUMN detector TEXT NOT NULL DEFAULT 'band';
             UPDATE alarms SET detector = 'validity' WHERE kind = 'measurement_invalid';
             ALTER TABLE alarms ADD COLUMN diagnosis TEXT;
             COMMIT;",
        )?;
    }
    Ok(())
}

/// Writes `r` whole (a new episode, or any change to one).
pub(super) fn upsert(conn: &Connection, r: &AlarmRecord) -> rusqlite::Result<()> {
    conn.prepare_cached(&format!(
        // An update in place, not REPLACE's delete and insert: a third less work
        // for the indexes (alarm_bench).
        "INSERT INTO alarms ({COLUMNS})
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17,
                 ?18, ?19, ?20, ?21, ?22)
         ON CONFLICT (id) DO UPDATE SET state = ?3, peak_abs_r = ?11, cleared_tick = ?12,
             cleared_unix_ms = ?13, closed_by = ?14, ended_unix_ms = ?15,
             acknowledged_by = ?18, acknowledged_unix_ms = ?19, comment = ?20,
             diagnosis = ?22"
    ))?
    .execute(params![
        r.id,
        r.kind.as_str(),
        r.state.as_str(),
        r.side.map(|s| s.as_str()),
        r.experiment_id,
        r.band.lower,
        r.band.upper,
        r.raised_tick as i64,
        r.raised_unix_ms,
        r.residual_at_raise,
        r.peak_abs_r,
        r.cleared_tick.map(|t| t as i64),
        r.cleared_unix_ms,
        r.closed_by.map(ClosedBy::as_str),
        r.ended_unix_ms,
        r.latched,
        r.shelved,
        r.acknowledged_by,
        r.acknowledged_unix_ms,
        r.comment,
        r.detector.as_str(),
        r.diagnosis
            .as_ref()
            .and_then(|d| serde_json::to_string(d).ok()),
    ])?;
    Ok(())
}

/// A row as a record; a value this daemon never writes is a conversion error.
fn record(row: &Row<'_>) -> rusqlite::Result<AlarmRecord> {
    let bad = |i: usize, what: &str| {
        rusqlite::Error::FromSqlConversionFailure(
            i,
            rusqlite::types::Type::Text,
            format!("not a {what}").into(),
        )
    };
    let kind: String = row.get(1)?;
    let state: String = row.get(2)?;
    let side: Option<String> = row.get(3)?;
    let closed_by: Option<String> = row.get(13)?;
    let acknowledged_by: Option<String> = row.get(17)?;
    let detector: String = row.get(20)?;
    let diagnosis: Option<String> = row.get(21)?;
    Ok(AlarmRecord {
        id: row.get(0)?,
        kind: AlarmName::parse(&kind).ok_or_else(|| bad(1, "kind"))?,
        detector: super::record::DetectorName::new(&detector).ok_or_else(|| bad(20, "detector"))?,
        diagnosis: match diagnosis {
            None => None,
            Some(d) => Some(serde_json::from_str(&d).map_err(|_| bad(21, "diagnosis"))?),
        },
        state: EpisodeState::parse(&state).ok_or_else(|| bad(2, "state"))?,
        side: match side.as_deref() {
            None => None,
            Some("upper") => Some(motorlab_fdd::Side::Upper),
            Some("lower") => Some(motorlab_fdd::Side::Lower),
            Some(_) => return Err(bad(3, "side")),
        },
        experiment_id: row.get(4)?,
        band: BandLimits {
            lower: row.get(5)?,
            upper: row.get(6)?,
        },
        raised_tick: row.get::<_, i64>(7)? as u64,
        raised_unix_ms: row.get(8)?,
        residual_at_raise: row.get(9)?,
        peak_abs_r: row.get(10)?,
        cleared_tick: row.get::<_, Option<i64>>(11)?.map(|t| t as u64),
        cleared_unix_ms: row.get(12)?,
        closed_by: match closed_by {
            None => None,
            Some(c) => Some(ClosedBy::parse(&c).ok_or_else(|| bad(13, "closed_by"))?),
        },
        ended_unix_ms: row.get(14)?,
        latched: row.get(15)?,
        shelved: row.get(16)?,
        acknowledged: acknowledged_by.is_some(),
        acknowledged_by,
        acknowledged_unix_ms: row.get(18)?,
        comment: row.get(19)?,
    })
}

/// The episode `id`, if the table has it.
pub(super) fn get(conn: &Connection, id: i64) -> rusqlite::Result<Option<AlarmRecord>> {
    conn.prepare_cached(&format!("SELECT {COLUMNS} FROM alarms WHERE id = ?1"))?
        .query_row(params![id], record)
        .optional()
}

/// Which episodes a list asks for.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Filter {
    /// Episodes that end at or after this (or are still open) (Unix ms).
    pub from_unix_ms: Option<f64>,
    /// Episodes raised at or before this (Unix ms).
    pub to_unix_ms: Option<f64>,
    /// In this state only.
    pub state: Option<EpisodeState>,
    /// Acknowledged (true) or not (false) only.
    pub acknowledged: Option<bool>,
    /// Of this experiment only.
    pub experiment_id: Option<i64>,
}

/// The page of episodes `filter` selects, newest first, and how many it selects.
pub(super) fn list(
    conn: &Connection,
    filter: &Filter,
    limit: u32,
    offset: u32,
) -> rusqlite::Result<(Vec<AlarmRecord>, u64)> {
    // Only the conditions asked for, each as its index reads it: "the last 24 h"
    // walks `alarms_by_end` from its start instead of counting the whole history.
    let mut clause: Vec<&str> = Vec::new();
    let mut args: Vec<rusqlite::types::Value> = Vec::new();
    use rusqlite::types::Value as V;
    if let Some(from) = filter.from_unix_ms {
        clause.push("coalesce(ended_unix_ms, 1e300) >= ?");
        args.push(V::Real(from));
    }
    if let Some(to) = filter.to_unix_ms {
        clause.push("raised_unix_ms <= ?");
        args.push(V::Real(to));
    }
    if let Some(state) = filter.state {
        clause.push("state = ?");
        args.push(V::Text(state.as_str().to_string()));
    }
    match filter.acknowledged {
        Some(true) => clause.push("acknowledged_by IS NOT NULL"),
        Some(false) => clause.push("acknowledged_by IS NULL"),
        None => {}
    }
    if let Some(e) = filter.experiment_id {
        clause.push("experiment_id = ?");
        args.push(V::Integer(e));
    }
    let clause = if clause.is_empty() {
        String::new()
    } else {
        format!("WHERE {}", clause.join(" AND "))
    };
    let total: i64 = conn
        .prepare_cached(&format!("SELECT count(*) FROM alarms {clause}"))?
        .query_row(rusqlite::params_from_iter(args.iter()), |r| r.get(0))?;
    args.push(V::Integer(i64::from(limit)));
    args.push(V::Integer(i64::from(offset)));
    let mut stmt = conn.prepare_cached(&format!(
        "SELECT {COLUMNS} FROM alarms {clause}
         ORDER BY raised_unix_ms DESC, id DESC LIMIT ? OFFSET ?"
    ))?;
    let items = stmt
        .query_map(rusqlite::params_from_iter(args.iter()), record)?
        .collect::<rusqlite::Result<Vec<_>>>()?;
    Ok((items, total as u64))
}

/// The ids of every unacknowledged episode, oldest first.
pub(super) fn unacknowledged(conn: &Connection) -> rusqlite::Result<Vec<i64>> {
    conn.prepare_cached("SELECT id FROM alarms WHERE acknowledged_by IS NULL ORDER BY id")?
        .query_map([], |r| r.get(0))?
        .collect()
}

/// How many episodes no one has acknowledged.
pub(super) fn count_unacknowledged(conn: &Connection) -> rusqlite::Result<u64> {
    conn.query_row(
        "SELECT count(*) FROM alarms WHERE acknowledged_by IS NULL",
        [],
        |r| r.get::<_, i64>(0),
    )
    .map(|n| n as u64)
}

/// The largest id given so far (0 for none).
pub(super) fn last_id(conn: &Connection) -> rusqlite::Result<i64> {
    conn.query_row("SELECT coalesce(max(id), 0) FROM alarms", [], |r| r.get(0))
}

/// Closes the episodes a dead daemon left open as `interrupted`, ended at the last
/// tick it recorded (or their raise, if later), and returns them.
pub(super) fn close_interrupted(conn: &Connection) -> rusqlite::Result<Vec<AlarmRecord>> {
    // The recording's last tick: the store's table, in the same file (absent in a
    // database that holds only the log).
    let has_chunks: bool = conn.query_row(
        "SELECT EXISTS (SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'chunks')",
        [],
        |r| r.get(0),
    )?;
    let last_ms: Option<f64> = if has_chunks {
        conn.query_row("SELECT max(last_unix_ms) FROM chunks", [], |r| r.get(0))?
    } else {
        None
    };
    let open: Vec<i64> = conn
        .prepare("SELECT id FROM alarms WHERE state = 'open' ORDER BY id")?
        .query_map([], |r| r.get(0))?
        .collect::<rusqlite::Result<_>>()?;
    let mut closed = Vec::with_capacity(open.len());
    for id in open {
        let Some(mut r) = get(conn, id)? else {
            continue;
        };
        let end = last_ms.map_or(r.raised_unix_ms, |t| t.max(r.raised_unix_ms));
        r.state = EpisodeState::Interrupted;
        if r.cleared_unix_ms.is_none() {
            r.cleared_unix_ms = Some(end);
            r.closed_by = Some(ClosedBy::Restart);
        }
        r.ended_unix_ms = Some(end);
        upsert(conn, &r)?;
        closed.push(r);
    }
    Ok(closed)
}

/// The shelving last begun, if it did not end before its expiry.
pub(super) fn shelving(conn: &Connection) -> rusqlite::Result<Option<Shelving>> {
    conn.query_row(
        "SELECT by, reason, since_unix_ms, until_unix_ms FROM shelvings
         WHERE ended_unix_ms IS NULL ORDER BY id DESC LIMIT 1",
        [],
        |r| {
            Ok(Shelving {
                by: r.get(0)?,
                reason: r.get(1)?,
                since_unix_ms: r.get(2)?,
                until_unix_ms: r.get(3)?,
            })
        },
    )
    .optional()
}

/// Ends the shelvings in force `how` (`unshelved`, `replaced`) at `unix_ms`.
pub(super) fn end_shelvings(conn: &Connection, unix_ms: f64, how: &str) -> rusqlite::Result<()> {
    conn.execute(
        "UPDATE shelvings SET ended_unix_ms = ?1, ended_how = ?2 WHERE ended_unix_ms IS NULL",
        params![unix_ms, how],
    )?;
    Ok(())
}

/// Records a new shelving.
pub(super) fn insert_shelving(conn: &Connection, s: &Shelving) -> rusqlite::Result<()> {
    conn.execute(
        "INSERT INTO shelvings (by, reason, since_unix_ms, until_unix_ms) VALUES (?1, ?2, ?3, ?4)",
        params![s.by, s.reason, s.since_unix_ms, s.until_unix_ms],
    )?;
    Ok(())
}
