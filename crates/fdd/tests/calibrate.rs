//! Threshold calibration: the band proposed from fault-free residuals. The small
//! cases are computed by hand with binary-exact numbers (so `==` is the right
//! comparison); the property checks that the band holds every counted residual with
//! the margin, whatever the samples.

use motorlab_fdd::{Calibrator, MIN_MARGIN_RAD_S, NoResidual, Proposal, propose};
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
