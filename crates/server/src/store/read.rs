//! Reading the recording: experiments, their provenance, their ticks, and any
//! time range of ticks.
//!
//! Key decision: reads use the store's own connection (WAL lets them run beside
//! the writer), except a long download, which opens a read-only connection of its
//! own ([`each_sample`], [`each_tick`]) so it holds nothing another request needs;
//! ticks are decoded a chunk at a time, so a download of a day holds one chunk in
//! memory.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Duration;

use rusqlite::{Connection, OptionalExtension, params};

use crate::model::{ExperimentRow, ExperimentState, SampleRow, TickRow};

use super::chunk::{self, ChunkHead, SegmentInfo};
use super::error::{StoreError, err};
use super::segment::design_from_json;

/// The recording's size and span, for `GET /api/status`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StorageStats {
    /// Bytes the database file uses (pages in use, the write-ahead log's included).
    pub bytes: u64,
    /// Ticks recorded.
    pub samples: u64,
    /// `bytes / samples`.
    pub bytes_per_sample: Option<f64>,
    /// The instant of the oldest tick kept (ms since the Unix epoch).
    pub oldest_unix_ms: Option<f64>,
    /// The instant of the newest tick written.
    pub newest_unix_ms: Option<f64>,
}

/// Read access to the recording.
#[derive(Debug)]
pub struct Store {
    pub(super) path: PathBuf,
    pub(super) conn: Mutex<Connection>,
}

impl Store {
    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn conn(&self) -> std::sync::MutexGuard<'_, Connection> {
        self.conn
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Experiments, newest first.
    pub fn list(&self, limit: u32, offset: u32) -> Result<Vec<ExperimentRow>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare_cached(&format!(
                "{SELECT_EXPERIMENT} ORDER BY e.id DESC LIMIT ?1 OFFSET ?2"
            ))
            .map_err(err(&self.path, "listing experiments"))?;
        stmt.query_map(params![limit, offset], experiment_row)
            .map_err(err(&self.path, "listing experiments"))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(err(&self.path, "listing experiments"))
    }

    /// How many experiments there are.
    pub fn count(&self) -> Result<u64, StoreError> {
        self.conn()
            .query_row("SELECT count(*) FROM experiments", [], |r| {
                r.get::<_, i64>(0)
            })
            .map(|n| n as u64)
            .map_err(err(&self.path, "counting experiments"))
    }

    /// One experiment.
    pub fn get(&self, id: i64) -> Result<Option<ExperimentRow>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare_cached(&format!("{SELECT_EXPERIMENT} WHERE e.id = ?1"))
            .map_err(err(&self.path, "reading an experiment"))?;
        stmt.query_row(params![id], experiment_row)
            .optional()
            .map_err(err(&self.path, "reading an experiment"))
    }

    /// An experiment's provenance record.
    pub fn provenance(&self, id: i64) -> Result<Option<serde_json::Value>, StoreError> {
        let text: Option<String> = self
            .conn()
            .query_row(
                "SELECT provenance FROM experiments WHERE id = ?1",
                params![id],
                |r| r.get(0),
            )
            .optional()
            .map_err(err(&self.path, "reading a provenance record"))?;
        Ok(text.and_then(|t| serde_json::from_str(&t).ok()))
    }

    /// An experiment's samples, in tick order.
    pub fn samples(&self, id: i64) -> Result<Vec<SampleRow>, StoreError> {
        let mut out = Vec::new();
        each_sample(&self.path, id, |r| {
            out.push(*r);
            true
        })?;
        Ok(out)
    }

    /// The recording's size and span.
    pub fn stats(&self) -> Result<StorageStats, StoreError> {
        let conn = self.conn();
        let what = "reading the recording's size";
        let pragma = |name: &str| -> Result<u64, StoreError> {
            conn.query_row(&format!("PRAGMA {name}"), [], |r| r.get::<_, i64>(0))
                .map(|n| n.max(0) as u64)
                .map_err(err(&self.path, what))
        };
        let bytes = (pragma("page_count")? - pragma("freelist_count")?) * pragma("page_size")?;
        let (samples, oldest, newest) = conn
            .query_row(
                "SELECT IFNULL(sum(ticks), 0), min(first_unix_ms), max(last_unix_ms)
                 FROM chunks INDEXED BY chunks_by_time",
                [],
                |r| Ok((r.get::<_, i64>(0)? as u64, r.get(1)?, r.get(2)?)),
            )
            .map_err(err(&self.path, what))?;
        Ok(StorageStats {
            bytes,
            samples,
            bytes_per_sample: (samples > 0).then(|| bytes as f64 / samples as f64),
            oldest_unix_ms: oldest,
            newest_unix_ms: newest,
        })
    }

    /// The segments with ticks recorded in `[from, to)`, oldest first: what ran
    /// (configuration, card, design, band, version) over that range.
    pub fn segments(&self, from_ms: f64, to_ms: f64) -> Result<Vec<Segment>, StoreError> {
        let conn = self.conn();
        let what = "reading the segments";
        let mut stmt = conn
            .prepare_cached(
                "SELECT s.id, s.origin_unix_ms, s.period_s, s.first_tick, s.provenance,
                        (SELECT min(c.first_unix_ms) FROM chunks c WHERE c.segment = s.id),
                        (SELECT max(c.last_unix_ms) FROM chunks c WHERE c.segment = s.id)
                 FROM segments s
                 WHERE EXISTS (SELECT 1 FROM chunks c WHERE c.segment = s.id
                               AND c.first_unix_ms < ?2 AND c.last_unix_ms >= ?1)
                 ORDER BY s.id",
            )
            .map_err(err(&self.path, what))?;
        stmt.query_map(params![from_ms, to_ms], |r| {
            Ok(Segment {
                id: r.get(0)?,
                origin_unix_ms: r.get(1)?,
                period_s: r.get(2)?,
                first_tick: r.get::<_, i64>(3)? as u64,
                provenance: serde_json::from_str(&r.get::<_, String>(4)?).unwrap_or_default(),
                first_unix_ms: r.get(5)?,
                last_unix_ms: r.get(6)?,
            })
        })
        .map_err(err(&self.path, what))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(err(&self.path, what))
    }

    /// The provenance events (band and voltage changes) in
    /// `[from, to)`, in order.
    pub fn events(&self, from_ms: f64, to_ms: f64) -> Result<Vec<Event>, StoreError> {
        let conn = self.conn();
        let what = "reading the provenance events";
        let mut stmt = conn
            .prepare_cached(
                "SELECT unix_ms, loop_tick, segment, kind, data FROM events
                 WHERE unix_ms >= ?1 AND unix_ms < ?2 ORDER BY unix_ms, id",
            )
            .map_err(err(&self.path, what))?;
        stmt.query_map(params![from_ms, to_ms], |r| {
            Ok(Event {
                unix_ms: r.get(0)?,
                loop_tick: r.get::<_, i64>(1)? as u64,
                segment: r.get(2)?,
                kind: r.get(3)?,
                data: serde_json::from_str(&r.get::<_, String>(4)?).unwrap_or_default(),
            })
        })
        .map_err(err(&self.path, what))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(err(&self.path, what))
    }

    /// `PRAGMA integrity_check`: `"ok"` for a sound file.
    pub fn integrity_check(&self) -> Result<String, StoreError> {
        self.conn()
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .map_err(err(&self.path, "checking integrity"))
    }
}

