//! The recording: one SQLite database (WAL) under `[storage] dir`.
//!
//! Writes go through one [`Recorder`] thread that owns its connection and batches
//! samples into transactions (at most 100 ms or 2,000 rows apart), so the hub never
//! waits on the disk and a killed daemon loses at most the last batch. Reads go
//! through [`Store`]'s own connection; WAL lets them run beside the writer. At open,
//! experiments left running by a daemon that died are marked `interrupted` (ended
//! at their last committed sample, every one of which is kept), those left queued
//! `not_run`.
//!
//! **Nothing is lost silently.** A full disk (or `[storage] max_bytes`) cannot be
//! waited out at 200 Hz, so a batch of samples that fails to commit is dropped but
//! *counted*, in total ([`Recorder::samples_lost`]) and per experiment
//! ([`Recorder::tally`]: the experiment then ends `failed`, "N of M samples could not
//! be recorded"). State changes (started, ended, score, delete) are few and must not
//! be lost: they are kept in order and retried every [`RETRY_EVERY`] until they land.
//! While writes fail the store is *failing* ([`Recorder::failing`]: health degraded,
//! 507 for new experiments); a probe (a 64 KiB row written and deleted) clears it by
//! itself once space returns. Only the probe clears it: a small update or a short
//! batch fits where the next batch may not.
//!
//! At open, `PRAGMA quick_check` runs on a read-only connection before anything
//! writes: a damaged database is refused, untouched.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use rusqlite::{Connection, OptionalExtension, params};

use crate::model::{ExperimentRow, ExperimentState, SampleRow};

/// The database file's name inside `[storage] dir`.
pub const DB_FILE: &str = "motorlab.sqlite3";

const SCHEMA_VERSION: i64 = 1;
const BATCH_ROWS: usize = 2_000;
const BATCH_AGE: Duration = Duration::from_millis(100);

/// A storage failure, naming the file and what was being done.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {what}{}", source.as_ref().map(|e| format!(": {e}")).unwrap_or_default())]
pub struct StoreError {
    path: String,
    what: std::borrow::Cow<'static, str>,
    #[source]
    source: Option<rusqlite::Error>,
}

impl StoreError {
    /// Whether the failure is a full disk (or the `[storage] max_bytes` limit).
    pub fn is_full(&self) -> bool {
        self.source
            .as_ref()
            .and_then(rusqlite::Error::sqlite_error_code)
            .is_some_and(|c| c == rusqlite::ErrorCode::DiskFull)
    }
}

fn err<'a>(path: &'a Path, what: &'static str) -> impl FnOnce(rusqlite::Error) -> StoreError + 'a {
    move |source| StoreError {
        path: path.display().to_string(),
        what: what.into(),
        source: Some(source),
    }
}

pub use crate::clock::now_ms;

fn connect(path: &Path) -> Result<Connection, StoreError> {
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

fn migrate(conn: &Connection, path: &Path) -> Result<(), StoreError> {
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
         CREATE TABLE IF NOT EXISTS samples (
             experiment_id INTEGER NOT NULL REFERENCES experiments(id) ON DELETE CASCADE,
             tick INTEGER NOT NULL,
             loop_tick INTEGER NOT NULL,
             t_s REAL NOT NULL,
             u_v REAL,
             y REAL,
             y_hat REAL,
             r REAL,
             alarm INTEGER NOT NULL,
             late INTEGER NOT NULL,
             fault_active INTEGER NOT NULL,
             sensor_offset REAL NOT NULL,
             sensor_disconnected INTEGER NOT NULL,
             actuator_offset REAL NOT NULL,
             actuator_disconnected INTEGER NOT NULL,
             PRIMARY KEY (experiment_id, tick)
         ) WITHOUT ROWID;
         -- The recorder's probe of a failing store (always empty).
         CREATE TABLE IF NOT EXISTS storage_probe (x BLOB);
         -- The last experiment id ever given: SQLite would give a deleted last
         -- row's id again, and an id names one experiment for good (links,
         -- webhooks, logs). One row, seeded from what is there.
         CREATE TABLE IF NOT EXISTS experiment_ids (last INTEGER NOT NULL);
         INSERT INTO experiment_ids (last)
             SELECT IFNULL(MAX(id), 0) FROM experiments
             WHERE NOT EXISTS (SELECT 1 FROM experiment_ids);
         PRAGMA user_version = 1;",
    )
    .map_err(err(path, "creating the schema"))
}

