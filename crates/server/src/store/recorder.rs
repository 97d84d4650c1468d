//! The recorder: the one writer thread, its chunks, and how it survives a full
//! disk.
//!
//! Key decision: the hub never waits on the disk. Every loop tick goes to the
//! writer thread through a channel and into the open chunk ([`super::chunk`]),
//! which is written (rewritten while it fills) at least every [`WRITE_EVERY`], so a
//! killed daemon loses at most that much. A chunk that cannot be written is kept
//! in memory and tried again, up to [`UNWRITTEN_MAX_S`] of loop time; beyond that
//! the oldest is dropped and counted. State changes and provenance events are kept
//! in order and retried until they land. Retention runs here too, a few chunks at
//! a time between writes ([`super::retention`]).

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use motorlab_rt::Sample;
use rusqlite::{Connection, params};

use crate::model::ExperimentState;

use super::chunk::{Encoded, Open, SegmentInfo};
use super::error::{StoreError, err};
use super::retention::{self, Retention};
use super::segment::{NewSegment, design_json};
use crate::clock::now_ms;

/// The open chunk is written at least this often: what a killed daemon can lose.
pub const WRITE_EVERY: Duration = Duration::from_millis(500);
/// Loop time of chunks kept in memory while they cannot be written (a full disk):
/// beyond it the oldest is dropped, counted as lost.
pub const UNWRITTEN_MAX_S: f64 = 600.0;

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
    /// A provenance event: (loop tick, unix ms, kind, data).
    Event(u64, f64, &'static str, serde_json::Value),
    /// A new run of the loop: the ticks that follow belong to it.
    Segment(Box<NewSegment>, f64),
    Ticks(Vec<Sample>),
    /// Replies once everything before it has landed (state changes retried
    /// included).
    Flush(mpsc::SyncSender<()>),
    /// Runs a retention pass now; replies with how many chunks it deleted.
    Retain(mpsc::SyncSender<usize>),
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
    /// Ticks handed over that the writer has not taken into a chunk yet: what the
    /// channel holds. An accelerated loop waits on this, not on the backlog, which
    /// also counts chunks kept for a retry while the disk is full.
    queued: Arc<AtomicU64>,
    health: Arc<WriteHealth>,
    dir: PathBuf,
}

impl std::fmt::Debug for Write {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Write")
    }
}

