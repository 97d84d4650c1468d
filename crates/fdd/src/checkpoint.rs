//! A detector's whole state between two ticks, as plain numbers: what a recording
//! keeps so that the estimate, the residual and the alarms can be recomputed from
//! the measurements alone.
//!
//! Key decision: a checkpoint is taken *before* a tick and holds everything the
//! step reads (the estimate, the tick count, both alarms with their settings and
//! counts), but not the fault schedule: a replay from a checkpoint is given each
//! tick's [`FaultTruth`] as it was recorded ([`crate::Detector::step_with`]), so it
//! needs no schedule and reproduces the online tick bit for bit. Its byte form
//! ([`DetectorState::to_bytes`]) is fixed-size little-endian, written and read in
//! one place.
//!
//! [`FaultTruth`]: crate::FaultTruth

use crate::{AlarmConfig, Band, Side};

/// Everything a [`crate::Detector`] carries from one tick to the next, faults aside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorState {
    /// The estimate `x̂[k]` (`[Ia in A, ω in rad/s]`).
    pub x_hat: [f64; 2],
    /// The next tick's index `k`.
    pub tick: u64,
    /// The residual alarm's settings.
    pub alarm: AlarmConfig,
    /// The first tick at which the residual alarm may raise.
    pub arm_tick: u64,
    /// Consecutive out-of-band ticks counted towards raising.
    pub out_of_band: u32,
    /// Consecutive in-band ticks counted towards clearing.
    pub in_band: u32,
    /// The side of the raised residual alarm, if raised.
    pub residual_active: Option<Side>,
    /// Consecutive valid ticks counted towards clearing the invalid alarm.
    pub valid: u32,
    /// Ticks of valid measurement that clear the invalid alarm.
    pub invalid_clear_after: u32,
    /// Whether the measurement-invalid alarm is raised.
    pub invalid_active: bool,
}

/// A byte form that is not a [`DetectorState`]: of another length, or with a value
/// no detector holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("not a detector checkpoint: {0}")]
pub struct BadCheckpoint(pub &'static str);

impl DetectorState {
    /// The length of [`DetectorState::to_bytes`].
    pub const BYTES: usize = 8 * 2 + 8 + 8 * 3 + 4 * 2 + 8 + 4 * 2 + 1 + 4 * 2 + 1;

    /// Whether two states are the same bit for bit (floats by their bit patterns,
    /// unlike `==`): a replay that continues from one reproduces the other's next
    /// tick exactly. Without serializing either: the recorder asks every tick.
    pub fn same_bits(&self, other: &DetectorState) -> bool {
        let f = |a: f64, b: f64| a.to_bits() == b.to_bits();
        let (a, b) = (self, other);
        f(a.x_hat[0], b.x_hat[0])
            && f(a.x_hat[1], b.x_hat[1])
            && a.tick == b.tick
            && f(a.alarm.band.lower, b.alarm.band.lower)
            && f(a.alarm.band.upper, b.alarm.band.upper)
            && f(a.alarm.arm_after_s, b.alarm.arm_after_s)
            && a.alarm.raise_after == b.alarm.raise_after
            && a.alarm.clear_after == b.alarm.clear_after
            && a.arm_tick == b.arm_tick
            && a.out_of_band == b.out_of_band
            && a.in_band == b.in_band
            && a.residual_active == b.residual_active
            && a.valid == b.valid
            && a.invalid_clear_after == b.invalid_clear_after
            && a.invalid_active == b.invalid_active
    }

    /// The fixed little-endian byte form (f64 as their bit patterns: lossless).
    pub fn to_bytes(&self) -> [u8; Self::BYTES] {
        let mut out = [0u8; Self::BYTES];
        let mut at = 0;
        let mut put = |b: &[u8]| {
            out[at..at + b.len()].copy_from_slice(b);
            at += b.len();
        };
        put(&self.x_hat[0].to_le_bytes());
        put(&self.x_hat[1].to_le_bytes());
        put(&self.tick.to_le_bytes());
        put(&self.alarm.band.lower.to_le_bytes());
        put(&self.alarm.band.upper.to_le_bytes());
        put(&self.alarm.arm_after_s.to_le_bytes());
        put(&self.alarm.raise_after.to_le_bytes());
        put(&self.alarm.clear_after.to_le_bytes());
        put(&self.arm_tick.to_le_bytes());
        put(&self.out_of_band.to_le_bytes());
        put(&self.in_band.to_le_bytes());
        put(&[match self.residual_active {
            None => 0,
            Some(Side::Upper) => 1,
            Some(Side::Lower) => 2,
        }]);
        put(&self.valid.to_le_bytes());
        put(&self.invalid_clear_after.to_le_bytes());
        put(&[u8::from(self.invalid_active)]);
        out
    }

    /// The state [`DetectorState::to_bytes`] wrote.
    pub fn from_bytes(b: &[u8]) -> Result<Self, BadCheckpoint> {
        if b.len() != Self::BYTES {
            return Err(BadCheckpoint("wrong length"));
        }
        let mut at = 0;
        let mut take = |n: usize| {
            let s = &b[at..at + n];
            at += n;
            s
        };
        let f64_ = |s: &[u8]| f64::from_le_bytes(s.try_into().unwrap_or_default());
        let u64_ = |s: &[u8]| u64::from_le_bytes(s.try_into().unwrap_or_default());
        let u32_ = |s: &[u8]| u32::from_le_bytes(s.try_into().unwrap_or_default());
        let x0 = f64_(take(8));
        let x1 = f64_(take(8));
        let tick = u64_(take(8));
        let lower = f64_(take(8));
        let upper = f64_(take(8));
        let arm_after_s = f64_(take(8));
        let raise_after = u32_(take(4));
        let clear_after = u32_(take(4));
        let arm_tick = u64_(take(8));
        let out_of_band = u32_(take(4));
        let in_band = u32_(take(4));
        let residual_active = match take(1)[0] {
            0 => None,
            1 => Some(Side::Upper),
            2 => Some(Side::Lower),
            _ => return Err(BadCheckpoint("residual alarm side")),
        };
        let valid = u32_(take(4));
        let invalid_clear_after = u32_(take(4));
        let invalid_active = match take(1)[0] {
            0 => false,
            1 => true,
            _ => return Err(BadCheckpoint("invalid alarm flag")),
        };
        Ok(Self {
            x_hat: [x0, x1],
            tick,
            alarm: AlarmConfig {
                band: Band { lower, upper },
                raise_after,
                clear_after,
                arm_after_s,
            },
            arm_tick,
            out_of_band,
            in_band,
            residual_active,
            valid,
            invalid_clear_after,
            invalid_active,
        })
    }
}
