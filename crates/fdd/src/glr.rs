//! GLR for a ramp: the generalised likelihood ratio of "a ramp started at some
//! tick `j` in the last `window` ticks" against "no fault", on the standardised
//! residual `z = (r − mean)/σ` (Gustafsson, *Adaptive Filtering and Change
//! Detection*, §6; Basseville & Nikiforov, §4.2). An incipient fault is a ramp in
//! the residual; a band sees it only once it has grown past the band.
//!
//! At tick `k`, for each onset `j` from `max(arming tick, k − window + 1)` to `k`,
//! with the ramp's shape `mᵢ = i − j + 1`:
//! `g_j = (Σᵢ mᵢ zᵢ)² / (2 Σᵢ mᵢ²)`, and `g = max_j g_j`. The maximising `j` is the
//! onset estimate, and `Σ mᵢ zᵢ / Σ mᵢ²` the least-squares slope (σ per tick).
//!
//! Key decision: **each onset keeps its own running sum** `S = Σ mᵢ zᵢ`, updated
//! `S += L·z` each tick, in a ring of `window` slots allocated once: no allocation
//! per tick, `O(window)` work, and no prefix sums that grow with the run and lose
//! precision after days of monitoring. An onset's length `L` is its place in the
//! ring (the newest has 1), and `1 / (2 Σ mᵢ²)` (with `Σ mᵢ² = L(L+1)(2L+1)/6`) is
//! a table made with the ring, so the scan is multiplications on two contiguous
//! runs of memory (criterion: `sequential/glr_ramp_400`). Raised at the first tick with `g > threshold` (its side the
//! sign of the maximising sum), cleared after `clear_after` consecutive ticks with
//! `g ≤ threshold`. A NaN residual is skipped: no onset starts there and no sum
//! moves.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::residual::{Side, Transition};

/// The largest window (ticks): 20 s at 5 ms. The work per tick is linear in it.
pub const MAX_WINDOW: usize = 4096;

/// A ramp GLR's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GlrRampConfig {
    /// The residual's fault-free standard deviation (rad/s).
    pub sigma_rad_s: f64,
    /// The residual's fault-free mean (rad/s).
    pub mean_rad_s: f64,
    /// How many onsets are considered: the last `window` ticks.
    pub window: usize,
    /// The alarm's threshold on `g`.
    pub threshold: f64,
    /// Consecutive ticks with `g ≤ threshold` that clear the alarm.
    pub clear_after: u32,
}

/// A setting a ramp GLR cannot run with, naming it.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GlrError {
    /// `sigma_rad_s` is not a positive finite number.
    #[error("sigma_rad_s = {0}: must be a finite number greater than 0")]
    Sigma(f64),
    /// `mean_rad_s` is not finite.
    #[error("mean_rad_s = {0}: must be a finite number")]
    Mean(f64),
    /// `window` is 0 or too large.
    #[error("window = {0}: must be 1..={MAX_WINDOW} ticks")]
    Window(usize),
    /// `threshold` is not a positive finite number.
    #[error("threshold = {0}: must be a finite number greater than 0")]
    Threshold(f64),
    /// `clear_after` is 0.
    #[error("clear_after = 0: must be at least 1 tick")]
    ClearAfter,
}

impl GlrError {
    /// The setting at fault.
    pub fn field(&self) -> &'static str {
        match self {
            GlrError::Sigma(_) => "sigma_rad_s",
            GlrError::Mean(_) => "mean_rad_s",
            GlrError::Window(_) => "window",
            GlrError::Threshold(_) => "threshold",
            GlrError::ClearAfter => "clear_after",
        }
    }
}

impl GlrRampConfig {
    /// Checks every setting.
    pub fn validate(&self) -> Result<(), GlrError> {
        if !(self.sigma_rad_s.is_finite() && self.sigma_rad_s > 0.0) {
            return Err(GlrError::Sigma(self.sigma_rad_s));
        }
        if !self.mean_rad_s.is_finite() {
            return Err(GlrError::Mean(self.mean_rad_s));
        }
        if !(1..=MAX_WINDOW).contains(&self.window) {
            return Err(GlrError::Window(self.window));
        }
        if !(self.threshold.is_finite() && self.threshold > 0.0) {
            return Err(GlrError::Threshold(self.threshold));
        }
        if self.clear_after == 0 {
            return Err(GlrError::ClearAfter);
        }
        Ok(())
    }
}

/// The best ramp at a tick: the test statistic and what it estimates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RampEstimate {
    /// `g`, the largest log-likelihood ratio over the onsets.
    pub g: f64,
    /// The onset estimate: the tick of the maximising `j`.
    pub onset_tick: u64,
    /// The slope estimate (rad/s per tick): `σ · Σ mᵢ zᵢ / Σ mᵢ²`.
    pub slope_rad_s_per_tick: f64,
    /// The side of the ramp: the sign of its sum.
    pub side: Side,
}

