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
//!
//! # Layout
//! `error.rs` the error, `schema.rs` the file and its schema, `read.rs` the reads
//! ([`Store`]), `recorder.rs` the writer ([`Recorder`]); this file opens them
//! together.

mod error;
mod read;
mod recorder;
mod schema;

use std::path::Path;
use std::sync::Mutex;

pub use error::StoreError;
use error::err;
pub use read::{Store, each_sample};
pub use recorder::{CreateError, NewExperiment, RETRY_EVERY, Recorder, WriteHealth};
pub use schema::{Closed, DB_FILE, NOT_RUN_MESSAGE};
use schema::{check_sound, close_unfinished, connect, migrate};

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
}
