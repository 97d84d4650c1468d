//! One tick, precisely (PAPER.md): fault → residual on the old estimate → alarm →
//! update with the commanded voltage → voltage out with the actuator fault. Pinned with
//! a hand-computable observer, then NaN/inf handling.
#![allow(non_snake_case)]

mod util;

use approx::assert_relative_eq;
use motorlab_fdd::{
    Detector, Fault, FaultInjector, Observer, Side, Target, TickOutput, Transition,
};
use nalgebra::{Vector1, Vector2};
use util::{alarm, hand_design};

const EPS: f64 = 1e-12;

/// Sensor step +0.5 from t = 0.1 s (tick 1); actuator step +0.25 V from t = 0.2 s (tick 2).
fn ordering_faults() -> FaultInjector {
    FaultInjector::new(
        &[
            Fault::Abrupt {
                target: Target::Sensor,
                start_s: 0.1,
                end_s: None,
                magnitude: 0.5,
            },
            Fault::Abrupt {
                target: Target::Actuator,
                start_s: 0.2,
                end_s: None,
                magnitude: 0.25,
            },
        ],
        0.1,
    )
}

// The tick order of PAPER.md, computed by hand with
// Ad = [[0.5, 0.1], [0.2, 0.8]], Bd = [1, 0.5], C = [0, 1], L = [0.1, 0.3]:
//
// k=0: y=1.0, no fault → y_f=1.0; ŷ = C·x̂0 = 0; r = 1.0; u_applied = 2.0
//      x̂1 = Ad·0 + Bd·2 + L·1 = [2, 1] + [0.1, 0.3] = [2.1, 1.3]
// k=1: y=1.0, sensor +0.5 → y_f=1.5; ŷ = 1.3; r = 0.2; u_applied = 2.0
//      Ad·x̂1 = [1.05 + 0.13, 0.42 + 1.04] = [1.18, 1.46]
//      x̂2 = [1.18, 1.46] + [2, 1] + [0.02, 0.06] = [3.2, 2.52]
// k=2: y=2.0, sensor +0.5 → y_f=2.5; ŷ = 2.52; r = -0.02; u_applied = 2.0 + 0.25
//      Ad·x̂2 = [1.6 + 0.252, 0.64 + 2.016] = [1.852, 2.656]
//      x̂3 = [1.852, 2.656] + Bd·2 (the COMMANDED u) + L·(-0.02)
//         = [3.852, 3.656] + [-0.002, -0.006] = [3.85, 3.65]
// k=3: ŷ = 3.65 (3.775 if the observer had been fed u_applied).
#[test]
fn tick_order_by_hand() {
    let mut det = Detector::new(&hand_design(), alarm(-10.0, 10.0, 1, 1, 0.0));
    det.start(ordering_faults()).unwrap();

    let t0 = det.step(1.0, 2.0);
    assert_eq!(t0.tick, 0);
    assert_relative_eq!(t0.y, 1.0, epsilon = EPS);
    assert_relative_eq!(t0.y_hat, 0.0, epsilon = EPS);
    assert_relative_eq!(t0.r, 1.0, epsilon = EPS);
    assert_relative_eq!(t0.u_applied, 2.0, epsilon = EPS);
    assert!(!t0.truth.any());

    let t1 = det.step(1.0, 2.0);
    assert_eq!(t1.tick, 1);
    assert_relative_eq!(t1.t_s, 0.1, epsilon = EPS);
    assert_relative_eq!(t1.y, 1.5, epsilon = EPS); // the sensor fault is in y before r
    assert_relative_eq!(t1.y_hat, 1.3, epsilon = EPS); // x̂1 from the update at k=0
    assert_relative_eq!(t1.r, 0.2, epsilon = EPS);
    assert_relative_eq!(t1.u_applied, 2.0, epsilon = EPS);
    assert_eq!(t1.truth.sensor_offset, 0.5);

    let t2 = det.step(2.0, 2.0);
    assert_relative_eq!(t2.y, 2.5, epsilon = EPS);
    assert_relative_eq!(t2.y_hat, 2.52, epsilon = EPS);
    assert_relative_eq!(t2.r, -0.02, epsilon = EPS);
    assert_relative_eq!(t2.u_applied, 2.25, epsilon = EPS); // actuator fault only here
    assert_eq!(t2.truth.actuator_offset, 0.25);

    let t3 = det.step(3.65 - 0.5, 2.0);
    assert_relative_eq!(t3.y_hat, 3.65, epsilon = EPS);
    assert_relative_eq!(t3.r, 0.0, epsilon = EPS);
    assert_eq!(det.tick(), 4);
}