/// `Σ_{n=1}^{L} n²`.
#[inline]
fn sum_of_squares(l: f64) -> f64 {
    l * (l + 1.0) * (2.0 * l + 1.0) / 6.0
}

/// The ramp GLR and its alarm.
#[derive(Debug, Clone)]
pub struct GlrRamp {
    config: GlrRampConfig,
    arm_tick: u64,
    /// The onsets in the window, a ring: their tick and sum `S`.
    onset: Box<[u64]>,
    sum: Box<[f64]>,
    /// `1 / (2 Σ_{n=1}^{L} n²)` at index `L − 1`.
    inv_two_sq: Box<[f64]>,
    /// The oldest onset's slot and how many are kept.
    first: usize,
    kept: usize,
    best: Option<RampEstimate>,
    raised: Option<Side>,
    below: u32,
}

impl GlrRamp {
    /// A ramp GLR armed from tick `arm_tick` on (settings checked by the caller
    /// with [`GlrRampConfig::validate`]). Its window is allocated here, once.
    pub fn new(config: GlrRampConfig, arm_tick: u64) -> Self {
        let n = config.window.clamp(1, MAX_WINDOW);
        Self {
            config,
            arm_tick,
            onset: vec![0; n].into_boxed_slice(),
            sum: vec![0.0; n].into_boxed_slice(),
            inv_two_sq: (1..=n)
                .map(|l| 1.0 / (2.0 * sum_of_squares(l as f64)))
                .collect(),
            first: 0,
            kept: 0,
            best: None,
            raised: None,
            below: 0,
        }
    }

    /// Evaluates the residual `r` (rad/s) of tick `tick`: the alarm's transition,
    /// if any.
    #[inline]
    pub fn update(&mut self, tick: u64, r: f64) -> Option<Transition> {
        if tick < self.arm_tick || r.is_nan() {
            return None;
        }
        let n = self.onset.len();
        // Onsets older than the window leave; a full ring gives up its oldest.
        let oldest = (tick + 1).saturating_sub(n as u64);
        while self.kept > 0 && self.onset[self.first] < oldest {
            self.first = (self.first + 1) % n;
            self.kept -= 1;
        }
        if self.kept == n {
            self.first = (self.first + 1) % n;
            self.kept -= 1;
        }
        let slot = (self.first + self.kept) % n;
        self.onset[slot] = tick;
        self.sum[slot] = 0.0;
        self.kept += 1;

        let z = (r - self.config.mean_rad_s) / self.config.sigma_rad_s;
        // The ring as its two contiguous runs, oldest first: the i-th oldest onset
        // has length kept − i.
        let kept = self.kept;
        let end = self.first + kept;
        let (a, b) = if end <= n {
            (self.first..end, 0..0)
        } else {
            (self.first..n, 0..end - n)
        };
        let mut best_g = f64::NEG_INFINITY;
        let mut best = (slot, 1_usize);
        let mut l = kept;
        for run in [a, b] {
            for s in run {
                let sum = self.sum[s] + l as f64 * z;
                self.sum[s] = sum;
                let g = sum * sum * self.inv_two_sq[l - 1];
                if g > best_g {
                    best_g = g;
                    best = (s, l);
                }
                l -= 1;
            }
        }
        let (best_slot, best_l) = best;
        let sum = self.sum[best_slot];
        let side = if sum < 0.0 { Side::Lower } else { Side::Upper };
        self.best = Some(RampEstimate {
            g: best_g,
            onset_tick: self.onset[best_slot],
            slope_rad_s_per_tick: self.config.sigma_rad_s * sum / sum_of_squares(best_l as f64),
            side,
        });

        let over = best_g > self.config.threshold;
        match self.raised {
            None if over => {
                self.raised = Some(side);
                self.below = 0;
                Some(Transition::Raised(Some(side)))
            }
            None => None,
            Some(_) if over => {
                self.below = 0;
                None
            }
            Some(_) => {
                self.below += 1;
                if self.below >= self.config.clear_after {
                    self.raised = None;
                    self.below = 0;
                    Some(Transition::Cleared)
                } else {
                    None
                }
            }
        }
    }

    /// The best ramp at the last tick evaluated (none before the first).
    pub fn estimate(&self) -> Option<RampEstimate> {
        self.best
    }

    /// The side of the raised alarm, if raised.
    pub fn raised(&self) -> Option<Side> {
        self.raised
    }

    /// The settings.
    pub fn config(&self) -> &GlrRampConfig {
        &self.config
    }
}
