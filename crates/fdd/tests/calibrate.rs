//! Threshold calibration: the band proposed from fault-free residuals. The small
//! cases are computed by hand with binary-exact numbers (so `==` is the right
//! comparison); the property checks that the band holds every counted residual with
//! the margin, whatever the samples. Then `far_per_h`: a band or a CUSUM threshold
//! for a target false-alarm rate, checked on fresh runs of the same noise.

use motorlab_fdd::{
    AlarmConfig, Band, Calibrator, MIN_MARGIN_RAD_S, NoResidual, Proposal, ResidualAlarm,
    Transition, propose,
};
use proptest::prelude::*;

#[test]
fn the_band_is_the_settled_extremes_widened_by_the_margin_fraction_of_their_range() {
    // Settled samples: -0.25, 0.5 (range 0.75); margin 0.5 → 0.375 on each side.
    let p = propose(
        [(0.5, 9.0), (1.0, -0.25), (1.5, 0.5), (2.0, 0.125)],
        1.0,
        0.5,
    )
    .unwrap();
    assert_eq!(
        p,
        Proposal {
            lower: -0.625,
            upper: 0.875,
            residual_min: -0.25,
            residual_max: 0.5,
            margin_rad_s: 0.375,
            samples: 3,
        }
    );
}

#[test]
fn samples_before_settling_and_invalid_residuals_are_left_out() {
    // 9.0 before settling, NaN and ±∞ (invalid measurements) are not the
    // fault-free range; the sample exactly at the settling time is.
    let p = propose(
        [
            (0.999, 9.0),
            (1.0, 0.25),
            (1.5, f64::NAN),
            (2.0, f64::INFINITY),
            (2.5, f64::NEG_INFINITY),
            (3.0, -0.25),
        ],
        1.0,
        1.0,
    )
    .unwrap();
    assert_eq!(
        (p.residual_min, p.residual_max, p.samples),
        (-0.25, 0.25, 2)
    );
    assert_eq!((p.lower, p.upper, p.margin_rad_s), (-0.75, 0.75, 0.5));
}

#[test]
fn a_noiseless_residual_gets_the_minimum_margin() {
    // One value: the range is 0, so the margin is the floor, 0.01 rad/s.
    let p = propose([(2.0, 0.5), (3.0, 0.5)], 1.0, 0.25).unwrap();
    assert_eq!(p.margin_rad_s, MIN_MARGIN_RAD_S);
    assert_eq!((p.lower, p.upper), (0.5 - 0.01, 0.5 + 0.01));
    // A zero margin fraction too.
    let p = propose([(2.0, -1.0), (3.0, 1.0)], 1.0, 0.0).unwrap();
    assert_eq!(
        (p.lower, p.upper, p.margin_rad_s),
        (-1.0 - 0.01, 1.0 + 0.01, 0.01)
    );
}

#[test]
fn no_settled_residual_is_no_proposal() {
    assert_eq!(propose([], 1.0, 0.25), Err(NoResidual));
    assert_eq!(
        propose([(0.5, 0.1), (2.0, f64::NAN)], 1.0, 0.25),
        Err(NoResidual)
    );
    assert_eq!(NoResidual.to_string(), "no residual sample after settling");
}

#[test]
fn runs_fold_into_one_calibration_in_any_order() {
    // Two runs, each timed from its own start: the second run's early sample is
    // left out although the first run had long settled.
    let run1 = [(0.0, 5.0), (1.0, 0.25), (2.0, 0.0)];
    let run2 = [(0.5, -5.0), (1.0, -0.5)];
    let mut a = Calibrator::new(1.0, 0.5);
    for (t_s, r) in run1.into_iter().chain(run2) {
        a.add(t_s, r);
    }
    let mut b = Calibrator::new(1.0, 0.5);
    for (t_s, r) in run2.into_iter().chain(run1) {
        b.add(t_s, r);
    }
    assert_eq!(a.samples(), 3);
    assert_eq!(a.proposal(), b.proposal());
    let p = a.proposal().unwrap();
    assert_eq!((p.residual_min, p.residual_max), (-0.5, 0.25));
    assert_eq!((p.lower, p.upper, p.margin_rad_s), (-0.875, 0.625, 0.375));
}

proptest! {
    #![proptest_config(motorlab_testkit::fixed_cases(256))]

    // The band contains every counted residual with at least the margin on each
    // side, the margin is at least its floor and its fraction of the range, and
    // the extremes are samples.
    #[test]
    fn the_band_holds_every_settled_residual_with_the_margin(
        samples in prop::collection::vec((0.0f64..10.0, -100.0f64..100.0), 1..200),
        settle_s in 0.0f64..5.0,
        margin in 0.0f64..10.0,
    ) {
        let counted: Vec<f64> =
            samples.iter().filter(|(t, _)| *t >= settle_s).map(|(_, r)| *r).collect();
        match propose(samples.iter().copied(), settle_s, margin) {
            Err(NoResidual) => prop_assert!(counted.is_empty()),
            Ok(p) => {
                prop_assert_eq!(p.samples, counted.len() as u64);
                prop_assert!(counted.contains(&p.residual_min));
                prop_assert!(counted.contains(&p.residual_max));
                let range = p.residual_max - p.residual_min;
                prop_assert!(p.margin_rad_s >= MIN_MARGIN_RAD_S);
                prop_assert!(p.margin_rad_s >= margin * range);
                // Rounding in `lo - m` may take a few ulps off the margin.
                let slack = 1e-12 * (1.0 + p.margin_rad_s + p.residual_max.abs().max(p.residual_min.abs()));
                for r in &counted {
                    prop_assert!(p.lower < *r && *r < p.upper);
                    prop_assert!(r - p.lower >= p.margin_rad_s - slack, "{r} {p:?}");
                    prop_assert!(p.upper - r >= p.margin_rad_s - slack, "{r} {p:?}");
                }
            }
        }
    }
}

