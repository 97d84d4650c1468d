//! Reading the recording: experiments, their provenance and their samples.
//!
//! Key decision: reads use the store's own connection (WAL lets them run beside
//! the writer), except a long sample download, which opens a read-only connection
//! of its own ([`each_sample`]) so it holds nothing another request needs.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Duration;

use rusqlite::{Connection, OptionalExtension, params};

use crate::model::{ExperimentRow, ExperimentState, SampleRow};

use super::error::{StoreError, err};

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
        let conn = self.conn();
        let mut stmt = conn
            .prepare_cached(SELECT_SAMPLES)
            .map_err(err(&self.path, "reading samples"))?;
        stmt.query_map(params![id], sample_row)
            .map_err(err(&self.path, "reading samples"))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(err(&self.path, "reading samples"))
    }

    /// `PRAGMA integrity_check`: `"ok"` for a sound file.
    pub fn integrity_check(&self) -> Result<String, StoreError> {
        self.conn()
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .map_err(err(&self.path, "checking integrity"))
    }
}

const SELECT_SAMPLES: &str =
    "SELECT tick, loop_tick, t_s, u_v, y, y_hat, r, alarm, late, fault_active,
            sensor_offset, sensor_disconnected, actuator_offset, actuator_disconnected
     FROM samples WHERE experiment_id = ?1 ORDER BY tick";

fn sample_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<SampleRow> {
    // NULL is how the store keeps NaN (SQLite has none).
    let nan = |v: Option<f64>| v.unwrap_or(f64::NAN);
    Ok(SampleRow {
        tick: r.get::<_, i64>(0)? as u64,
        loop_tick: r.get::<_, i64>(1)? as u64,
        t_s: r.get(2)?,
        u_v: nan(r.get(3)?),
        y: nan(r.get(4)?),
        y_hat: nan(r.get(5)?),
        r: nan(r.get(6)?),
        alarm: r.get(7)?,
        late: r.get(8)?,
        fault_active: r.get(9)?,
        sensor_offset: r.get(10)?,
        sensor_disconnected: r.get(11)?,
        actuator_offset: r.get(12)?,
        actuator_disconnected: r.get(13)?,
    })
}

/// Calls `f` with each sample of experiment `id` in tick order, on a read-only
/// connection of its own (a long download must not hold the store's connection),
/// until `f` returns false.
pub fn each_sample(
    db: &Path,
    id: i64,
    mut f: impl FnMut(&SampleRow) -> bool,
) -> rusqlite::Result<()> {
    let conn = Connection::open_with_flags(
        db,
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )?;
    conn.busy_timeout(Duration::from_secs(5))?;
    let mut stmt = conn.prepare(SELECT_SAMPLES)?;
    let mut rows = stmt.query([id])?;
    while let Some(r) = rows.next()? {
        if !f(&sample_row(r)?) {
            break;
        }
    }
    Ok(())
}

const SELECT_EXPERIMENT: &str =
    "SELECT e.id, e.name, e.state, e.schedule, e.created_ms, e.started_ms,
        e.ended_ms, e.message, e.score,
        (SELECT count(*) FROM samples s WHERE s.experiment_id = e.id)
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
