//! The design pipeline against values computed independently with scipy/python-control
//! (`tests/reference/make_reference.py` → `tests/reference/designs.json`).
#![allow(non_snake_case)]

mod util;

use approx::assert_relative_eq;
use motorlab_fdd::{Complex, MotorDesign, MotorParams, Pole, PoleSpec};
use nalgebra::{Matrix1x2, Matrix2, SMatrix, Vector2};
use serde::Deserialize;
use util::{sorted, sum_product, trace_det};

const RTOL: f64 = 1e-9;
const ATOL: f64 = 1e-12;

#[derive(Debug, Deserialize)]
struct Case {
    name: String,
    motor: MotorParams,
    period_s: f64,
    poles_s: Option<Vec<[f64; 2]>>,
    poles_z: Option<Vec<[f64; 2]>>,
    voltage_v: f64,
    A: [[f64; 2]; 2],
    B: [[f64; 1]; 2],
    C: [[f64; 2]; 1],
    Ad: [[f64; 2]; 2],
    Bd: [[f64; 1]; 2],
    L: [[f64; 1]; 2],
    plant_poles_s: Vec<[f64; 2]>,
    observer_poles_z: Vec<[f64; 2]>,
    sensor_bias_gain: f64,
    steady_state: [f64; 2],
}

impl Case {
    fn spec(&self) -> PoleSpec {
        let poles = |v: &Vec<[f64; 2]>| -> Vec<Pole> {
            v.iter()
                .map(|&[re, im]| {
                    if im == 0.0 {
                        Pole::Real(re)
                    } else {
                        Pole::Complex([re, im])
                    }
                })
                .collect()
        };
        match (&self.poles_s, &self.poles_z) {
            (Some(s), None) => PoleSpec::S(poles(s)),
            (None, Some(z)) => PoleSpec::Z(poles(z)),
            _ => panic!(
                "case {}: exactly one of poles_s / poles_z must be given",
                self.name
            ),
        }
    }

    fn requested_z(&self) -> Vec<Complex<f64>> {
        match (&self.poles_s, &self.poles_z) {
            (Some(s), None) => s
                .iter()
                .map(|&[re, im]| (Complex::new(re, im) * self.period_s).exp())
                .collect(),
            (None, Some(z)) => z.iter().map(|&[re, im]| Complex::new(re, im)).collect(),
            _ => unreachable!(),
        }
    }
}

fn m2(a: &[[f64; 2]; 2]) -> Matrix2<f64> {
    Matrix2::new(a[0][0], a[0][1], a[1][0], a[1][1])
}

fn v2(a: &[[f64; 1]; 2]) -> Vector2<f64> {
    Vector2::new(a[0][0], a[1][0])
}

fn cplx(v: &[[f64; 2]]) -> Vec<Complex<f64>> {
    v.iter().map(|&[re, im]| Complex::new(re, im)).collect()
}

fn assert_complex_close(got: &[Complex<f64>], want: &[Complex<f64>], rtol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (g, w) in got.iter().zip(want) {
        assert_relative_eq!(g.re, w.re, epsilon = ATOL, max_relative = rtol);
        assert!(
            (g.im - w.im).abs() <= rtol * w.norm().max(1.0) + ATOL,
            "{what}: imaginary part {g} vs {w}"
        );
    }
}

fn cases() -> Vec<Case> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/reference/designs.json");
    let text = std::fs::read_to_string(path).expect("reference file is readable");
    let cases: Vec<Case> = serde_json::from_str(&text).expect("reference file parses");
    assert_eq!(cases.len(), 8, "the reference file has all eight cases");
    cases
}

