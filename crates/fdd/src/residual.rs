//! Residual evaluation: the threshold band and the alarm state machines.
//!
//! The paper raises an alarm when `r > upper` or `r < lower` (its band is
//! [-0.15, -0.06]). Here an alarm is raised after `raise_after` consecutive
//! out-of-band ticks and cleared after `clear_after` consecutive in-band ticks, so a
//! single noisy sample can be tolerated when the user asks for it; `raise_after = 1`
//! is the paper's plain crossing. Nothing is raised before `arm_after_s`: an
//! experiment starts from rest, and with model mismatch the residual needs a moment to
//! settle into its band.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::limits::{MAX_ALARM_TICKS, MAX_ARM_AFTER_S, MAX_BAND_RAD_S};

/// Which side of the band a residual sample is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// `r > upper`.
    Upper,
    /// `r < lower`.
    Lower,
}

impl Side {
    /// `"upper"` or `"lower"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Upper => "upper",
            Side::Lower => "lower",
        }
    }
}

/// The threshold band `[lower, upper]` on the residual (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Band {
    /// Lower threshold.
    pub lower: f64,
    /// Upper threshold.
    pub upper: f64,
}

impl Band {
    /// The side a residual falls on, or `None` inside the band (edges included).
    #[inline]
    pub fn classify(&self, r: f64) -> Option<Side> {
        if r > self.upper {
            Some(Side::Upper)
        } else if r < self.lower {
            Some(Side::Lower)
        } else {
            None
        }
    }
}

/// Settings of the residual alarm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AlarmConfig {
    /// The band.
    pub band: Band,
    /// Consecutive out-of-band ticks that raise an alarm (≥ 1).
    pub raise_after: u32,
    /// Consecutive in-band ticks that clear it (≥ 1).
    pub clear_after: u32,
    /// Seconds from the start during which nothing is raised (≥ 0).
    pub arm_after_s: f64,
}

/// An invalid alarm setting; the message names the key and the value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AlarmConfigError {
    /// A threshold is NaN or infinite.
    #[error("{name} = {value}: must be a finite number")]
    NotFinite {
        /// `upper` or `lower`.
        name: &'static str,
        /// The value.
        value: f64,
    },
    /// `lower >= upper`.
    #[error("lower = {lower} is not below upper = {upper}: the band would be empty")]
    EmptyBand {
        /// Lower threshold.
        lower: f64,
        /// Upper threshold.
        upper: f64,
    },
    /// A count of zero.
    #[error("{name} = 0: must be at least 1 tick")]
    ZeroCount {
        /// `raise_after` or `clear_after`.
        name: &'static str,
    },
    /// A negative or non-finite arming delay.
    #[error("arm_after_s = {0}: must be a finite number of seconds of at least 0")]
    ArmAfter(f64),
    /// A finite value beyond its physical bound ([`crate::limits`]).
    #[error("{name} = {value}: beyond the limit of {limit} {unit}")]
    TooLarge {
        /// `upper`, `lower`, `raise_after`, `clear_after` or `arm_after_s`.
        name: &'static str,
        /// The value.
        value: f64,
        /// The bound (in magnitude).
        limit: f64,
        /// Its unit.
        unit: &'static str,
    },
}

impl AlarmConfigError {
    /// The setting at fault, as the configuration and the REST API name it (an
    /// empty band is blamed on `lower`, the one its message names first).
    pub fn field(&self) -> &'static str {
        match self {
            Self::NotFinite { name, .. }
            | Self::ZeroCount { name }
            | Self::TooLarge { name, .. } => name,
            Self::EmptyBand { .. } => "lower",
            Self::ArmAfter(_) => "arm_after_s",
        }
    }
}

impl AlarmConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), AlarmConfigError> {
        for (name, value) in [("upper", self.band.upper), ("lower", self.band.lower)] {
            if !value.is_finite() {
                return Err(AlarmConfigError::NotFinite { name, value });
            }
        }
        for (name, value) in [("upper", self.band.upper), ("lower", self.band.lower)] {
            if value.abs() > MAX_BAND_RAD_S {
                return Err(AlarmConfigError::TooLarge {
                    name,
                    value,
                    limit: MAX_BAND_RAD_S,
                    unit: "rad/s either side of 0",
                });
            }
        }
        if self.band.lower >= self.band.upper {
            return Err(AlarmConfigError::EmptyBand {
                lower: self.band.lower,
                upper: self.band.upper,
            });
        }
        if self.raise_after == 0 {
            return Err(AlarmConfigError::ZeroCount {
                name: "raise_after",
            });
        }
        if self.clear_after == 0 {
            return Err(AlarmConfigError::ZeroCount {
                name: "clear_after",
            });
        }
        for (name, value) in [
            ("raise_after", self.raise_after),
            ("clear_after", self.clear_after),
        ] {
            if value > MAX_ALARM_TICKS {
                return Err(AlarmConfigError::TooLarge {
                    name,
                    value: f64::from(value),
                    limit: f64::from(MAX_ALARM_TICKS),
                    unit: "ticks",
                });
            }
        }
        if !(self.arm_after_s.is_finite() && self.arm_after_s >= 0.0) {
            return Err(AlarmConfigError::ArmAfter(self.arm_after_s));
        }
        if self.arm_after_s > MAX_ARM_AFTER_S {
            return Err(AlarmConfigError::TooLarge {
                name: "arm_after_s",
                value: self.arm_after_s,
                limit: MAX_ARM_AFTER_S,
                unit: "s",
            });
        }
        Ok(())
    }
}

