//! The alarm history: every alarm episode in the daemon's database with its
//! life-cycle (raised, cleared or closed, latched, acknowledged with who and why),
//! and the shelving of alarms (still detected, logged and streamed; no webhooks).
//!
//! The hub writes an episode when it is raised, before its frame and webhook
//! leave, and again when its condition ends; the API reads and acknowledges them.
//! What the annunciation means (Phoebus's alarm server is the model): a latched
//! episode stays open after its condition ended until someone acknowledges it; a
//! shelved one is still logged and streamed, but receivers are not paged.
//!
//! # Layout
//! `record.rs` the types every reader sees, `table.rs` the SQL, `log.rs` the log
//! ([`AlarmLog`]) and its memory of the open episodes, `error.rs` the error.

pub mod error;
pub mod log;
pub mod record;
pub mod table;

pub use error::AlarmLogError;
pub use log::{AckError, Acked, AlarmLog, ConditionEnd, OpenedLog};
pub use record::{
    AlarmDiagnosis, AlarmName, AlarmRecord, BandLimits, ClosedBy, DetectorName, EpisodeState,
    Shelving,
};
pub use table::Filter;
