//! # motorlab-rt: the loop
//!
//! [`Engine::run_one_iteration`] is one tick on a card: read the tachogenerator,
//! run the detector step of `motorlab-fdd`, write the voltage. Every driver calls
//! exactly this — the offline driver ([`run_unpaced`], used by `motorlab simulate`)
//! and the real-time loop ([`RtLoop`]) that paces it on the monotonic clock — so an
//! offline run and an online run of the same schedule on the same card are the same
//! computation, and give the same residuals bit for bit. Both start an experiment
//! from what [`prepare`] compiled ([`start`]): the same schedules are accepted and
//! refused, offline and online.
//!
//! [`RtLoop`] owns the card and the detector on a dedicated thread: absolute
//! deadlines (`clock_nanosleep(TIMER_ABSTIME)`), `SCHED_FIFO`, `mlockall` and CPU
//! pinning when permitted (reported, not required), missed periods skipped and
//! counted, a deadman, an over-speed trip, lock-free rings in and out, statistics in
//! atomics. Nothing in its tick allocates, locks, logs or awaits.
//!
//! Every way a run ends leaves the motor output at 0 V.

#![deny(unsafe_code)]

pub mod clock;
mod engine;
mod os;
pub mod realtime;
pub mod start;
pub mod stats;

pub use clock::{Clock, ManualClock, ManualClockHandle, MonotonicClock};
pub use engine::{Engine, RunError, TickError, run_prepared, run_unpaced};
pub use motorlab_daq::Channels;
pub use realtime::{
    Command, CommandSender, Control, Event, EventKind, ExperimentStart, LoopConfig, LoopExit, Pace,
    RealtimeOptions, RealtimeReport, Rejection, RtLoop, Running, Sample, SendError, Setting,
    SetupError, StopReason,
};
pub use start::{PrepareError, Prepared, card_limits, prepare};
pub use stats::{Histogram, HistogramSummary, LoopStatus, StatusSnapshot};
