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
//! `S += L·z` each tick (`L` the onset's length so far), in a buffer allocated
//! once: no allocation per tick, `O(window)` work, and no prefix sums that grow
//! with the run and lose precision after days of monitoring. The live onsets are
//! one contiguous run, oldest first (the buffer holds two windows and moves the
//! live run back to its front when it reaches the end, once a window of ticks), so
//! the lengths and `1 / (2 Σ mᵢ²)` (with `Σ mᵢ² = L(L+1)(2L+1)/6`) are read from
//! two tables in the same order, and the tick's work is a plain maximum the
//! compiler vectorises. **Which onset maximises is found only when asked**
//! ([`GlrRamp::estimate`]) or at a raise (the side is the sign of its sum): the
//! same products over the same sums, so it finds the very maximum the tick saw
//! (criterion: `sequential/glr_ramp_400`). Raised at the first tick with
//! `g > threshold`, cleared after `clear_after` consecutive ticks with
//! `g ≤ threshold`. A NaN residual is skipped: no onset starts there and no sum
//! moves.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::cusum::Edge;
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
    /// The onsets' ticks and sums `S`, two windows long; the live ones are
    /// `start..end`, oldest first.
    onset: Box<[u64]>,
    sum: Box<[f64]>,
    /// At index `window − L`: `L` and `1 / (2 Σ_{n=1}^{L} n²)`, so that the live
    /// onsets (lengths `kept … 1`) read `window − kept ..` in their own order.
    length_rev: Box<[f64]>,
    inv_two_sq_rev: Box<[f64]>,
    start: usize,
    end: usize,
    /// `g` at the last tick evaluated.
    g: Option<f64>,
    hold: Hysteresis,
    side: Side,
}

impl GlrRamp {
    /// A ramp GLR armed from tick `arm_tick` on (settings checked by the caller
    /// with [`GlrRampConfig::validate`]). Its buffers are allocated here, once.
    pub fn new(config: GlrRampConfig, arm_tick: u64) -> Self {
        let n = config.window.clamp(1, MAX_WINDOW);
        let length_rev: Box<[f64]> = (0..n).map(|i| (n - i) as f64).collect();
        let inv_two_sq_rev = length_rev
            .iter()
            .map(|&l| 1.0 / (2.0 * sum_of_squares(l)))
            .collect();
        Self {
            config,
            arm_tick,
            onset: vec![0; 2 * n].into_boxed_slice(),
            sum: vec![0.0; 2 * n].into_boxed_slice(),
            length_rev,
            inv_two_sq_rev,
            start: 0,
            end: 0,
            g: None,
            hold: Hysteresis::new(config.threshold, config.clear_after),
            side: Side::Upper,
        }
    }

    /// Back to the state at construction (no onsets, cleared), armed from
    /// `arm_tick`: an experiment's start. Allocates nothing.
    pub fn reset(&mut self, arm_tick: u64) {
        self.arm_tick = arm_tick;
        self.start = 0;
        self.end = 0;
        self.g = None;
        self.hold = Hysteresis::new(self.config.threshold, self.config.clear_after);
    }

    /// Moves the arming tick (the arming delay changed live); the state stands.
    pub fn set_arm_tick(&mut self, arm_tick: u64) {
        self.arm_tick = arm_tick;
    }

