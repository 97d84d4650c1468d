//! The voltage a schedule will command, checked before it runs.
//!
//! The card refuses a write outside its output range, and the real-time loop then
//! stops in the safe state (issue 12: `voltage_v` 6 plus an actuator step of 5 V was
//! accepted, and at 0.5 s the card refused 11 V). So a schedule is judged by what it
//! commands, not by its `voltage_v` alone: the experiment's voltage plus every
//! actuator fault, overlapping faults added, a disconnect giving 0 V.
//!
//! Key decision: the check evaluates the very [`FaultInjector`] the loop will run,
//! tick by tick arithmetic included, but only at the ticks where the command can be
//! extreme. Between two consecutive window edges the set of active faults is fixed
//! and the command is linear in the tick (steps are constant, ramps linear), so its
//! extremes lie at the first and the last tick of each such piece. That is at most
//! four evaluations per fault window, whatever the run's length, instead of one per
//! tick of a day-long run.

use std::fmt;

use crate::fault::{Fault, Schedule};
use crate::injector::{FaultInjector, WindowOrigin};

/// The voltages an experiment may command: the card's output range, narrowed to
/// `±max_abs_v` when `[loop] max_voltage_v` is set. Both edges are allowed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputLimits {
    /// The card's lowest output (V).
    pub card_min_v: f64,
    /// The card's highest output (V).
    pub card_max_v: f64,
    /// `[loop] max_voltage_v`: the largest magnitude allowed (V), if set.
    pub max_abs_v: Option<f64>,
}

impl OutputLimits {
    /// No limit at all: [`check_output`] then only measures the command's extremes.
    pub const UNBOUNDED: OutputLimits = OutputLimits {
        card_min_v: f64::NEG_INFINITY,
        card_max_v: f64::INFINITY,
        max_abs_v: None,
    };

    /// The lowest voltage allowed.
    pub fn min_v(&self) -> f64 {
        self.max_abs_v
            .map_or(self.card_min_v, |m| self.card_min_v.max(-m))
    }

    /// The highest voltage allowed.
    pub fn max_v(&self) -> f64 {
        self.max_abs_v
            .map_or(self.card_max_v, |m| self.card_max_v.min(m))
    }

    /// Whether `v` is a number within the limits (edges included).
    pub fn contains(&self, v: f64) -> bool {
        v >= self.min_v() && v <= self.max_v()
    }
}

impl fmt::Display for OutputLimits {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let card = format!(
            "the card's output range [{}, {}] V",
            self.card_min_v, self.card_max_v
        );
        match self.max_abs_v {
            Some(m) if -m > self.card_min_v || m < self.card_max_v => write!(
                f,
                "[{}, {}] V (loop.max_voltage_v = {m} within {card})",
                self.min_v(),
                self.max_v()
            ),
            _ => f.write_str(&card),
        }
    }
}

/// The lowest and highest voltage a schedule commands, and when.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandRange {
    /// Lowest command (V).
    pub min_v: f64,
    /// Its first instant (s from the experiment's start).
    pub min_t_s: f64,
    /// Highest command (V).
    pub max_v: f64,
    /// Its first instant (s).
    pub max_t_s: f64,
}

/// A schedule that would command a voltage outside the limits.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "schedule: {field} = {value}: commands {voltage_v} V at t = {t_s} s ({detail}), outside {limits}; the card would refuse it and the loop would stop"
)]
pub struct OutputError {
    /// The key to change: `voltage_v`, `faults[0].magnitude`,
    /// `faults[1].pulses[2].magnitude`, `faults[3].slope_per_s`.
    pub field: String,
    /// Its value (V, or V per s for a slope).
    pub value: f64,
    /// The voltage commanded (V).
    pub voltage_v: f64,
    /// When (s from the experiment's start).
    pub t_s: f64,
    /// The limits it leaves.
    pub limits: OutputLimits,
    /// How the voltage is made up, in words.
    pub detail: String,
}

/// The schedule key and value a window comes from, for the error.
fn named(faults: &[Fault], origin: WindowOrigin) -> (String, f64) {
    let i = origin.fault;
    match (&faults[i], origin.pulse) {
        (Fault::Abrupt { magnitude, .. }, _) => (format!("faults[{i}].magnitude"), *magnitude),
        (Fault::Incipient { slope_per_s, .. }, _) => {
            (format!("faults[{i}].slope_per_s"), *slope_per_s)
        }
        (Fault::Intermittent { pulses, .. }, Some(j)) => (
            format!("faults[{i}].pulses[{j}].magnitude"),
            pulses[j].magnitude,
        ),
        (fault, _) => (format!("faults[{i}].start_s"), fault.start_s()),
    }
}