/// A segment as read: a run of the loop and what it ran.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Segment {
    /// Its id (the `segment` column of the ticks).
    pub id: i64,
    /// The instant of its loop tick 0 (ms since the Unix epoch).
    pub origin_unix_ms: f64,
    /// Its loop period (s).
    pub period_s: f64,
    /// The first loop tick it recorded.
    pub first_tick: u64,
    /// Its configuration, card, design, band and version.
    pub provenance: serde_json::Value,
    /// The instant of its oldest tick kept.
    pub first_unix_ms: Option<f64>,
    /// The instant of its newest tick written.
    pub last_unix_ms: Option<f64>,
}

/// A provenance event: what was changed, and when.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Event {
    /// When it was sent to the loop (ms since the Unix epoch).
    pub unix_ms: f64,
    /// The loop tick it was sent at (the loop applies it at its next tick).
    pub loop_tick: u64,
    /// The segment.
    pub segment: i64,
    /// `band` or `voltage`.
    pub kind: String,
    /// What it was set to.
    pub data: serde_json::Value,
}

/// A read-only connection of a download's own.
pub(super) fn reader(db: &Path) -> Result<Connection, StoreError> {
    let conn = Connection::open_with_flags(
        db,
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(err(db, "opening the database to read"))?;
    conn.busy_timeout(Duration::from_secs(5))
        .map_err(err(db, "setting the busy timeout"))?;
    Ok(conn)
}

/// The segments chunks are read in, loaded as they are met.
pub(super) struct Segments(HashMap<i64, SegmentInfo>);

impl Segments {
    pub(super) fn new() -> Self {
        Self(HashMap::new())
    }

    pub(super) fn get(
        &mut self,
        conn: &Connection,
        db: &Path,
        id: i64,
    ) -> Result<&SegmentInfo, StoreError> {
        if let std::collections::hash_map::Entry::Vacant(slot) = self.0.entry(id) {
            let (origin, period_s, design): (f64, f64, Option<String>) = conn
                .query_row(
                    "SELECT origin_unix_ms, period_s, design FROM segments WHERE id = ?1",
                    [id],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
                )
                .map_err(err(db, "reading a segment"))?;
            let design = design
                .and_then(|t| serde_json::from_str(&t).ok())
                .and_then(|v| design_from_json(&v));
            slot.insert(SegmentInfo {
                id,
                started_unix_ms: origin,
                period_s,
                design,
            });
        }
        Ok(&self.0[&id])
    }
}

/// A chunk's head from a row whose first four columns are segment, first_tick,
/// ticks and experiment_id.
pub(super) fn chunk_head(r: &rusqlite::Row<'_>) -> rusqlite::Result<ChunkHead> {
    Ok(ChunkHead {
        segment: r.get(0)?,
        first_tick: r.get::<_, i64>(1)? as u64,
        ticks: r.get::<_, i64>(2)? as u64,
        experiment_id: r.get(3)?,
    })
}

/// A chunk row's blob (data or summary) in its fifth column, borrowed from the
/// row: a day's read must not copy every chunk once more.
pub(super) fn chunk_blob<'r>(r: &'r rusqlite::Row<'_>) -> rusqlite::Result<&'r [u8]> {
    r.get_ref(4)?.as_blob().map_err(|e| {
        rusqlite::Error::FromSqlConversionFailure(4, rusqlite::types::Type::Blob, Box::new(e))
    })
}

pub(super) fn chunk_error(db: &Path, e: &chunk::ChunkError) -> StoreError {
    StoreError {
        path: db.display().to_string(),
        what: format!("reading the recording: {e}").into(),
        source: None,
    }
}

/// Decodes the chunks `stmt` selects (segment, first_tick, ticks, experiment_id,
/// data as its first five columns) through `f`, until it returns false.
fn each_chunk_tick(
    conn: &Connection,
    db: &Path,
    sql: &str,
    args: impl rusqlite::Params,
    mut f: impl FnMut(&TickRow) -> bool,
) -> Result<(), StoreError> {
    let what = "reading recorded ticks";
    let mut segments = Segments::new();
    let mut stmt = conn.prepare(sql).map_err(err(db, what))?;
    let mut rows = stmt.query(args).map_err(err(db, what))?;
    while let Some(r) = rows.next().map_err(err(db, what))? {
        let head = chunk_head(r).map_err(err(db, what))?;
        let data = chunk_blob(r).map_err(err(db, what))?;
        let seg = segments.get(conn, db, head.segment)?;
        let go_on = chunk::decode(&head, data, seg, &mut f).map_err(|e| chunk_error(db, &e))?;
        if !go_on {
            break;
        }
    }
    Ok(())
}

/// Calls `f` with each sample of experiment `id` in tick order, on a read-only
/// connection of its own (a long download must not hold the store's connection),
/// until `f` returns false.
pub fn each_sample(
    db: &Path,
    id: i64,
    mut f: impl FnMut(&SampleRow) -> bool,
) -> Result<(), StoreError> {
    let conn = reader(db)?;
    each_chunk_tick(
        &conn,
        db,
        "SELECT segment, first_tick, ticks, experiment_id, data FROM chunks
         WHERE experiment_id = ?1 ORDER BY segment, first_tick",
        [id],
        |t| f(&t.sample),
    )
}

/// Calls `f` with every recorded tick whose instant is in `[from_ms, to_ms)`, in
/// time order (chunk by chunk), on a read-only connection of its own, until `f`
/// returns false.
pub fn each_tick(
    db: &Path,
    from_ms: f64,
    to_ms: f64,
    mut f: impl FnMut(&TickRow) -> bool,
) -> Result<(), StoreError> {
    let conn = reader(db)?;
    each_chunk_tick(
        &conn,
        db,
        "SELECT segment, first_tick, ticks, experiment_id, data FROM chunks
         WHERE first_unix_ms < ?2 AND last_unix_ms >= ?1
         ORDER BY first_unix_ms, segment, first_tick",
        params![from_ms, to_ms],
        // A chunk's ticks outside the range are passed over, not a reason to stop:
        // an accelerated loop's simulated time can overlap a later segment's.
        |t| !(from_ms..to_ms).contains(&t.unix_ms) || f(t),
    )
}

const SELECT_EXPERIMENT: &str =
    "SELECT e.id, e.name, e.state, e.schedule, e.created_ms, e.started_ms,
        e.ended_ms, e.message, e.score,
        (SELECT IFNULL(sum(c.ticks), 0) FROM chunks c WHERE c.experiment_id = e.id)
     FROM experiments e";

fn experiment_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<ExperimentRow> {
    let state: String = r.get(2)?;
    let json = |i: usize| -> rusqlite::Result<Option<serde_json::Value>> {
        Ok(r.get::<_, Option<String>>(i)?
            .and_then(|t| serde_json::from_str(&t).ok()))
    };
    Ok(ExperimentRow {
        id: r.get(0)?,
        name: r.get(1)?,
        state: ExperimentState::parse(&state).unwrap_or(ExperimentState::Interrupted),
        schedule: json(3)?.unwrap_or(serde_json::Value::Null),
        created_ms: r.get(4)?,
        started_ms: r.get(5)?,
        ended_ms: r.get(6)?,
        message: r.get(7)?,
        score: json(8)?,
        samples: r.get::<_, i64>(9)? as u64,
    })
}