    /// Evaluates the residual `r` (rad/s) of tick `tick`: the alarm's transition,
    /// if any.
    #[inline]
    pub fn update(&mut self, tick: u64, r: f64) -> Option<Transition> {
        if tick < self.arm_tick || r.is_nan() {
            return None;
        }
        let n = self.length_rev.len();
        // Onsets older than the window leave; a full window gives up its oldest.
        let oldest = (tick + 1).saturating_sub(n as u64);
        while self.start < self.end && self.onset[self.start] < oldest {
            self.start += 1;
        }
        if self.end - self.start == n {
            self.start += 1;
        }
        if self.end == self.onset.len() {
            self.onset.copy_within(self.start..self.end, 0);
            self.sum.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        self.onset[self.end] = tick;
        self.sum[self.end] = 0.0;
        self.end += 1;

        let z = (r - self.config.mean_rad_s) / self.config.sigma_rad_s;
        let from = n - (self.end - self.start);
        let g = scan(
            &mut self.sum[self.start..self.end],
            &self.length_rev[from..],
            &self.inv_two_sq_rev[from..],
            z,
        );
        self.g = Some(g);

        match self.hold.update(g)? {
            Edge::Raised => {
                self.side = self.estimate().map_or(Side::Upper, |e| e.side);
                Some(Transition::Raised(Some(self.side)))
            }
            Edge::Cleared => Some(Transition::Cleared),
        }
    }

    /// `g` at the last tick evaluated (none before the first).
    pub fn statistic(&self) -> Option<f64> {
        self.g
    }

    /// The best ramp at the last tick evaluated (none before the first): a scan
    /// of the window, the first (oldest) onset among equals.
    pub fn estimate(&self) -> Option<RampEstimate> {
        self.g?;
        let n = self.length_rev.len();
        let from = n - (self.end - self.start);
        let mut best: Option<(f64, usize)> = None;
        for (i, (&s, &inv)) in self.sum[self.start..self.end]
            .iter()
            .zip(&self.inv_two_sq_rev[from..])
            .enumerate()
        {
            let g = s * s * inv;
            if best.is_none_or(|(b, _)| g > b) {
                best = Some((g, i));
            }
        }
        let (g, i) = best?;
        let sum = self.sum[self.start + i];
        let l = self.length_rev[from + i];
        Some(RampEstimate {
            g,
            onset_tick: self.onset[self.start + i],
            slope_rad_s_per_tick: self.config.sigma_rad_s * sum / sum_of_squares(l),
            side: if sum < 0.0 { Side::Lower } else { Side::Upper },
        })
    }

    /// The side of the raised alarm, if raised.
    pub fn raised(&self) -> Option<Side> {
        self.hold.raised().then_some(self.side)
    }

    /// The settings.
    pub fn config(&self) -> &GlrRampConfig {
        &self.config
    }
}

/// `S += L·z` for every onset and the largest `S²/(2 Σ m²)`: four running maxima
/// (lanes the compiler keeps in vector registers) instead of one chain.
#[inline]
fn scan(sum: &mut [f64], length: &[f64], inv_two_sq: &[f64], z: f64) -> f64 {
    const LANES: usize = 4;
    let mut m = [f64::NEG_INFINITY; LANES];
    let mut sums = sum.chunks_exact_mut(LANES);
    let mut lengths = length.chunks_exact(LANES);
    let mut invs = inv_two_sq.chunks_exact(LANES);
    for ((s, l), inv) in (&mut sums).zip(&mut lengths).zip(&mut invs) {
        for lane in 0..LANES {
            let v = s[lane] + l[lane] * z;
            s[lane] = v;
            let g = v * v * inv[lane];
            m[lane] = if g > m[lane] { g } else { m[lane] };
        }
    }
    for ((s, l), inv) in sums
        .into_remainder()
        .iter_mut()
        .zip(lengths.remainder())
        .zip(invs.remainder())
    {
        let v = *s + l * z;
        *s = v;
        let g = v * v * inv;
        m[0] = if g > m[0] { g } else { m[0] };
    }
    m.into_iter()
        .fold(f64::NEG_INFINITY, |a, b| if b > a { b } else { a })
}

/// The GLR's alarm rule on its statistic: raised at the first value above
/// `threshold`, cleared after `clear_after` consecutive values at or below it. Its
/// own type, so that a ladder of thresholds on one statistic
/// (`motorlab evaluate`) applies the very rule the detector does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hysteresis {
    threshold: f64,
    clear_after: u32,
    raised: bool,
    below: u32,
}

impl Hysteresis {
    /// Cleared, at `threshold` with `clear_after` (at least 1 is taken).
    pub fn new(threshold: f64, clear_after: u32) -> Self {
        Self {
            threshold,
            clear_after: clear_after.max(1),
            raised: false,
            below: 0,
        }
    }

    /// One value of the statistic: the edge it makes, if any.
    #[inline]
    pub fn update(&mut self, g: f64) -> Option<Edge> {
        let over = g > self.threshold;
        if !self.raised {
            if over {
                self.raised = true;
                self.below = 0;
                return Some(Edge::Raised);
            }
            return None;
        }
        if over {
            self.below = 0;
            return None;
        }
        self.below += 1;
        if self.below >= self.clear_after {
            self.raised = false;
            self.below = 0;
            return Some(Edge::Cleared);
        }
        None
    }

    /// Whether it is raised.
    pub fn raised(&self) -> bool {
        self.raised
    }
}
