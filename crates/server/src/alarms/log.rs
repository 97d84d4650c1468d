//! The alarm log: every alarm episode in the daemon's database, written before
//! anyone is told of it, with its acknowledgement; and the shelving in force.
//!
//! Key decisions:
//! - **On disk before the frame and the webhook.** The hub calls [`AlarmLog::raise`]
//!   first; the log's own connection commits with `synchronous = FULL`, as the
//!   webhook outbox does, so an episode a receiver heard of survives a power cut.
//! - **Ids are given in memory** (after the table's largest at open), so a write the
//!   database refuses (a full disk) holds back neither the id, nor the frame, nor the
//!   webhook: the record waits in memory, its latest version, and is written at the
//!   next write or [`AlarmLog::retry`]. An operator's change (an acknowledgement, a
//!   shelving) is different: it is refused whole with the reason, so that what the
//!   API answers is what the disk has.
//! - **The open episodes live in memory too**, with the raise frame and, for a
//!   latched one whose condition ended, the clearing its latch holds back. They are
//!   the truth while open (the peak grows every tick); a read overlays them on the
//!   table. One mutex orders every change, so an acknowledgement and the hub's
//!   clearing of the same episode cannot cross.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

use rusqlite::Connection;

use crate::frames::{Alarm, AlarmState, ClosedBy};

use super::error::{AlarmLogError, err};
use super::record::{AlarmDiagnosis, AlarmRecord, BandLimits, EpisodeState, Shelving};
use super::table::{self, Filter};

/// Longest wait for the database lock (the recorder and the outbox share the file).
const BUSY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

/// An episode not yet ended.
#[derive(Debug, Clone)]
struct Open {
    record: AlarmRecord,
    /// Its raise frame, as sent.
    raise: Alarm,
    /// The clearing (or closing) the latch holds back until an acknowledgement.
    held: Option<Alarm>,
}

#[derive(Debug)]
struct Inner {
    conn: Connection,
    next_id: i64,
    open: Vec<Open>,
    /// Records the database refused, oldest first, each its latest version.
    unwritten: Vec<AlarmRecord>,
    unacknowledged: u64,
    shelving: Option<Shelving>,
}

/// What the end of an episode's condition means for the stream and the webhooks.
#[derive(Debug, Clone, PartialEq)]
pub enum ConditionEnd {
    /// The episode ended: send this clearing (or closing).
    Ended(Alarm),
    /// The latch holds it open: send this `latched` frame to the stream (no
    /// webhook); the clearing goes out at the acknowledgement.
    Latched(Alarm),
}

/// An acknowledgement that was recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct Acked {
    /// The episode as the log has it now.
    pub record: AlarmRecord,
    /// The clearing the latch held back, released by this acknowledgement.
    pub released: Option<Alarm>,
}

