//! The daemon's core: its shared state, the loop thread in service, and what runs
//! beside it. Nothing here knows HTTP: the edge ([`crate::http`]) calls in, never
//! the other way round.
//!
//! - The **hub** ([`hub`]) is a plain thread, not a tokio task, so that no amount
//!   of web traffic delays it: every 2 ms it empties the loop's rings, keeps the last
//!   seconds of samples for new WebSocket clients, batches samples into frames
//!   ([`stream`]: sent through a `broadcast` channel that drops for laggards instead
//!   of waiting), hands an experiment's samples to the recorder, and turns the loop's
//!   events into alarm frames and experiment transitions.
//! - The **manager** ([`manager`]) is a tokio task that runs the queued experiments
//!   one at a time: motor to rest, schedule, scoring, back to monitoring.
//! - A loop that stopped stays stopped (output at 0 V) until it is re-armed on
//!   request ([`rearm`]): a new loop thread and hub replace the old ones, so the
//!   loop's status, command sender and threads are those of the loop in service.

pub mod closing;
pub mod hub;
pub mod manager;
pub mod rearm;
pub mod start;
pub mod state;
pub mod stream;

pub use hub::ACCELERATED_BACKLOG_ROWS;
pub use manager::{REST_TIMEOUT, provenance};
pub use start::{StartError, Started};
pub use state::{Current, Daemon, Live, Mode, Queued, StatusCell};
pub use stream::{BACKFILL_S, FRAME_BUFFER, Frame};
