//! The model and observer design as a user sees them: the paper's numbers, the errata,
//! the trade-off `g`, and every way a design is rejected.
#![allow(non_snake_case)]

mod util;

use approx::assert_relative_eq;
use motorlab_fdd::{
    Complex, DesignError, DiscreteModel, MotorDesign, MotorParams, Pole, PoleSpec,
    check_observable, design_observer, zoh,
};
use nalgebra::{Matrix1x2, Matrix2, Vector2};
use util::{TS, paper_design, sorted, sum_product, trace_det};

fn z(poles: &[f64]) -> PoleSpec {
    PoleSpec::Z(poles.iter().map(|&p| Pole::Real(p)).collect())
}

fn s(poles: &[f64]) -> PoleSpec {
    PoleSpec::S(poles.iter().map(|&p| Pole::Real(p)).collect())
}

// --- PAPER.md self-checks -------------------------------------------------------------

// The motor's continuous poles are the paper's ≈ -115.0 and -7.25 s⁻¹.
#[test]
fn paper_continuous_poles() {
    let poles = sorted(paper_design().plant_poles_s().to_vec());
    assert!(
        (poles[0].re - -115.0).abs() < 0.05,
        "fast pole {}",
        poles[0]
    );
    assert!(
        (poles[1].re - -7.25).abs() < 0.005,
        "slow pole {}",
        poles[1]
    );
    assert!(poles.iter().all(|p| p.im == 0.0));
}

// At 6 V the motor settles at Ia ≈ 0.334 A and ω ≈ 4.973 rad/s (PAPER.md).
#[test]
fn paper_steady_state_at_6_volts() {
    let x = paper_design().continuous.steady_state(6.0).unwrap();
    assert!((x[0] - 0.334).abs() < 5e-4, "Ia = {}", x[0]);
    assert!((x[1] - 4.973).abs() < 5e-4, "ω = {}", x[1]);
}

// Erratum 1: damping opposes motion, A22 = -B/J (the paper prints +B/J).
#[test]
fn erratum_1_damping_entry_is_negative() {
    let p = MotorParams::PAPER;
    let A = p.state_space().unwrap().A;
    assert!(A[(1, 1)] < 0.0);
    assert_relative_eq!(
        A[(1, 1)],
        -p.damping_nm_s_per_rad / p.inertia_kg_m2,
        max_relative = 1e-15
    );
}

// Erratum 2: L is read in henries, so the electrical time constant is ≈ 8.2 ms.
#[test]
fn erratum_2_inductance_in_henries() {
    let p = MotorParams::PAPER;
    let A = p.state_space().unwrap().A;
    let tau_ms = -1000.0 / A[(0, 0)];
    assert!((tau_ms - 8.24).abs() < 0.05, "L/R = {tau_ms} ms");
}

// The discrete model is the exact ZOH (PAPER.md "Discrete time"), not forward Euler,
// and it reproduces the continuous steady state (DC gain).
#[test]
fn zoh_is_exact_not_euler() {
    let d = paper_design();
    let A = d.continuous.A;
    let Ad = d.discrete().Ad;
    let euler = Matrix2::identity() + A * TS;
    assert!(
        (Ad[(0, 0)] - euler[(0, 0)]).abs() > 0.05,
        "Ad looks like forward Euler"
    );
    // A continuous pole p maps to exp(p·Ts).
    let (trace, det) = trace_det(&Ad);
    let zp: Vec<Complex<f64>> = d.plant_poles_s().iter().map(|p| (p * TS).exp()).collect();
    let (sum, product) = sum_product(&zp);
    assert_relative_eq!(trace, sum, max_relative = 1e-12);
    assert_relative_eq!(det, product, max_relative = 1e-12);
    // Discrete steady state (I - Ad)⁻¹·Bd·u equals the continuous one.
    let xd = (Matrix2::identity() - Ad).try_inverse().unwrap() * d.discrete().Bd * 6.0;
    let xc = d.continuous.steady_state(6.0).unwrap();
    assert_relative_eq!(xd, xc, max_relative = 1e-9);
}

