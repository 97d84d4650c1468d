//! A threshold for a target false-alarm rate (`far_per_h`), from recorded
//! fault-free residuals: the band's half-width, or a CUSUM's `h`.
//!
//! The paper's calibration (the residual's extremes plus a margin,
//! [`crate::calibrate`]) says nothing about how often the band will raise on a
//! night of monitoring. A lab asks the other way round: "at most one false alarm a
//! week". Minutes of recording cannot show a rate that low directly, so the rate is
//! measured where it is high and the tail extrapolated.
//!
//! Key decision: **each detector's own alarm rule on the recorded residual, at a
//! ladder of thresholds, then the tail's line** ([`crate::arl`]'s fit). The band:
//! a [`ResidualAlarm`] with its raise and clear counts at half-widths 1 σ … 6 σ
//! about the residual's mean, `ln(ticks between alarms)` fitted linear in `c²`
//! (a Gaussian tail falls as `exp(−c²/2σ²)`). The CUSUM: a [`Cusum`] on the
//! residual standardised by its own mean and σ, at `h` = 1 … 14, fitted linear in
//! `h` (as for `arl0_h`). Unlike `arl0_h`, nothing is assumed of the noise: what the
//! runs recorded is what is counted, correlation and quantisation included. Each run
//! starts the rules from rest (the runs are not one signal), and a proposal says
//! whether its threshold came from the line beyond the measured steps.

use serde::Serialize;
use thiserror::Error;

use crate::arl::tail_fit;
use crate::cusum::CusumConfig;
use crate::ladder::Ladder;
use crate::residual::{AlarmConfig, Band};

/// A ladder step counts in the fit once it raised at least this often.
const MIN_ALARMS: u64 = 10;

/// Why no threshold can be proposed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FarError {
    /// `far_per_h` is not a positive finite number.
    #[error("far_per_h = {0}: must be a finite number of false alarms per hour greater than 0")]
    Target(f64),
    /// Fewer than two residual samples.
    #[error("no residual sample after settling")]
    NoResidual,
    /// The residual does not vary (a noiseless recording): every threshold above it
    /// never raises.
    #[error(
        "the residual does not vary: no rate can be measured (calibrate with a margin instead)"
    )]
    Constant,
    /// The threshold the rate needs is not a usable one: beyond the band's limit
    /// ([`crate::limits::MAX_BAND_RAD_S`]) or not a number (a rate so low the
    /// tail's line runs off).
    #[error(
        "far_per_h = {far_per_h}: the threshold it needs ({threshold}) is beyond what the runs can support; ask for a higher rate"
    )]
    Beyond {
        /// The rate asked.
        far_per_h: f64,
        /// The threshold the line gave (the band's half-width in rad/s, or h).
        threshold: f64,
    },
    /// Too few false alarms at any measured step to fit the tail.
    #[error(
        "the runs hold too few false alarms to measure a rate ({samples} samples): record more or longer runs"
    )]
    TooFew {
        /// Residual samples counted.
        samples: u64,
    },
}

/// One measured ladder step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FarStep {
    /// The threshold: the band's half-width (rad/s), or the CUSUM's `h` (σ).
    pub threshold: f64,
    /// Raises counted.
    pub alarms: u64,
    /// Their rate (per hour of the runs).
    pub per_h: f64,
}

/// A threshold for a false-alarm rate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FarProposal {
    /// The rate asked for (per hour).
    pub far_per_h: f64,
    /// For the band: the proposed band.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lower: Option<f64>,
    /// For the band: the proposed band.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub upper: Option<f64>,
    /// For a CUSUM: the proposed `threshold_h` (σ).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub threshold_h: Option<f64>,
    /// The residual's mean over the runs (rad/s): the band's centre, the CUSUM's
    /// `mean_rad_s`.
    pub mean_rad_s: f64,
    /// The residual's standard deviation (rad/s): the CUSUM's `sigma_rad_s`.
    pub sigma_rad_s: f64,
    /// The threshold came from the tail's line beyond the measured steps (the
    /// rate asked is lower than the runs can show).
    pub extrapolated: bool,
    /// Every ladder step that raised.
    pub measured: Vec<FarStep>,
    /// Residual samples counted.
    pub samples: u64,
}

fn stats(runs: &[Vec<f64>]) -> Result<(f64, f64, u64), FarError> {
    let n: u64 = runs.iter().map(|r| r.len() as u64).sum();
    if n < 2 {
        return Err(FarError::NoResidual);
    }
    let mean = runs.iter().flatten().sum::<f64>() / n as f64;
    let var = runs
        .iter()
        .flatten()
        .map(|r| (r - mean).powi(2))
        .sum::<f64>()
        / (n - 1) as f64;
    let sigma = var.sqrt();
    // Below a picoradian per second the residual is one value, its spread rounding.
    if !(sigma.is_finite() && sigma > 1e-12) {
        return Err(FarError::Constant);
    }
    Ok((mean, sigma, n))
}