impl Recorder {
    pub(super) fn start(conn: Connection, path: PathBuf, retention: Retention) -> Recorder {
        let (tx, rx) = mpsc::channel();
        let backlog = Arc::new(AtomicU64::new(0));
        let health = Arc::new(WriteHealth::default());
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let queued = Arc::new(AtomicU64::new(0));
        let w = Writer {
            conn,
            path,
            backlog: Arc::clone(&backlog),
            queued: Arc::clone(&queued),
            health: Arc::clone(&health),
            retry: VecDeque::new(),
            tallies: HashMap::new(),
            last_try: Instant::now(),
            segment: None,
            open: None,
            unwritten: VecDeque::new(),
            last_write: Instant::now(),
            retention,
            next_retention: Instant::now(),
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
            queued,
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

    /// Deletes an experiment and every tick recorded in it (a queued one, or one
    /// that has ended: the caller checks which).
    pub fn delete(&self, id: i64) {
        let _ = self.tx.send(Write::Delete(id));
    }

    /// Begins a segment (a loop started): the ticks handed over next belong to it.
    /// `period_s` is the loop's.
    pub fn begin_segment(&self, segment: NewSegment, period_s: f64) {
        let _ = self.tx.send(Write::Segment(Box::new(segment), period_s));
    }

    /// Records a provenance event (a band or voltage change) sent to the loop at
    /// `loop_tick`.
    pub fn event(&self, loop_tick: u64, kind: &'static str, data: serde_json::Value) {
        let _ = self.tx.send(Write::Event(
            loop_tick,
            crate::clock::now_ms_f64(),
            kind,
            data,
        ));
    }

    /// Loop ticks, in order, to record.
    pub fn ticks(&self, rows: Vec<Sample>) {
        let n = rows.len() as u64;
        // Counted before the send: the writer may commit them before send returns.
        let now = self.backlog.fetch_add(n, Ordering::Relaxed) + n;
        self.backlog_peak.fetch_max(now, Ordering::Relaxed);
        self.queued.fetch_add(n, Ordering::Relaxed);
        if self.tx.send(Write::Ticks(rows)).is_err() {
            // The writer is gone: these will never be recorded, and say so.
            self.backlog.fetch_sub(n, Ordering::Relaxed);
            self.queued.fetch_sub(n, Ordering::Relaxed);
            self.health.samples_lost.fetch_add(n, Ordering::Relaxed);
        }
    }

    /// Sample rows handed over and not yet committed.
    pub fn backlog_rows(&self) -> u64 {
        self.backlog.load(Ordering::Relaxed)
    }

    /// Ticks handed over and not yet taken into a chunk.
    pub fn queued_rows(&self) -> u64 {
        self.queued.load(Ordering::Relaxed)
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

    /// Runs a retention pass now (they run by themselves every minute, or every
    /// 200 ms while old chunks remain): how many chunks it deleted. None if the
    /// writer did not answer within `timeout`.
    pub fn retain(&self, timeout: Duration) -> Option<usize> {
        let (reply, done) = mpsc::sync_channel(1);
        self.tx.send(Write::Retain(reply)).ok()?;
        done.recv_timeout(timeout).ok()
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
    queued: Arc<AtomicU64>,
    health: Arc<WriteHealth>,
    /// State changes and events that failed, in order, retried every
    /// [`RETRY_EVERY`] until they land (a `Flush` waits here behind them). An end
    /// that failed to write must not leave an experiment `running`.
    retry: VecDeque<Write>,
    /// Per experiment: ticks handed over and lost, until it is tallied.
    tallies: HashMap<i64, (u64, u64)>,
    last_try: Instant,
    /// The segment the ticks handed over belong to.
    segment: Option<SegmentInfo>,
    /// The chunk being filled.
    open: Option<Pending>,
    /// Chunks closed but not yet written, oldest first.
    unwritten: VecDeque<Pending>,
    last_write: Instant,
    retention: Retention,
    next_retention: Instant,
}

/// A chunk and how much of it is in the database.
struct Pending {
    chunk: Open,
    /// Its ticks in the database (the row last written).
    written: u64,
}

impl Pending {
    fn new(chunk: Open) -> Self {
        Self { chunk, written: 0 }
    }

    fn unwritten(&self) -> u64 {
        self.chunk.len() as u64 - self.written
    }
}

/// Writes (or rewrites, as it grows) a chunk's row.
pub(super) fn insert_chunk(conn: &Connection, e: &Encoded) -> rusqlite::Result<()> {
    let mut stmt = conn.prepare_cached(
        "INSERT INTO chunks (segment, first_tick, ticks, experiment_id, first_unix_ms,
             last_unix_ms, alarm, data, summary)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)
         ON CONFLICT (segment, first_tick) DO UPDATE SET ticks = excluded.ticks,
             last_unix_ms = excluded.last_unix_ms, alarm = excluded.alarm,
             data = excluded.data, summary = excluded.summary",
    )?;
    stmt.execute(params![
        e.head.segment,
        e.head.first_tick as i64,
        e.head.ticks as i64,
        e.head.experiment_id,
        e.first_unix_ms,
        e.last_unix_ms,
        e.alarm,
        e.data,
        e.summary
    ])?;
    Ok(())
}

impl Writer {
    fn run(mut self, rx: mpsc::Receiver<Write>) {
        loop {
            let write_wait = match &self.open {
                Some(p) if p.unwritten() > 0 => {
                    WRITE_EVERY.saturating_sub(self.last_write.elapsed())
                }
                _ => Duration::from_secs(3600),
            };
            let mut timeout = write_wait.min(
                self.next_retention
                    .saturating_duration_since(Instant::now()),
            );
            if self.is_failing() {
                timeout = timeout.min(RETRY_EVERY.saturating_sub(self.last_try.elapsed()));
            }
            match rx.recv_timeout(timeout) {
                Ok(Write::Ticks(rows)) => self.take(rows),
                Ok(other) => {
                    // Keep the order: ticks before whatever follows them.
                    self.write_chunks(true);
                    self.handle(other);
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    self.close_open();
                    self.write_chunks(true);
                    self.retry_pending();
                    if !self.retry.is_empty() || !self.unwritten.is_empty() {
                        tracing::error!(
                            "{}: {} state changes and {} chunks could not be written before the recorder stopped; the next start marks unfinished experiments interrupted",
                            self.path.display(),
                            self.retry.len(),
                            self.unwritten.len()
                        );
                    }
                    return;
                }
            }
            // Closed chunks go at once; the open one every WRITE_EVERY. While the
            // store fails, chunks wait for the retry interval like state changes.
            let due = self.last_write.elapsed() >= WRITE_EVERY;
            if (!self.unwritten.is_empty() || due)
                && (!self.is_failing() || self.last_try.elapsed() >= RETRY_EVERY)
            {
                self.write_chunks(due);
            }
            if self.is_failing() && self.last_try.elapsed() >= RETRY_EVERY {
                self.last_try = Instant::now();
                self.retry_pending();
                self.write_chunks(true);
                if self.retry.is_empty() && self.unwritten.is_empty() {
                    self.probe();
                }
            }
            if Instant::now() >= self.next_retention {
                self.next_retention = Instant::now() + self.retain();
            }
        }
    }

    /// Ticks into the open chunk; a tick that does not continue it closes it.
    fn take(&mut self, rows: Vec<Sample>) {
        self.queued.fetch_sub(rows.len() as u64, Ordering::Relaxed);
        let Some(seg) = self.segment.as_ref() else {
            // No segment: the daemon hands over ticks only after beginning one.
            let n = rows.len() as u64;
            self.backlog.fetch_sub(n, Ordering::Relaxed);
            self.health.samples_lost.fetch_add(n, Ordering::Relaxed);
            return;
        };
        for s in &rows {
            if let Some(id) = s.experiment {
                self.tallies.entry(id as i64).or_default().0 += 1;
            }
            let taken = self.open.as_mut().is_some_and(|p| p.chunk.push(s));
            if !taken {
                if let Some(done) = self.open.take() {
                    self.unwritten.push_back(done);
                }
                self.open = Some(Pending::new(Open::start(seg, s)));
            }
        }
        self.bound_unwritten();
    }

    fn close_open(&mut self) {
        if let Some(p) = self.open.take() {
            self.unwritten.push_back(p);
        }
    }

    /// Drops the oldest unwritten chunks beyond [`UNWRITTEN_MAX_S`], counted.
    fn bound_unwritten(&mut self) {
        let period_s = self.segment.as_ref().map_or(0.005, |s| s.period_s);
        let most = (UNWRITTEN_MAX_S / period_s) as u64;
        let mut held: u64 = self.unwritten.iter().map(Pending::unwritten).sum();
        while held > most {
            let Some(p) = self.unwritten.pop_front() else {
                break;
            };
            held -= p.unwritten();
            self.lose(&p);
        }
    }

    /// Counts a chunk's unwritten ticks as lost, in total and for its experiment.
    fn lose(&mut self, p: &Pending) {
        let n = p.unwritten();
        self.backlog.fetch_sub(n, Ordering::Relaxed);
        self.health.samples_lost.fetch_add(n, Ordering::Relaxed);
        if let Some(id) = p.chunk.head().experiment_id {
            self.tallies.entry(id).or_default().1 += n;
        }
    }

    /// Writes the closed chunks, and the open one if `with_open`, in one
    /// transaction. On failure they wait for the next try.
    fn write_chunks(&mut self, with_open: bool) {
        let open = self
            .open
            .as_ref()
            .filter(|p| with_open && p.unwritten() > 0);
        if self.unwritten.is_empty() && open.is_none() {
            return;
        }
        let encoded: Vec<Encoded> = self
            .unwritten
            .iter()
            .chain(open)
            .map(|p| p.chunk.encode())
            .collect();
        let result = (|| -> rusqlite::Result<()> {
            let tx = self
                .conn
                .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
            for e in &encoded {
                insert_chunk(&tx, e)?;
            }
            tx.commit()
        })();
        self.last_write = Instant::now();
        match result {
            Ok(()) => {
                let mut landed: u64 = 0;
                for p in self.unwritten.drain(..) {
                    landed += p.unwritten();
                }
                if let Some(p) = self.open.as_mut().filter(|_| with_open) {
                    landed += p.unwritten();
                    p.written = p.chunk.len() as u64;
                }
                self.backlog.fetch_sub(landed, Ordering::Relaxed);
            }
            Err(e) => {
                // Kept, and tried again with the state changes; only the probe
                // says the store takes writes again.
                self.health.fail(&self.path, &e);
                self.last_try = Instant::now();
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
                // What of the experiment is still unwritten is lost now: its end
                // says how many of its ticks could not be recorded, and stays true.
                self.close_open_of(id);
                let lost: VecDeque<Pending> = {
                    let (theirs, others) = self
                        .unwritten
                        .drain(..)
                        .partition(|p| p.chunk.head().experiment_id == Some(id));
                    self.unwritten = others;
                    theirs
                };
                for p in &lost {
                    self.lose(p);
                }
                let _ = reply.send(self.tallies.remove(&id).unwrap_or_default());
            }
            Write::Retain(reply) => {
                let n = retention::pass(&self.conn, &self.retention, crate::clock::now_ms_f64())
                    .unwrap_or_else(|e| {
                        tracing::warn!("{}: the retention pass failed: {e}", self.path.display());
                        0
                    });
                let _ = reply.send(n);
            }
            Write::Segment(new, period_s) => {
                self.close_open();
                self.write_chunks(true);
                self.begin_segment(&new, period_s);
            }
            // Behind the changes waiting: a flush means "all landed".
            Write::Flush(reply) if self.retry.is_empty() && self.unwritten.is_empty() => {
                let _ = reply.send(());
            }
            change => {
                // Order matters (started before ended): behind any that wait.
                self.retry.push_back(change);
                self.retry_pending();
            }
        }
    }

    /// One retention pass; how long until the next.
    fn retain(&mut self) -> Duration {
        if self.is_failing() {
            return retention::IDLE_EVERY;
        }
        match retention::pass(&self.conn, &self.retention, crate::clock::now_ms_f64()) {
            Ok(n) if n as i64 >= retention::PASS_CHUNKS => retention::BUSY_EVERY,
            Ok(_) => retention::IDLE_EVERY,
            Err(e) => {
                tracing::warn!("{}: the retention pass failed: {e}", self.path.display());
                retention::IDLE_EVERY
            }
        }
    }

    /// The open chunk, closed if it is experiment `id`'s (it ended).
    fn close_open_of(&mut self, id: i64) {
        if self
            .open
            .as_ref()
            .is_some_and(|p| p.chunk.head().experiment_id == Some(id))
        {
            self.close_open();
            self.write_chunks(false);
        }
    }

    fn begin_segment(&mut self, new: &NewSegment, period_s: f64) {
        let r = self.conn.execute(
            "INSERT INTO segments (origin_unix_ms, period_s, first_tick, design, provenance)
             VALUES (?1, ?2, ?3, ?4, ?5)",
            params![
                new.origin_unix_ms,
                period_s,
                new.first_tick as i64,
                design_json(&new.design).to_string(),
                new.provenance.to_string()
            ],
        );
        match r {
            Ok(_) => {
                self.segment = Some(SegmentInfo {
                    id: self.conn.last_insert_rowid(),
                    started_unix_ms: new.origin_unix_ms,
                    period_s,
                    design: Some(new.design.clone()),
                });
            }
            Err(e) => {
                // Without its segment no tick of this loop can be read back: they
                // are counted as lost (take) until a segment can be written.
                self.health.fail(&self.path, &e);
                tracing::error!(
                    "{}: the loop's segment could not be recorded ({e}); its ticks are not recorded",
                    self.path.display()
                );
                self.segment = None;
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
                Write::Delete(id) => (|| {
                    let tx = self.conn.unchecked_transaction()?;
                    tx.execute("DELETE FROM chunks WHERE experiment_id = ?1", params![id])?;
                    let n = tx.execute("DELETE FROM experiments WHERE id = ?1", params![id])?;
                    tx.commit()?;
                    Ok(n)
                })(),
                Write::Event(loop_tick, unix_ms, kind, data) => match &self.segment {
                    Some(seg) => self.conn.execute(
                        "INSERT INTO events (segment, loop_tick, unix_ms, kind, data)
                         VALUES (?1, ?2, ?3, ?4, ?5)",
                        params![seg.id, *loop_tick as i64, unix_ms, kind, data.to_string()],
                    ),
                    None => Ok(0),
                },
                Write::Flush(reply) => {
                    let _ = reply.send(());
                    Ok(0)
                }
                Write::Create(..)
                | Write::Ticks(..)
                | Write::Tally(..)
                | Write::Segment(..)
                | Write::Retain(..) => Ok(0),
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
}
