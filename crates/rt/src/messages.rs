//! What crosses the loop's thread boundary: the commands in, the samples and events
//! out, and why a loop stopped.
//!
//! Key decision: plain values moved through lock-free rings, each sized and built
//! before the tick that uses it (a schedule arrives compiled, an [`ExperimentStart`]
//! made by `prepare`), so the tick only moves them and never allocates or frees.

use std::fmt;

use motorlab_daq::{DaqError, VoltRange};
use motorlab_fdd::{
    AlarmConfig, AlarmSource, CommandRange, DetectorState, FaultInjector, OutputLimits, Schedule,
    ScheduleError, TickOutput, Transition,
};

use crate::start::PrepareError;

/// A command to the loop.
#[derive(Debug)]
pub enum Command {
    /// Start an experiment now (rejected while one runs).
    StartExperiment(ExperimentStart),
    /// Stop the running experiment; the output returns to the voltage outside
    /// experiments.
    StopExperiment,
    /// The output voltage outside experiments (0 V: idle). During an experiment it
    /// takes effect when the experiment ends.
    SetVoltage(f64),
    /// New alarm settings, live.
    SetAlarm(AlarmConfig),
    /// Put the observer's estimate back to rest.
    ResetObserver,
    /// Stop the loop in the safe state.
    Shutdown,
}

/// An experiment, compiled on the control side so that the loop only moves it.
#[derive(Debug)]
pub struct ExperimentStart {
    /// The caller's identifier, carried by every sample and event of the experiment.
    pub id: u64,
    /// The faults, compiled at the loop's period.
    pub faults: FaultInjector,
    /// Ticks to run (`t = 0 … duration_s`).
    pub ticks: u64,
    /// The voltage applied during the experiment (V).
    pub voltage_v: f64,
    /// The lowest and highest voltage the experiment will command, actuator faults
    /// included ([`motorlab_fdd::check_output`]): the loop refuses to start one that
    /// would leave the card's range, instead of stopping when the card refuses it.
    pub command: CommandRange,
}

impl ExperimentStart {
    /// Validates `schedule` at `period_s` and compiles it; `voltage_v` is used when
    /// the schedule has none. Its command is only measured here, not bounded: the
    /// loop compares it with the card's range it alone knows (a daemon checks the
    /// configured limits first, with [`crate::prepare`] and
    /// [`ExperimentStart::prepared`]).
    pub fn new(
        id: u64,
        schedule: &Schedule,
        period_s: f64,
        voltage_v: f64,
    ) -> Result<Self, ScheduleError> {
        // Unbounded limits refuse only non-finite arithmetic.
        match crate::prepare(schedule, voltage_v, period_s, OutputLimits::UNBOUNDED) {
            Ok(p) => Ok(Self::prepared(id, p)),
            Err(PrepareError::Schedule(e)) => Err(e),
            Err(PrepareError::Voltage(e) | PrepareError::Output(e)) => Err(ScheduleError {
                key: e.field.clone(),
                value: e.voltage_v.to_string(),
                problem: e.to_string(),
            }),
        }
    }

    /// The experiment `id` from a schedule [`crate::prepare`] accepted.
    pub fn prepared(id: u64, p: crate::Prepared) -> Self {
        Self {
            id,
            faults: p.faults,
            ticks: p.ticks,
            voltage_v: p.voltage_v,
            command: p.command,
        }
    }
}

/// One tick's record, as it leaves the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// The tick's index since the loop started (skipped periods counted).
    pub loop_tick: u64,
    /// The experiment it belongs to.
    pub experiment: Option<u64>,
    /// The speed the card measured, before injected sensor faults (rad/s).
    pub measured_rad_s: f64,
    /// The voltage commanded at this tick, before injected actuator faults: what the
    /// observer was fed (V).
    pub u_command_v: f64,
    /// The detector's state just before this tick: with `measured_rad_s`,
    /// `u_command_v` and `out.truth` it recomputes `out` bit for bit
    /// ([`motorlab_fdd::Detector::resume`]), which is how the recording keeps it.
    pub state: DetectorState,
    /// The detector's output (its `tick` and `t_s` count from the experiment's start).
    pub out: TickOutput,
    /// Periods skipped just before this tick because the loop was late.
    pub missed_before: u64,
    /// How long after its deadline the tick started (ns).
    pub latency_ns: u64,
}

impl Sample {
    /// Whether the loop missed deadlines just before this sample.
    pub fn late(&self) -> bool {
        self.missed_before > 0
    }
}

/// Something that happened in the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// The loop tick at which it happened.
    pub loop_tick: u64,
    /// What happened.
    pub kind: EventKind,
}