/// Checks every voltage a (validated, see [`Schedule::validate`]) schedule commands
/// at `period_s` against `limits`; `default_voltage_v` applies when the schedule
/// has no `voltage_v`. Returns the command's extremes, or an error naming the key
/// that takes it outside: `voltage_v` when the experiment's own voltage is outside,
/// otherwise the active fault that pushes hardest towards the edge crossed.
pub fn check_output(
    schedule: &Schedule,
    default_voltage_v: f64,
    period_s: f64,
    limits: OutputLimits,
) -> Result<CommandRange, OutputError> {
    let u0 = schedule.voltage_v.unwrap_or(default_voltage_v);
    if !limits.contains(u0) {
        return Err(OutputError {
            field: "voltage_v".to_string(),
            value: u0,
            voltage_v: u0,
            t_s: 0.0,
            limits,
            detail: "the experiment's voltage".to_string(),
        });
    }
    let ticks = schedule.ticks(period_s);
    let injector = FaultInjector::new(&schedule.faults, period_s);
    // Every tick where the set of active windows changes, and the run's ends.
    let mut edges: Vec<u64> = vec![0, ticks];
    for w in injector.actuator_windows() {
        edges.extend([w.start_tick().min(ticks), w.end_tick().min(ticks)]);
    }
    edges.sort_unstable();
    edges.dedup();
    let mut range = CommandRange {
        min_v: u0,
        min_t_s: 0.0,
        max_v: u0,
        max_t_s: 0.0,
    };
    // What the loop will write at tick k, computed as the loop computes it.
    let command = |k: u64| injector.truth(k).apply_actuator(u0);
    for piece in edges.windows(2) {
        let (first, last) = (piece[0], piece[1] - 1);
        for k in [first, last] {
            let u = command(k);
            if !limits.contains(u) {
                // A ramp may cross the edge inside the piece: name the first tick
                // outside (the command is monotonic there, so bisect).
                let k = if k == last && limits.contains(command(first)) {
                    let (mut inside, mut outside) = (first, last);
                    while outside - inside > 1 {
                        let mid = inside + (outside - inside) / 2;
                        if limits.contains(command(mid)) {
                            inside = mid;
                        } else {
                            outside = mid;
                        }
                    }
                    outside
                } else {
                    k
                };
                let (u, t_s) = (command(k), k as f64 * period_s);
                return Err(blame(&schedule.faults, &injector, k, u0, u, t_s, limits));
            }
            let t_s = k as f64 * period_s;
            if u < range.min_v {
                (range.min_v, range.min_t_s) = (u, t_s);
            }
            if u > range.max_v {
                (range.max_v, range.max_t_s) = (u, t_s);
            }
        }
    }
    Ok(range)
}

/// The error for command `u` at tick `k`: the active fault contributing most in the
/// direction of the edge crossed.
fn blame(
    faults: &[Fault],
    injector: &FaultInjector,
    k: u64,
    u0: f64,
    u: f64,
    t_s: f64,
    limits: OutputLimits,
) -> OutputError {
    let sign = if u > limits.max_v() { 1.0 } else { -1.0 };
    let active: Vec<((String, f64), f64)> = injector
        .actuator_windows()
        .filter_map(|w| w.offset_at(k).map(|o| (named(faults, w.origin()), o)))
        .collect();
    let culprit = active
        .iter()
        .filter(|(_, o)| o * sign > 0.0)
        .max_by(|a, b| (a.1 * sign).total_cmp(&(b.1 * sign)));
    let faults = active
        .iter()
        .map(|((field, _), o)| format!("{field} {o:+} V"))
        .collect::<Vec<_>>()
        .join(", ");
    OutputError {
        // Non-finite arithmetic with nothing to blame: the experiment's voltage.
        field: culprit.map_or_else(|| "voltage_v".to_string(), |((field, _), _)| field.clone()),
        value: culprit.map_or(u0, |((_, value), _)| *value),
        voltage_v: u,
        t_s,
        limits,
        detail: format!("voltage_v {u0} V plus the actuator faults active then: {faults}"),
    }
}
