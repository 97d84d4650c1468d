//! CUSUM: a two-sided cumulative sum on the standardised residual (Page's test;
//! Basseville & Nikiforov, *Detection of Abrupt Changes*, §2.2).
//!
//! A band must sit far out in the noise to keep false alarms away, so a small or
//! slow fault waits until it crosses it. CUSUM adds up the evidence instead: every
//! tick, the standardised residual `z = (r − mean)/σ` less a drift `k`, so that
//! noise (mean 0) drains the sums and a shift of more than `k` σ fills one of them.
//!
//! Key decision: **the recursion exactly as stated, capped at `2h`**:
//! `g⁺ = min(2h, max(0, g⁺ + z − k))`, `g⁻ = min(2h, max(0, g⁻ − z − k))`. An
//! upper alarm is raised at the first tick with `g⁺ > h` and cleared at the first
//! later tick with `g⁺ = 0` (the lower likewise with `g⁻`); the cap lets an alarm
//! clear soon after its cause ends instead of draining a sum that grew for hours.
//! Both sums are 0 before the arming tick (`[residual] arm_after_s`) and start
//! from 0 there; a NaN residual leaves them unchanged. The two sides are two
//! alarms: for a moment both can be raised (a large step down drains `g⁺` more
//! slowly than it fills `g⁻` when `|z| > 3k`).
//!
//! `update` does a few floating-point operations and never allocates.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::residual::Side;

/// A CUSUM's settings: the residual's fault-free statistics and the test's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CusumConfig {
    /// The residual's fault-free standard deviation (rad/s).
    pub sigma_rad_s: f64,
    /// The residual's fault-free mean (rad/s).
    pub mean_rad_s: f64,
    /// The drift `k`, in σ: shifts smaller than this are not accumulated.
    pub drift_k: f64,
    /// The threshold `h`, in σ.
    pub threshold_h: f64,
}

/// A setting a CUSUM cannot run with, naming it.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CusumError {
    /// `sigma_rad_s` is not a positive finite number.
    #[error("sigma_rad_s = {0}: must be a finite number greater than 0")]
    Sigma(f64),
    /// `mean_rad_s` is not finite.
    #[error("mean_rad_s = {0}: must be a finite number")]
    Mean(f64),
    /// `drift_k` is negative or not finite.
    #[error("drift_k = {0}: must be a finite number of at least 0 (in σ)")]
    Drift(f64),
    /// `threshold_h` is not a positive finite number.
    #[error("threshold_h = {0}: must be a finite number greater than 0 (in σ)")]
    Threshold(f64),
}

impl CusumError {
    /// The setting at fault.
    pub fn field(&self) -> &'static str {
        match self {
            CusumError::Sigma(_) => "sigma_rad_s",
            CusumError::Mean(_) => "mean_rad_s",
            CusumError::Drift(_) => "drift_k",
            CusumError::Threshold(_) => "threshold_h",
        }
    }
}

impl CusumConfig {
    /// Checks every setting.
    pub fn validate(&self) -> Result<(), CusumError> {
        if !(self.sigma_rad_s.is_finite() && self.sigma_rad_s > 0.0) {
            return Err(CusumError::Sigma(self.sigma_rad_s));
        }
        if !self.mean_rad_s.is_finite() {
            return Err(CusumError::Mean(self.mean_rad_s));
        }
        if !(self.drift_k.is_finite() && self.drift_k >= 0.0) {
            return Err(CusumError::Drift(self.drift_k));
        }
        if !(self.threshold_h.is_finite() && self.threshold_h > 0.0) {
            return Err(CusumError::Threshold(self.threshold_h));
        }
        Ok(())
    }
}

/// One side's alarm changing at a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Edge {
    /// Raised at this tick.
    Raised,
    /// Cleared at this tick.
    Cleared,
}

/// What one tick did to the two alarms: `[upper, lower]`.
pub type CusumEdges = [Option<Edge>; 2];

/// The two-sided CUSUM and its two alarms.
#[derive(Debug, Clone)]
pub struct Cusum {
    config: CusumConfig,
    arm_tick: u64,
    /// `g⁺`, `g⁻` (σ).
    g: [f64; 2],
    /// The tick after each sum was last 0 (the arming tick at first): where its
    /// current climb began, the change-time estimate.
    climb_from: [u64; 2],
    raised: [bool; 2],
}

impl Cusum {
    /// A CUSUM armed from tick `arm_tick` on (settings checked by the caller with
    /// [`CusumConfig::validate`]).
    pub fn new(config: CusumConfig, arm_tick: u64) -> Self {
        Self {
            config,
            arm_tick,
            g: [0.0; 2],
            climb_from: [arm_tick; 2],
            raised: [false; 2],
        }
    }

    /// Back to the state at construction, armed from `arm_tick`: an experiment's
    /// start.
    pub fn reset(&mut self, arm_tick: u64) {
        *self = Self::new(self.config, arm_tick);
    }

    /// Moves the arming tick (the arming delay changed live); the sums stand.
    pub fn set_arm_tick(&mut self, arm_tick: u64) {
        self.arm_tick = arm_tick;
    }

    /// Evaluates the residual `r` (rad/s) of tick `tick`: which alarms changed.
    #[inline]
    pub fn update(&mut self, tick: u64, r: f64) -> CusumEdges {
        if tick < self.arm_tick || r.is_nan() {
            return [None, None];
        }
        let c = &self.config;
        let z = (r - c.mean_rad_s) / c.sigma_rad_s;
        let cap = 2.0 * c.threshold_h;
        let steps = [z - c.drift_k, -z - c.drift_k];
        let mut edges = [None, None];
        for side in 0..2 {
            let g = (self.g[side] + steps[side]).max(0.0).min(cap);
            self.g[side] = g;
            if g == 0.0 {
                self.climb_from[side] = tick + 1;
            }
            if !self.raised[side] && g > c.threshold_h {
                self.raised[side] = true;
                edges[side] = Some(Edge::Raised);
            } else if self.raised[side] && g == 0.0 {
                self.raised[side] = false;
                edges[side] = Some(Edge::Cleared);
            }
        }
        edges
    }

    /// `g⁺` and `g⁻` now (σ).
    pub fn statistics(&self) -> [f64; 2] {
        self.g
    }

    /// The change-time estimate of each side's current climb (upper, lower): the
    /// tick after its sum was last 0, where the evidence began to add up.
    pub fn onset_ticks(&self) -> [u64; 2] {
        self.climb_from
    }

    /// Whether the upper, the lower alarm is raised.
    pub fn raised(&self) -> [bool; 2] {
        self.raised
    }

    /// The sides raised, upper first.
    pub fn sides(&self) -> impl Iterator<Item = Side> + '_ {
        [Side::Upper, Side::Lower]
            .into_iter()
            .zip(self.raised)
            .filter_map(|(s, r)| r.then_some(s))
    }

    /// The settings.
    pub fn config(&self) -> &CusumConfig {
        &self.config
    }
}
