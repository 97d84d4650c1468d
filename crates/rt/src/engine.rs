//! One tick on a card, and the offline driver.
//!
//! Key decision: the offline driver starts an experiment from what [`crate::prepare`]
//! compiled, as the daemon does, so the two refuse the same schedules.

use motorlab_daq::{Channels, Daq, DaqError, ErrorKind};
use motorlab_fdd::{Detector, PeriodMismatch, Schedule, ScheduleError, TickOutput};

use crate::start::{Prepared, card_limits, prepare};

/// A card and a detector, advanced one tick at a time.
#[derive(Debug)]
pub struct Engine<D: Daq> {
    card: D,
    detector: Detector,
    channels: Channels,
    tach_v_per_rad_s: f64,
    /// The speed the card measured at the last tick, before any injected sensor fault
    /// (NaN when the input saturated): what the over-speed guard looks at.
    measured_rad_s: f64,
    /// The commanded voltage of the last tick, which the card holds until the next.
    u_held: f64,
}

/// Why a guarded tick did not complete.
#[derive(Debug, Clone, PartialEq)]
pub enum TickError {
    /// The card failed.
    Card(DaqError),
    /// The measured speed exceeded the limit; nothing was written at this tick.
    OverSpeed {
        /// The measured speed (rad/s).
        speed_rad_s: f64,
        /// The limit (rad/s).
        limit_rad_s: f64,
    },
}