/// Why an acknowledgement (or a shelving) was not recorded.
#[derive(Debug, thiserror::Error)]
pub enum AckError {
    /// No episode has this id.
    #[error("no alarm {0}")]
    NotFound(i64),
    /// Someone acknowledged it before: their record.
    #[error("alarm {} was acknowledged already", .0.id)]
    Already(Box<AlarmRecord>),
    /// The database refused the write; nothing changed.
    #[error(transparent)]
    Storage(#[from] AlarmLogError),
}

/// The durable alarm log. `Send + Sync`: share it in an `Arc`. Its methods block
/// (a short SQLite statement, an fsync on writes).
#[derive(Debug)]
pub struct AlarmLog {
    path: PathBuf,
    inner: Mutex<Inner>,
    /// A connection for the API's reads, beside the writer (WAL).
    read: Mutex<Connection>,
    has_unwritten: AtomicBool,
    write_errors: AtomicU64,
    /// Copies of what the status and the metrics read, so that they never wait for
    /// a write's fsync under the lock.
    open_count: AtomicU64,
    unacknowledged_count: AtomicU64,
    shelving: Mutex<Option<Shelving>>,
}

/// What [`AlarmLog::open`] found.
#[derive(Debug)]
pub struct OpenedLog {
    /// The log.
    pub log: AlarmLog,
    /// The episodes a dead daemon left open, closed now as `interrupted`.
    pub interrupted: Vec<AlarmRecord>,
}

fn connect(path: &Path) -> Result<Connection, AlarmLogError> {
    let conn = Connection::open(path).map_err(err(path, "opening the database"))?;
    conn.busy_timeout(BUSY_TIMEOUT)
        .map_err(err(path, "setting busy_timeout"))?;
    conn.query_row("PRAGMA journal_mode=WAL", [], |r| r.get::<_, String>(0))
        .map_err(err(path, "setting journal_mode=WAL"))?;
    // FULL: a raise is on disk before its frame and webhook leave, power cut or not.
    conn.pragma_update(None, "synchronous", "FULL")
        .map_err(err(path, "setting synchronous=FULL"))?;
    Ok(conn)
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic under the lock leaves plain data and a connection whose open
    // transaction rolled back when dropped: safe to go on with.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl AlarmLog {
    /// Opens (creating) the log's tables in the database at `db_path` and closes
    /// the episodes a dead daemon left open as `interrupted`.
    pub fn open(db_path: &Path) -> Result<OpenedLog, AlarmLogError> {
        let conn = connect(db_path)?;
        conn.execute_batch(table::SCHEMA)
            .and_then(|()| table::migrate(&conn))
            .map_err(err(db_path, "creating the alarm tables"))?;
        let interrupted = table::close_interrupted(&conn).map_err(err(
            db_path,
            "closing the alarms a stopped daemon left open",
        ))?;
        let next_id = table::last_id(&conn).map_err(err(db_path, "reading the last id"))? + 1;
        let unacknowledged = table::count_unacknowledged(&conn)
            .map_err(err(db_path, "counting the unacknowledged alarms"))?;
        let shelving = table::shelving(&conn).map_err(err(db_path, "reading the shelving"))?;
        let read = connect(db_path)?;
        Ok(OpenedLog {
            log: AlarmLog {
                path: db_path.to_path_buf(),
                inner: Mutex::new(Inner {
                    conn,
                    next_id,
                    open: Vec::new(),
                    unwritten: Vec::new(),
                    unacknowledged,
                    shelving: shelving.clone(),
                }),
                read: Mutex::new(read),
                has_unwritten: AtomicBool::new(false),
                write_errors: AtomicU64::new(0),
                open_count: AtomicU64::new(0),
                unacknowledged_count: AtomicU64::new(unacknowledged),
                shelving: Mutex::new(shelving.clone()),
            },
            interrupted,
        })
    }

    /// Limits the database file as the recorder's `[storage] max_bytes` does
    /// (SQLite's `max_page_count` holds per connection): past it the log's writes
    /// fail as on a full disk. Called again with a larger size, it lifts the limit.
    pub fn limit_bytes(&self, max_bytes: u64) -> Result<(), AlarmLogError> {
        let inner = lock(&self.inner);
        let page: i64 = inner
            .conn
            .pragma_query_value(None, "page_size", |r| r.get(0))
            .map_err(err(&self.path, "reading the page size"))?;
        let pages = (max_bytes / page.max(512) as u64).max(1);
        inner
            .conn
            .pragma_update(
                None,
                "max_page_count",
                i64::try_from(pages).unwrap_or(i64::MAX),
            )
            .map_err(err(&self.path, "setting [storage] max_bytes"))
    }

    /// Writes `record` (and the records waiting before it); on a refusal it waits
    /// in memory and is written later. Never fails: the episode goes on.
    fn write_or_keep(&self, inner: &mut Inner, record: &AlarmRecord) {
        inner.unwritten.retain(|r| r.id != record.id);
        inner.unwritten.push(record.clone());
        // Refused: it waits (logged once by flush), and the episode goes on.
        let _ = self.flush(inner);
    }

    /// Writes the waiting records in order until one is refused: why, then.
    fn flush(&self, inner: &mut Inner) -> Option<rusqlite::Error> {
        let mut refused = None;
        while let Some(first) = inner.unwritten.first() {
            match table::upsert(&inner.conn, first) {
                Ok(()) => {
                    inner.unwritten.remove(0);
                }
                Err(e) => {
                    if self.write_errors.fetch_add(1, Ordering::Relaxed) == 0 {
                        tracing::error!(
                            "alarm log {}: cannot write alarm {}: {e}; it waits in memory and is written when the storage takes writes again",
                            self.path.display(),
                            first.id
                        );
                    }
                    refused = Some(e);
                    break;
                }
            }
        }
        self.has_unwritten
            .store(!inner.unwritten.is_empty(), Ordering::Release);
        refused
    }

    /// Publishes the counts and the shelving for lock-free readers.
    fn publish(&self, inner: &Inner) {
        self.open_count
            .store(inner.open.len() as u64, Ordering::Release);
        self.unacknowledged_count
            .store(inner.unacknowledged, Ordering::Release);
        *lock(&self.shelving) = inner.shelving.clone();
    }

    /// Writes what waits in memory, if anything does (the hub calls it every pass;
    /// it costs an atomic load when nothing waits).
    pub fn retry(&self) {
        if self.has_unwritten.load(Ordering::Acquire) {
            let mut inner = lock(&self.inner);
            if self.flush(&mut inner).is_none() {
                self.write_errors.store(0, Ordering::Relaxed);
                tracing::info!("alarm log: the alarms that waited for the storage are written");
            }
        }
    }

    /// Records the raise `frame`: gives it its episode id and its shelved flag
    /// (from the shelving in force at its `unix_ms`), and returns the episode.
    pub fn raise(&self, frame: &mut Alarm, band: BandLimits, latched: bool) -> AlarmRecord {
        let mut inner = lock(&self.inner);
        let id = inner.next_id;
        inner.next_id += 1;
        let shelved = inner
            .shelving
            .as_ref()
            .is_some_and(|s| s.in_force(frame.unix_ms));
        frame.alarm_id = Some(id);
        frame.shelved = shelved;
        let record = AlarmRecord {
            id,
            kind: frame.kind,
            detector: frame.detector,
            diagnosis: None,
            state: EpisodeState::Open,
            side: frame.side,
            experiment_id: frame.experiment_id,
            band,
            raised_tick: frame.tick.unwrap_or(0),
            raised_unix_ms: frame.unix_ms,
            residual_at_raise: frame.residual.filter(|r| r.is_finite()),
            peak_abs_r: frame.residual.filter(|r| r.is_finite()).map(f64::abs),
            cleared_tick: None,
            cleared_unix_ms: None,
            closed_by: None,
            ended_unix_ms: None,
            latched,
            shelved,
            acknowledged: false,
            acknowledged_by: None,
            acknowledged_unix_ms: None,
            comment: None,
        };
        self.write_or_keep(&mut inner, &record);
        inner.unacknowledged += 1;
        inner.open.push(Open {
            record: record.clone(),
            raise: frame.clone(),
            held: None,
        });
        self.publish(&inner);
        record
    }

    /// The largest |r| of episode `id` so far is at least `peak` (memory only: it is
    /// written when the condition ends).
    pub fn note_peak(&self, id: i64, peak: f64) {
        let mut inner = lock(&self.inner);
        if let Some(o) = inner.open.iter_mut().find(|o| o.record.id == id) {
            o.record.peak_abs_r = Some(o.record.peak_abs_r.map_or(peak, |p| p.max(peak)));
        }
    }

    /// Episode `id` was diagnosed: the record, open (in memory, then written) or
    /// ended (read back and written), with its diagnosis; `None` when the log has
    /// no such episode. A write the disk refuses waits in memory, as a raise's.
    pub fn diagnose(&self, id: i64, diagnosis: AlarmDiagnosis) -> Option<AlarmRecord> {
        let mut inner = lock(&self.inner);
        let found = inner
            .open
            .iter()
            .map(|o| &o.record)
            .chain(inner.unwritten.iter())
            .find(|r| r.id == id)
            .cloned();
        let mut record = match found {
            Some(r) => r,
            None => table::get(&inner.conn, id).ok().flatten()?,
        };
        record.diagnosis = Some(diagnosis);
        if let Some(o) = inner.open.iter_mut().find(|o| o.record.id == id) {
            o.record.diagnosis = Some(diagnosis);
        }
        self.write_or_keep(&mut inner, &record);
        Some(record)
    }

    /// The condition of the episode whose raise `clearing` ends has ended (its
    /// clearing, or a closing: `clearing.closed_by`), with the largest |r| seen.
    /// A latched, unacknowledged episode stays open unless `hold` is false (a
    /// shutdown ends everything). Fills the frame's episode id and shelved flag.
    pub fn condition_ended(
        &self,
        mut clearing: Alarm,
        peak: Option<f64>,
        hold: bool,
    ) -> ConditionEnd {
        let mut inner = lock(&self.inner);
        let Some(at) = clearing
            .alarm_id
            .and_then(|id| inner.open.iter().position(|o| o.record.id == id))
        else {
            return ConditionEnd::Ended(clearing);
        };
        let open = &mut inner.open[at];
        clearing.shelved = open.record.shelved;
        let r = &mut open.record;
        if let Some(p) = peak.filter(|p| p.is_finite()) {
            r.peak_abs_r = Some(r.peak_abs_r.map_or(p, |q| q.max(p)));
        }
        if r.cleared_unix_ms.is_none() {
            r.cleared_tick = clearing.tick;
            r.cleared_unix_ms = Some(clearing.unix_ms);
            r.closed_by = clearing.closed_by;
        }
        let end = if hold && r.latched && !r.acknowledged {
            let mut latched = clearing.clone();
            latched.state = AlarmState::Latched;
            open.held = Some(clearing);
            ConditionEnd::Latched(latched)
        } else {
            r.state = EpisodeState::Cleared;
            r.ended_unix_ms = Some(clearing.unix_ms);
            ConditionEnd::Ended(clearing)
        };
        let record = r.clone();
        if matches!(end, ConditionEnd::Ended(_)) {
            inner.open.remove(at);
        }
        self.write_or_keep(&mut inner, &record);
        self.publish(&inner);
        end
    }

    /// Shutdown: ends every latched episode still held open, and returns the
    /// closings to send for them (their clearings were never sent).
    pub fn end_held(&self, unix_ms: f64) -> Vec<Alarm> {
        let mut inner = lock(&self.inner);
        let held: Vec<Open> = inner
            .open
            .iter()
            .filter(|o| o.held.is_some())
            .cloned()
            .collect();
        inner.open.retain(|o| o.held.is_none());
        let mut out = Vec::with_capacity(held.len());
        for o in held {
            let mut r = o.record;
            r.state = EpisodeState::Cleared;
            r.ended_unix_ms = Some(unix_ms);
            self.write_or_keep(&mut inner, &r);
            if let Some(raise) = o.raise.raise() {
                out.push(Alarm::closing(raise, ClosedBy::Shutdown, unix_ms));
            }
        }
        self.publish(&inner);
        out
    }

    /// Acknowledges episode `id`: who, why, when. A latched episode whose
    /// condition ended ends now, and its held clearing is returned to be sent.
    pub fn acknowledge(
        &self,
        id: i64,
        by: &str,
        comment: Option<&str>,
        unix_ms: f64,
    ) -> Result<Acked, AckError> {
        let mut inner = lock(&self.inner);
        let mut acked = self.acknowledge_in(&mut inner, &[id], by, comment, unix_ms)?;
        Ok(acked.remove(0))
    }

    /// Acknowledges every unacknowledged episode at once (open or ended), in one
    /// transaction: all or none.
    pub fn acknowledge_all(
        &self,
        by: &str,
        comment: Option<&str>,
        unix_ms: f64,
    ) -> Result<Vec<Acked>, AckError> {
        let mut inner = lock(&self.inner);
        let mut ids =
            table::unacknowledged(&inner.conn).map_err(err(&self.path, "listing alarms"))?;
        for r in inner
            .open
            .iter()
            .map(|o| &o.record)
            .chain(inner.unwritten.iter())
        {
            if !r.acknowledged && !ids.contains(&r.id) {
                ids.push(r.id);
            }
        }
        ids.sort_unstable();
        ids.dedup();
        // Acknowledged meanwhile in memory (a record not yet written) is not again.
        ids.retain(|id| !self.current(&inner, *id).is_some_and(|r| r.acknowledged));
        self.acknowledge_in(&mut inner, &ids, by, comment, unix_ms)
    }

    /// The record of `id` as the log has it: memory first, then the table.
    fn current(&self, inner: &Inner, id: i64) -> Option<AlarmRecord> {
        if let Some(o) = inner.open.iter().find(|o| o.record.id == id) {
            return Some(o.record.clone());
        }
        if let Some(r) = inner.unwritten.iter().find(|r| r.id == id) {
            return Some(r.clone());
        }
        table::get(&inner.conn, id).ok().flatten()
    }

    fn acknowledge_in(
        &self,
        inner: &mut Inner,
        ids: &[i64],
        by: &str,
        comment: Option<&str>,
        unix_ms: f64,
    ) -> Result<Vec<Acked>, AckError> {
        // Everything waiting goes first: the acknowledgement is written behind it.
        if let Some(e) = self.flush(inner) {
            return Err(err(&self.path, "writing the alarms that wait for the storage")(e).into());
        }
        let mut done = Vec::with_capacity(ids.len());
        for &id in ids {
            let mut r = self.current(inner, id).ok_or(AckError::NotFound(id))?;
            if r.acknowledged {
                return Err(AckError::Already(Box::new(r)));
            }
            r.acknowledged = true;
            r.acknowledged_by = Some(by.to_string());
            r.acknowledged_unix_ms = Some(unix_ms);
            r.comment = comment.map(str::to_string);
            let open = inner.open.iter().find(|o| o.record.id == id);
            let released = open.and_then(|o| o.held.clone()).map(|mut c| {
                c.latched = true;
                c.unix_ms = unix_ms;
                c
            });
            if released.is_some() {
                r.state = EpisodeState::Cleared;
                r.ended_unix_ms = Some(unix_ms);
            }
            done.push(Acked {
                record: r,
                released,
            });
        }
        let tx = inner
            .conn
            .transaction()
            .map_err(err(&self.path, "starting an acknowledgement"))?;
        for a in &done {
            table::upsert(&tx, &a.record).map_err(err(&self.path, "writing an acknowledgement"))?;
        }
        tx.commit()
            .map_err(err(&self.path, "committing an acknowledgement"))?;
        // Written: now memory follows.
        for a in &done {
            let id = a.record.id;
            if a.released.is_some() {
                inner.open.retain(|o| o.record.id != id);
            } else if let Some(o) = inner.open.iter_mut().find(|o| o.record.id == id) {
                o.record = a.record.clone();
            }
        }
        inner.unacknowledged = inner.unacknowledged.saturating_sub(done.len() as u64);
        self.publish(inner);
        Ok(done)
    }

    /// Episode `id`, if there is one.
    pub fn get(&self, id: i64) -> Result<Option<AlarmRecord>, AlarmLogError> {
        {
            let inner = lock(&self.inner);
            if let Some(r) = inner
                .open
                .iter()
                .map(|o| &o.record)
                .chain(inner.unwritten.iter())
                .find(|r| r.id == id)
            {
                return Ok(Some(r.clone()));
            }
        }
        table::get(&lock(&self.read), id).map_err(err(&self.path, "reading an alarm"))
    }

    /// The page of episodes `filter` selects, newest first, and how many it
    /// selects. Open episodes show as they are now (their peak so far); an episode
    /// whose first write waits for the storage is not listed until it is written.
    pub fn list(
        &self,
        filter: &Filter,
        limit: u32,
        offset: u32,
    ) -> Result<(Vec<AlarmRecord>, u64), AlarmLogError> {
        let (mut items, total) = table::list(&lock(&self.read), filter, limit, offset)
            .map_err(err(&self.path, "listing alarms"))?;
        let inner = lock(&self.inner);
        for item in &mut items {
            if let Some(now) = inner
                .open
                .iter()
                .map(|o| &o.record)
                .chain(inner.unwritten.iter())
                .find(|r| r.id == item.id)
            {
                *item = now.clone();
            }
        }
        Ok((items, total))
    }

    /// Episodes open now (latched ones waiting for an acknowledgement included),
    /// and episodes no one has acknowledged.
    pub fn counts(&self) -> (u64, u64) {
        (
            self.open_count.load(Ordering::Acquire),
            self.unacknowledged_count.load(Ordering::Acquire),
        )
    }

    /// The raise frames of the latched episodes whose condition ended and that
    /// wait for an acknowledgement (a new client is told of them in `hello`).
    pub fn held_raises(&self) -> Vec<Alarm> {
        lock(&self.inner)
            .open
            .iter()
            .filter(|o| o.held.is_some())
            .map(|o| o.raise.clone())
            .collect()
    }

    /// Whether records wait in memory for the storage, and how many writes it
    /// refused since it last took them all.
    pub fn unwritten(&self) -> (usize, u64) {
        let waiting = lock(&self.inner).unwritten.len();
        (waiting, self.write_errors.load(Ordering::Relaxed))
    }

    /// The shelving in force at `unix_ms`, if any.
    pub fn shelving(&self, unix_ms: f64) -> Option<Shelving> {
        lock(&self.shelving).clone().filter(|s| s.in_force(unix_ms))
    }

    /// Shelves alarms as `s` says, replacing the shelving in force.
    pub fn shelve(&self, s: Shelving) -> Result<(), AlarmLogError> {
        let mut inner = lock(&self.inner);
        let tx = inner
            .conn
            .transaction()
            .map_err(err(&self.path, "starting a shelving"))?;
        table::end_shelvings(&tx, s.since_unix_ms, "replaced")
            .map_err(err(&self.path, "ending the shelving in force"))?;
        table::insert_shelving(&tx, &s).map_err(err(&self.path, "recording a shelving"))?;
        tx.commit()
            .map_err(err(&self.path, "committing a shelving"))?;
        inner.shelving = Some(s);
        self.publish(&inner);
        Ok(())
    }

    /// Ends the shelving in force at `unix_ms` on request; returns it, or `None`
    /// when none was in force.
    pub fn unshelve(&self, unix_ms: f64) -> Result<Option<Shelving>, AlarmLogError> {
        let mut inner = lock(&self.inner);
        let Some(s) = inner.shelving.clone().filter(|s| s.in_force(unix_ms)) else {
            return Ok(None);
        };
        table::end_shelvings(&inner.conn, unix_ms, "unshelved")
            .map_err(err(&self.path, "ending a shelving"))?;
        inner.shelving = None;
        self.publish(&inner);
        Ok(Some(s))
    }

    /// Ends the shelving whose time is up at `unix_ms` (recorded as ended at its
    /// expiry); returns it, or `None` when none was due.
    pub fn expire(&self, unix_ms: f64) -> Result<Option<Shelving>, AlarmLogError> {
        let mut inner = lock(&self.inner);
        let Some(s) = inner.shelving.clone().filter(|s| !s.in_force(unix_ms)) else {
            return Ok(None);
        };
        table::end_shelvings(&inner.conn, s.until_unix_ms, "expired")
            .map_err(err(&self.path, "ending an expired shelving"))?;
        inner.shelving = None;
        self.publish(&inner);
        Ok(Some(s))
    }

    /// The shelving recorded, in force or due to expire.
    pub fn shelving_recorded(&self) -> Option<Shelving> {
        lock(&self.shelving).clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::AlarmName;

    fn raise_frame(tick: u64) -> Alarm {
        Alarm {
            side: Some(motorlab_fdd::Side::Upper),
            residual: Some(0.5),
            ..Alarm::transition(
                AlarmState::Raised,
                AlarmName::Residual,
                tick,
                1.0e12 + tick as f64,
            )
        }
    }

    const BAND: BandLimits = BandLimits {
        lower: -0.1,
        upper: 0.1,
    };

    fn page_count(path: &Path) -> u64 {
        let c = Connection::open(path).unwrap();
        c.pragma_query_value(None, "page_count", |r| r.get::<_, i64>(0))
            .unwrap() as u64
    }

    /// A full disk holds back nothing of an episode: its id, its frame and its
    /// changes go on, wait in memory, and are written once space returns; an
    /// acknowledgement is refused whole instead, with nothing changed.
    #[test]
    fn a_full_disk_keeps_episodes_in_memory_and_refuses_acknowledgements() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.sqlite3");
        let log = AlarmLog::open(&path).unwrap().log;
        let mut first = raise_frame(10);
        let a = log.raise(&mut first, BAND, false);
        assert_eq!((a.id, first.alarm_id), (1, Some(1)));
        // No page more than the file has now: new episodes fill the free space of
        // the pages there are until a write is refused.
        log.limit_bytes(page_count(&path) * 4096).unwrap();
        let mut ids = Vec::new();
        for tick in 0..2_000u64 {
            let mut f = raise_frame(100 + tick);
            ids.push(log.raise(&mut f, BAND, false).id);
            if log.unwritten().0 > 0 {
                break;
            }
        }
        let (waiting, refused) = log.unwritten();
        assert!(waiting > 0 && refused > 0, "the limit never bit");
        // Ids went on regardless, one after the other.
        assert_eq!(ids, (2..2 + ids.len() as i64).collect::<Vec<_>>());
        let last = *ids.last().unwrap();
        // The log still answers for the unwritten episode.
        assert_eq!(log.get(last).unwrap().unwrap().id, last);
        // An operator's acknowledgement is refused whole: nothing changed.
        match log.acknowledge(1, "ana", Some("seen"), 2.0e12) {
            Err(AckError::Storage(_)) => {}
            other => panic!("{other:?}"),
        }
        assert!(!log.get(1).unwrap().unwrap().acknowledged);
        assert_eq!(log.counts().1, 1 + ids.len() as u64);
        // So is a shelving, once its table's pages are full too: the one in force
        // stays the last one written.
        let shelving = |n: usize| Shelving {
            by: "ana".into(),
            reason: format!("maintenance {n}"),
            since_unix_ms: 2.0e12,
            until_unix_ms: 2.0e12 + 60e3,
        };
        let refused = (0..1000)
            .find(|&n| log.shelve(shelving(n)).is_err())
            .expect("a shelving refused");
        let in_force = refused.checked_sub(1).map(shelving);
        assert_eq!(log.shelving(2.0e12 + 1.0), in_force);
        assert_eq!(
            table::shelving(&Connection::open(&path).unwrap()).unwrap(),
            in_force
        );
        let shelving = shelving(refused);

        // Space again: everything waiting is written, then the acknowledgement.
        log.limit_bytes(1 << 30).unwrap();
        log.retry();
        assert_eq!(log.unwritten().0, 0);
        let read = Connection::open(&path).unwrap();
        assert_eq!(table::get(&read, last).unwrap().unwrap().id, last);
        let acked = log.acknowledge(1, "ana", Some("seen"), 2.0e12).unwrap();
        assert_eq!(acked.record.acknowledged_by.as_deref(), Some("ana"));
        assert!(table::get(&read, 1).unwrap().unwrap().acknowledged);
        log.shelve(shelving.clone()).unwrap();
        assert_eq!(log.shelving(2.0e12 + 1.0), Some(shelving.clone()));
        assert_eq!(table::shelving(&read).unwrap(), Some(shelving));
    }

    /// A latched episode's clearing is held until the acknowledgement, and an
    /// episode acknowledged while raised is not held when it clears.
    #[test]
    fn the_latch_holds_the_clearing_until_the_acknowledgement() {
        let dir = tempfile::tempdir().unwrap();
        let log = AlarmLog::open(&dir.path().join("log.sqlite3")).unwrap().log;
        let mut raised = raise_frame(10);
        let a = log.raise(&mut raised, BAND, true);
        let mut clearing = raise_frame(50);
        clearing.state = AlarmState::Cleared;
        clearing.alarm_id = Some(a.id);
        let ConditionEnd::Latched(l) = log.condition_ended(clearing.clone(), Some(0.7), true)
        else {
            panic!("not held")
        };
        assert_eq!(l.state, AlarmState::Latched);
        assert_eq!(log.held_raises(), vec![raised.clone()]);
        let r = log.get(a.id).unwrap().unwrap();
        assert_eq!(
            (r.state, r.cleared_tick, r.peak_abs_r),
            (EpisodeState::Open, Some(50), Some(0.7))
        );
        let acked = log.acknowledge(a.id, "ana", None, 2.0e12).unwrap();
        let released = acked.released.expect("the held clearing");
        assert!(released.latched);
        assert_eq!((released.tick, released.unix_ms), (Some(50), 2.0e12));
        assert_eq!(acked.record.state, EpisodeState::Cleared);
        assert_eq!(acked.record.ended_unix_ms, Some(2.0e12));
        assert_eq!(log.counts(), (0, 0));

        // Acknowledged while raised: its clearing ends it at once.
        let mut second = raise_frame(60);
        let b = log.raise(&mut second, BAND, true);
        log.acknowledge(b.id, "ana", None, 2.0e12).unwrap();
        let mut c = raise_frame(70);
        c.state = AlarmState::Cleared;
        c.alarm_id = Some(b.id);
        assert!(matches!(
            log.condition_ended(c, None, true),
            ConditionEnd::Ended(_)
        ));
        assert_eq!(log.get(b.id).unwrap().unwrap().state, EpisodeState::Cleared);
    }

    /// A daemon that died with episodes open: the next open closes them as
    /// interrupted, and the ids go on after the largest.
    #[test]
    fn episodes_open_at_a_crash_are_interrupted_at_the_next_open() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.sqlite3");
        {
            let log = AlarmLog::open(&path).unwrap().log;
            log.raise(&mut raise_frame(1), BAND, false);
            log.raise(&mut raise_frame(2), BAND, true);
            // Dropped without any end: as a kill -9 leaves it.
        }
        let OpenedLog { log, interrupted } = AlarmLog::open(&path).unwrap();
        assert_eq!(interrupted.len(), 2);
        for r in &interrupted {
            assert_eq!(r.state, EpisodeState::Interrupted);
            assert_eq!(r.closed_by, Some(ClosedBy::Restart));
            assert_eq!(
                r.ended_unix_ms,
                Some(r.raised_unix_ms),
                "no recording: its raise"
            );
        }
        assert_eq!(log.raise(&mut raise_frame(3), BAND, false).id, 3);
        assert_eq!(log.counts(), (1, 3));
        assert!(AlarmLog::open(&path).unwrap().interrupted.len() == 1);
    }
}
