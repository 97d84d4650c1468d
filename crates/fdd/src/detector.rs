//! One tick of fault detection, exactly as PAPER.md "One tick, precisely" orders it:
//!
//! 1. read the measurement `y[k]` (the caller converts tach volts to rad/s);
//! 2. apply the sensor fault: `y_f[k]`;
//! 3. `r[k] = y_f[k] - C·x̂[k]`, and evaluate the alarm on `r[k]`;
//! 4. `x̂[k+1] = Ad·x̂[k] + Bd·u[k] + L·r[k]`;
//! 5. return `u[k]` plus the actuator fault, for the caller to write.
//!
//! The observer is fed the *commanded* `u[k]`: it does not know about actuator faults,
//! which is what makes them visible in the residual. A NaN or infinite `y_f[k]` never
//! reaches the state: the observer predicts open loop and the "measurement invalid"
//! alarm is raised instead. An invalid tick carries no information about the residual:
//! it neither counts towards raising nor towards clearing the residual alarm. The
//! sequential detectors ([`crate::sequential`]) evaluate the same `r[k]` right after
//! the band, under the same arming. The step does not allocate (tests count
//! allocations).

use nalgebra::Vector1;

use crate::sequential::{Sequential, SequentialAlarms};
use crate::{
    AlarmConfig, DetectorState, FaultInjector, FaultTruth, InvalidAlarm, Observer, ObserverDesign,
    ResidualAlarm, Side, Transition,
};

/// Everything one tick produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// Tick index from the experiment's start.
    pub tick: u64,
    /// `t = tick·Ts` (s).
    pub t_s: f64,
    /// The measurement the observer saw, after the sensor fault (rad/s).
    pub y: f64,
    /// The estimate `ŷ[k] = C·x̂[k]` it was compared with (rad/s).
    pub y_hat: f64,
    /// The residual `r[k] = y - ŷ`; NaN when the measurement was invalid.
    pub r: f64,
    /// The voltage to write to the card, after the actuator fault (V).
    pub u_applied: f64,
    /// Whether `y` was a finite number.
    pub valid: bool,
    /// The residual alarm after this tick: the side that raised it, if raised.
    pub residual_alarm: Option<Side>,
    /// The measurement-invalid alarm after this tick.
    pub invalid_alarm: bool,
    /// The residual alarm changed at this tick.
    pub residual_event: Option<Transition>,
    /// The measurement-invalid alarm changed at this tick.
    pub invalid_event: Option<Transition>,
    /// The sequential detectors' alarms after and at this tick.
    pub sequential: SequentialAlarms,
    /// What the scheduled faults did at this tick.
    pub truth: FaultTruth,
}

impl TickOutput {
    /// Whether any alarm is raised after this tick.
    #[inline]
    pub fn alarm(&self) -> bool {
        self.residual_alarm.is_some() || self.invalid_alarm || self.sequential.any()
    }

    /// Whether two outputs are the same bit for bit: floats compared by their bit
    /// patterns (a NaN equals itself, -0 is not +0), unlike `==`. What a replay
    /// that claims to reproduce a tick is held to.
    pub fn same_bits(&self, other: &TickOutput) -> bool {
        let f = |x: f64, y: f64| x.to_bits() == y.to_bits();
        let (a, b) = (self, other);
        a.tick == b.tick
            && f(a.t_s, b.t_s)
            && f(a.y, b.y)
            && f(a.y_hat, b.y_hat)
            && f(a.r, b.r)
            && f(a.u_applied, b.u_applied)
            && a.valid == b.valid
            && a.residual_alarm == b.residual_alarm
            && a.invalid_alarm == b.invalid_alarm
            && a.residual_event == b.residual_event
            && a.invalid_event == b.invalid_event
            && a.sequential == b.sequential
            && a.truth.active == b.truth.active
            && f(a.truth.sensor_offset, b.truth.sensor_offset)
            && a.truth.sensor_disconnected == b.truth.sensor_disconnected
            && f(a.truth.actuator_offset, b.truth.actuator_offset)
            && a.truth.actuator_disconnected == b.truth.actuator_disconnected
    }
}

/// A fault schedule compiled at another period than the detector's.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "the fault schedule was compiled at period {faults_s} s but the detector runs at {detector_s} s"
)]
pub struct PeriodMismatch {
    /// The schedule's period.
    pub faults_s: f64,
    /// The detector's period.
    pub detector_s: f64,
}