// A faster observer hides a sensor bias more: g falls towards 0 as the poles speed up
// (the trade-off PAPER.md asks to show the user).
#[test]
fn faster_observer_has_smaller_sensor_bias_gain() {
    let gains: Vec<f64> = [-10.0, -15.0, -20.0, -40.0, -80.0]
        .iter()
        .map(|&slow| {
            MotorDesign::new(MotorParams::PAPER, TS, &s(&[slow, -115.0]))
                .unwrap()
                .sensor_bias_gain()
        })
        .collect();
    assert!(gains.iter().all(|&g| g > 0.0 && g < 1.0), "{gains:?}");
    assert!(
        gains.windows(2).all(|w| w[1] < w[0]),
        "g must decrease: {gains:?}"
    );
}

// g means what it says: g·f = 1 - C(I - Ad + LC)⁻¹L matches a direct computation of
// the residual's fixed point for a constant bias f on a perfect-model plant.
#[test]
fn sensor_bias_gain_is_residual_fixed_point() {
    let d = paper_design();
    let m = d.discrete();
    let L = d.observer.gain;
    // Error e = x - x̂ with bias f: e+ = (Ad - LC)e - L f, r = C e + f.
    let F = m.Ad - L * m.C;
    let e_ss = (Matrix2::identity() - F).try_inverse().unwrap() * (-L);
    let r_per_f = (m.C * e_ss)[(0, 0)] + 1.0;
    assert_relative_eq!(r_per_f, d.sensor_bias_gain(), max_relative = 1e-12);
}

// s-plane and z-plane specifications of the same poles give the same gain.
#[test]
fn s_and_z_specs_agree() {
    let from_s = MotorDesign::new(MotorParams::PAPER, TS, &s(&[-15.0, -115.0])).unwrap();
    let zs = [(-15.0 * TS).exp(), (-115.0 * TS).exp()];
    let from_z = MotorDesign::new(MotorParams::PAPER, TS, &z(&zs)).unwrap();
    assert_relative_eq!(
        from_s.observer.gain,
        from_z.observer.gain,
        max_relative = 1e-12
    );
}

// --- design errors --------------------------------------------------------------------

// A pair whose output does not see every state is rejected as unobservable.
#[test]
fn unobservable_pair_is_rejected() {
    let model = DiscreteModel::<2, 1> {
        period_s: TS,
        Ad: Matrix2::new(0.9, 0.0, 0.0, 0.5),
        Bd: Vector2::new(1.0, 0.0),
        C: Matrix1x2::new(0.0, 1.0),
    };
    assert!(matches!(
        check_observable(&model.Ad, &model.C),
        Err(DesignError::Unobservable { .. })
    ));
    let err = design_observer(&model, &z(&[0.5, 0.6])).unwrap_err();
    assert!(matches!(err, DesignError::Unobservable { .. }), "{err:?}");
    assert!(err.to_string().contains("not observable"), "{err}");
}

// A motor whose current does not reach the shaft (Kt ≈ 0) is rejected, not given an
// astronomically large gain.
#[test]
fn invisible_current_is_unobservable() {
    let mut p = MotorParams::PAPER;
    p.torque_constant_nm_per_a = 1e-13;
    let err = MotorDesign::new(p, TS, &z(&[0.9, 0.5])).unwrap_err();
    assert!(matches!(err, DesignError::Unobservable { .. }), "{err:?}");
}

