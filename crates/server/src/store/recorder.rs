//! The recorder: the one writer thread, its batches, and how it survives a full
//! disk.
//!
//! Key decision: the hub never waits on the disk. Samples go to the writer thread
//! through a channel and are committed in batches (at most 100 ms or 2,000 rows
//! apart); a batch that cannot be committed is dropped but counted, while state
//! changes are kept in order and retried until they land.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use rusqlite::{Connection, params};

use crate::model::{ExperimentState, SampleRow};

use super::error::{StoreError, err};
use crate::clock::now_ms;

const BATCH_ROWS: usize = 2_000;
const BATCH_AGE: Duration = Duration::from_millis(100);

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
    pub(super) fn start(conn: Connection, path: PathBuf) -> Recorder {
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