/// What happened.
#[derive(Debug, Clone, PartialEq)]
pub enum EventKind {
    /// An alarm was raised or cleared.
    Alarm {
        /// Which alarm: the band's, the measurement-invalid one, or one side of a
        /// sequential detector ([`AlarmSource::kind`] its kind).
        source: AlarmSource,
        /// Raised (with the side, for the residual alarm) or cleared.
        transition: Transition,
        /// The experiment, if one runs.
        experiment: Option<u64>,
        /// The detector tick (from the experiment's start).
        tick: u64,
        /// Its time (s).
        t_s: f64,
        /// The residual at that tick (rad/s; NaN for an invalid measurement).
        residual: f64,
    },
    /// An experiment started.
    ExperimentStarted {
        /// Its identifier.
        id: u64,
    },
    /// An experiment ran to its end.
    ExperimentFinished {
        /// Its identifier.
        id: u64,
        /// Ticks it ran.
        ticks: u64,
    },
    /// An experiment was stopped by a command.
    ExperimentStopped {
        /// Its identifier.
        id: u64,
        /// Ticks it ran.
        ticks: u64,
    },
    /// A command was refused; nothing changed.
    Rejected(Rejection),
    /// The loop stopped; the output was driven to 0 V (`safe_state` says whether
    /// that write succeeded).
    Stopped {
        /// Why.
        reason: StopReason,
        /// The error of the safe-state write, if it failed.
        safe_state: Option<DaqError>,
    },
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// An experiment already runs.
    #[error("experiment {id}: experiment {running} is still running")]
    Busy {
        /// The refused experiment.
        id: u64,
        /// The running one.
        running: u64,
    },
    /// A voltage outside the card's output range.
    #[error("voltage_v = {voltage_v}: outside the card's output range {range}")]
    Voltage {
        /// The voltage asked for.
        voltage_v: f64,
        /// The card's range.
        range: VoltRange,
    },
    /// The experiment would command a voltage outside the card's output range at
    /// some instant (its voltage plus actuator faults).
    #[error(
        "experiment {id}: it would command {voltage_v} V at t = {t_s} s, outside the card's output range {range}"
    )]
    Output {
        /// The refused experiment.
        id: u64,
        /// The voltage it would command.
        voltage_v: f64,
        /// When (s from its start).
        t_s: f64,
        /// The card's range.
        range: VoltRange,
    },
    /// The faults were compiled at another period.
    #[error(
        "experiment {id}: its faults were compiled at period {faults_s} s but the loop runs at {loop_s} s"
    )]
    Period {
        /// The refused experiment.
        id: u64,
        /// The faults' period.
        faults_s: f64,
        /// The loop's.
        loop_s: f64,
    },
}

/// Why the loop stopped.
#[derive(Debug, Clone, PartialEq)]
pub enum StopReason {
    /// A [`Command::Shutdown`].
    Shutdown,
    /// The command sender was dropped: nobody controls the loop any more.
    ControlGone,
    /// An experiment ended and the loop was configured to stop then.
    ExperimentDone,
    /// [`crate::LoopConfig::stop_after_ticks`] ticks ran.
    TickLimit,
    /// Too many consecutive missed periods.
    Deadman {
        /// Consecutive periods missed.
        missed: u64,
        /// The configured limit.
        limit: u64,
    },
    /// The card failed.
    Card {
        /// The loop tick.
        loop_tick: u64,
        /// The card's error.
        error: DaqError,
    },
    /// The measured speed exceeded the limit.
    OverSpeed {
        /// The loop tick.
        loop_tick: u64,
        /// The measured speed (rad/s).
        speed_rad_s: f64,
        /// The limit (rad/s).
        limit_rad_s: f64,
    },
    /// Code inside the tick panicked.
    Panic {
        /// The loop tick.
        loop_tick: u64,
        /// The panic's message.
        message: String,
    },
}

impl StopReason {
    /// Whether this is a fault (as opposed to an orderly stop).
    pub fn is_fault(&self) -> bool {
        matches!(
            self,
            Self::Deadman { .. } | Self::Card { .. } | Self::OverSpeed { .. } | Self::Panic { .. }
        )
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Shutdown => write!(f, "shut down"),
            Self::ControlGone => write!(f, "the control side went away"),
            Self::ExperimentDone => write!(f, "the experiment ended"),
            Self::TickLimit => write!(f, "the tick limit was reached"),
            Self::Deadman { missed, limit } => write!(
                f,
                "deadman: {missed} consecutive periods missed (limit {limit}); output set to 0 V"
            ),
            Self::Card { loop_tick, error } => {
                write!(
                    f,
                    "card error at tick {loop_tick}: {error}; output set to 0 V"
                )
            }
            Self::OverSpeed {
                loop_tick,
                speed_rad_s,
                limit_rad_s,
            } => write!(
                f,
                "over-speed trip at tick {loop_tick}: measured {speed_rad_s:.3} rad/s, limit {limit_rad_s} rad/s; output set to 0 V"
            ),
            Self::Panic { loop_tick, message } => {
                write!(
                    f,
                    "panic inside the tick at {loop_tick}: {message}; output set to 0 V"
                )
            }
        }
    }
}
