//! The start of an experiment, offline and online alike: one function decides whether
//! a schedule can run and compiles it.
//!
//! Key decision: [`prepare`] is the only place that turns a schedule into what a run
//! needs — validated at the loop's period, its voltage chosen (the schedule's, else
//! the configured one), every instant's command checked against the output limits
//! (the card's range, narrowed by `[loop] max_voltage_v`), the faults compiled and
//! the ticks counted — so that `motorlab simulate` ([`crate::run_unpaced`]), the
//! REST API's admission and the daemon's start of a queued experiment
//! ([`crate::ExperimentStart::prepared`]) accept and refuse the same schedules with
//! the same words. The real-time loop still compares the command with the card's
//! range it alone holds, as the last guard before a write.

use motorlab_daq::VoltRange;
use motorlab_fdd::{
    CommandRange, FaultInjector, OutputError, OutputLimits, Schedule, ScheduleError, check_output,
};

use crate::RunError;

/// Why a schedule cannot start. Each way names the schedule key to change.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PrepareError {
    /// The schedule is invalid at the loop's period.
    #[error(transparent)]
    Schedule(#[from] ScheduleError),
    /// The experiment's own voltage is outside the limits (key `voltage_v`).
    #[error(transparent)]
    Voltage(OutputError),
    /// An actuator fault takes the command outside the limits at some instant.
    #[error(transparent)]
    Output(OutputError),
}

impl PrepareError {
    /// The schedule key to change: `duration_s`, `voltage_v`, `faults[0].magnitude`.
    pub fn field(&self) -> &str {
        match self {
            Self::Schedule(e) => &e.key,
            Self::Voltage(e) | Self::Output(e) => &e.field,
        }
    }
}

impl From<PrepareError> for RunError {
    fn from(e: PrepareError) -> Self {
        match e {
            PrepareError::Schedule(e) => RunError::Schedule(e),
            PrepareError::Voltage(e) => RunError::Voltage(e),
            PrepareError::Output(e) => RunError::Output(e),
        }
    }
}

/// A schedule that can run, compiled at the loop's period. Only [`prepare`] makes
/// one, so holding one means the checks passed.
#[derive(Debug)]
pub struct Prepared {
    pub(crate) voltage_v: f64,
    pub(crate) ticks: u64,
    pub(crate) faults: FaultInjector,
    pub(crate) command: CommandRange,
}

impl Prepared {
    /// The voltage applied during the experiment (V): the schedule's, else the
    /// default.
    pub fn voltage_v(&self) -> f64 {
        self.voltage_v
    }

    /// Ticks to run (`t = 0 … duration_s`).
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// The lowest and highest voltage the experiment will command, actuator faults
    /// included.
    pub fn command(&self) -> CommandRange {
        self.command
    }

    /// The faults, compiled at the period.
    pub fn faults(&self) -> &FaultInjector {
        &self.faults
    }
}

/// The output limits of a card whose motor output spans `range`, narrowed to
/// `±max_abs_v` when given (`[loop] max_voltage_v`).
pub fn card_limits(range: VoltRange, max_abs_v: Option<f64>) -> OutputLimits {
    OutputLimits {
        card_min_v: range.min_v,
        card_max_v: range.max_v,
        max_abs_v,
    }
}

/// Validates `schedule` at `period_s`, chooses its voltage (`default_voltage_v` when
/// it has none), checks every voltage it commands against `limits`, and compiles
/// it. The experiment's own voltage outside the limits is [`PrepareError::Voltage`];
/// a fault taking the command outside them is [`PrepareError::Output`].
pub fn prepare(
    schedule: &Schedule,
    default_voltage_v: f64,
    period_s: f64,
    limits: OutputLimits,
) -> Result<Prepared, PrepareError> {
    schedule.validate(period_s)?;
    let voltage_v = schedule.voltage_v.unwrap_or(default_voltage_v);
    // Every instant's command, actuator faults included: the card would refuse one
    // outside its range mid-run, and the loop would stop.
    let command = check_output(schedule, default_voltage_v, period_s, limits).map_err(|e| {
        if limits.contains(voltage_v) {
            PrepareError::Output(e)
        } else {
            PrepareError::Voltage(e)
        }
    })?;
    Ok(Prepared {
        voltage_v,
        ticks: schedule.ticks(period_s),
        faults: FaultInjector::new(&schedule.faults, period_s),
        command,
    })
}
