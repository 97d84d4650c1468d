//! The database file: its name, its connection settings, its schema and its
//! migrations, the soundness check before anything writes, and the closing of what
//! a dead daemon left open.
//!
//! Key decision: `PRAGMA quick_check` runs on a read-only connection before
//! anything writes, so a damaged database is refused untouched; only then are
//! running experiments marked `interrupted` and queued ones `not_run`.

use std::path::Path;
use std::time::Duration;

use rusqlite::{Connection, params};

use crate::model::ExperimentState;

use super::error::{StoreError, err};

/// The database file's name inside `[storage] dir`.
pub const DB_FILE: &str = "motorlab.sqlite3";

/// 2: samples in chunks (`chunks`, `segments`, `events`) instead of one row a tick.
const SCHEMA_VERSION: i64 = 2;

pub(super) fn connect(path: &Path) -> Result<Connection, StoreError> {
    let conn = Connection::open(path).map_err(err(path, "opening the database"))?;
    // WAL: readers beside the writer, and a killed process loses nothing committed.
    // NORMAL is durable against a process crash (not a power cut), at a fraction of
    // FULL's fsyncs.
    conn.pragma_update(None, "journal_mode", "WAL")
        .map_err(err(path, "setting WAL mode"))?;
    conn.pragma_update(None, "synchronous", "NORMAL")
        .map_err(err(path, "setting synchronous"))?;
    conn.busy_timeout(Duration::from_secs(5))
        .map_err(err(path, "setting the busy timeout"))?;
    Ok(conn)
}

pub(super) fn migrate(conn: &Connection, path: &Path) -> Result<(), StoreError> {
    let version: i64 = conn
        .pragma_query_value(None, "user_version", |r| r.get(0))
        .map_err(err(path, "reading the schema version"))?;
    if version > SCHEMA_VERSION {
        return Err(StoreError {
            path: path.display().to_string(),
            what: "the database was written by a newer motorlab".into(),
            source: None,
        });
    }
    conn.execute_batch(
        "CREATE TABLE IF NOT EXISTS experiments (
             id INTEGER PRIMARY KEY,
             name TEXT,
             state TEXT NOT NULL,
             schedule TEXT NOT NULL,
             provenance TEXT NOT NULL,
             created_ms INTEGER NOT NULL,
             started_ms INTEGER,
             ended_ms INTEGER,
             message TEXT,
             score TEXT
         );
         -- A run of the loop (a daemon start or a re-arm): the frame its ticks are
         -- read in. origin_unix_ms is the instant of loop tick 0.
         CREATE TABLE IF NOT EXISTS segments (
             id INTEGER PRIMARY KEY,
             origin_unix_ms REAL NOT NULL,
             period_s REAL NOT NULL,
             first_tick INTEGER NOT NULL,
             design TEXT,
             provenance TEXT NOT NULL
         );
         -- Up to a minute of consecutive ticks of one segment and one experiment
         -- (store/chunk.rs). Rewritten while it fills, so a killed daemon loses at
         -- most the last write interval.
         CREATE TABLE IF NOT EXISTS chunks (
             id INTEGER PRIMARY KEY,
             segment INTEGER NOT NULL REFERENCES segments(id),
             first_tick INTEGER NOT NULL,
             ticks INTEGER NOT NULL,
             experiment_id INTEGER,
             first_unix_ms REAL NOT NULL,
             last_unix_ms REAL NOT NULL,
             alarm INTEGER NOT NULL,
             data BLOB NOT NULL,
             summary BLOB NOT NULL,
             UNIQUE (segment, first_tick)
         );
         -- Covering: a range's chunks, the retention pass and the status read no
         -- chunk's data.
         CREATE INDEX IF NOT EXISTS chunks_by_time
             ON chunks (first_unix_ms, last_unix_ms, ticks, experiment_id, alarm);
         -- The chunks with an alarm, whose neighbours retention keeps.
         CREATE INDEX IF NOT EXISTS chunks_alarms
             ON chunks (first_unix_ms, last_unix_ms) WHERE alarm = 1;
         CREATE INDEX IF NOT EXISTS chunks_by_experiment
             ON chunks (experiment_id, segment, first_tick) WHERE experiment_id IS NOT NULL;
         -- What explains a range afterwards: a band or voltage change, with the loop
         -- tick it was sent at.
         CREATE TABLE IF NOT EXISTS events (
             id INTEGER PRIMARY KEY,
             segment INTEGER NOT NULL REFERENCES segments(id),
             loop_tick INTEGER NOT NULL,
             unix_ms REAL NOT NULL,
             kind TEXT NOT NULL,
             data TEXT NOT NULL
         );
         CREATE INDEX IF NOT EXISTS events_by_time ON events (unix_ms);
         -- The recorder's probe of a failing store (always empty).
         CREATE TABLE IF NOT EXISTS storage_probe (x BLOB);
         -- The last experiment id ever given: SQLite would give a deleted last
         -- row's id again, and an id names one experiment for good (links,
         -- webhooks, logs). One row, seeded from what is there.
         CREATE TABLE IF NOT EXISTS experiment_ids (last INTEGER NOT NULL);
         INSERT INTO experiment_ids (last)
             SELECT IFNULL(MAX(id), 0) FROM experiments
             WHERE NOT EXISTS (SELECT 1 FROM experiment_ids);",
    )
    .map_err(err(path, "creating the schema"))?;
    if version == 1 {
        super::migrate::from_v1(conn, path)?;
    }
    conn.pragma_update(None, "user_version", SCHEMA_VERSION)
        .map_err(err(path, "setting the schema version"))
}