// The observer alone follows the same arithmetic, full state visible.
#[test]
fn observer_state_by_hand() {
    let mut obs = Observer::new(&hand_design());
    assert_eq!(*obs.state(), Vector2::zeros());
    let r = obs.step(&Vector1::new(1.0), 2.0);
    assert_relative_eq!(r[0], 1.0, epsilon = EPS);
    assert_relative_eq!(*obs.state(), Vector2::new(2.1, 1.3), epsilon = EPS);
    let r = obs.step(&Vector1::new(1.5), 2.0);
    assert_relative_eq!(r[0], 0.2, epsilon = EPS);
    assert_relative_eq!(*obs.state(), Vector2::new(3.2, 2.52), epsilon = EPS);
    let r = obs.step(&Vector1::new(2.5), 2.0);
    assert_relative_eq!(r[0], -0.02, epsilon = EPS);
    assert_relative_eq!(*obs.state(), Vector2::new(3.85, 3.65), epsilon = EPS);
    assert_relative_eq!(obs.estimate()[0], 3.65, epsilon = EPS);
    obs.reset();
    assert_eq!(*obs.state(), Vector2::zeros());
}

// The alarm is evaluated on r[k] of this tick (before the estimate moves).
#[test]
fn alarm_sees_this_ticks_residual() {
    // Band [-0.1, 0.1]: r = 1.0 at k=0 raises at once; r = 0.2 at k=1 keeps it up.
    let mut det = Detector::new(&hand_design(), alarm(-0.1, 0.1, 1, 1, 0.0));
    let t0 = det.step(1.0, 2.0);
    assert_eq!(
        t0.residual_event,
        Some(Transition::Raised(Some(Side::Upper)))
    );
    assert_eq!(t0.residual_alarm, Some(Side::Upper));
    assert!(t0.alarm());
    // k=1 without the sensor fault: y = 1.3 = ŷ, r = 0 → cleared at this tick.
    let t1 = det.step(1.3, 2.0);
    assert_relative_eq!(t1.r, 0.0, epsilon = EPS);
    assert_eq!(t1.residual_event, Some(Transition::Cleared));
    assert!(!t1.alarm());
}

// start() goes back to rest: tick 0, x̂ = 0, alarms cleared, new faults in force.
#[test]
fn start_restarts_from_rest() {
    let mut det = Detector::new(&hand_design(), alarm(-0.1, 0.1, 1, 5, 0.0));
    det.start(ordering_faults()).unwrap();
    let first: Vec<TickOutput> = (0..3).map(|_| det.step(1.0, 2.0)).collect();
    assert!(det.step(f64::NAN, 2.0).invalid_alarm);
    det.start(ordering_faults()).unwrap();
    assert_eq!(det.tick(), 0);
    let again: Vec<TickOutput> = (0..3).map(|_| det.step(1.0, 2.0)).collect();
    assert_eq!(first, again);
    // Without faults the sensor step is gone.
    det.start(FaultInjector::none()).unwrap();
    det.step(1.0, 2.0);
    assert_relative_eq!(det.step(1.0, 2.0).y, 1.0, epsilon = EPS);
}