/// Refuses a damaged database: `PRAGMA quick_check` on a read-only connection
/// (the page structure of every table and index, in time linear in the file's
/// size), before anything opens it for writing. A missing or empty file is new.
fn check_sound(path: &Path) -> Result<(), StoreError> {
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

/// Read access to the recording.
#[derive(Debug)]
pub struct Store {
    path: PathBuf,
    conn: Mutex<Connection>,
}

/// What [`Store::open`] found and started.
#[derive(Debug)]
pub struct Opened {
    /// Read access.
    pub store: Store,
    /// The writer.
    pub recorder: Recorder,
    /// Experiments a previous daemon left queued or running, closed now:
    /// `interrupted` (it ran) or `not_run` (it was queued). Their end events were
    /// never sent: the daemon sends them now.
    pub closed: Vec<Closed>,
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
/// and ends at its last recorded sample (or its start, with none), a queued one
/// `not_run` (no end time: it never began).
fn close_unfinished(conn: &Connection, path: &Path) -> Result<Vec<Closed>, StoreError> {
    let what = "closing the experiments a stopped daemon left open";
    let mut stmt = conn
        .prepare(
            "SELECT id, state = 'running' OR started_ms IS NOT NULL
                 OR EXISTS (SELECT 1 FROM samples s WHERE s.experiment_id = e.id)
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
                         + (SELECT CAST(round(max(t_s) * 1000) AS INTEGER)
                            FROM samples WHERE experiment_id = ?1), started_ms, created_ms)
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

/// A new experiment, as submitted.
#[derive(Debug, Clone)]
pub struct NewExperiment {
    /// Its name, if given.
    pub name: Option<String>,
    /// The schedule.
    pub schedule: serde_json::Value,
    /// Everything needed to reproduce it: config, design, thresholds, version.
    pub provenance: serde_json::Value,
}

impl Store {
    /// Opens (creating) the database in `dir`, marks what a dead daemon left running
    /// as interrupted, and starts the writer thread.
    pub fn open(dir: &Path) -> Result<Opened, StoreError> {
        Store::open_limited(dir, None)
    }

    /// [`Store::open`], the writer's database file limited to `max_bytes`
    /// (`[storage] max_bytes`; SQLite's `max_page_count`, so that the limit fails
    /// writes exactly as a full disk does).
    pub fn open_limited(dir: &Path, max_bytes: Option<u64>) -> Result<Opened, StoreError> {
        std::fs::create_dir_all(dir).map_err(|e| StoreError {
            path: dir.display().to_string(),
            what: format!("creating the storage directory: {e}").into(),
            source: None,
        })?;
        let path = dir.join(DB_FILE);
        // Before the first write (WAL mode, the schema, marking experiments): a
        // damaged file is refused as it is.
        check_sound(&path)?;
        let conn = connect(&path)?;
        migrate(&conn, &path)?;
        let closed = close_unfinished(&conn, &path)?;
        let writer = connect(&path)?;
        if let Some(max) = max_bytes {
            let page: u64 = writer
                .pragma_query_value(None, "page_size", |r| r.get::<_, i64>(0))
                .map_err(err(&path, "reading the page size"))?
                .max(512) as u64;
            writer
                .pragma_update(None, "max_page_count", (max / page).max(1) as i64)
                .map_err(err(&path, "setting [storage] max_bytes"))?;
        }
        let recorder = Recorder::start(writer, path.clone());
        Ok(Opened {
            store: Store {
                path,
                conn: Mutex::new(conn),
            },
            recorder,
            closed,
        })
    }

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

enum Write {
    Create(NewExperiment, mpsc::SyncSender<Result<i64, StoreError>>),
    Started(i64, i64),
    Ended(i64, ExperimentState, i64, Option<String>),
    Score(i64, serde_json::Value),
    Delete(i64),
    Samples(i64, Vec<SampleRow>),
    /// Replies once everything before it has landed (state changes retried
    /// included).
    Flush(mpsc::SyncSender<()>),
    /// Replies, once every sample handed over before it has been tried, with the
    /// experiment's sample rows: (handed over, lost).
    Tally(i64, mpsc::SyncSender<(u64, u64)>),
}

/// How often a failing store is tried again (state changes waiting, or a probe).
pub const RETRY_EVERY: Duration = Duration::from_secs(1);
/// What the probe of a failing store writes (and deletes in the same
/// transaction): room for a few batches of samples, so that "writable again"
/// means samples fit again, not merely one more page.
const PROBE_BYTES: usize = 64 * 1024;

/// How the writer is doing, shared with the API: the counters a full disk shows
/// in (`/api/status`, `/metrics`, `/api/health`).
#[derive(Debug, Default)]
pub struct WriteHealth {
    /// Sample rows that could not be recorded since start-up.
    samples_lost: AtomicU64,
    /// Writes (samples, state changes, new experiments) that failed.
    write_errors: AtomicU64,
    /// State changes (started, ended, score, delete) waiting to be retried.
    pending_changes: AtomicU64,
    /// Why the last write failed, while writes fail; None once the probe
    /// succeeds.
    failing: Mutex<Option<String>>,
}

impl WriteHealth {
    fn fail(&self, path: &Path, e: &rusqlite::Error) {
        self.write_errors.fetch_add(1, Ordering::Relaxed);
        let mut failing = lock(&self.failing);
        if failing.is_none() {
            tracing::error!(
                "{}: cannot write: {e}; samples are counted as lost and state changes kept for retry until writes succeed again",
                path.display()
            );
        }
        *failing = Some(e.to_string());
    }

    fn ok(&self, path: &Path) {
        let mut failing = lock(&self.failing);
        if failing.take().is_some() {
            tracing::warn!(
                "{}: writing again ({} samples lost since start-up)",
                path.display(),
                self.samples_lost.load(Ordering::Relaxed)
            );
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The writer: a thread that owns its connection. Cheap to clone.
#[derive(Debug, Clone)]
pub struct Recorder {
    tx: mpsc::Sender<Write>,
    /// Sample rows handed over and not yet committed (or given up on): what the
    /// channel and the writer's batch hold. At 200 Hz it stays near one batch; a
    /// slow disk, or an accelerated loop, makes it grow.
    backlog: Arc<AtomicU64>,
    /// The largest `backlog` since start-up: what an accelerated run's bound is
    /// checked against (a sampled status could miss a peak).
    backlog_peak: Arc<AtomicU64>,
    health: Arc<WriteHealth>,
    dir: PathBuf,
}

impl std::fmt::Debug for Write {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Write")
    }
}

impl Recorder {
    fn start(conn: Connection, path: PathBuf) -> Recorder {
        let (tx, rx) = mpsc::channel();
        let backlog = Arc::new(AtomicU64::new(0));
        let health = Arc::new(WriteHealth::default());
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let w = Writer {
            conn,
            path,
            backlog: Arc::clone(&backlog),
            health: Arc::clone(&health),
            retry: VecDeque::new(),
            tallies: HashMap::new(),
            last_try: Instant::now(),
        };
        // A thread of its own: SQLite is blocking, and the hub must never wait on it.
        let spawned = thread::Builder::new()
            .name("motorlab-recorder".to_string())
            .spawn(move || w.run(rx));
        if let Err(e) = spawned {
            tracing::error!("cannot start the recorder thread: {e}");
        }
        Recorder {
            tx,
            backlog,
            backlog_peak: Arc::new(AtomicU64::new(0)),
            health,
            dir,
        }
    }

    /// Records a new experiment (queued); its id.
    pub fn create(&self, new: NewExperiment) -> Result<i64, CreateError> {
        let (reply, answer) = mpsc::sync_channel(1);
        self.tx
            .send(Write::Create(new, reply))
            .map_err(|_| CreateError::Stopped)?;
        answer
            .recv()
            .map_err(|_| CreateError::Stopped)?
            .map_err(|e| {
                if e.is_full() {
                    CreateError::Full(self.full_message())
                } else {
                    CreateError::Store(e)
                }
            })
    }

    /// Why nothing can be recorded now, naming the disk: None while writes succeed.
    pub fn failing(&self) -> Option<String> {
        lock(&self.health.failing).clone()
    }

    /// The message a refused experiment gets while the store cannot write.
    pub fn full_message(&self) -> String {
        let why = self
            .failing()
            .unwrap_or_else(|| "database or disk is full".to_string());
        format!(
            "cannot record a new experiment: the storage {} cannot be written ({why}); free space on the disk holding it (or raise [storage] max_bytes), recording resumes by itself",
            self.dir.display()
        )
    }

    /// Sample rows that could not be recorded since start-up.
    pub fn samples_lost(&self) -> u64 {
        self.health.samples_lost.load(Ordering::Relaxed)
    }

    /// Writes that failed since start-up.
    pub fn write_errors(&self) -> u64 {
        self.health.write_errors.load(Ordering::Relaxed)
    }

    /// State changes waiting to be written.
    pub fn pending_changes(&self) -> u64 {
        self.health.pending_changes.load(Ordering::Relaxed)
    }

    /// The experiment's schedule started now.
    pub fn started(&self, id: i64) {
        let _ = self.tx.send(Write::Started(id, now_ms()));
    }

    /// The experiment ended in `state`.
    pub fn ended(&self, id: i64, state: ExperimentState, message: Option<String>) {
        let _ = self.tx.send(Write::Ended(id, state, now_ms(), message));
    }

    /// The experiment's scoring.
    pub fn score(&self, id: i64, score: serde_json::Value) {
        let _ = self.tx.send(Write::Score(id, score));
    }

    /// Forgets a queued experiment that never ran.
    pub fn delete(&self, id: i64) {
        let _ = self.tx.send(Write::Delete(id));
    }

    /// Samples of a running experiment (batched by the writer).
    pub fn samples(&self, id: i64, rows: Vec<SampleRow>) {
        let n = rows.len() as u64;
        // Counted before the send: the writer may commit them before send returns.
        let now = self.backlog.fetch_add(n, Ordering::Relaxed) + n;
        self.backlog_peak.fetch_max(now, Ordering::Relaxed);
        if self.tx.send(Write::Samples(id, rows)).is_err() {
            // The writer is gone: these will never be recorded, and say so.
            self.backlog.fetch_sub(n, Ordering::Relaxed);
            self.health.samples_lost.fetch_add(n, Ordering::Relaxed);
        }
    }

    /// Sample rows handed over and not yet committed.
    pub fn backlog_rows(&self) -> u64 {
        self.backlog.load(Ordering::Relaxed)
    }

    /// The largest backlog since start-up (rows).
    pub fn backlog_peak_rows(&self) -> u64 {
        self.backlog_peak.load(Ordering::Relaxed)
    }

    /// Waits until everything sent so far is committed (bounded by `timeout`).
    pub fn flush(&self, timeout: Duration) -> bool {
        let (reply, done) = mpsc::sync_channel(1);
        self.tx.send(Write::Flush(reply)).is_ok() && done.recv_timeout(timeout).is_ok()
    }

    /// Once every sample handed over so far has been tried: experiment `id`'s rows
    /// (handed over, could not be recorded), forgotten by the writer afterwards.
    /// None if the writer did not answer within `timeout`.
    pub fn tally(&self, id: i64, timeout: Duration) -> Option<(u64, u64)> {
        let (reply, done) = mpsc::sync_channel(1);
        self.tx.send(Write::Tally(id, reply)).ok()?;
        done.recv_timeout(timeout).ok()
    }
}

/// Why [`Recorder::create`] failed.
#[derive(Debug, thiserror::Error)]
pub enum CreateError {
    /// The disk (or `[storage] max_bytes`) is full: the API's 507.
    #[error("{0}")]
    Full(String),
    /// Another storage failure.
    #[error(transparent)]
    Store(StoreError),
    /// The writer thread is gone.
    #[error("the recorder has stopped")]
    Stopped,
}

/// The writer thread's state.
struct Writer {
    conn: Connection,
    path: PathBuf,
    backlog: Arc<AtomicU64>,
    health: Arc<WriteHealth>,
    /// State changes that failed, in order, retried every [`RETRY_EVERY`] until
    /// they land (a `Flush` waits here behind them). An end that failed to write
    /// must not leave an experiment `running`.
    retry: VecDeque<Write>,
    /// Per experiment: sample rows handed over and lost, until it is tallied.
    tallies: HashMap<i64, (u64, u64)>,
    last_try: Instant,
}

impl Writer {
    fn run(mut self, rx: mpsc::Receiver<Write>) {
        let mut pending: Vec<(i64, SampleRow)> = Vec::new();
        let mut oldest: Option<Instant> = None;
        loop {
            let batch_wait = oldest.map_or(Duration::from_secs(3600), |t| {
                BATCH_AGE.saturating_sub(t.elapsed())
            });
            let timeout = if self.is_failing() {
                batch_wait.min(RETRY_EVERY.saturating_sub(self.last_try.elapsed()))
            } else {
                batch_wait
            };
            match rx.recv_timeout(timeout) {
                Ok(Write::Samples(id, rows)) => {
                    oldest.get_or_insert_with(Instant::now);
                    self.tallies.entry(id).or_default().0 += rows.len() as u64;
                    pending.extend(rows.into_iter().map(|r| (id, r)));
                    if pending.len() >= BATCH_ROWS {
                        self.commit_samples(&mut pending);
                        oldest = None;
                    }
                }
                Ok(other) => {
                    // Keep the order: samples before whatever follows them.
                    self.commit_samples(&mut pending);
                    oldest = None;
                    self.handle(other);
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if oldest.is_some_and(|t| t.elapsed() >= BATCH_AGE) {
                        self.commit_samples(&mut pending);
                        oldest = None;
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    self.commit_samples(&mut pending);
                    self.retry_pending();
                    if !self.retry.is_empty() {
                        tracing::error!(
                            "{}: {} state changes could not be written before the recorder stopped; the next start marks unfinished experiments interrupted",
                            self.path.display(),
                            self.retry.len()
                        );
                    }
                    return;
                }
            }
            if self.is_failing() && self.last_try.elapsed() >= RETRY_EVERY {
                self.last_try = Instant::now();
                self.retry_pending();
                if self.retry.is_empty() {
                    self.probe();
                }
            }
        }
    }

    /// Changes wait for retry, or a write failed and no probe has succeeded since.
    fn is_failing(&self) -> bool {
        !self.retry.is_empty() || lock(&self.health.failing).is_some()
    }

    fn handle(&mut self, w: Write) {
        match w {
            Write::Create(new, reply) => {
                let r = self.create(&new);
                let _ = reply.send(r);
            }
            Write::Tally(id, reply) => {
                let _ = reply.send(self.tallies.remove(&id).unwrap_or_default());
            }
            // Behind the changes waiting: a flush means "all landed".
            Write::Flush(reply) if self.retry.is_empty() => {
                let _ = reply.send(());
            }
            change => {
                // Order matters (started before ended): behind any that wait.
                self.retry.push_back(change);
                self.retry_pending();
            }
        }
    }

    fn create(&self, new: &NewExperiment) -> Result<i64, StoreError> {
        // A fresh id, above every id ever given (also one deleted since), and the
        // row, in one transaction.
        let r = (|| -> rusqlite::Result<i64> {
            let tx = self.conn.unchecked_transaction()?;
            let id: i64 = tx.query_row(
                "UPDATE experiment_ids
                 SET last = MAX(last, (SELECT IFNULL(MAX(id), 0) FROM experiments)) + 1
                 RETURNING last",
                [],
                |r| r.get(0),
            )?;
            tx.execute(
                "INSERT INTO experiments (id, name, state, schedule, provenance, created_ms)
                 VALUES (?1, ?2, 'queued', ?3, ?4, ?5)",
                params![
                    id,
                    new.name,
                    new.schedule.to_string(),
                    new.provenance.to_string(),
                    now_ms()
                ],
            )?;
            tx.commit()?;
            Ok(id)
        })();
        // A success does not clear a failure: a row fits where a batch may not;
        // only the probe says the store takes writes again.
        if let Err(e) = &r {
            self.health.fail(&self.path, e);
        }
        r.map_err(err(&self.path, "recording a new experiment"))
    }

    /// Writes the waiting state changes in order, stopping at the first failure.
    fn retry_pending(&mut self) {
        while let Some(w) = self.retry.pop_front() {
            let r = match &w {
                Write::Started(id, at) => self.conn.execute(
                    "UPDATE experiments SET state = 'running', started_ms = ?2 WHERE id = ?1",
                    params![id, at],
                ),
                Write::Ended(id, state, at, message) => self.conn.execute(
                    "UPDATE experiments SET state = ?2, ended_ms = ?3, message = ?4 WHERE id = ?1",
                    params![id, state.as_str(), at, message],
                ),
                Write::Score(id, score) => self.conn.execute(
                    "UPDATE experiments SET score = ?2 WHERE id = ?1",
                    params![id, score.to_string()],
                ),
                Write::Delete(id) => self.conn.execute(
                    "DELETE FROM experiments WHERE id = ?1 AND state = 'queued'",
                    params![id],
                ),
                Write::Flush(reply) => {
                    let _ = reply.send(());
                    Ok(0)
                }
                Write::Create(..) | Write::Samples(..) | Write::Tally(..) => Ok(0),
            };
            if let Err(e) = r {
                self.health.fail(&self.path, &e);
                self.retry.push_front(w);
                break;
            }
        }
        self.health
            .pending_changes
            .store(self.retry.len() as u64, Ordering::Relaxed);
    }

    /// Whether the store takes writes again, with nothing else to write: a
    /// [`PROBE_BYTES`] row inserted and deleted in one committed transaction.
    fn probe(&mut self) {
        let r = (|| -> rusqlite::Result<()> {
            let tx = self
                .conn
                .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
            tx.execute(
                "INSERT INTO storage_probe (x) VALUES (zeroblob(?1))",
                params![PROBE_BYTES as i64],
            )?;
            tx.execute("DELETE FROM storage_probe", [])?;
            tx.commit()
        })();
        match r {
            Ok(()) => self.health.ok(&self.path),
            Err(e) => self.health.fail(&self.path, &e),
        }
    }

    fn commit_samples(&mut self, pending: &mut Vec<(i64, SampleRow)>) {
        if pending.is_empty() {
            return;
        }
        let result = (|| -> rusqlite::Result<()> {
            let tx = self
                .conn
                .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
            {
                let mut stmt = tx.prepare_cached(
                    "INSERT OR REPLACE INTO samples (experiment_id, tick, loop_tick, t_s, u_v, y,
                         y_hat, r, alarm, late, fault_active, sensor_offset, sensor_disconnected,
                         actuator_offset, actuator_disconnected)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)",
                )?;
                // NaN is stored as NULL (SQLite has no NaN) and read back as NaN.
                let finite = |v: f64| v.is_finite().then_some(v);
                for (id, s) in pending.iter() {
                    stmt.execute(params![
                        id,
                        s.tick as i64,
                        s.loop_tick as i64,
                        s.t_s,
                        finite(s.u_v),
                        finite(s.y),
                        finite(s.y_hat),
                        finite(s.r),
                        s.alarm,
                        s.late,
                        s.fault_active,
                        s.sensor_offset,
                        s.sensor_disconnected,
                        s.actuator_offset,
                        s.actuator_disconnected
                    ])?;
                }
            }
            tx.commit()
        })();
        match result {
            // Only the probe clears a failure: a last small batch may fit in a
            // page where the next full one will not.
            Ok(()) => {}
            Err(e) => {
                // Counted, per experiment and in total: an experiment with a hole
                // ends failed saying how many, and the status shows the loss.
                self.health.fail(&self.path, &e);
                self.health
                    .samples_lost
                    .fetch_add(pending.len() as u64, Ordering::Relaxed);
                for (id, _) in pending.iter() {
                    self.tallies.entry(*id).or_default().1 += 1;
                }
            }
        }
        // Committed or counted as lost: either way no longer waiting.
        self.backlog
            .fetch_sub(pending.len() as u64, Ordering::Relaxed);
        pending.clear();
    }
}
