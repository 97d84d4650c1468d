//! The fault injector: a schedule compiled once into tick windows, applied at each
//! tick of a run.
//!
//! Key decision: compiled before the run, so the per-tick evaluation is a scan
//! over a few plain structs: no allocation, no search. The windows keep the
//! schedule key they come from ([`WindowOrigin`]), so the output check
//! ([`crate::output`]) runs the loop's own windows instead of a copy of them.

use crate::first_tick_at_or_after;

use crate::fault::{Fault, Target};

/// What the faults do at one tick: the ground truth recorded beside each sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultTruth {
    /// Some fault window is open at this tick (true on a ramp's first tick too, where
    /// its value is still 0).
    pub active: bool,
    /// Sum of the additive sensor faults (rad/s).
    pub sensor_offset: f64,
    /// The sensor reads 0.
    pub sensor_disconnected: bool,
    /// Sum of the additive actuator faults (V).
    pub actuator_offset: f64,
    /// The motor gets 0 V.
    pub actuator_disconnected: bool,
}

impl FaultTruth {
    /// Whether any fault window is open at this tick.
    pub fn any(&self) -> bool {
        self.active
    }

    /// The measurement the observer sees (step 2 of the tick).
    #[inline]
    pub fn apply_sensor(&self, y: f64) -> f64 {
        if self.sensor_disconnected {
            0.0
        } else {
            y + self.sensor_offset
        }
    }

    /// The voltage written to the card (step 5 of the tick).
    #[inline]
    pub fn apply_actuator(&self, u: f64) -> f64 {
        if self.actuator_disconnected {
            0.0
        } else {
            u + self.actuator_offset
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Effect {
    Offset(f64),
    Ramp { slope_per_s: f64, start_s: f64 },
    Disconnect,
}

#[derive(Debug, Clone, Copy)]
struct TickWindow {
    start_tick: u64,
    end_tick: u64,
    effect: Effect,
    origin: WindowOrigin,
}

/// Where a window of a [`FaultInjector`] comes from in its schedule: the index in
/// `faults`, and for an intermittent fault the pulse's index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowOrigin {
    /// The fault's index in the schedule's `faults`.
    pub fault: usize,
    /// The pulse's index, for an intermittent fault.
    pub pulse: Option<usize>,
}

/// One actuator window as the injector runs it (see
/// [`FaultInjector::actuator_windows`]).
#[derive(Debug, Clone, Copy)]
pub struct ActuatorWindow<'a> {
    window: &'a TickWindow,
    period_s: f64,
}

impl ActuatorWindow<'_> {
    /// The first tick it is active.
    pub fn start_tick(&self) -> u64 {
        self.window.start_tick
    }

    /// The first tick it is no longer active (`u64::MAX`: until the run's end).
    pub fn end_tick(&self) -> u64 {
        self.window.end_tick
    }

    /// Which fault (and pulse) of the schedule it is.
    pub fn origin(&self) -> WindowOrigin {
        self.window.origin
    }

    /// What it adds to the command at tick `k` (V), exactly as the loop adds it;
    /// `None` when it is not active then or is a disconnect (0 V, nothing added).
    pub fn offset_at(&self, k: u64) -> Option<f64> {
        let w = self.window;
        if k < w.start_tick || k >= w.end_tick {
            return None;
        }
        match w.effect {
            Effect::Offset(m) => Some(m),
            Effect::Ramp {
                slope_per_s,
                start_s,
            } => Some(slope_per_s * (k as f64 * self.period_s - start_s)),
            Effect::Disconnect => None,
        }
    }
}

/// A schedule compiled into tick windows at one period.
#[derive(Debug, Clone, Default)]
pub struct FaultInjector {
    period_s: f64,
    sensor: Vec<TickWindow>,
    actuator: Vec<TickWindow>,
}

impl FaultInjector {
    /// No faults.
    pub fn none() -> Self {
        Self::default()
    }