// replay() is the same step: identical outputs to stepping by hand.
#[test]
fn replay_equals_step() {
    let y = [1.0, 1.0, 2.0, f64::NAN, 3.0, 2.9];
    let u = [2.0, 2.0, 2.0, 2.0, 2.0];
    let mut a = Detector::new(&hand_design(), alarm(-0.1, 0.1, 2, 2, 0.0));
    a.start(ordering_faults()).unwrap();
    let stepped: Vec<TickOutput> = y.iter().zip(&u).map(|(&y, &u)| a.step(y, u)).collect();
    let mut b = Detector::new(&hand_design(), alarm(-0.1, 0.1, 2, 2, 0.0));
    b.start(ordering_faults()).unwrap();
    let mut replayed = Vec::new();
    b.replay(&y, &u, |t| replayed.push(*t));
    assert_eq!(replayed.len(), 5, "stops at the shorter slice");
    // NaN != NaN, so compare bit patterns of r.
    for (s, r) in stepped.iter().zip(&replayed) {
        assert_eq!(s.r.to_bits(), r.r.to_bits());
        assert_eq!(
            (s.y_hat, s.residual_alarm, s.invalid_alarm),
            (r.y_hat, r.residual_alarm, r.invalid_alarm)
        );
    }
}

// --- NaN / inf measurements ------------------------------------------------------------

// A NaN measurement never enters the state: the next estimate is the open-loop
// prediction Ad·x̂ + Bd·u; r is NaN and the invalid alarm is raised at once, even before
// the residual alarm is armed; it clears after clear_after valid ticks.
#[test]
fn nan_measurement_predicts_open_loop_and_raises_invalid() {
    // arm_after_s = 100 s: the residual alarm can't raise in this test.
    let mut det = Detector::new(&hand_design(), alarm(-0.1, 0.1, 1, 2, 100.0));
    // k=0: as in tick_order_by_hand → x̂1 = [2.1, 1.3].
    let t0 = det.step(1.0, 2.0);
    assert!(t0.valid && !t0.invalid_alarm && t0.invalid_event.is_none());

    // k=1: NaN. x̂2 = Ad·x̂1 + Bd·2 = [1.18 + 2, 1.46 + 1] = [3.18, 2.46].
    let t1 = det.step(f64::NAN, 2.0);
    assert!(!t1.valid);
    assert!(t1.r.is_nan());
    assert_relative_eq!(t1.y_hat, 1.3, epsilon = EPS);
    assert!(t1.invalid_alarm && t1.alarm());
    assert_eq!(t1.invalid_event, Some(Transition::Raised(None)));
    assert_eq!(t1.residual_alarm, None);
    assert_eq!(t1.u_applied, 2.0);

    // k=2: valid; ŷ is the open-loop prediction; first valid tick, alarm still up.
    // x̂3 = Ad·[3.18, 2.46] + [2, 1] + L·(3.0 - 2.46)
    //    = [1.59 + 0.246, 0.636 + 1.968] + [2, 1] + [0.054, 0.162] = [3.89, 3.766]
    let t2 = det.step(3.0, 2.0);
    assert!(t2.valid && t2.y_hat.is_finite());
    assert_relative_eq!(t2.y_hat, 2.46, epsilon = EPS);
    assert_relative_eq!(t2.r, 0.54, epsilon = EPS);
    assert!(t2.invalid_alarm);
    assert_eq!(t2.invalid_event, None);

    // k=3: second valid tick clears the invalid alarm.
    let t3 = det.step(3.766, 2.0);
    assert_relative_eq!(t3.y_hat, 3.766, epsilon = EPS);
    assert!(!t3.invalid_alarm);
    assert_eq!(t3.invalid_event, Some(Transition::Cleared));
}

// ±inf is invalid exactly like NaN, and a run of invalid ticks raises only once; an
// invalid tick in the middle of the clearing count restarts it.
#[test]
fn infinite_measurements_and_clearing_count() {
    let mut det = Detector::new(&hand_design(), alarm(-10.0, 10.0, 1, 2, 0.0));
    let events: Vec<_> = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        0.0,
        f64::NAN,
        0.0,
        0.0,
        0.0,
    ]
    .iter()
    .map(|&y| {
        let t = det.step(y, 0.0);
        assert_eq!(t.valid, y.is_finite());
        assert!(t.y_hat.is_finite(), "the estimate stays finite");
        (t.invalid_alarm, t.invalid_event)
    })
    .collect();
    assert_eq!(
        events,
        vec![
            (true, Some(Transition::Raised(None))),
            (true, None),
            (true, None),
            (true, None),                       // 1 valid
            (true, None),                       // invalid again: count restarts
            (true, None),                       // 1 valid
            (false, Some(Transition::Cleared)), // 2 valid
            (false, None),
        ]
    );
}