/// Refuses a damaged database: `PRAGMA quick_check` on a read-only connection
/// (the page structure of every table and index, in time linear in the file's
/// size), before anything opens it for writing. A missing or empty file is new.
pub(super) fn check_sound(path: &Path) -> Result<(), StoreError> {
    if std::fs::metadata(path).map_or(true, |m| m.len() == 0) {
        return Ok(());
    }
    let damaged = |detail: String| {
        StoreError {
        path: path.display().to_string(),
        what: format!(
            "the database is damaged ({detail}); the daemon did not start and wrote nothing into it. \
             Keep the file for inspection and restore a backup, or move it aside \
             (with its -wal and -shm files) to start with an empty database"
        )
        .into(),
        source: None,
    }
    };
    let conn = Connection::open_with_flags(
        path,
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(err(path, "opening the database to check it"))?;
    let found = (|| -> rusqlite::Result<Vec<String>> {
        let mut stmt = conn.prepare("PRAGMA quick_check(5)")?;
        stmt.query_map([], |r| r.get::<_, String>(0))?.collect()
    })();
    match found {
        Ok(lines) if lines.len() == 1 && lines[0] == "ok" => Ok(()),
        Ok(lines) => Err(damaged(format!("quick_check: {}", lines.join("; ")))),
        // A header or first page that cannot even be read is damage too.
        Err(e)
            if matches!(
                e.sqlite_error_code(),
                Some(rusqlite::ErrorCode::DatabaseCorrupt | rusqlite::ErrorCode::NotADatabase)
            ) =>
        {
            Err(damaged(e.to_string()))
        }
        Err(e) => Err(err(path, "checking the database")(e)),
    }
}

/// An experiment a dead daemon left open, as closed at the next start.
#[derive(Debug, Clone, PartialEq)]
pub struct Closed {
    /// Its id.
    pub id: i64,
    /// `interrupted` or `not_run`.
    pub state: ExperimentState,
    /// Why, in words.
    pub message: String,
}

const INTERRUPTED_MESSAGE: &str =
    "the daemon stopped before the experiment ended; samples recorded until then are kept";
/// The message of an experiment that was still queued when the daemon stopped.
pub const NOT_RUN_MESSAGE: &str = "never ran: the daemon stopped";

/// Closes what a dead daemon left open: a running experiment becomes `interrupted`
/// and ends at its last recorded sample, or its start with none (the sample's
/// `t_s`: the loop ticks since its first, missed periods included, not the count
/// of ticks recorded); a queued one `not_run` (no end time: it never began).
pub(super) fn close_unfinished(conn: &Connection, path: &Path) -> Result<Vec<Closed>, StoreError> {
    let what = "closing the experiments a stopped daemon left open";
    let mut stmt = conn
        .prepare(
            "SELECT id, state = 'running' OR started_ms IS NOT NULL
                 OR EXISTS (SELECT 1 FROM chunks c WHERE c.experiment_id = e.id)
             FROM experiments e WHERE state IN ('queued', 'running') ORDER BY id",
        )
        .map_err(err(path, what))?;
    let open = stmt
        .query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, bool>(1)?)))
        .map_err(err(path, what))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(err(path, what))?;
    drop(stmt);
    let mut closed = Vec::with_capacity(open.len());
    for (id, ran) in open {
        let c = if ran {
            conn.execute(
                "UPDATE experiments SET state = 'interrupted', message = ?2,
                     ended_ms = coalesce(started_ms
                         + (SELECT CAST(round((max(c.first_tick + c.ticks - 1) - min(c.first_tick))
                                              * max(s.period_s) * 1000) AS INTEGER)
                            FROM chunks c JOIN segments s ON s.id = c.segment
                            WHERE c.experiment_id = ?1), started_ms, created_ms)
                 WHERE id = ?1",
                params![id, INTERRUPTED_MESSAGE],
            )
            .map_err(err(path, what))?;
            Closed {
                id,
                state: ExperimentState::Interrupted,
                message: INTERRUPTED_MESSAGE.to_string(),
            }
        } else {
            conn.execute(
                "UPDATE experiments SET state = 'not_run', message = ?2 WHERE id = ?1",
                params![id, NOT_RUN_MESSAGE],
            )
            .map_err(err(path, what))?;
            Closed {
                id,
                state: ExperimentState::NotRun,
                message: NOT_RUN_MESSAGE.to_string(),
            }
        };
        closed.push(c);
    }
    Ok(closed)
}