// ---- far_per_h: a threshold for a target false-alarm rate ----

/// Deterministic Gaussian noise (Box–Muller over a 64-bit LCG), independent of
/// the generator `arl0_h` calibrates with.
struct Gauss(u64);
impl Gauss {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) + 1) as f64 / (1u64 << 53) as f64
    }
    fn next(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

/// `n` runs of `ticks` residuals: white noise of σ 0.005 about 0.001 rad/s.
fn runs(seed: u64, n: usize, ticks: usize) -> Vec<Vec<f64>> {
    let mut g = Gauss(seed);
    (0..n)
        .map(|_| (0..ticks).map(|_| 0.001 + 0.005 * g.next()).collect())
        .collect()
}

const TS: f64 = 0.005;

// The band proposed for a rate raises at that rate on fresh runs of the same
// noise: 20 runs of 600 s (the most a REST calibration records) calibrate for 30
// alarms an hour, which 10 fresh hours measure within ±30 % (300 expected). The
// spreads: the fresh count's ±6 %, the calibration's ±10 % (about 100 alarms at
// the rate asked in its 3.3 h): ±30 % is 2.5 of their combined σ.
#[test]
fn a_band_for_a_false_alarm_rate_raises_at_it() {
    let p = motorlab_fdd::band_for_far(&runs(1, 20, 120_000), TS, 2, 20, 30.0).unwrap();
    let (lower, upper) = (p.lower.unwrap(), p.upper.unwrap());
    assert!(
        (p.mean_rad_s - 0.001).abs() < 1e-4 && (p.sigma_rad_s - 0.005).abs() < 1e-4,
        "{p:?}"
    );
    assert!(
        ((lower + upper) / 2.0 - p.mean_rad_s).abs() < 1e-12,
        "about the mean"
    );
    let hours = 10.0;
    let fresh = runs(2, 1, (hours * 3600.0 / TS) as usize);
    let mut band = ResidualAlarm::new(
        AlarmConfig {
            band: Band { lower, upper },
            raise_after: 2,
            clear_after: 20,
            arm_after_s: 0.0,
        },
        TS,
    );
    let raised = fresh[0]
        .iter()
        .enumerate()
        .filter(|(k, r)| matches!(band.update(*k as u64, **r), Some(Transition::Raised(_))))
        .count();
    let ratio = raised as f64 / (30.0 * hours);
    eprintln!(
        "band ±{:.5} about {:.5}: {raised} in {hours} h ({ratio:.2} of the rate asked); {p:?}",
        (upper - lower) / 2.0,
        p.mean_rad_s
    );
    assert!((0.7..=1.3).contains(&ratio), "{raised} alarms");
    // A rarer rate is a wider band, found by the tail's line.
    let rare = motorlab_fdd::band_for_far(&runs(1, 20, 120_000), TS, 2, 20, 0.01).unwrap();
    assert!(
        rare.extrapolated && rare.upper.unwrap() > upper + 0.002,
        "{rare:?}"
    );
}

// Likewise a CUSUM's h, both sides together, within the same ±30 %.
#[test]
fn a_cusum_for_a_false_alarm_rate_raises_at_it() {
    let p = motorlab_fdd::cusum_for_far(&runs(3, 20, 120_000), TS, 0.5, 30.0).unwrap();
    let h = p.threshold_h.unwrap();
    let hours = 10.0;
    let fresh = runs(4, 1, (hours * 3600.0 / TS) as usize);
    let mut c = motorlab_fdd::Cusum::new(
        motorlab_fdd::CusumConfig {
            sigma_rad_s: p.sigma_rad_s,
            mean_rad_s: p.mean_rad_s,
            drift_k: 0.5,
            threshold_h: h,
        },
        0,
    );
    let raised: usize = fresh[0]
        .iter()
        .enumerate()
        .map(|(k, r)| {
            c.update(k as u64, *r)
                .iter()
                .filter(|e| **e == Some(motorlab_fdd::Edge::Raised))
                .count()
        })
        .sum();
    let ratio = raised as f64 / (30.0 * hours);
    eprintln!("cusum h = {h:.3}: {raised} in {hours} h ({ratio:.2}); {p:?}");
    assert!((0.7..=1.3).contains(&ratio), "{raised} alarms");
}

// What cannot be measured says so, naming why.
#[test]
fn a_rate_that_cannot_be_measured_is_refused() {
    use motorlab_fdd::FarError;
    assert_eq!(
        motorlab_fdd::band_for_far(&runs(1, 1, 100), TS, 2, 20, -1.0),
        Err(FarError::Target(-1.0))
    );
    assert_eq!(
        motorlab_fdd::band_for_far(&[vec![0.01; 1000]], TS, 1, 1, 1.0),
        Err(FarError::Constant)
    );
    assert_eq!(
        motorlab_fdd::band_for_far(&[], TS, 1, 1, 1.0),
        Err(FarError::NoResidual)
    );
    // A rate so low (the smallest float) that the tail's line runs off to an
    // infinite band is refused, not proposed.
    assert!(matches!(
        motorlab_fdd::band_for_far(&runs(1, 2, 20_000), TS, 2, 20, 5e-324),
        Err(FarError::Beyond { .. })
    ));
    // 50 samples hold no rate at all.
    assert!(matches!(
        motorlab_fdd::cusum_for_far(&runs(1, 1, 50), TS, 0.5, 1.0),
        Err(FarError::TooFew { samples: 50 })
    ));
}
