//! The output check (issue 12, finding 1): a schedule is judged by the voltage it
//! commands at every instant, its `voltage_v` plus every actuator fault, against the
//! card's range and `[loop] max_voltage_v`. Exactly at a limit is accepted, just over
//! it refused, naming the key to change, the voltage, the instant and the limit.

use motorlab_fdd::{OutputLimits, Schedule, check_output};
use serde_json::{Value, json};

const PERIOD_S: f64 = 0.005;
const CARD: OutputLimits = OutputLimits {
    card_min_v: -10.0,
    card_max_v: 10.0,
    max_abs_v: None,
};

fn schedule(v: Value) -> Schedule {
    let s: Schedule = serde_json::from_value(v.clone()).unwrap();
    s.validate(PERIOD_S).unwrap_or_else(|e| panic!("{v}: {e}"));
    s
}

fn abrupt(voltage_v: f64, magnitude: f64) -> Schedule {
    schedule(json!({"duration_s": 2, "voltage_v": voltage_v, "faults": [
        {"kind": "abrupt", "target": "actuator", "start_s": 0.5, "magnitude": magnitude}]}))
}

#[test]
fn the_audits_abrupt_step_is_refused_naming_the_magnitude_the_voltage_and_the_instant() {
    // The configuration's 6 V plus 5 V: 11 V from 0.5 s.
    let s = schedule(json!({"duration_s": 2, "faults": [
        {"kind": "abrupt", "target": "actuator", "start_s": 0.5, "magnitude": 5}]}));
    let e = check_output(&s, 6.0, PERIOD_S, CARD).unwrap_err();
    assert_eq!(e.field, "faults[0].magnitude");
    assert_eq!(e.voltage_v, 11.0);
    assert_eq!(e.t_s, 0.5);
    let text = e.to_string();
    for part in ["faults[0].magnitude", "11 V", "t = 0.5 s", "[-10, 10] V"] {
        assert!(text.contains(part), "{part} missing from: {text}");
    }
}

#[test]
fn exactly_at_the_limit_is_accepted_and_just_over_it_refused() {
    let r = check_output(&abrupt(6.0, 4.0), 6.0, PERIOD_S, CARD).unwrap();
    assert_eq!((r.max_v, r.max_t_s, r.min_v), (10.0, 0.5, 6.0));
    let r = check_output(&abrupt(-6.0, -4.0), 6.0, PERIOD_S, CARD).unwrap();
    assert_eq!(r.min_v, -10.0);
    assert!(check_output(&abrupt(6.0, 4.000_001), 6.0, PERIOD_S, CARD).is_err());
    assert!(check_output(&abrupt(-6.0, -4.000_001), 6.0, PERIOD_S, CARD).is_err());
    // The audit's 10 V + 0.01.
    let e = check_output(&abrupt(10.0, 0.01), 6.0, PERIOD_S, CARD).unwrap_err();
    assert_eq!(
        (e.field.as_str(), e.voltage_v),
        ("faults[0].magnitude", 10.01)
    );
    // The experiment's own voltage at the edge, and over it.
    let bare = |v: f64| schedule(json!({"duration_s": 1, "voltage_v": v}));
    assert!(check_output(&bare(10.0), 6.0, PERIOD_S, CARD).is_ok());
    let e = check_output(&bare(10.5), 6.0, PERIOD_S, CARD).unwrap_err();
    assert_eq!(e.field, "voltage_v");
}

#[test]
fn a_pulse_names_its_own_magnitude() {
    let s = schedule(json!({"duration_s": 3, "faults": [{"kind": "intermittent",
        "target": "actuator", "pulses": [
            {"start_s": 0.5, "duration_s": 0.25, "magnitude": 1},
            {"start_s": 1.0, "duration_s": 0.25, "magnitude": -17}]}]}));
    let e = check_output(&s, 6.0, PERIOD_S, CARD).unwrap_err();
    assert_eq!(e.field, "faults[0].pulses[1].magnitude");
    assert_eq!((e.voltage_v, e.t_s), (-11.0, 1.0));
}

#[test]
fn overlapping_faults_add_up_and_the_one_pushing_hardest_is_named() {
    let s = |second_start: f64| {
        schedule(json!({"duration_s": 3, "faults": [
            {"kind": "abrupt", "target": "actuator", "start_s": 0.5, "end_s": 1.0, "magnitude": 1.5},
            {"kind": "abrupt", "target": "actuator", "start_s": second_start, "magnitude": 3}]}))
    };
    // 6 + 1.5 + 3 = 10.5 V while both act.
    let e = check_output(&s(0.8), 6.0, PERIOD_S, CARD).unwrap_err();
    assert_eq!(
        (e.field.as_str(), e.voltage_v),
        ("faults[1].magnitude", 10.5)
    );
    assert_eq!(e.t_s, 0.8);
    // One after the other: 9 V at most.
    let r = check_output(&s(1.0), 6.0, PERIOD_S, CARD).unwrap();
    assert_eq!(r.max_v, 9.0);
}

