//! Helpers shared by the integration tests of `motorlab-fdd`.
//!
//! Each test binary includes this module with `mod util;` and uses only part of it.
#![allow(dead_code, non_snake_case)]

use motorlab_fdd::{
    AlarmConfig, Band, Complex, DiscreteModel, MotorDesign, MotorParams, ObserverDesign, Pole,
    PoleSpec,
};
use nalgebra::{Matrix1x2, Matrix2, SMatrix, Vector2};

/// The paper's loop period (s).
pub const TS: f64 = 0.005;

/// The paper's motor with observer poles at s = -15 and -115 s⁻¹ (reference case 1).
pub fn paper_design() -> MotorDesign {
    MotorDesign::new(
        MotorParams::PAPER,
        TS,
        &PoleSpec::S(vec![Pole::Real(-15.0), Pole::Real(-115.0)]),
    )
    .expect("the paper's design is valid")
}

/// A validated alarm configuration.
pub fn alarm(
    lower: f64,
    upper: f64,
    raise_after: u32,
    clear_after: u32,
    arm_after_s: f64,
) -> AlarmConfig {
    let config = AlarmConfig {
        band: Band { lower, upper },
        raise_after,
        clear_after,
        arm_after_s,
    };
    config.validate().expect("test alarm config is valid");
    config
}

/// The hand-computable observer of `tests/tick.rs`, built directly (no placement):
/// `Ad = [[0.5, 0.1], [0.2, 0.8]]`, `Bd = [1, 0.5]`, `C = [0, 1]`, `L = [0.1, 0.3]`,
/// `Ts = 0.1 s`.
pub fn hand_design() -> ObserverDesign<2, 1> {
    ObserverDesign {
        model: DiscreteModel {
            period_s: 0.1,
            Ad: Matrix2::new(0.5, 0.1, 0.2, 0.8),
            Bd: Vector2::new(1.0, 0.5),
            C: Matrix1x2::new(0.0, 1.0),
        },
        gain: SMatrix::<f64, 2, 1>::new(0.1, 0.3),
        poles_z: [Complex::new(0.0, 0.0); 2],
        sensor_bias_gain: SMatrix::<f64, 1, 1>::new(0.0),
    }
}

/// Sorts complex numbers by (re, im), as the reference file does.
pub fn sorted(mut v: Vec<Complex<f64>>) -> Vec<Complex<f64>> {
    v.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
    v
}

/// `(trace, det)` of a 2×2 matrix: the coefficients of its characteristic polynomial
/// `z² - trace·z + det`.
pub fn trace_det(F: &Matrix2<f64>) -> (f64, f64) {
    (
        F[(0, 0)] + F[(1, 1)],
        F[(0, 0)] * F[(1, 1)] - F[(0, 1)] * F[(1, 0)],
    )
}

/// `(sum, product)` of two conjugate-closed poles: what `(trace, det)` must equal.
pub fn sum_product(p: &[Complex<f64>]) -> (f64, f64) {
    assert_eq!(p.len(), 2);
    ((p[0] + p[1]).re, (p[0] * p[1]).re)
}
