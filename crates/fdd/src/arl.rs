//! A CUSUM's threshold for a target mean time between false alarms (`arl0_h`).
//!
//! The textbook formulas for the average run length (Siegmund's, Brook & Evans's
//! Markov chain) assume independent samples. The residual is not: it is the
//! measurement noise filtered by the observer, `r[k] = C·e[k] + v[k]`,
//! `e[k+1] = (Ad − L·C)·e[k] − L·v[k]`, whose low frequencies the observer partly
//! tracks (a constant shows as `g·f`), so its sums wander less far than
//! independent samples of the same σ would. On the default design, with drift
//! 0.5 σ, `h = 6.34 σ` raises once every 36 s (tests/sequential.rs measures it);
//! Siegmund's approximation for independent samples says every 9 s, so a
//! threshold taken from it would raise about 4 times less often than asked.
//!
//! Key decision: **calibrate on the design's own residual noise, by simulation,
//! and extrapolate the tail**. A seeded run of white noise through that filter,
//! standardised by its exact σ (the `sigma_rad_s` a user measures on the fault-free
//! residual), drives a ladder of CUSUMs at thresholds 1 σ apart, each with its own
//! cap and clearing rule, counting their raises. Where a ladder step raises often
//! enough to be measured, `ln(mean ticks between alarms)` is close to linear in
//! `h` (it is asymptotically, for any drift); the fit over the measured steps is
//! solved for the target. Deterministic (a fixed seed): the same design and
//! target give the same `h` on every machine. Its assumption is white sensor noise;
//! a bench with other noise measures its own rate (`motorlab evaluate`, or the
//! REST calibration's `far_per_h` on recorded residuals).

use thiserror::Error;

use crate::ObserverDesign;
use crate::cusum::CusumConfig;

/// Ticks of simulated residual the calibration runs.
pub const CALIBRATION_TICKS: u64 = 4_000_000;
/// A ladder step counts in the fit once it raised at least this often.
const MIN_ALARMS: u64 = 40;
/// The thresholds tried (σ): 1, 2, …
const LADDER: usize = 14;

/// A target the calibration cannot meet.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ArlError {
    /// `arl0_h` is not a positive finite number.
    #[error("arl0_h = {0}: must be a finite number of hours greater than 0")]
    Target(f64),
    /// `drift_k` is negative or not finite.
    #[error("drift_k = {0}: must be a finite number of at least 0 (in σ)")]
    Drift(f64),
    /// Too few ladder steps raised often enough to fit (a drift so large the sums
    /// hardly ever climb).
    #[error(
        "drift_k = {drift_k}: the CUSUM raises too rarely on fault-free noise to calibrate (give threshold_h instead)"
    )]
    TooRare {
        /// The drift.
        drift_k: f64,
    },
}

/// A calibrated threshold and how it was found.
#[derive(Debug, Clone, PartialEq)]
pub struct ArlCalibration {
    /// The threshold `h` (σ).
    pub threshold_h: f64,
    /// The measured ladder: `(h, mean ticks between alarms)` for each step that
    /// raised often enough.
    pub measured: Vec<(f64, f64)>,
    /// The fit `ln(ticks between alarms) = intercept + slope·h`.
    pub intercept: f64,
    /// Its slope (per σ).
    pub slope: f64,
}

/// SplitMix64 and Box–Muller: a generator this crate owns, so that a calibration
/// never changes with a dependency's version.
struct Gauss {
    state: u64,
    spare: Option<f64>,
}

impl Gauss {
    fn uniform(&mut self) -> f64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        // In (0, 1]: never 0, whose logarithm Box–Muller would take.
        ((z >> 11) + 1) as f64 / (1_u64 << 53) as f64
    }

    fn next(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let radius = (-2.0 * u1.ln()).sqrt();
        let angle = std::f64::consts::TAU * u2;
        self.spare = Some(radius * angle.sin());
        radius * angle.cos()
    }
}

/// The residual's σ for unit white measurement noise: `√(Σ fᵢ²)` over the impulse
/// response of noise to residual, summed until its terms vanish.
pub fn residual_noise_gain(design: &ObserverDesign<2, 1>) -> f64 {
    let m = &design.model;
    let a_l = m.Ad - design.gain * m.C;
    // The impulse: r[0] = 1, then r[i] = C·A_L^(i−1)·(−L).
    let mut e = -design.gain;
    let mut sum = 1.0;
    for _ in 0..100_000 {
        let r = (m.C * e)[0];
        sum += r * r;
        if r.abs() < 1e-15 && e.norm() < 1e-15 {
            break;
        }
        e = a_l * e;
    }
    sum.sqrt()
}

