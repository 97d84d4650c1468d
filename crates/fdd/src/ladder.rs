//! Threshold ladders: one detector at several thresholds at once, on the same
//! residual, counting each step's raises.
//!
//! Key decision: **each step is the detector's own alarm rule, not a count of
//! threshold crossings.** A band step is a [`ResidualAlarm`] (its raise and clear
//! counts as given), a CUSUM step a [`Cusum`] at its own `h` (its cap and clearing
//! move with it), a GLR step the GLR's own [`Hysteresis`] on one shared statistic:
//! the GLR's `g` does not depend on its threshold, so the window is scanned once a
//! tick, not once a step. The calibrations (`arl0_h`, `far_per_h`) and `motorlab
//! evaluate` measure with this one type, so a rate they report is the rate the
//! configured detector would raise at. Not for the real-time thread: it is built
//! from vectors.

use crate::cusum::{Cusum, CusumConfig, Edge};
use crate::glr::{GlrRamp, GlrRampConfig, Hysteresis};
use crate::residual::{AlarmConfig, ResidualAlarm, Transition};

enum Steps {
    Band(Vec<ResidualAlarm>),
    Cusum(Vec<Cusum>),
    Glr {
        statistic: Box<GlrRamp>,
        holds: Vec<Hysteresis>,
    },
}

/// One detector at several thresholds.
pub struct Ladder {
    /// Each step's threshold: the band's upper limit, the CUSUM's `h`, the GLR's
    /// threshold on `g`.
    pub thresholds: Vec<f64>,
    steps: Steps,
    /// Each step's raises so far (a two-sided CUSUM's sides together).
    pub raises: Vec<u64>,
    /// Whether each step's alarm is raised after the last tick.
    pub raised: Vec<bool>,
}

impl Ladder {
    /// A band at each of `configs`, on a loop of period `period_s`.
    pub fn band(configs: &[AlarmConfig], period_s: f64) -> Ladder {
        Ladder::new(
            configs.iter().map(|c| c.band.upper).collect(),
            Steps::Band(
                configs
                    .iter()
                    .map(|c| ResidualAlarm::new(*c, period_s))
                    .collect(),
            ),
        )
    }

    /// A CUSUM at each of `configs` (taken as given), armed from `arm_tick`.
    pub fn cusum(configs: &[CusumConfig], arm_tick: u64) -> Ladder {
        Ladder::new(
            configs.iter().map(|c| c.threshold_h).collect(),
            Steps::Cusum(configs.iter().map(|c| Cusum::new(*c, arm_tick)).collect()),
        )
    }