// An invalid measurement neither raises, clears nor re-sides the residual alarm.
#[test]
fn nan_leaves_residual_alarm_alone() {
    let mut det = Detector::new(&hand_design(), alarm(-0.1, 0.1, 1, 1, 0.0));
    let t0 = det.step(1.0, 2.0); // r = 1.0: raised upper
    assert_eq!(t0.residual_alarm, Some(Side::Upper));
    for _ in 0..3 {
        let t = det.step(f64::NAN, 2.0);
        assert_eq!(t.residual_alarm, Some(Side::Upper));
        assert_eq!(t.residual_event, None);
        assert!(t.invalid_alarm);
    }
    // And a NaN does not raise a cleared residual alarm either.
    let mut det = Detector::new(&hand_design(), alarm(-10.0, 10.0, 1, 1, 0.0));
    for _ in 0..3 {
        let t = det.step(f64::NAN, 2.0);
        assert_eq!((t.residual_alarm, t.residual_event), (None, None));
    }
}

// A sensor fault added to a NaN stays NaN (invalid); a disconnected sensor reads 0,
// which is a valid number and goes through the residual.
#[test]
fn faults_and_invalid_measurements() {
    let faults = FaultInjector::new(
        &[
            Fault::Abrupt {
                target: Target::Sensor,
                start_s: 0.0,
                end_s: None,
                magnitude: 0.5,
            },
            Fault::Disconnect {
                target: Target::Sensor,
                start_s: 0.2,
                duration_s: 0.1,
            },
        ],
        0.1,
    );
    let mut det = Detector::new(&hand_design(), alarm(-10.0, 10.0, 1, 1, 0.0));
    det.start(faults).unwrap();
    assert!(!det.step(f64::NAN, 0.0).valid); // k=0: NaN + 0.5
    assert!(!det.step(f64::NAN, 0.0).valid); // k=1
    let t2 = det.step(f64::NAN, 0.0); // k=2: disconnected → reads 0
    assert!(t2.valid);
    assert_eq!(t2.y, 0.0);
    assert!(t2.r.is_finite());
}

// A schedule compiled at another period would put the faults at the wrong times: the
// detector refuses it instead.
#[test]
fn faults_compiled_at_another_period_are_refused() {
    let mut det = Detector::new(&hand_design(), alarm(-1.0, 1.0, 1, 1, 0.0));
    let err = det.start(ordering_faults_at(0.05)).unwrap_err();
    assert!(err.to_string().contains("0.05"), "{err}");
    det.start(FaultInjector::none()).unwrap();
}

fn ordering_faults_at(period_s: f64) -> FaultInjector {
    FaultInjector::new(
        &[Fault::Abrupt {
            target: Target::Sensor,
            start_s: 0.1,
            end_s: None,
            magnitude: 0.5,
        }],
        period_s,
    )
}

// Thresholds changed live take effect at the next tick; a raised alarm stays raised
// until it clears under the new band. Resetting the observer puts the estimate at rest
// without restarting the tick count.
#[test]
fn live_band_change_and_observer_reset() {
    let mut det = Detector::new(&hand_design(), alarm(-10.0, 10.0, 1, 2, 0.0));
    det.start(FaultInjector::none()).unwrap();
    assert!(
        det.step(1.0, 0.0).residual_alarm.is_none(),
        "r = 1 is inside ±10"
    );
    det.set_alarm_config(alarm(-0.5, 0.5, 1, 2, 0.0));
    assert_eq!(det.alarm_config().band.upper, 0.5);
    let out = det.step(5.0, 0.0);
    assert_eq!(out.residual_alarm, Some(Side::Upper), "r > 0.5 now raises");
    det.reset_observer();
    let out = det.step(0.0, 0.0);
    assert_eq!(out.y_hat, 0.0, "the estimate was put back to rest");
    assert_eq!(out.tick, 2, "the tick count goes on");
}