// A z-plane pole on the unit circle is rejected and the message names it.
#[test]
fn unstable_z_pole_is_rejected_and_named() {
    let err = MotorDesign::new(MotorParams::PAPER, TS, &z(&[1.0, 0.5])).unwrap_err();
    match &err {
        DesignError::UnstablePole { z, magnitude, .. } => {
            assert_eq!(*z, Complex::new(1.0, 0.0));
            assert_eq!(*magnitude, 1.0);
        }
        other => panic!("expected UnstablePole, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("z = 1+0i") && msg.contains("|z| = 1.000000"),
        "{msg}"
    );
    // Outside the circle, and a complex pair outside it, too.
    assert!(matches!(
        MotorDesign::new(MotorParams::PAPER, TS, &z(&[0.5, -1.2])),
        Err(DesignError::UnstablePole { .. })
    ));
    let pair = PoleSpec::Z(vec![Pole::Complex([0.8, 0.7]), Pole::Complex([0.8, -0.7])]);
    assert!(matches!(
        MotorDesign::new(MotorParams::PAPER, TS, &pair),
        Err(DesignError::UnstablePole { .. })
    ));
}

// An unstable s-plane pole is rejected; the message gives both z and the s it came from.
#[test]
fn unstable_s_pole_is_rejected_and_named() {
    let err = MotorDesign::new(MotorParams::PAPER, TS, &s(&[5.0, -100.0])).unwrap_err();
    assert!(matches!(err, DesignError::UnstablePole { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains("from s = 5+0i"), "{msg}");
    assert!(msg.contains(&format!("{}", (5.0 * TS).exp())), "{msg}");
    // s = 0 maps to z = 1: not inside the circle either.
    assert!(matches!(
        MotorDesign::new(MotorParams::PAPER, TS, &s(&[0.0, -100.0])),
        Err(DesignError::UnstablePole { .. })
    ));
}

// A complex pole without its conjugate cannot be placed with a real gain.
#[test]
fn missing_conjugate_is_rejected() {
    let spec = PoleSpec::Z(vec![Pole::Complex([0.5, 0.1]), Pole::Real(0.5)]);
    let err = MotorDesign::new(MotorParams::PAPER, TS, &spec).unwrap_err();
    assert_eq!(err, DesignError::MissingConjugate(Complex::new(0.5, 0.1)));
    assert!(err.to_string().contains("0.5+0.1i"), "{err}");
    // The same complex pole twice is not a conjugate pair.
    let twice = PoleSpec::S(vec![
        Pole::Complex([-30.0, 10.0]),
        Pole::Complex([-30.0, 10.0]),
    ]);
    assert!(matches!(
        MotorDesign::new(MotorParams::PAPER, TS, &twice),
        Err(DesignError::MissingConjugate(_))
    ));
}

// Exactly one pole per state is required.
#[test]
fn wrong_pole_count_is_rejected() {
    for poles in [vec![], vec![0.5], vec![0.5, 0.6, 0.7]] {
        let got = poles.len();
        let err = MotorDesign::new(MotorParams::PAPER, TS, &z(&poles)).unwrap_err();
        assert_eq!(err, DesignError::PoleCount { expected: 2, got });
    }
}

// A NaN or infinite pole is rejected rather than producing a NaN gain.
#[test]
fn non_finite_pole_is_rejected() {
    for bad in [f64::NAN, f64::INFINITY] {
        let err = MotorDesign::new(MotorParams::PAPER, TS, &z(&[bad, 0.5])).unwrap_err();
        assert!(matches!(err, DesignError::PoleNotFinite(_)), "{err:?}");
    }
}

// A non-physical motor parameter is rejected and the message names the key.
#[test]
fn bad_motor_parameter_names_the_key() {
    type Set = fn(&mut MotorParams, f64);
    let keys: [(&str, Set); 5] = [
        ("resistance_ohm", |p, v| p.resistance_ohm = v),
        ("inductance_h", |p, v| p.inductance_h = v),
        ("back_emf_v_s_per_rad", |p, v| p.back_emf_v_s_per_rad = v),
        ("torque_constant_nm_per_a", |p, v| {
            p.torque_constant_nm_per_a = v
        }),
        ("inertia_kg_m2", |p, v| p.inertia_kg_m2 = v),
    ];
    for (key, set) in keys {
        for value in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let mut p = MotorParams::PAPER;
            set(&mut p, value);
            let err = MotorDesign::new(p, TS, &z(&[0.9, 0.5])).unwrap_err();
            match &err {
                DesignError::Parameter { name, .. } => assert_eq!(*name, key),
                other => panic!("{key} = {value}: expected Parameter, got {other:?}"),
            }
            assert!(err.to_string().starts_with(key), "{err}");
        }
    }
    // Damping may be 0 (a frictionless shaft) but not negative or NaN.
    let mut p = MotorParams::PAPER;
    p.damping_nm_s_per_rad = 0.0;
    assert!(p.validate().is_ok());
    for value in [-0.1, f64::NAN] {
        p.damping_nm_s_per_rad = value;
        let err = MotorDesign::new(p, TS, &z(&[0.9, 0.5])).unwrap_err();
        assert!(
            matches!(
                err,
                DesignError::Parameter {
                    name: "damping_nm_s_per_rad",
                    ..
                }
            ),
            "{err:?}"
        );
    }
}

// The loop period must be a positive, finite number of seconds.
#[test]
fn bad_period_is_rejected() {
    for period in [0.0, -0.005, f64::NAN, f64::INFINITY] {
        let err = MotorDesign::new(MotorParams::PAPER, period, &s(&[-15.0, -115.0])).unwrap_err();
        assert!(
            matches!(err, DesignError::Period(p) if p.to_bits() == period.to_bits()),
            "{err:?}"
        );
        assert!(err.to_string().contains("period_s"), "{err}");
    }
    let c = MotorParams::PAPER.state_space().unwrap();
    assert!(matches!(
        zoh(&c.A, &c.B, &c.C, f64::NAN),
        Err(DesignError::Period(_))
    ));
}

// --- multi-output API -----------------------------------------------------------------

// With two outputs (C = I) the same API places the poles of Ad - L·C.
#[test]
fn multi_output_design_places_poles() {
    let c = MotorParams::PAPER.state_space().unwrap();
    let model = zoh(&c.A, &c.B, &Matrix2::identity(), TS).unwrap();
    for spec in [
        z(&[0.6, 0.3]),
        PoleSpec::Z(vec![Pole::Complex([0.4, 0.2]), Pole::Complex([0.4, -0.2])]),
    ] {
        let d = design_observer(&model, &spec).unwrap();
        let (trace, det) = trace_det(&(model.Ad - d.gain * model.C));
        let (sum, product) = sum_product(&d.poles_z);
        assert_relative_eq!(trace, sum, max_relative = 1e-9);
        assert_relative_eq!(det, product, max_relative = 1e-9);
        // g is I - C(I - Ad + LC)⁻¹L (2×2 here).
        let g = Matrix2::identity()
            - model.C
                * (Matrix2::identity() - model.Ad + d.gain * model.C)
                    .try_inverse()
                    .unwrap()
                * d.gain;
        assert_relative_eq!(d.sensor_bias_gain, g, max_relative = 1e-12, epsilon = 1e-12);
    }
}

// A two-output model where no single output is observable on its own still gets its
// poles placed (via a combination of the outputs).
#[test]
fn multi_output_with_decoupled_states() {
    let model = DiscreteModel::<2, 2> {
        period_s: TS,
        Ad: Matrix2::new(0.9, 0.0, 0.0, 0.5),
        Bd: Vector2::new(1.0, 1.0),
        C: Matrix2::identity(),
    };
    let d = design_observer(&model, &z(&[0.2, 0.1])).unwrap();
    let (trace, det) = trace_det(&(model.Ad - d.gain * model.C));
    assert_relative_eq!(trace, 0.3, max_relative = 1e-9);
    assert_relative_eq!(det, 0.02, max_relative = 1e-9);
}
