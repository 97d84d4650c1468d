//! Fault models and the experiment schedule (PAPER.md, "Faults"; Figure 3 of the paper).
//!
//! Every fault acts on the sensor (added to the measured speed, rad/s) or on the
//! actuator (added to the commanded voltage, V). A disconnect makes the target read 0:
//! the paper's sensor failure, or an unplugged motor. Faults are active on
//! `start ≤ t < end`; a fault with an end vanishes after it (the sensor is repaired),
//! a fault without one lasts to the end of the run. Any number may be combined:
//! additive faults add up, and a disconnect overrides them while it lasts.
//!
//! A schedule is compiled once into tick windows ([`crate::injector`]), so the
//! per-tick evaluation is a scan over a few plain structs: no allocation, no search.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::first_tick_at_or_after;
use crate::limits::{
    MAX_ACTUATOR_OFFSET_V, MAX_ACTUATOR_SLOPE_V_PER_S, MAX_DURATION_S, MAX_FAULT_WINDOWS,
    MAX_SENSOR_OFFSET_RAD_S, MAX_SENSOR_SLOPE_RAD_S_PER_S,
};

/// What a fault acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Target {
    /// The measured speed (rad/s).
    Sensor,
    /// The motor voltage (V).
    Actuator,
}

impl Target {
    /// `"sensor"` or `"actuator"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Target::Sensor => "sensor",
            Target::Actuator => "actuator",
        }
    }
}

/// One pulse of an intermittent fault.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pulse {
    /// Start, seconds from the experiment's start.
    pub start_s: f64,
    /// Length in seconds.
    pub duration_s: f64,
    /// Size (rad/s on the sensor, V on the actuator).
    pub magnitude: f64,
}

/// One fault of a schedule. The JSON form is tagged by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Fault {
    /// A step of `magnitude` from `start_s` (until `end_s`, if given).
    Abrupt {
        /// Sensor or actuator.
        target: Target,
        /// Onset (s).
        start_s: f64,
        /// End (s), or none: lasts to the end of the run.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        end_s: Option<f64>,
        /// Step size.
        magnitude: f64,
    },
    /// A ramp `slope_per_s·(t - start_s)` from `start_s` (until `end_s`, if given).
    Incipient {
        /// Sensor or actuator.
        target: Target,
        /// Onset (s).
        start_s: f64,
        /// End (s), or none.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        end_s: Option<f64>,
        /// Slope per second.
        slope_per_s: f64,
    },
    /// A list of rectangular pulses.
    Intermittent {
        /// Sensor or actuator.
        target: Target,
        /// The pulses, in any order; overlapping pulses add up.
        pulses: Vec<Pulse>,
    },
    /// The target reads 0 from `start_s` for `duration_s`.
    Disconnect {
        /// Sensor or actuator.
        target: Target,
        /// Onset (s).
        start_s: f64,
        /// Length (s).
        duration_s: f64,
    },
}

/// A time window `[start_s, end_s)` during which (part of) a fault is active.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Start (s).
    pub start_s: f64,
    /// End (s); `None` lasts to the end of the run.
    pub end_s: Option<f64>,
}

impl Fault {
    /// `"abrupt"`, `"incipient"`, `"intermittent"` or `"disconnect"`.
    pub fn kind(&self) -> &'static str {
        match self {
            Fault::Abrupt { .. } => "abrupt",
            Fault::Incipient { .. } => "incipient",
            Fault::Intermittent { .. } => "intermittent",
            Fault::Disconnect { .. } => "disconnect",
        }
    }

    /// What the fault acts on.
    pub fn target(&self) -> Target {
        match self {
            Fault::Abrupt { target, .. }
            | Fault::Incipient { target, .. }
            | Fault::Intermittent { target, .. }
            | Fault::Disconnect { target, .. } => *target,
        }
    }

    /// The windows in which the fault is active: one, or one per pulse (sorted by start).
    pub fn windows(&self) -> Vec<Window> {
        match self {
            Fault::Abrupt { start_s, end_s, .. } | Fault::Incipient { start_s, end_s, .. } => {
                vec![Window {
                    start_s: *start_s,
                    end_s: *end_s,
                }]
            }
            Fault::Intermittent { pulses, .. } => {
                let mut w: Vec<Window> = pulses
                    .iter()
                    .map(|p| Window {
                        start_s: p.start_s,
                        end_s: Some(p.start_s + p.duration_s),
                    })
                    .collect();
                w.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
                w
            }
            Fault::Disconnect {
                start_s,
                duration_s,
                ..
            } => vec![Window {
                start_s: *start_s,
                end_s: Some(start_s + duration_s),
            }],
        }
    }

    /// The earliest onset.
    pub fn start_s(&self) -> f64 {
        self.windows().first().map_or(0.0, |w| w.start_s)
    }
}