// Every design matches the independent scipy/python-control computation: A, B, C, ZOH
// Ad/Bd, the gain L, g, the steady state and the poles.
#[test]
fn designs_match_independent_reference() {
    for case in cases() {
        let name = case.name.as_str();
        let design = MotorDesign::new(case.motor, case.period_s, &case.spec())
            .unwrap_or_else(|e| panic!("case {name}: design failed: {e}"));
        println!("checking case {name}");

        let cont = &design.continuous;
        assert_relative_eq!(cont.A, m2(&case.A), epsilon = ATOL, max_relative = RTOL);
        assert_relative_eq!(cont.B, v2(&case.B), epsilon = ATOL, max_relative = RTOL);
        assert_relative_eq!(
            cont.C,
            Matrix1x2::new(case.C[0][0], case.C[0][1]),
            epsilon = ATOL,
            max_relative = RTOL
        );

        let model = design.discrete();
        assert_eq!(model.period_s, case.period_s, "case {name}: period");
        assert_eq!(design.period_s(), case.period_s, "case {name}: period");
        assert_relative_eq!(model.Ad, m2(&case.Ad), epsilon = ATOL, max_relative = RTOL);
        assert_relative_eq!(model.Bd, v2(&case.Bd), epsilon = ATOL, max_relative = RTOL);
        assert_relative_eq!(model.C, cont.C);

        let L = design.observer.gain;
        assert_relative_eq!(
            L,
            SMatrix::<f64, 2, 1>::new(case.L[0][0], case.L[1][0]),
            epsilon = ATOL,
            max_relative = RTOL
        );
        assert_relative_eq!(
            design.sensor_bias_gain(),
            case.sensor_bias_gain,
            epsilon = ATOL,
            max_relative = RTOL
        );
        assert_relative_eq!(
            design.observer.sensor_bias_gain[(0, 0)],
            case.sensor_bias_gain,
            epsilon = ATOL,
            max_relative = RTOL
        );

        let x_ss = cont.steady_state(case.voltage_v).expect("A is invertible");
        assert_relative_eq!(
            x_ss,
            Vector2::new(case.steady_state[0], case.steady_state[1]),
            epsilon = ATOL,
            max_relative = RTOL
        );

        assert_complex_close(
            &sorted(design.plant_poles_s().to_vec()),
            &cplx(&case.plant_poles_s),
            RTOL,
            &format!("{name}: plant poles"),
        );

        // The design reports the requested poles mapped to z; the reference holds
        // eig(Ad - L·C), which for the double pole is only good to ~sqrt(eps).
        let pole_tol = if name == "paper_z_repeated" {
            1e-7
        } else {
            RTOL
        };
        assert_complex_close(
            &sorted(design.observer.poles_z.to_vec()),
            &cplx(&case.observer_poles_z),
            pole_tol,
            &format!("{name}: observer poles"),
        );
        assert_complex_close(
            &sorted(design.observer.poles_z.to_vec()),
            &sorted(case.requested_z()),
            RTOL,
            &format!("{name}: poles_z are the requested poles"),
        );

        // Independently: the characteristic polynomial of Ad - L·C is the requested one.
        let (trace, det) = trace_det(&(model.Ad - L * model.C));
        let (sum, product) = sum_product(&case.requested_z());
        assert_relative_eq!(trace, sum, epsilon = ATOL, max_relative = RTOL);
        assert_relative_eq!(det, product, epsilon = ATOL, max_relative = RTOL);
    }
}

// A wrong implementation must be caught: a perturbed gain no longer places the poles
// to the tolerance the reference test uses (guards against a vacuous comparison).
#[test]
fn reference_tolerance_detects_a_perturbed_gain() {
    let case = &cases()[0];
    let design = MotorDesign::new(case.motor, case.period_s, &case.spec()).unwrap();
    let model = design.discrete();
    let L = design.observer.gain * (1.0 + 1e-6);
    let (trace, det) = trace_det(&(model.Ad - L * model.C));
    let (sum, product) = sum_product(&case.requested_z());
    let close = |a: f64, b: f64| (a - b).abs() <= RTOL * a.abs().max(b.abs()) + ATOL;
    assert!(!(close(trace, sum) && close(det, product)));
}