    /// The ramp GLR of `config` at each of `thresholds` (its `clear_after` for
    /// all), armed from `arm_tick`.
    pub fn glr(config: GlrRampConfig, thresholds: &[f64], arm_tick: u64) -> Ladder {
        let holds = thresholds
            .iter()
            .map(|&t| Hysteresis::new(t, config.clear_after))
            .collect();
        // The statistic alone: its own alarm never raises.
        let statistic = GlrRamp::new(
            GlrRampConfig {
                threshold: f64::MAX,
                ..config
            },
            arm_tick,
        );
        Ladder::new(
            thresholds.to_vec(),
            Steps::Glr {
                statistic: Box::new(statistic),
                holds,
            },
        )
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

    /// Evaluates the residual `r` of `tick` at every step. A NaN (an invalid
    /// measurement) is counted by no step, as in the loop: the band skips it, a
    /// CUSUM keeps its sums, a GLR its statistic.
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
                    self.raises[i] +=
                        edges.iter().filter(|e| **e == Some(Edge::Raised)).count() as u64;
                    self.raised[i] = c.raised().iter().any(|r| *r);
                }
            }
            Steps::Glr { statistic, holds } => {
                statistic.update(tick, r);
                let Some(g) = statistic.statistic().filter(|_| !r.is_nan()) else {
                    return;
                };
                for (i, h) in holds.iter_mut().enumerate() {
                    if h.update(g) == Some(Edge::Raised) {
                        self.raises[i] += 1;
                    }
                    self.raised[i] = h.raised();
                }
            }
        }
    }

    /// Runs the residuals `r` (ticks 0, 1, …) through every step; the raises of
    /// each step, from rest.
    pub fn count(mut self, r: impl IntoIterator<Item = f64>) -> Vec<u64> {
        for (k, r) in r.into_iter().enumerate() {
            self.update(k as u64, r);
        }
        self.raises
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::residual::Band;

    // Each step counts what its detector alone counts on the same residual: the
    // ladder adds nothing and loses nothing of the rule.
    #[test]
    fn each_step_counts_what_its_detector_alone_counts() {
        let r: Vec<f64> = (0..5000)
            .map(|k| {
                let x = k as f64;
                0.02 * (x * 0.37).sin()
                    + 0.015 * (x * 0.011).sin()
                    + if k % 997 == 0 { f64::NAN } else { 0.0 }
            })
            .collect();
        let bands: Vec<AlarmConfig> = [0.01, 0.02, 0.03]
            .iter()
            .map(|&c| AlarmConfig {
                band: Band {
                    lower: -c,
                    upper: c,
                },
                raise_after: 2,
                clear_after: 5,
                arm_after_s: 0.0,
            })
            .collect();
        let counted = Ladder::band(&bands, 0.005).count(r.iter().copied());
        for (b, n) in bands.iter().zip(&counted) {
            let mut alone = ResidualAlarm::new(*b, 0.005);
            let own = r
                .iter()
                .enumerate()
                .filter(|(_, x)| !x.is_nan())
                .filter(|(k, x)| {
                    matches!(alone.update(*k as u64, **x), Some(Transition::Raised(_)))
                })
                .count() as u64;
            assert_eq!(*n, own, "{b:?}");
        }
        assert!(
            counted[0] > counted[2],
            "a narrower band raises more: {counted:?}"
        );

        let cusums: Vec<CusumConfig> = [2.0, 4.0, 8.0]
            .iter()
            .map(|&threshold_h| CusumConfig {
                sigma_rad_s: 0.01,
                mean_rad_s: 0.0,
                drift_k: 0.5,
                threshold_h,
            })
            .collect();
        let counted = Ladder::cusum(&cusums, 0).count(r.iter().copied());
        assert!(
            counted[0] > counted[2],
            "a lower h raises more: {counted:?}"
        );
        for (c, n) in cusums.iter().zip(&counted) {
            let mut alone = Cusum::new(*c, 0);
            let own: u64 = r
                .iter()
                .enumerate()
                .map(|(k, x)| {
                    alone
                        .update(k as u64, *x)
                        .iter()
                        .filter(|e| **e == Some(Edge::Raised))
                        .count() as u64
                })
                .sum();
            assert_eq!(*n, own, "{c:?}");
        }

        let glr = GlrRampConfig {
            sigma_rad_s: 0.01,
            mean_rad_s: 0.0,
            window: 50,
            threshold: 1.0,
            clear_after: 5,
        };
        let thresholds = [2.0, 6.0, 12.0];
        let counted = Ladder::glr(glr, &thresholds, 0).count(r.iter().copied());
        // (Not monotonic: at 2 the statistic stays above, one long alarm.)
        assert!(
            counted.iter().all(|&n| n > 0),
            "every step raises: {counted:?}"
        );
        for (t, n) in thresholds.iter().zip(&counted) {
            let mut alone = GlrRamp::new(
                GlrRampConfig {
                    threshold: *t,
                    ..glr
                },
                0,
            );
            let own: u64 = r
                .iter()
                .enumerate()
                .filter(|(k, x)| {
                    matches!(alone.update(*k as u64, **x), Some(Transition::Raised(_)))
                })
                .count() as u64;
            assert_eq!(*n, own, "GLR threshold {t}");
        }
    }
}