/// Observer, alarms and fault injection for one motor, advanced one tick at a time.
#[derive(Debug, Clone)]
pub struct Detector {
    observer: Observer<2, 1>,
    residual: ResidualAlarm,
    invalid: InvalidAlarm,
    sequential: Sequential,
    faults: FaultInjector,
    period_s: f64,
    tick: u64,
}

impl Detector {
    /// A detector at rest with no faults scheduled. `alarm` must be validated.
    pub fn new(design: &ObserverDesign<2, 1>, alarm: AlarmConfig) -> Self {
        let period_s = design.model.period_s;
        Self {
            observer: Observer::new(design),
            residual: ResidualAlarm::new(alarm, period_s),
            invalid: InvalidAlarm::new(alarm.clear_after),
            sequential: Sequential::none(),
            faults: FaultInjector::none(),
            period_s,
            tick: 0,
        }
    }

    /// This detector with sequential detectors beside the band, armed as the band
    /// is. Built once, before a run: their windows are allocated in `sequential`.
    pub fn with_sequential(mut self, mut sequential: Sequential) -> Self {
        sequential.set_arm_tick(self.arm_tick());
        self.sequential = sequential;
        self
    }

    /// The sequential detectors.
    pub fn sequential(&self) -> &Sequential {
        &self.sequential
    }

    fn arm_tick(&self) -> u64 {
        crate::first_tick_at_or_after(self.residual.config().arm_after_s, self.period_s)
    }

    /// Restarts from rest at tick 0 with these faults: observer `x̂ = 0`, alarms cleared.
    /// The faults must have been compiled at this detector's period, or their ticks
    /// would fall at the wrong times.
    pub fn start(&mut self, faults: FaultInjector) -> Result<(), PeriodMismatch> {
        if let Some(p) = faults.period_s()
            && p != self.period_s
        {
            return Err(PeriodMismatch {
                faults_s: p,
                detector_s: self.period_s,
            });
        }
        self.faults = faults;
        self.observer.reset();
        self.residual.reset();
        self.invalid.reset();
        self.sequential.reset(self.arm_tick());
        self.tick = 0;
        Ok(())
    }

    /// Takes the scheduled faults out, leaving none, without touching the estimate, the
    /// alarms or the tick count: an experiment ends and monitoring goes on. The caller
    /// gets the injector back so that a real-time thread can hand it elsewhere to be
    /// freed instead of freeing memory itself.
    pub fn take_faults(&mut self) -> FaultInjector {
        std::mem::replace(&mut self.faults, FaultInjector::none())
    }

    /// Passes over `periods` sample instants that were never taken (the loop missed its
    /// deadlines): the observer predicts open loop, `x̂ ← Ad·x̂ + Bd·u_held`, with the
    /// voltage the card held meanwhile, and the tick count moves on so that fault
    /// windows stay on their times. The alarms see no sample, so their counts stand.
    pub fn skip(&mut self, periods: u64, u_held: f64) {
        for _ in 0..periods {
            self.observer.predict(u_held);
        }
        self.tick += periods;
    }

    /// Replaces the alarm settings live; raised alarms stay raised until they clear.
    pub fn set_alarm_config(&mut self, alarm: AlarmConfig) {
        self.residual.set_config(alarm, self.period_s);
        self.invalid.set_clear_after(alarm.clear_after);
        self.sequential.set_arm_tick(self.arm_tick());
    }

    /// The alarm settings in force.
    pub fn alarm_config(&self) -> &AlarmConfig {
        self.residual.config()
    }

    /// Puts the estimate back to rest without touching the tick count.
    pub fn reset_observer(&mut self) {
        self.observer.reset();
    }

    /// The next tick's index.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Loop period (s).
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// One tick: `y_measured` in rad/s, `u_command` the voltage `u[k]` in V.
    #[inline]
    pub fn step(&mut self, y_measured: f64, u_command: f64) -> TickOutput {
        let truth = self.faults.truth(self.tick);
        self.step_with(y_measured, u_command, truth)
    }

