//! # motorlab-run: from a configuration to a running loop
//!
//! From a configuration to a running loop: the engine and detector built from a
//! `Setup`, the loop's settings, and the JSON reports the CLI and the daemon share.
//!
//! Key decision: everything the offline command line (`motorlab simulate`, `model`,
//! `loop-bench`) and the daemon both derive from a [`motorlab_config::Setup`] lives
//! here, below the daemon, so the command line does not depend on the web server
//! and the two cannot drift:
//!
//! - [`engine()`]: the one construction of an engine and its detector on a card;
//! - [`loop_config()`]: the real-time loop's settings;
//! - [`report`]: the design, alarm and scoring JSON.
//!
//! An experiment's start itself is `motorlab_rt::prepare`, one level lower still,
//! since the offline driver of `motorlab-rt` runs it too.

#![forbid(unsafe_code)]

pub mod engine;
pub mod loop_config;
pub mod report;

pub use engine::engine;
pub use loop_config::loop_config;
