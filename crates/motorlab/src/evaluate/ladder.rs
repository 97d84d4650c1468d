//! The threshold ladders of a configuration's detectors: each at several
//! thresholds at once, on the same residual, for the trade-off between false alarms
//! and delay.
//!
//! Key decision: **the configured detector scaled, step 1.0 being itself.** The
//! ladders are [`motorlab_fdd::Ladder`]s, each step the detector's own alarm rule
//! (the band scaled about its centre with its raise and clear counts, a CUSUM at
//! another `h`, the GLR's hysteresis at another threshold), as the calibrations
//! measure; step 1.0 is the configured detector, so a ladder's measurement and the
//! detector's own count agree (a test holds them to it).

use motorlab_config::Setup;
use motorlab_fdd::{AlarmConfig, Band, CusumConfig, Ladder, SequentialConfig};

/// The thresholds tried, as factors of the configured one (for the band: of its
/// half-width about its centre).
pub const FACTORS: [f64; 11] = [0.3, 0.35, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.25, 1.5];

/// The ladders of `setup`'s detectors: the band first, then `[[detectors]]` in
/// order, armed from `arm_tick`.
pub fn all(setup: &Setup, arm_tick: u64) -> Vec<Ladder> {
    let period_s = setup.design.period_s();
    let a = setup.alarm;
    let centre = (a.band.upper + a.band.lower) / 2.0;
    let half = (a.band.upper - a.band.lower) / 2.0;
    let bands: Vec<AlarmConfig> = FACTORS
        .iter()
        .map(|f| AlarmConfig {
            band: Band {
                lower: centre - f * half,
                upper: centre + f * half,
            },
            ..a
        })
        .collect();
    let mut out = vec![Ladder::band(&bands, period_s)];
    for d in &setup.detectors {
        out.push(match d.config {
            SequentialConfig::Cusum(c) => {
                let steps: Vec<CusumConfig> = FACTORS
                    .iter()
                    .map(|f| CusumConfig {
                        threshold_h: f * c.threshold_h,
                        ..c
                    })
                    .collect();
                Ladder::cusum(&steps, arm_tick)
            }
            SequentialConfig::GlrRamp(c) => {
                let thresholds: Vec<f64> = FACTORS.iter().map(|f| f * c.threshold).collect();
                Ladder::glr(c, &thresholds, arm_tick)
            }
        });
    }
    out
}
