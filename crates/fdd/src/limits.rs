//! Sane physical bounds on every number a user gives: schedules, fault sizes, bands.
//!
//! Key decision: a number that is finite but absurd (±1e308, found by the audit of
//! issue 12) is refused where it is read, naming its key, instead of being carried
//! into arithmetic that overflows or into a command the card refuses mid-run. The
//! bounds are generous for a lab bench — a real experiment never comes near them —
//! so they only ever catch typos and attacks. The voltage a schedule commands is
//! checked separately and exactly, against the card and `[loop] max_voltage_v`
//! ([`crate::output`]).

/// Longest experiment (s): one day. A longer `duration_s` (schemathesis sent 4e306)
/// overflowed the daemon's deadline arithmetic.
pub const MAX_DURATION_S: f64 = 86_400.0;

/// Largest size of a sensor fault (rad/s), step or pulse: about 9,500 rpm, far above
/// any speed the bench's motor reaches (≈ 8 rad/s at 10 V).
pub const MAX_SENSOR_OFFSET_RAD_S: f64 = 1_000.0;

/// Steepest sensor ramp (rad/s per s).
pub const MAX_SENSOR_SLOPE_RAD_S_PER_S: f64 = 1_000.0;

/// Largest size of an actuator fault (V), step or pulse. Ten times the card's ±10 V:
/// the commanded voltage itself is then checked against the output range.
pub const MAX_ACTUATOR_OFFSET_V: f64 = 100.0;

/// Steepest actuator ramp (V per s).
pub const MAX_ACTUATOR_SLOPE_V_PER_S: f64 = 100.0;

/// Most fault windows in one schedule (one per abrupt, incipient or disconnect
/// fault, one per intermittent pulse). A 64 KiB body holds about 1,300 pulses; the
/// output check evaluates every window, so this bounds its work too.
pub const MAX_FAULT_WINDOWS: usize = 1_000;

/// Widest residual threshold (rad/s), either side of 0: the paper's band is
/// [-0.15, -0.06].
pub const MAX_BAND_RAD_S: f64 = 1_000.0;

/// Most consecutive ticks for `raise_after` / `clear_after`: 1,000,000 ticks, 83 min
/// at 200 Hz.
pub const MAX_ALARM_TICKS: u32 = 1_000_000;

/// Longest arming delay (s), like [`MAX_DURATION_S`].
pub const MAX_ARM_AFTER_S: f64 = MAX_DURATION_S;
