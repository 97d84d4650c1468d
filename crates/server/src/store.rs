//! The recording: one SQLite database (WAL) under `[storage] dir`.
//!
//! Writes go through one [`Recorder`] thread that owns its connection and batches
//! samples into transactions (at most 100 ms or 2,000 rows apart), so the hub never
//! waits on the disk and a killed daemon loses at most the last batch. Reads go
//! through [`Store`]'s own connection; WAL lets them run beside the writer. At open,
//! experiments left queued or running by a daemon that died are marked
//! `interrupted`, keeping every sample that was committed.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use rusqlite::{Connection, OptionalExtension, params};

use crate::model::{ExperimentRow, ExperimentState, SampleRow};

/// The database file's name inside `[storage] dir`.
pub const DB_FILE: &str = "motorlab.sqlite3";

const SCHEMA_VERSION: i64 = 1;
const BATCH_ROWS: usize = 2_000;
const BATCH_AGE: Duration = Duration::from_millis(100);

/// A storage failure, naming the file and what was being done.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {what}: {source}")]
pub struct StoreError {
    path: String,
    what: &'static str,
    #[source]
    source: rusqlite::Error,
}

fn err<'a>(path: &'a Path, what: &'static str) -> impl FnOnce(rusqlite::Error) -> StoreError + 'a {
    move |source| StoreError {
        path: path.display().to_string(),
        what,
        source,
    }
}

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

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
            what: "the database was written by a newer motorlab",
            source: rusqlite::Error::InvalidQuery,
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
         PRAGMA user_version = 1;",
    )
    .map_err(err(path, "creating the schema"))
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
    /// Experiments a previous daemon left queued or running, now `interrupted`.
    pub interrupted: Vec<i64>,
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
        std::fs::create_dir_all(dir).map_err(|e| StoreError {
            path: dir.display().to_string(),
            what: "creating the storage directory",
            source: rusqlite::Error::ToSqlConversionFailure(Box::new(e)),
        })?;
        let path = dir.join(DB_FILE);
        let conn = connect(&path)?;
        migrate(&conn, &path)?;
        let interrupted = {
            let mut stmt = conn
                .prepare(
                    "SELECT id FROM experiments WHERE state IN ('queued', 'running') ORDER BY id",
                )
                .map_err(err(&path, "finding unfinished experiments"))?;
            let ids = stmt
                .query_map([], |r| r.get::<_, i64>(0))
                .map_err(err(&path, "finding unfinished experiments"))?
                .collect::<Result<Vec<_>, _>>()
                .map_err(err(&path, "finding unfinished experiments"))?;
            drop(stmt);
            conn.execute(
                "UPDATE experiments SET state = 'interrupted', ended_ms = ?1,
                     message = 'the daemon stopped before the experiment ended; samples recorded until then are kept'
                 WHERE state IN ('queued', 'running')",
                params![now_ms()],
            )
            .map_err(err(&path, "marking unfinished experiments interrupted"))?;
            ids
        };
        let writer = connect(&path)?;
        let recorder = Recorder::start(writer, path.clone());
        Ok(Opened {
            store: Store {
                path,
                conn: Mutex::new(conn),
            },
            recorder,
            interrupted,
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
    Flush(mpsc::SyncSender<()>),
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
        let done = Arc::clone(&backlog);
        // A thread of its own: SQLite is blocking, and the hub must never wait on it.
        let spawned = thread::Builder::new()
            .name("motorlab-recorder".to_string())
            .spawn(move || writer(conn, path, rx, &done));
        if let Err(e) = spawned {
            tracing::error!("cannot start the recorder thread: {e}");
        }
        Recorder {
            tx,
            backlog,
            backlog_peak: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Records a new experiment (queued); its id.
    pub fn create(&self, new: NewExperiment) -> Result<i64, String> {
        let (reply, answer) = mpsc::sync_channel(1);
        self.tx
            .send(Write::Create(new, reply))
            .map_err(|_| "the recorder has stopped".to_string())?;
        answer
            .recv()
            .map_err(|_| "the recorder has stopped".to_string())?
            .map_err(|e| e.to_string())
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
            self.backlog.fetch_sub(n, Ordering::Relaxed);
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
}

fn writer(mut conn: Connection, path: PathBuf, rx: mpsc::Receiver<Write>, backlog: &AtomicU64) {
    let mut pending: Vec<(i64, SampleRow)> = Vec::new();
    let mut oldest: Option<Instant> = None;
    loop {
        let timeout = oldest.map_or(Duration::from_secs(3600), |t| {
            BATCH_AGE.saturating_sub(t.elapsed())
        });
        match rx.recv_timeout(timeout) {
            Ok(Write::Samples(id, rows)) => {
                oldest.get_or_insert_with(Instant::now);
                pending.extend(rows.into_iter().map(|r| (id, r)));
                if pending.len() >= BATCH_ROWS {
                    commit_samples(&mut conn, &path, &mut pending, backlog);
                    oldest = None;
                }
            }
            Ok(other) => {
                // Keep the order: samples before whatever follows them.
                commit_samples(&mut conn, &path, &mut pending, backlog);
                oldest = None;
                apply(&conn, &path, other);
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {
                commit_samples(&mut conn, &path, &mut pending, backlog);
                oldest = None;
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                commit_samples(&mut conn, &path, &mut pending, backlog);
                return;
            }
        }
    }
}

fn apply(conn: &Connection, path: &Path, w: Write) {
    let result = match w {
        Write::Create(new, reply) => {
            let r = conn
                .execute(
                    "INSERT INTO experiments (name, state, schedule, provenance, created_ms)
                     VALUES (?1, 'queued', ?2, ?3, ?4)",
                    params![
                        new.name,
                        new.schedule.to_string(),
                        new.provenance.to_string(),
                        now_ms()
                    ],
                )
                .map(|_| conn.last_insert_rowid())
                .map_err(err(path, "recording a new experiment"));
            let _ = reply.send(r);
            Ok(0)
        }
        Write::Started(id, at) => conn.execute(
            "UPDATE experiments SET state = 'running', started_ms = ?2 WHERE id = ?1",
            params![id, at],
        ),
        Write::Ended(id, state, at, message) => conn.execute(
            "UPDATE experiments SET state = ?2, ended_ms = ?3, message = ?4 WHERE id = ?1",
            params![id, state.as_str(), at, message],
        ),
        Write::Score(id, score) => conn.execute(
            "UPDATE experiments SET score = ?2 WHERE id = ?1",
            params![id, score.to_string()],
        ),
        Write::Delete(id) => conn.execute(
            "DELETE FROM experiments WHERE id = ?1 AND state = 'queued'",
            params![id],
        ),
        Write::Flush(reply) => {
            let _ = reply.send(());
            Ok(0)
        }
        Write::Samples(..) => Ok(0),
    };
    if let Err(e) = result {
        tracing::error!("{}: recording failed: {e}", path.display());
    }
}

fn commit_samples(
    conn: &mut Connection,
    path: &Path,
    pending: &mut Vec<(i64, SampleRow)>,
    backlog: &AtomicU64,
) {
    if pending.is_empty() {
        return;
    }
    let result = (|| -> rusqlite::Result<()> {
        let tx = conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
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
    if let Err(e) = result {
        tracing::error!(
            "{}: {} samples could not be recorded: {e}",
            path.display(),
            pending.len()
        );
    }
    // Committed or given up on (and said so): either way no longer waiting.
    backlog.fetch_sub(pending.len() as u64, Ordering::Relaxed);
    pending.clear();
}