/// Why a run stopped early.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    /// The schedule cannot run.
    #[error(transparent)]
    Schedule(#[from] ScheduleError),
    /// The faults were compiled at another period than the detector's.
    #[error(transparent)]
    Period(#[from] PeriodMismatch),
    /// The experiment's voltage is outside what the card can output (or what
    /// `[loop] max_voltage_v` allows); the error names `voltage_v` and the limits.
    #[error(transparent)]
    Voltage(motorlab_fdd::OutputError),
    /// The schedule would command a voltage outside the card's output range (its
    /// voltage plus actuator faults) at some instant.
    #[error(transparent)]
    Output(#[from] motorlab_fdd::OutputError),
    /// The card failed at a tick; the output was driven to 0 V (or that failed too,
    /// which `safe_state` says).
    #[error("card error at tick {tick}: {error}{}", safe_state.as_ref().map_or(String::new(), |e| format!("; driving the output to 0 V also failed: {e}")))]
    Card {
        /// The tick at which it failed.
        tick: u64,
        /// The card's error.
        error: DaqError,
        /// The error of the safe-state write, if it failed too.
        safe_state: Option<DaqError>,
    },
}

impl<D: Daq> Engine<D> {
    /// An engine on `card`, converting tach volts with `tach_v_per_rad_s`.
    pub fn new(card: D, detector: Detector, channels: Channels, tach_v_per_rad_s: f64) -> Self {
        Self {
            card,
            detector,
            channels,
            tach_v_per_rad_s,
            measured_rad_s: f64::NAN,
            u_held: 0.0,
        }
    }

    /// The speed the card measured at the last tick, before injected sensor faults
    /// (rad/s; NaN before the first tick and when the input saturated).
    pub fn measured_rad_s(&self) -> f64 {
        self.measured_rad_s
    }

    /// The channels in use.
    pub fn channels(&self) -> Channels {
        self.channels
    }

    /// The card.
    pub fn card(&self) -> &D {
        &self.card
    }

    /// The card, mutably (tests unplug the simulated sensor through it).
    pub fn card_mut(&mut self) -> &mut D {
        &mut self.card
    }

    /// The detector.
    pub fn detector(&self) -> &Detector {
        &self.detector
    }

    /// The detector, mutably (to start an experiment or change the band).
    pub fn detector_mut(&mut self) -> &mut Detector {
        &mut self.detector
    }

    /// Gives the card back.
    pub fn into_card(self) -> D {
        self.card
    }

    /// One tick (PAPER.md "One tick, precisely"): read `y[k]`, detect, write `u[k]`
    /// plus the actuator fault. A saturated input is an invalid measurement (NaN into
    /// the detector, which raises its alarm), not a card failure; any other card error
    /// is returned as is and the caller decides (every driver here goes to 0 V).
    #[inline]
    pub fn run_one_iteration(&mut self, u_command: f64) -> Result<TickOutput, DaqError> {
        let y = self.read_speed()?;
        self.step_and_write(y, u_command)
    }

    /// [`Engine::run_one_iteration`] with an over-speed guard on the *measured* speed,
    /// independent of the observer and of injected faults: when `|y| > limit_rad_s`
    /// nothing is written and the caller must go to the safe state.
    #[inline]
    pub fn run_guarded(
        &mut self,
        u_command: f64,
        limit_rad_s: f64,
    ) -> Result<TickOutput, TickError> {
        let y = self.read_speed().map_err(TickError::Card)?;
        if y.abs() > limit_rad_s {
            return Err(TickError::OverSpeed {
                speed_rad_s: y,
                limit_rad_s,
            });
        }
        self.step_and_write(y, u_command).map_err(TickError::Card)
    }

    #[inline]
    fn read_speed(&mut self) -> Result<f64, DaqError> {
        let y = match self.card.read_volts(self.channels.tach) {
            Ok(volts) => volts / self.tach_v_per_rad_s,
            Err(e) if e.kind == ErrorKind::Saturated => f64::NAN,
            Err(e) => return Err(e),
        };
        self.measured_rad_s = y;
        Ok(y)
    }

    #[inline]
    fn step_and_write(&mut self, y: f64, u_command: f64) -> Result<TickOutput, DaqError> {
        let out = self.detector.step(y, u_command);
        self.card.write_volts(self.channels.motor, out.u_applied)?;
        self.u_held = u_command;
        Ok(out)
    }

    /// Passes over `periods` sample instants the loop missed: the card is told (the
    /// simulated plant moves on), and the detector predicts over them with the held
    /// voltage ([`Detector::skip`]).
    pub fn skip(&mut self, periods: u64) {
        self.card.missed_periods(periods);
        self.detector.skip(periods, self.u_held);
    }

    /// Drives the motor output (and every other output) to 0 V.
    pub fn safe_state(&mut self) -> Result<(), DaqError> {
        self.u_held = 0.0;
        self.card.safe_state()
    }

    fn fail(&mut self, tick: u64, error: DaqError) -> RunError {
        RunError::Card {
            tick,
            error,
            safe_state: self.safe_state().err(),
        }
    }
}

/// Runs one experiment as fast as the CPU allows: checks the schedule against the
/// card's output range ([`prepare`]), then runs it ([`run_prepared`]).
/// `voltage_v` is used when the schedule has none.
// A card failure carries two DaqErrors (the failure and the safe state's), each a
// hundred-odd bytes of fields: boxing them would allocate on the failure path, which
// the card's errors exist to avoid; moving them is cheap and happens once, at the end.
#[allow(clippy::result_large_err)]
pub fn run_unpaced<D: Daq>(
    engine: &mut Engine<D>,
    schedule: &Schedule,
    voltage_v: f64,
    sink: impl FnMut(&TickOutput),
) -> Result<u64, RunError> {
    let range = engine
        .card
        .output_range(engine.channels.motor)
        .map_err(|e| RunError::Card {
            tick: 0,
            error: e,
            safe_state: None,
        })?;
    let prepared = prepare(
        schedule,
        voltage_v,
        engine.detector.period_s(),
        card_limits(range, None),
    )?;
    run_prepared(engine, prepared, sink)
}

/// Runs a prepared experiment as fast as the CPU allows: starts the detector from
/// rest with its faults, runs every tick, hands each to `sink`, and ends at 0 V.
// Not boxed, as for `run_unpaced`: the card's errors must not allocate.
#[allow(clippy::result_large_err)]
pub fn run_prepared<D: Daq>(
    engine: &mut Engine<D>,
    prepared: Prepared,
    mut sink: impl FnMut(&TickOutput),
) -> Result<u64, RunError> {
    let Prepared {
        voltage_v: u,
        ticks,
        faults,
        ..
    } = prepared;
    engine.detector.start(faults)?;
    for k in 0..ticks {
        match engine.run_one_iteration(u) {
            Ok(out) => sink(&out),
            Err(e) => return Err(engine.fail(k, e)),
        }
    }
    engine.safe_state().map_err(|e| engine.fail(ticks, e))?;
    Ok(ticks)
}