    /// Compiles the faults of a (validated) schedule at `period_s`.
    pub fn new(faults: &[Fault], period_s: f64) -> Self {
        let mut out = Self {
            period_s,
            ..Self::default()
        };
        let tick = |t: f64| first_tick_at_or_after(t, period_s);
        let end_tick = |e: Option<f64>| e.map_or(u64::MAX, tick);
        for (i, fault) in faults.iter().enumerate() {
            let origin = WindowOrigin {
                fault: i,
                pulse: None,
            };
            let list = match fault.target() {
                Target::Sensor => &mut out.sensor,
                Target::Actuator => &mut out.actuator,
            };
            match fault {
                Fault::Abrupt {
                    start_s,
                    end_s,
                    magnitude,
                    ..
                } => list.push(TickWindow {
                    start_tick: tick(*start_s),
                    end_tick: end_tick(*end_s),
                    effect: Effect::Offset(*magnitude),
                    origin,
                }),
                Fault::Incipient {
                    start_s,
                    end_s,
                    slope_per_s,
                    ..
                } => list.push(TickWindow {
                    start_tick: tick(*start_s),
                    end_tick: end_tick(*end_s),
                    effect: Effect::Ramp {
                        slope_per_s: *slope_per_s,
                        start_s: *start_s,
                    },
                    origin,
                }),
                Fault::Intermittent { pulses, .. } => {
                    list.extend(pulses.iter().enumerate().map(|(j, p)| TickWindow {
                        start_tick: tick(p.start_s),
                        end_tick: tick(p.start_s + p.duration_s),
                        effect: Effect::Offset(p.magnitude),
                        origin: WindowOrigin {
                            fault: i,
                            pulse: Some(j),
                        },
                    }))
                }
                Fault::Disconnect {
                    start_s,
                    duration_s,
                    ..
                } => list.push(TickWindow {
                    start_tick: tick(*start_s),
                    end_tick: tick(start_s + duration_s),
                    effect: Effect::Disconnect,
                    origin,
                }),
            }
        }
        out
    }

    /// The faults' effect at tick `k`.
    #[inline]
    pub fn truth(&self, k: u64) -> FaultTruth {
        let (sensor_offset, sensor_disconnected, sensor_active) =
            Self::sum(&self.sensor, k, self.period_s);
        let (actuator_offset, actuator_disconnected, actuator_active) =
            Self::sum(&self.actuator, k, self.period_s);
        FaultTruth {
            active: sensor_active || actuator_active,
            sensor_offset,
            sensor_disconnected,
            actuator_offset,
            actuator_disconnected,
        }
    }

    /// The actuator windows, in schedule order: what [`FaultInjector::truth`] adds
    /// to the command, one window at a time (the output check names its culprit
    /// from them).
    pub fn actuator_windows(&self) -> impl Iterator<Item = ActuatorWindow<'_>> {
        self.actuator.iter().map(|window| ActuatorWindow {
            window,
            period_s: self.period_s,
        })
    }

    /// Whether any fault is scheduled at all (a fault-free run skips the scan).
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.sensor.is_empty() && self.actuator.is_empty()
    }

    /// The period the schedule was compiled at; `None` for an empty injector, which
    /// fits any period.
    pub fn period_s(&self) -> Option<f64> {
        (!self.is_empty()).then_some(self.period_s)
    }

    #[inline]
    fn sum(windows: &[TickWindow], k: u64, period_s: f64) -> (f64, bool, bool) {
        let mut offset = 0.0;
        let mut disconnected = false;
        let mut active = false;
        for w in windows {
            if k < w.start_tick || k >= w.end_tick {
                continue;
            }
            active = true;
            match w.effect {
                Effect::Offset(m) => offset += m,
                Effect::Ramp {
                    slope_per_s,
                    start_s,
                } => offset += slope_per_s * (k as f64 * period_s - start_s),
                Effect::Disconnect => disconnected = true,
            }
        }
        (offset, disconnected, active)
    }
}
