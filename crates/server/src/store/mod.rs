//! The recording: one SQLite database (WAL) under `[storage] dir` that holds every
//! loop tick, monitoring and experiments alike.
//!
//! Ticks are kept in chunks of up to a minute ([`chunk`]): the detector's checkpoint
//! and the loop's inputs, compressed, about a byte a tick where one row a tick took
//! 70. Writes go through one [`Recorder`] thread that owns its connection and
//! rewrites the open chunk at least every [`WRITE_EVERY`], so the hub never waits
//! on the disk and a killed daemon loses at most that interval. Reads go through
//! [`Store`]'s own connection, or one of their own for long downloads; WAL lets
//! them run beside the writer. At open, experiments left running by a daemon that
//! died are marked `interrupted` (ended at their last committed tick, every one of
//! which is kept), those left queued `not_run`.
//!
//! **Nothing is lost silently.** A full disk (or `[storage] max_bytes`) cannot be
//! waited out forever: chunks that cannot be written are kept in memory up to
//! [`UNWRITTEN_MAX_S`] of loop time and tried again; beyond that the oldest are
//! dropped but *counted*, in total ([`Recorder::samples_lost`]) and per experiment
//! ([`Recorder::tally`]: the experiment then ends `failed`, "N of M samples could
//! not be recorded"). State changes (started, ended, score, delete) and provenance
//! events are few and must not be lost: they are kept in order and retried every
//! [`RETRY_EVERY`] until they land. While writes fail the store is *failing*
//! ([`Recorder::failing`]: health degraded, 507 for new experiments); a probe (a
//! 64 KiB row written and deleted) clears it by itself once space returns.
//!
//! At open, `PRAGMA quick_check` runs on a read-only connection before anything
//! writes; a schema-1 recording is migrated into chunks ([`migrate`]).
//!
//! # Layout
//! `error.rs` the error, `schema.rs` the file and its schema, `migrate.rs` schema
//! 1 to 2, `segment.rs` a run of the loop, `chunk.rs` the codec, `read.rs` the
//! reads ([`Store`]), `decimate.rs` min/max series, `recorder.rs` the writer
//! ([`Recorder`]), `retention.rs` what is kept; this file opens them together.

mod chunk;
mod decimate;
mod error;
mod migrate;
mod read;
mod recorder;
mod retention;
mod schema;
mod segment;

use std::path::Path;
use std::sync::Mutex;

pub use chunk::{BLOCK_S, CHUNK_S, tick_unix_ms};
pub use decimate::{Buckets, Decimated, SpanColumns, decimate};
pub use error::StoreError;
use error::err;
pub use read::{Event, StorageStats, Store, each_sample, each_tick};
pub use recorder::{
    CreateError, NewExperiment, RETRY_EVERY, Recorder, UNWRITTEN_MAX_S, WRITE_EVERY, WriteHealth,
};
pub use retention::Retention;
pub use schema::{Closed, DB_FILE, NOT_RUN_MESSAGE};
use schema::{check_sound, close_unfinished, connect, migrate};
pub use segment::NewSegment;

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
        Store::open_with(dir, max_bytes, Retention::default())
    }

    /// [`Store::open_limited`], keeping what `retention` says.
    pub fn open_with(
        dir: &Path,
        max_bytes: Option<u64>,
        retention: Retention,
    ) -> Result<Opened, StoreError> {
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
        let recorder = Recorder::start(writer, path.clone(), retention);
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