    /// One tick with the faults given as `truth` instead of taken from the schedule:
    /// how a recording is replayed from a [`DetectorState`], each tick with the
    /// fault truth recorded for it. [`Detector::step`] is this with the schedule's.
    #[inline]
    pub fn step_with(&mut self, y_measured: f64, u_command: f64, truth: FaultTruth) -> TickOutput {
        let k = self.tick;
        let y = truth.apply_sensor(y_measured);
        let valid = y.is_finite();
        let (y_hat, r, residual_event) = if valid {
            let (y_hat, r) = self.observer.update(&Vector1::new(y), u_command);
            (y_hat[0], r[0], self.residual.update(k, r[0]))
        } else {
            let y_hat = self.observer.estimate()[0];
            self.observer.predict(u_command);
            (y_hat, f64::NAN, None)
        };
        let invalid_event = self.invalid.update(valid);
        let sequential = self.sequential.update(k, r);
        self.tick = k + 1;
        TickOutput {
            tick: k,
            t_s: k as f64 * self.period_s,
            y,
            y_hat,
            r,
            u_applied: truth.apply_actuator(u_command),
            valid,
            residual_alarm: self.residual.active(),
            invalid_alarm: self.invalid.active(),
            residual_event,
            invalid_event,
            sequential,
            truth,
        }
    }

    /// The state before the next tick, faults aside: a checkpoint a recording keeps
    /// (copied, never allocated: the real-time loop takes one every tick).
    #[inline]
    pub fn state(&self) -> DetectorState {
        let x = self.observer.state();
        let (arm_tick, out_of_band, in_band, residual_active) = self.residual.parts();
        let (invalid_clear_after, valid, invalid_active) = self.invalid.parts();
        DetectorState {
            x_hat: [x[0], x[1]],
            tick: self.tick,
            alarm: *self.residual.config(),
            arm_tick,
            out_of_band,
            in_band,
            residual_active,
            valid,
            invalid_clear_after,
            invalid_active,
        }
    }

    /// A detector of `design` in `state`, with no faults scheduled and no sequential
    /// detectors (a checkpoint holds the band's state only: a GLR's window is
    /// not a few numbers; their alarms are in the alarm log): the next
    /// [`Detector::step_with`] continues where the one that took the checkpoint
    /// left off, bit for bit.
    pub fn resume(design: &ObserverDesign<2, 1>, state: &DetectorState) -> Self {
        let period_s = design.model.period_s;
        let mut observer = Observer::new(design);
        observer.set_state(nalgebra::Vector2::new(state.x_hat[0], state.x_hat[1]));
        Self {
            observer,
            residual: ResidualAlarm::from_parts(
                state.alarm,
                (
                    state.arm_tick,
                    state.out_of_band,
                    state.in_band,
                    state.residual_active,
                ),
            ),
            invalid: InvalidAlarm::from_parts((
                state.invalid_clear_after,
                state.valid,
                state.invalid_active,
            )),
            sequential: Sequential::none(),
            faults: FaultInjector::none(),
            period_s,
            tick: state.tick,
        }
    }

    /// Runs the step over a recorded run: `y[k]` as the observer saw it and the voltage
    /// `u[k]` it was fed. The same code as online, so a recorded run re-scores with
    /// other thresholds bit for bit. Stops at the shorter of the two slices.
    pub fn replay(&mut self, y: &[f64], u: &[f64], mut sink: impl FnMut(&TickOutput)) {
        // Work on a local whose address never escapes: the compiler can then keep the
        // estimate in registers instead of storing and reloading it around every call
        // of `sink` (which might otherwise alias it). That store-to-load round trip sat
        // on the tick-to-tick dependency chain and cost about a third of the replay.
        let mut local = std::mem::replace(self, Self::vacant(self.period_s));
        for (&yk, &uk) in y.iter().zip(u) {
            let out = local.step(yk, uk);
            sink(&out);
        }
        *self = local;
    }

    /// A detector with zero matrices, only ever a placeholder while `replay` runs.
    fn vacant(period_s: f64) -> Self {
        use nalgebra::{Complex, SMatrix, SVector};
        let design = ObserverDesign {
            model: crate::DiscreteModel {
                period_s,
                Ad: SMatrix::zeros(),
                Bd: SVector::zeros(),
                C: SMatrix::zeros(),
            },
            gain: SMatrix::zeros(),
            poles_z: [Complex::new(0.0, 0.0); 2],
            sensor_bias_gain: SMatrix::zeros(),
        };
        let alarm = AlarmConfig {
            band: crate::Band {
                lower: 0.0,
                upper: 0.0,
            },
            raise_after: 1,
            clear_after: 1,
            arm_after_s: 0.0,
        };
        Self {
            observer: Observer::new(&design),
            residual: ResidualAlarm::new(alarm, period_s),
            invalid: InvalidAlarm::new(1),
            sequential: Sequential::none(),
            faults: FaultInjector::none(),
            period_s,
            tick: 0,
        }
    }
}