/// An experiment: its length, the voltage applied, and the faults to inject.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schedule {
    /// Length of the run (s); the run covers ticks with `0 ≤ t < duration_s`.
    pub duration_s: f64,
    /// Armature voltage (V); when absent, the configuration's `[loop] voltage_v`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub voltage_v: Option<f64>,
    /// Faults to inject; none for a fault-free run.
    #[serde(default)]
    pub faults: Vec<Fault>,
}

/// A schedule that cannot run; the message names the key and the value.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("schedule: {key} = {value}: {problem}")]
pub struct ScheduleError {
    /// Path of the offending key, e.g. `faults[1].start_s`.
    pub key: String,
    /// The offending value as written.
    pub value: String,
    /// What is wrong with it.
    pub problem: String,
}

fn bad(key: impl Into<String>, value: impl ToString, problem: impl Into<String>) -> ScheduleError {
    ScheduleError {
        key: key.into(),
        value: value.to_string(),
        problem: problem.into(),
    }
}

impl Schedule {
    /// Number of ticks in the run at `period_s`.
    pub fn ticks(&self, period_s: f64) -> u64 {
        first_tick_at_or_after(self.duration_s, period_s)
    }

    /// Number of fault windows: one per fault, one per pulse of an intermittent one.
    pub fn window_count(&self) -> usize {
        self.faults
            .iter()
            .map(|f| match f {
                Fault::Intermittent { pulses, .. } => pulses.len(),
                _ => 1,
            })
            .sum()
    }