#[test]
fn a_ramp_is_checked_up_to_the_last_tick_of_the_run() {
    let ramp = |duration_s: f64| {
        schedule(json!({"duration_s": duration_s, "faults": [
            {"kind": "incipient", "target": "actuator", "start_s": 1.0, "slope_per_s": 1.0}]}))
    };
    // Its last tick is 4.995 s: 6 + 3.995 V.
    let r = check_output(&ramp(5.0), 6.0, PERIOD_S, CARD).unwrap();
    assert!((r.max_v - 9.995).abs() < 1e-9, "{r:?}");
    // At 5 s it commands exactly 10 V (accepted); the first instant over is the
    // next tick.
    let e = check_output(&ramp(6.0), 6.0, PERIOD_S, CARD).unwrap_err();
    assert_eq!(e.field, "faults[0].slope_per_s");
    assert!((e.t_s - 5.005).abs() < 1e-9, "{e}");
    assert!((e.voltage_v - 10.005).abs() < 1e-9, "{e}");
    // A ramp that ends in time is fine however long the run.
    let ended = schedule(json!({"duration_s": 60, "faults": [{"kind": "incipient",
        "target": "actuator", "start_s": 1.0, "end_s": 4.0, "slope_per_s": 1.0}]}));
    assert!(check_output(&ended, 6.0, PERIOD_S, CARD).is_ok());
}

#[test]
fn sensor_faults_and_a_disconnect_command_nothing_more() {
    let s = schedule(json!({"duration_s": 3, "voltage_v": 10, "faults": [
        {"kind": "abrupt", "target": "sensor", "start_s": 0.5, "magnitude": 500},
        {"kind": "disconnect", "target": "actuator", "start_s": 1.0, "duration_s": 0.5}]}));
    let r = check_output(&s, 6.0, PERIOD_S, CARD).unwrap();
    assert_eq!((r.min_v, r.min_t_s, r.max_v), (0.0, 1.0, 10.0));
}

#[test]
fn max_voltage_narrows_the_card_range_and_says_so() {
    let limits = OutputLimits {
        max_abs_v: Some(7.0),
        ..CARD
    };
    assert!(check_output(&abrupt(6.0, 1.0), 6.0, PERIOD_S, limits).is_ok());
    let e = check_output(&abrupt(6.0, 1.5), 6.0, PERIOD_S, limits).unwrap_err();
    assert_eq!(e.voltage_v, 7.5);
    assert!(e.to_string().contains("loop.max_voltage_v = 7"), "{e}");
}

#[test]
fn absurd_numbers_are_refused_by_validate_naming_the_key() {
    for (fault, key) in [
        (
            json!({"kind": "abrupt", "target": "actuator", "start_s": 0.5, "magnitude": 1e308}),
            "faults[0].magnitude",
        ),
        (
            json!({"kind": "abrupt", "target": "sensor", "start_s": 0.5, "magnitude": -1e308}),
            "faults[0].magnitude",
        ),
        (
            json!({"kind": "incipient", "target": "sensor", "start_s": 0.5, "slope_per_s": 1e308}),
            "faults[0].slope_per_s",
        ),
        (
            json!({"kind": "abrupt", "target": "sensor", "start_s": 0.5, "end_s": 1e308, "magnitude": 1}),
            "faults[0].end_s",
        ),
        (
            json!({"kind": "disconnect", "target": "sensor", "start_s": 0.5, "duration_s": 1e308}),
            "faults[0].duration_s",
        ),
        (
            json!({"kind": "intermittent", "target": "sensor", "pulses": [
                {"start_s": 0.5, "duration_s": 0.1, "magnitude": 1e308}]}),
            "faults[0].pulses[0].magnitude",
        ),
    ] {
        let s: Schedule =
            serde_json::from_value(json!({"duration_s": 2, "faults": [fault]})).unwrap();
        let e = s.validate(PERIOD_S).expect_err("an absurd number");
        assert_eq!(e.key, key, "{e}");
        assert!(e.problem.contains("limit"), "{e}");
    }
    // Sizes at the bounds are accepted.
    let s: Schedule = serde_json::from_value(json!({"duration_s": 86400, "faults": [
        {"kind": "abrupt", "target": "sensor", "start_s": 0.5, "magnitude": 1000}]}))
    .unwrap();
    s.validate(PERIOD_S).unwrap();
    let long: Schedule = serde_json::from_value(json!({"duration_s": 86400.5})).unwrap();
    assert_eq!(long.validate(PERIOD_S).unwrap_err().key, "duration_s");
    // Too many fault windows.
    let pulses: Vec<Value> = (0..1001)
        .map(|i| json!({"start_s": f64::from(i) * 0.001, "duration_s": 0.001, "magnitude": 0.1}))
        .collect();
    let many: Schedule = serde_json::from_value(json!({"duration_s": 2, "faults": [
        {"kind": "intermittent", "target": "sensor", "pulses": pulses}]}))
    .unwrap();
    assert_eq!(many.validate(PERIOD_S).unwrap_err().key, "faults");
}

#[test]
fn absurd_bands_are_refused_naming_the_threshold() {
    let mut a = motorlab_fdd::AlarmConfig {
        band: motorlab_fdd::Band {
            lower: -1e308,
            upper: 0.1,
        },
        raise_after: 1,
        clear_after: 1,
        arm_after_s: 0.0,
    };
    let e = a.validate().unwrap_err();
    assert!(e.to_string().starts_with("lower = "), "{e}");
    a.band.lower = -1000.0;
    a.validate().unwrap();
    a.band.upper = 1e308;
    assert!(
        a.validate()
            .unwrap_err()
            .to_string()
            .starts_with("upper = ")
    );
}
