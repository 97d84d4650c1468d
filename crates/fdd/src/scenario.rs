//! The paper's five experiments as schedules (Section 4; PAPER.md "Faults").
//!
//! All faults act on the measured speed at 3 s, in steady state, in 10 s runs. The
//! paper omits two sizes; the defaults chosen here are:
//! - abrupt step: [`ABRUPT_MAGNITUDE_RAD_S`] = 0.5 rad/s (about 10 % of the 4.97 rad/s
//!   steady speed at 6 V, large against the band's 0.09 rad/s width);
//! - incipient ramp: [`INCIPIENT_SLOPE_RAD_S_PER_S`] = 0.12 rad/s per second, which the
//!   paper's band catches about 0.5 s after onset, as in its Figure 6.

use std::fmt;
use std::str::FromStr;

use crate::{Fault, Pulse, Schedule, Target};

/// Length of each of the paper's runs (s).
pub const RUN_DURATION_S: f64 = 10.0;
/// Onset of every fault in the paper (s).
pub const FAULT_START_S: f64 = 3.0;
/// Default abrupt step (rad/s); the paper does not give its size.
pub const ABRUPT_MAGNITUDE_RAD_S: f64 = 0.5;
/// Default incipient slope (rad/s per s); the paper does not give it.
pub const INCIPIENT_SLOPE_RAD_S_PER_S: f64 = 0.12;

/// One of the paper's experiments.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scenario {
    /// No fault (Figure 4).
    FaultFree,
    /// A sensor step from 3 s (Figure 5).
    Abrupt,
    /// A sensor ramp from 3 s (Figure 6).
    Incipient,
    /// Sensor pulses of 1, 1.5 and 2 rad/s at 3, 5 and 7 s, 0.25 s each (Figure 7).
    Intermittent,
    /// The sensor disconnected at 3 s for 1 s (Figure 8).
    SensorFailure,
}

impl Scenario {
    /// All five, in the paper's order.
    pub const ALL: [Scenario; 5] = [
        Scenario::FaultFree,
        Scenario::Abrupt,
        Scenario::Incipient,
        Scenario::Intermittent,
        Scenario::SensorFailure,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Scenario::FaultFree => "fault-free",
            Scenario::Abrupt => "abrupt",
            Scenario::Incipient => "incipient",
            Scenario::Intermittent => "intermittent",
            Scenario::SensorFailure => "sensor-failure",
        }
    }

    /// The schedule; `voltage_v: None` applies the configuration's voltage (6 V in the
    /// paper's configuration).
    pub fn schedule(self) -> Schedule {
        let target = Target::Sensor;
        let faults = match self {
            Scenario::FaultFree => vec![],
            Scenario::Abrupt => vec![Fault::Abrupt {
                target,
                start_s: FAULT_START_S,
                end_s: None,
                magnitude: ABRUPT_MAGNITUDE_RAD_S,
            }],
            Scenario::Incipient => vec![Fault::Incipient {
                target,
                start_s: FAULT_START_S,
                end_s: None,
                slope_per_s: INCIPIENT_SLOPE_RAD_S_PER_S,
            }],
            Scenario::Intermittent => vec![Fault::Intermittent {
                target,
                pulses: [(3.0, 1.0), (5.0, 1.5), (7.0, 2.0)]
                    .into_iter()
                    .map(|(start_s, magnitude)| Pulse {
                        start_s,
                        duration_s: 0.25,
                        magnitude,
                    })
                    .collect(),
            }],
            Scenario::SensorFailure => vec![Fault::Disconnect {
                target,
                start_s: FAULT_START_S,
                duration_s: 1.0,
            }],
        };
        Schedule {
            duration_s: RUN_DURATION_S,
            voltage_v: None,
            faults,
        }
    }
}

impl fmt::Display for Scenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown scenario name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown scenario `{0}`; the scenarios are fault-free, abrupt, incipient, intermittent, sensor-failure"
)]
pub struct UnknownScenario(pub String);

impl FromStr for Scenario {
    type Err = UnknownScenario;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Scenario::ALL
            .into_iter()
            .find(|sc| sc.name() == s)
            .ok_or_else(|| UnknownScenario(s.to_string()))
    }
}