    /// Checks that the schedule can run at `period_s` and that every number is within
    /// its physical bound ([`crate::limits`]). The voltage it commands is checked
    /// against an output range by [`crate::output::check_output`].
    pub fn validate(&self, period_s: f64) -> Result<(), ScheduleError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(bad(
                "period_s",
                period_s,
                "the loop period must be a finite number of seconds greater than 0",
            ));
        }
        let d = self.duration_s;
        if !(d.is_finite() && d > 0.0) {
            return Err(bad(
                "duration_s",
                d,
                "must be a finite number of seconds greater than 0",
            ));
        }
        if d < period_s {
            return Err(bad(
                "duration_s",
                d,
                format!("shorter than one loop period ({period_s} s)"),
            ));
        }
        if d > MAX_DURATION_S {
            return Err(bad(
                "duration_s",
                d,
                format!("longer than the limit of {MAX_DURATION_S} s (one day)"),
            ));
        }
        let windows = self.window_count();
        if windows > MAX_FAULT_WINDOWS {
            return Err(bad(
                "faults",
                format!("{windows} fault windows"),
                format!(
                    "more than {MAX_FAULT_WINDOWS} fault windows (one per fault, one per pulse)"
                ),
            ));
        }
        if let Some(v) = self.voltage_v
            && !v.is_finite()
        {
            return Err(bad("voltage_v", v, "must be a finite number of volts"));
        }
        for (i, fault) in self.faults.iter().enumerate() {
            let key = |k: &str| format!("faults[{i}].{k}");
            let check_start = |k: String, s: f64| -> Result<(), ScheduleError> {
                if !(s.is_finite() && s >= 0.0) {
                    return Err(bad(
                        k,
                        s,
                        "must be a finite number of seconds of at least 0",
                    ));
                }
                if s >= d {
                    return Err(bad(
                        k,
                        s,
                        format!("the fault starts outside the run (duration_s = {d})"),
                    ));
                }
                Ok(())
            };
            // Sizes are bounded by what they act on: rad/s on the sensor, V on the
            // actuator.
            let (offset_max, slope_max, unit) = match fault.target() {
                Target::Sensor => (
                    MAX_SENSOR_OFFSET_RAD_S,
                    MAX_SENSOR_SLOPE_RAD_S_PER_S,
                    "rad/s",
                ),
                Target::Actuator => (MAX_ACTUATOR_OFFSET_V, MAX_ACTUATOR_SLOPE_V_PER_S, "V"),
            };
            let check_size =
                |k: String, v: f64, max: f64, unit: &str| -> Result<(), ScheduleError> {
                    if !v.is_finite() {
                        return Err(bad(k, v, "must be a finite number"));
                    }
                    if v.abs() > max {
                        return Err(bad(
                            k,
                            v,
                            format!(
                                "beyond the limit of ±{max} {unit} for a {} fault",
                                fault.target().as_str()
                            ),
                        ));
                    }
                    Ok(())
                };
            let check_length = |k: String, start: f64, v: f64| -> Result<(), ScheduleError> {
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(
                        k,
                        v,
                        "must be a finite number of seconds greater than 0",
                    ));
                }
                if v > MAX_DURATION_S {
                    return Err(bad(
                        k,
                        v,
                        format!("longer than the limit of {MAX_DURATION_S} s (one day)"),
                    ));
                }
                // A length so small that start + length rounds to start (1e-261 at
                // 3 s, found by the schedule fuzzing) gives a window that ends where
                // it starts: a fault that never acts, scored as missed.
                let end = start + v;
                if !(end.is_finite() && end > start) {
                    return Err(bad(
                        k,
                        v,
                        format!("too short to end after start_s = {start}"),
                    ));
                }
                Ok(())
            };
            match fault {
                Fault::Abrupt {
                    start_s,
                    end_s,
                    magnitude,
                    ..
                } => {
                    check_start(key("start_s"), *start_s)?;
                    check_end(key("end_s"), *start_s, *end_s)?;
                    check_size(key("magnitude"), *magnitude, offset_max, unit)?;
                }
                Fault::Incipient {
                    start_s,
                    end_s,
                    slope_per_s,
                    ..
                } => {
                    check_start(key("start_s"), *start_s)?;
                    check_end(key("end_s"), *start_s, *end_s)?;
                    check_size(
                        key("slope_per_s"),
                        *slope_per_s,
                        slope_max,
                        &format!("{unit} per s"),
                    )?;
                }
                Fault::Intermittent { pulses, .. } => {
                    if pulses.is_empty() {
                        return Err(bad(
                            key("pulses"),
                            "[]",
                            "an intermittent fault needs at least one pulse",
                        ));
                    }
                    for (j, p) in pulses.iter().enumerate() {
                        let pk = |k: &str| format!("faults[{i}].pulses[{j}].{k}");
                        check_start(pk("start_s"), p.start_s)?;
                        check_length(pk("duration_s"), p.start_s, p.duration_s)?;
                        check_size(pk("magnitude"), p.magnitude, offset_max, unit)?;
                    }
                }
                Fault::Disconnect {
                    start_s,
                    duration_s,
                    ..
                } => {
                    check_start(key("start_s"), *start_s)?;
                    check_length(key("duration_s"), *start_s, *duration_s)?;
                }
            }
        }
        Ok(())
    }
}

fn check_end(key: String, start_s: f64, end_s: Option<f64>) -> Result<(), ScheduleError> {
    match end_s {
        Some(e) if !(e.is_finite() && e > start_s) => Err(bad(
            key,
            e,
            format!("must be a finite time after start_s = {start_s}"),
        )),
        Some(e) if e > MAX_DURATION_S => Err(bad(
            key,
            e,
            format!("later than the limit of {MAX_DURATION_S} s (one day)"),
        )),
        _ => Ok(()),
    }
}
