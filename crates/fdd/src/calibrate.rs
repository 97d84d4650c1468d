//! Threshold calibration, the paper's method: from fault-free runs, the residual's
//! extremes once each run has settled, widened by a margin on each side, are the
//! proposed band.
//!
//! Key decision: the margin is a fraction of the residual's fault-free range, but
//! never less than [`MIN_MARGIN_RAD_S`], so that a noiseless simulation (whose
//! residual is one value) still gets a band a sample can sit inside. Samples before
//! the settling time (the observer's start from rest is not its fault-free range)
//! and non-finite residuals (invalid measurements, which have their own alarm) are
//! left out. The runs are folded in one sample at a time ([`Calibrator::add`]), so
//! a caller never holds more than one run in memory.

use serde::Serialize;

/// The smallest margin a proposal adds on each side (rad/s).
pub const MIN_MARGIN_RAD_S: f64 = 0.01;

/// A proposed band, and what it comes from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Proposal {
    /// Proposed lower threshold (rad/s).
    pub lower: f64,
    /// Proposed upper threshold (rad/s).
    pub upper: f64,
    /// The smallest residual seen after settling (rad/s).
    pub residual_min: f64,
    /// The largest.
    pub residual_max: f64,
    /// The margin added on each side (rad/s).
    pub margin_rad_s: f64,
    /// Residual samples the extremes come from.
    pub samples: u64,
}

/// No residual sample counted: every one was before the settling time, or not a
/// number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("no residual sample after settling")]
pub struct NoResidual;

/// The fault-free residual's extremes, gathered sample by sample over any number of
/// runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibrator {
    settle_s: f64,
    margin: f64,
    min: f64,
    max: f64,
    samples: u64,
}

impl Calibrator {
    /// A calibration leaving out the first `settle_s` seconds of each run, with a
    /// margin of `margin` times the residual's range on each side.
    pub fn new(settle_s: f64, margin: f64) -> Self {
        Self {
            settle_s,
            margin,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            samples: 0,
        }
    }

    /// One sample of a fault-free run: `t_s` seconds from the run's start, residual
    /// `r` (rad/s). Counted when `t_s >= settle_s` and `r` is finite.
    pub fn add(&mut self, t_s: f64, r: f64) {
        if t_s >= self.settle_s && r.is_finite() {
            self.min = self.min.min(r);
            self.max = self.max.max(r);
            self.samples += 1;
        }
    }

    /// The residual samples counted so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The band that holds every counted residual with the margin on each side.
    pub fn proposal(&self) -> Result<Proposal, NoResidual> {
        if self.samples == 0 {
            return Err(NoResidual);
        }
        let (lo, hi) = (self.min, self.max);
        let m = (self.margin * (hi - lo)).max(MIN_MARGIN_RAD_S);
        Ok(Proposal {
            lower: lo - m,
            upper: hi + m,
            residual_min: lo,
            residual_max: hi,
            margin_rad_s: m,
            samples: self.samples,
        })
    }
}

/// The proposal from `(t_s, r)` samples of fault-free runs ([`Calibrator`] over one
/// sequence): each sample's time counts from its own run's start.
pub fn propose(
    samples: impl IntoIterator<Item = (f64, f64)>,
    settle_s: f64,
    margin: f64,
) -> Result<Proposal, NoResidual> {
    let mut c = Calibrator::new(settle_s, margin);
    for (t_s, r) in samples {
        c.add(t_s, r);
    }
    c.proposal()
}
