//! # motorlab-fdd: the science of motorlab
//!
//! Model-based fault detection for a permanent-magnet DC motor after Alkaya & Eker,
//! "Luenberger observer-based sensor fault detection: online application to DC motor"
//! (see `shared/docs/PAPER.md` for the model, its errata and the exact tick).
//!
//! - [`motor`]: parameters and the continuous state space `A, B, C`;
//! - [`discretize`]: the exact zero-order-hold model `Ad, Bd` at the loop period;
//! - [`observer`]: observability, pole placement (s- or z-plane), the gain `L`, the
//!   sensor-bias gain `g`, and the observer step;
//! - [`residual`]: the threshold band and the alarm state machines;
//! - [`cusum`], [`glr`]: sequential detectors beside the band (a two-sided CUSUM,
//!   a ramp GLR), run together by [`sequential`] on the same residual; [`arl`]: a
//!   CUSUM's threshold for a target time between false alarms;
//! - [`fault`]: fault models and schedules; [`scenario`]: the paper's five runs;
//! - [`limits`]: the physical bounds of every number; [`output`]: the voltage a
//!   schedule commands, checked against the card's range before it runs;
//! - [`checkpoint`]: a detector's state between ticks, what a recording keeps to
//!   recompute the estimate, the residual and the alarms;
//! - [`detector`]: one tick (fault → observer → residual → alarm), the code the
//!   real-time loop and every offline run share;
//! - [`diagnosis`]: each alarm episode's fault kind, target, onset, size and
//!   confidence, from a bank of fault signatures fitted to the whitened residual;
//!   [`window`]: the ticks around each raise it reads, collected as a run goes;
//! - [`score`](mod@score): detection delays and false alarms against a schedule;
//! - [`calibrate`]: the band proposed from fault-free runs' residuals; [`far`]: the
//!   band's or a CUSUM's threshold for a target false-alarm rate from them.
//!
//! Key design decision: this crate is pure — no I/O, no threads, no clock — and the
//! per-tick step allocates nothing, so the same code runs on the real-time thread, in
//! `motorlab simulate` and in replays, bit for bit.

#![forbid(unsafe_code)]

pub mod arl;
pub mod calibrate;
pub mod checkpoint;
pub mod cusum;
pub mod design;
pub mod detector;
pub mod diagnosis;
pub mod discretize;
pub mod error;
pub mod far;
pub mod fault;
pub mod glr;
pub mod injector;
pub mod ladder;
pub mod limits;
pub mod motor;
pub mod observer;
pub mod output;
pub mod residual;
pub mod scenario;
pub mod score;
pub mod sequential;
pub mod window;

pub use arl::{ArlCalibration, ArlError, cusum_threshold_for_arl0, residual_noise_gain};
pub use calibrate::{Calibrator, MIN_MARGIN_RAD_S, NoResidual, Proposal, propose};
pub use checkpoint::{BadCheckpoint, DetectorState};
pub use cusum::{Cusum, CusumConfig, CusumEdges, CusumError, Edge};
pub use design::MotorDesign;
pub use detector::{Detector, PeriodMismatch, TickOutput};
pub use diagnosis::{
    DiagnosedKind, DiagnosedTarget, Diagnoser, Diagnosis, DiagnosisConfig, DiagnosisError,
    DiagnosisTick,
};
pub use discretize::{DiscreteModel, zoh};
pub use error::DesignError;
pub use far::{FarError, FarProposal, FarStep, band_for_far, cusum_for_far};
pub use fault::{Fault, Pulse, Schedule, ScheduleError, Target, Window};
pub use glr::{GlrError, GlrRamp, GlrRampConfig, Hysteresis, RampEstimate};
pub use injector::{ActuatorWindow, FaultInjector, FaultTruth, WindowOrigin};
pub use ladder::Ladder;
pub use motor::{ContinuousModel, MotorParams};
pub use nalgebra::Complex;
pub use observer::{
    Observer, ObserverDesign, Pole, PoleSpec, check_observable, design_observer, poles_to_z,
};
pub use output::{CommandRange, OutputError, OutputLimits, check_output};
pub use residual::{
    AlarmConfig, AlarmConfigError, Band, InvalidAlarm, ResidualAlarm, Side, Transition,
};
pub use scenario::{Scenario, UnknownScenario};
pub use score::{AlarmEpisode, AlarmKind, EpisodeLog, FaultScore, Score, WindowScore, score};
pub use sequential::{
    AlarmSource, MAX_SEQUENTIAL, Sequential, SequentialAlarms, SequentialConfig, SequentialError,
    SequentialEvent,
};
pub use window::{DiagnosisWindow, DiagnosisWindows};

/// The first tick `k` with `k·period_s ≥ t_s` (ticks count from 0).
///
/// A tolerance of 1e-9 tick absorbs binary rounding, so `3.0 / 0.005` is tick 600,
/// not 601.
pub fn first_tick_at_or_after(t_s: f64, period_s: f64) -> u64 {
    let k = (t_s / period_s - 1e-9).ceil();
    if k <= 0.0 { 0 } else { k as u64 }
}
