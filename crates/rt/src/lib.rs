//! # motorlab-rt: the loop
//!
//! [`Engine::run_one_iteration`] is one tick on a card: read the tachogenerator,
//! run the detector step of `motorlab-fdd`, write the voltage. Every driver calls
//! exactly this — the offline driver here ([`run_unpaced`], used by
//! `motorlab simulate`), and the real-time thread that paces it on the monotonic
//! clock — so an offline run and an online run of the same schedule on the same card
//! are the same computation.
//!
//! Every way a run ends leaves the motor output at 0 V: the normal end, and any card
//! error (the engine tries the safe state before it reports the error).

#![forbid(unsafe_code)]

use motorlab_daq::{AnalogInput, AnalogOutput, Daq, DaqError, ErrorKind};
use motorlab_fdd::{Detector, FaultInjector, PeriodMismatch, Schedule, ScheduleError, TickOutput};

/// Which channels the loop uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Channels {
    /// The tachogenerator input.
    pub tach: AnalogInput,
    /// The motor output.
    pub motor: AnalogOutput,
}

impl Default for Channels {
    fn default() -> Self {
        Self {
            tach: AnalogInput(0),
            motor: AnalogOutput(0),
        }
    }
}

/// A card and a detector, advanced one tick at a time.
#[derive(Debug)]
pub struct Engine<D: Daq> {
    card: D,
    detector: Detector,
    channels: Channels,
    tach_v_per_rad_s: f64,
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
    /// The voltage is outside what the card can output.
    #[error("schedule: voltage_v = {voltage_v}: outside the card's output range {range}")]
    Voltage {
        /// The requested voltage.
        voltage_v: f64,
        /// The card's range.
        range: motorlab_daq::VoltRange,
    },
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
        }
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
        let y = match self.card.read_volts(self.channels.tach) {
            Ok(volts) => volts / self.tach_v_per_rad_s,
            Err(e) if e.kind == ErrorKind::Saturated => f64::NAN,
            Err(e) => return Err(e),
        };
        let out = self.detector.step(y, u_command);
        self.card.write_volts(self.channels.motor, out.u_applied)?;
        Ok(out)
    }

    /// Drives the motor output (and every other output) to 0 V.
    pub fn safe_state(&mut self) -> Result<(), DaqError> {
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

/// Runs one experiment as fast as the CPU allows: validates the schedule, starts the
/// detector from rest with its faults, runs every tick, hands each to `sink`, and
/// ends at 0 V. `voltage_v` is used when the schedule has none.
pub fn run_unpaced<D: Daq>(
    engine: &mut Engine<D>,
    schedule: &Schedule,
    voltage_v: f64,
    mut sink: impl FnMut(&TickOutput),
) -> Result<u64, RunError> {
    let period_s = engine.detector.period_s();
    schedule.validate(period_s)?;
    let u = schedule.voltage_v.unwrap_or(voltage_v);
    let range = engine
        .card
        .output_range(engine.channels.motor)
        .map_err(|e| RunError::Card {
            tick: 0,
            error: e,
            safe_state: None,
        })?;
    if !range.contains(u) {
        return Err(RunError::Voltage {
            voltage_v: u,
            range,
        });
    }
    let ticks = schedule.ticks(period_s);
    engine
        .detector
        .start(FaultInjector::new(&schedule.faults, period_s))?;
    for k in 0..ticks {
        match engine.run_one_iteration(u) {
            Ok(out) => sink(&out),
            Err(e) => return Err(engine.fail(k, e)),
        }
    }
    engine.safe_state().map_err(|e| engine.fail(ticks, e))?;
    Ok(ticks)
}
