//! Threshold ladders: each detector of a configuration at several thresholds at
//! once, on the same residual, for the trade-off between false alarms and delay.
//!
//! Key decision: **one residual, many thresholds, each with the detector's own
//! alarm rule.** A band step is a [`ResidualAlarm`] with the band scaled about its
//! centre (its raise and clear counts as configured), a CUSUM step a [`Cusum`] at
//! another `h` (its cap and clearing move with it), and a GLR step the GLR's own
//! [`Hysteresis`] on one shared statistic (the GLR's `g` does not depend on its threshold, so the
//! window is scanned once per tick, not once per step). Step 1.0 of every ladder is
//! the configured detector itself, so a ladder's measurement and the detector's
//! own count agree (a test holds them to it).

use motorlab_config::Setup;
use motorlab_fdd::{
    AlarmConfig, Band, Cusum, GlrRamp, GlrRampConfig, Hysteresis, ResidualAlarm, SequentialConfig,
    Transition,
};

/// The thresholds tried, as factors of the configured one (for the band: of its
/// half-width about its centre).
pub const FACTORS: [f64; 11] = [0.3, 0.35, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.25, 1.5];

enum Steps {
    Band(Vec<ResidualAlarm>),
    Cusum(Vec<Cusum>),
    Glr {
        statistic: Box<GlrRamp>,
        holds: Vec<Hysteresis>,
    },
}

/// One detector's ladder.
pub struct Ladder {
    /// Each step's threshold (the band: its upper limit).
    pub thresholds: Vec<f64>,
    steps: Steps,
    /// Each step's raises so far.
    pub raises: Vec<u64>,
    /// Each step's alarm state after the last tick.
    pub raised: Vec<bool>,
}

impl Ladder {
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
        let mut out = vec![Ladder::new(
            bands.iter().map(|b| b.band.upper).collect(),
            Steps::Band(
                bands
                    .iter()
                    .map(|b| ResidualAlarm::new(*b, period_s))
                    .collect(),
            ),
        )];
        for d in &setup.detectors {
            out.push(match d.config {
                SequentialConfig::Cusum(c) => {
                    let hs: Vec<f64> = FACTORS.iter().map(|f| f * c.threshold_h).collect();
                    let steps = hs
                        .iter()
                        .map(|&threshold_h| {
                            Cusum::new(motorlab_fdd::CusumConfig { threshold_h, ..c }, arm_tick)
                        })
                        .collect();
                    Ladder::new(hs, Steps::Cusum(steps))
                }
                SequentialConfig::GlrRamp(c) => {
                    let thresholds: Vec<f64> = FACTORS.iter().map(|f| f * c.threshold).collect();
                    let holds = thresholds
                        .iter()
                        .map(|&t| Hysteresis::new(t, c.clear_after))
                        .collect();
                    let statistic = GlrRamp::new(
                        GlrRampConfig {
                            threshold: f64::MAX,
                            ..c
                        },
                        arm_tick,
                    );
                    Ladder::new(
                        thresholds.clone(),
                        Steps::Glr {
                            statistic: Box::new(statistic),
                            holds,
                        },
                    )
                }
            });
        }
        out
    }

    fn new(thresholds: Vec<f64>, steps: Steps) -> Ladder {
        let n = thresholds.len();
        Ladder {
            thresholds,
            steps,
            raises: vec![0; n],
            raised: vec![false; n],
        }
    }

    /// Evaluates the residual `r` of `tick` (NaN: an invalid measurement, which no
    /// detector counts) at every step.
    pub fn update(&mut self, tick: u64, r: f64) {
        match &mut self.steps {
            Steps::Band(alarms) => {
                if r.is_nan() {
                    return;
                }
                for (i, a) in alarms.iter_mut().enumerate() {
                    if let Some(Transition::Raised(_)) = a.update(tick, r) {
                        self.raises[i] += 1;
                    }
                    self.raised[i] = a.active().is_some();
                }
            }
            Steps::Cusum(sums) => {
                for (i, c) in sums.iter_mut().enumerate() {
                    let edges = c.update(tick, r);
                    self.raises[i] += edges
                        .iter()
                        .filter(|e| **e == Some(motorlab_fdd::Edge::Raised))
                        .count() as u64;
                    self.raised[i] = c.raised().iter().any(|r| *r);
                }
            }
            Steps::Glr { statistic, holds } => {
                statistic.update(tick, r);
                let Some(g) = statistic.statistic().filter(|_| !r.is_nan()) else {
                    return;
                };
                for (i, h) in holds.iter_mut().enumerate() {
                    if h.update(g) == Some(motorlab_fdd::Edge::Raised) {
                        self.raises[i] += 1;
                    }
                    self.raised[i] = h.raised();
                }
            }
        }
    }
}