/// The threshold `h` (σ) at which a two-sided CUSUM of drift `drift_k` on the
/// design's fault-free residual raises once every `arl0_h` hours on average (both
/// sides together), at loop period `design.model.period_s`.
pub fn cusum_threshold_for_arl0(
    design: &ObserverDesign<2, 1>,
    drift_k: f64,
    arl0_h: f64,
) -> Result<ArlCalibration, ArlError> {
    if !(arl0_h.is_finite() && arl0_h > 0.0) {
        return Err(ArlError::Target(arl0_h));
    }
    if !(drift_k.is_finite() && drift_k >= 0.0) {
        return Err(ArlError::Drift(drift_k));
    }
    let m = &design.model;
    let a_l = m.Ad - design.gain * m.C;
    let l = design.gain;
    let sigma = residual_noise_gain(design);
    let h: [f64; LADDER] = std::array::from_fn(|i| (i + 1) as f64);
    let configs: Vec<CusumConfig> = h
        .iter()
        .map(|&threshold_h| CusumConfig {
            sigma_rad_s: sigma,
            mean_rad_s: 0.0,
            drift_k,
            threshold_h,
        })
        .collect();
    let mut noise = Gauss {
        state: 0x6D6F_746F_726C_6162, // "motorlab"
        spare: None,
    };
    let mut e = nalgebra::Vector2::<f64>::zeros();
    // The design's fault-free residual for unit white sensor noise.
    let residual = (0..CALIBRATION_TICKS).map(|_| {
        let v = noise.next();
        let r = (m.C * e)[0] + v;
        e = a_l * e - l * v;
        r
    });
    let alarms = crate::ladder::Ladder::cusum(&configs, 0).count(residual);
    let measured: Vec<(f64, f64)> = (0..LADDER)
        .filter(|&i| alarms[i] >= MIN_ALARMS)
        .map(|i| (h[i], CALIBRATION_TICKS as f64 / alarms[i] as f64))
        .collect();
    let target_ticks = arl0_h * 3600.0 / m.period_s;
    let Some(fit) = tail_fit(&measured, target_ticks) else {
        return Err(ArlError::TooRare { drift_k });
    };
    let (threshold_h, intercept, slope) = (fit.threshold, fit.intercept, fit.slope);
    Ok(ArlCalibration {
        threshold_h: threshold_h.max(f64::MIN_POSITIVE),
        measured,
        intercept,
        slope,
    })
}

/// A line through the tail of a measured ladder, and the threshold it gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TailFit {
    /// The ladder variable at the target (the threshold, or what stands for it).
    pub(crate) threshold: f64,
    /// `ln(ticks between alarms) = intercept + slope·x`.
    pub(crate) intercept: f64,
    pub(crate) slope: f64,
    /// The target lies beyond the measured steps: the line, not the data, gave it.
    pub(crate) extrapolated: bool,
}

/// Fits `ln(ticks between alarms)` linear in the ladder variable over the last
/// (highest) four `measured` steps, `(x, ticks between alarms)` in increasing `x`,
/// and solves it for `target_ticks`; inside the measured range it interpolates
/// between the two steps around the target instead. `None` with fewer than two
/// steps, or a line that does not rise.
pub(crate) fn tail_fit(measured: &[(f64, f64)], target_ticks: f64) -> Option<TailFit> {
    let tail = &measured[measured.len().saturating_sub(4)..];
    if tail.len() < 2 {
        return None;
    }
    let n = tail.len() as f64;
    let mean_x = tail.iter().map(|p| p.0).sum::<f64>() / n;
    let mean_y = tail.iter().map(|p| p.1.ln()).sum::<f64>() / n;
    let sxx: f64 = tail.iter().map(|p| (p.0 - mean_x).powi(2)).sum();
    let sxy: f64 = tail
        .iter()
        .map(|p| (p.0 - mean_x) * (p.1.ln() - mean_y))
        .sum();
    let slope = sxy / sxx;
    if !(slope.is_finite() && slope > 0.0) {
        return None;
    }
    let intercept = mean_y - slope * mean_x;
    let inside = measured
        .windows(2)
        .find(|w| w[0].1 <= target_ticks && target_ticks <= w[1].1);
    let (threshold, extrapolated) = match inside {
        Some(w) => {
            let (a, b) = (w[0], w[1]);
            let f = (target_ticks.ln() - a.1.ln()) / (b.1.ln() - a.1.ln()).max(f64::MIN_POSITIVE);
            (a.0 + f * (b.0 - a.0), false)
        }
        None => ((target_ticks.ln() - intercept) / slope, true),
    };
    Some(TailFit {
        threshold,
        intercept,
        slope,
        extrapolated,
    })
}