/// A change of an alarm's state at one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// The alarm was raised; for the residual alarm, by a sample on this side.
    Raised(Option<Side>),
    /// The alarm was cleared.
    Cleared,
}

/// The residual alarm: raise/clear with consecutive-tick counts, armed after a delay.
#[derive(Debug, Clone)]
pub struct ResidualAlarm {
    config: AlarmConfig,
    arm_tick: u64,
    out_of_band: u32,
    in_band: u32,
    active: Option<Side>,
}

impl ResidualAlarm {
    /// A cleared alarm; `period_s` converts `arm_after_s` to ticks.
    pub fn new(config: AlarmConfig, period_s: f64) -> Self {
        Self {
            arm_tick: crate::first_tick_at_or_after(config.arm_after_s, period_s),
            config,
            out_of_band: 0,
            in_band: 0,
            active: None,
        }
    }

    /// Replaces the settings live. The alarm keeps its state; the counts restart.
    pub fn set_config(&mut self, config: AlarmConfig, period_s: f64) {
        self.arm_tick = crate::first_tick_at_or_after(config.arm_after_s, period_s);
        self.config = config;
        self.out_of_band = 0;
        self.in_band = 0;
    }

    /// The settings in force.
    pub fn config(&self) -> &AlarmConfig {
        &self.config
    }

    /// The side of the sample that raised the active alarm, or `None` when cleared.
    #[inline]
    pub fn active(&self) -> Option<Side> {
        self.active
    }

    /// Evaluates the residual of tick `tick` (ticks count from the start).
    #[inline]
    pub fn update(&mut self, tick: u64, r: f64) -> Option<Transition> {
        let side = self.config.band.classify(r);
        match self.active {
            None => {
                if tick < self.arm_tick {
                    self.out_of_band = 0;
                    return None;
                }
                match side {
                    Some(s) => {
                        self.out_of_band += 1;
                        if self.out_of_band >= self.config.raise_after {
                            self.out_of_band = 0;
                            self.in_band = 0;
                            self.active = Some(s);
                            return Some(Transition::Raised(Some(s)));
                        }
                    }
                    None => self.out_of_band = 0,
                }
                None
            }
            Some(_) => {
                match side {
                    None => {
                        self.in_band += 1;
                        if self.in_band >= self.config.clear_after {
                            self.in_band = 0;
                            self.active = None;
                            return Some(Transition::Cleared);
                        }
                    }
                    Some(_) => self.in_band = 0,
                }
                None
            }
        }
    }

    /// Its state as plain numbers: `(arm_tick, out_of_band, in_band, active)`.
    pub(crate) fn parts(&self) -> (u64, u32, u32, Option<Side>) {
        (self.arm_tick, self.out_of_band, self.in_band, self.active)
    }

    /// The alarm [`ResidualAlarm::parts`] described.
    pub(crate) fn from_parts(
        config: AlarmConfig,
        (arm_tick, out_of_band, in_band, active): (u64, u32, u32, Option<Side>),
    ) -> Self {
        Self {
            config,
            arm_tick,
            out_of_band,
            in_band,
            active,
        }
    }

    /// Clears the alarm and its counts.
    pub fn reset(&mut self) {
        self.active = None;
        self.out_of_band = 0;
        self.in_band = 0;
    }
}

/// The "measurement invalid" alarm: raised at once by a NaN or infinite measurement
/// (a broken sensor path is never a matter of tuning), cleared after `clear_after`
/// consecutive valid ones.
#[derive(Debug, Clone)]
pub struct InvalidAlarm {
    clear_after: u32,
    valid: u32,
    active: bool,
}

impl InvalidAlarm {
    /// A cleared alarm.
    pub fn new(clear_after: u32) -> Self {
        Self {
            clear_after,
            valid: 0,
            active: false,
        }
    }

    /// Whether the alarm is raised.
    #[inline]
    pub fn active(&self) -> bool {
        self.active
    }

    /// Changes the clearing count live.
    pub fn set_clear_after(&mut self, clear_after: u32) {
        self.clear_after = clear_after;
    }

    /// Evaluates one measurement's validity.
    #[inline]
    pub fn update(&mut self, valid: bool) -> Option<Transition> {
        if !valid {
            self.valid = 0;
            if !self.active {
                self.active = true;
                return Some(Transition::Raised(None));
            }
            return None;
        }
        if self.active {
            self.valid += 1;
            if self.valid >= self.clear_after {
                self.valid = 0;
                self.active = false;
                return Some(Transition::Cleared);
            }
        }
        None
    }

    /// Its state as plain numbers: `(clear_after, valid, active)`.
    pub(crate) fn parts(&self) -> (u32, u32, bool) {
        (self.clear_after, self.valid, self.active)
    }

    /// The alarm [`InvalidAlarm::parts`] described.
    pub(crate) fn from_parts((clear_after, valid, active): (u32, u32, bool)) -> Self {
        Self {
            clear_after,
            valid,
            active,
        }
    }

    /// Clears the alarm.
    pub fn reset(&mut self) {
        self.active = false;
        self.valid = 0;
    }
}