fn check(far_per_h: f64) -> Result<(), FarError> {
    if far_per_h.is_finite() && far_per_h > 0.0 {
        Ok(())
    } else {
        Err(FarError::Target(far_per_h))
    }
}

/// The band about the residual's mean that raises `far_per_h` times an hour on
/// `runs` (each a run's finite residuals after settling, at `period_s`), with
/// `raise_after` and `clear_after` as the band will use them.
pub fn band_for_far(
    runs: &[Vec<f64>],
    period_s: f64,
    raise_after: u32,
    clear_after: u32,
    far_per_h: f64,
) -> Result<FarProposal, FarError> {
    check(far_per_h)?;
    let (mean, sigma, samples) = stats(runs)?;
    let widths: Vec<f64> = (0..41)
        .map(|i| sigma * (1.0 + 0.125 * f64::from(i)))
        .collect();
    let bands: Vec<AlarmConfig> = widths
        .iter()
        .map(|c| AlarmConfig {
            band: Band {
                lower: mean - c,
                upper: mean + c,
            },
            raise_after: raise_after.max(1),
            clear_after: clear_after.max(1),
            arm_after_s: 0.0,
        })
        .collect();
    let mut alarms = vec![0_u64; widths.len()];
    for run in runs {
        let counted = Ladder::band(&bands, period_s).count(run.iter().copied());
        for (a, n) in alarms.iter_mut().zip(counted) {
            *a += n;
        }
    }
    let (threshold, extrapolated, measured) =
        solve(&widths, &alarms, samples, period_s, far_per_h, |c| {
            (c / sigma).powi(2)
        })?;
    let c = sigma * threshold.max(0.0).sqrt();
    if !(c.is_finite() && (mean.abs() + c) <= crate::limits::MAX_BAND_RAD_S) {
        return Err(FarError::Beyond {
            far_per_h,
            threshold: c,
        });
    }
    Ok(FarProposal {
        far_per_h,
        lower: Some(mean - c),
        upper: Some(mean + c),
        threshold_h: None,
        mean_rad_s: mean,
        sigma_rad_s: sigma,
        extrapolated,
        measured,
        samples,
    })
}

/// The `h` at which a two-sided CUSUM of drift `drift_k`, on `runs` standardised by
/// their own mean and σ, raises `far_per_h` times an hour (both sides together).
pub fn cusum_for_far(
    runs: &[Vec<f64>],
    period_s: f64,
    drift_k: f64,
    far_per_h: f64,
) -> Result<FarProposal, FarError> {
    check(far_per_h)?;
    let (mean, sigma, samples) = stats(runs)?;
    let hs: Vec<f64> = (1..=14).map(f64::from).collect();
    let configs: Vec<CusumConfig> = hs
        .iter()
        .map(|&threshold_h| CusumConfig {
            sigma_rad_s: sigma,
            mean_rad_s: mean,
            drift_k,
            threshold_h,
        })
        .collect();
    let mut alarms = vec![0_u64; hs.len()];
    for run in runs {
        let counted = Ladder::cusum(&configs, 0).count(run.iter().copied());
        for (a, n) in alarms.iter_mut().zip(counted) {
            *a += n;
        }
    }
    let (h, extrapolated, measured) = solve(&hs, &alarms, samples, period_s, far_per_h, |h| h)?;
    if !(h.is_finite() && h > 0.0 && h <= crate::limits::MAX_BAND_RAD_S) {
        return Err(FarError::Beyond {
            far_per_h,
            threshold: h,
        });
    }
    Ok(FarProposal {
        far_per_h,
        lower: None,
        upper: None,
        threshold_h: Some(h),
        mean_rad_s: mean,
        sigma_rad_s: sigma,
        extrapolated,
        measured,
        samples,
    })
}

/// The ladder's measured steps and the threshold for the target: in the ladder's
/// fit variable `x(threshold)`, returned as `x` at the target.
fn solve(
    thresholds: &[f64],
    alarms: &[u64],
    samples: u64,
    period_s: f64,
    far_per_h: f64,
    x: impl Fn(f64) -> f64,
) -> Result<(f64, bool, Vec<FarStep>), FarError> {
    let hours = samples as f64 * period_s / 3600.0;
    let measured: Vec<FarStep> = thresholds
        .iter()
        .zip(alarms)
        .filter(|(_, a)| **a > 0)
        .map(|(&threshold, &a)| FarStep {
            threshold,
            alarms: a,
            per_h: a as f64 / hours,
        })
        .collect();
    let points: Vec<(f64, f64)> = thresholds
        .iter()
        .zip(alarms)
        .filter(|(_, a)| **a >= MIN_ALARMS)
        .map(|(&t, &a)| (x(t), samples as f64 / a as f64))
        .collect();
    let target_ticks = 3600.0 / (far_per_h * period_s);
    let fit = tail_fit(&points, target_ticks).ok_or(FarError::TooFew { samples })?;
    Ok((fit.threshold, fit.extrapolated, measured))
}
