//! The one start of an experiment (`prepare`): what it accepts, what it refuses and
//! with which key, and that the offline driver and the loop's start both run what
//! it compiled.

mod util;

use motorlab_daq::VoltRange;
use motorlab_fdd::{OutputLimits, Scenario, Schedule};
use motorlab_rt::{
    ExperimentStart, PrepareError, RunError, card_limits, prepare, run_prepared, run_unpaced,
};
use serde_json::json;
use util::{engine, setup, sim};

const PERIOD_S: f64 = 0.005;
const CARD: OutputLimits = OutputLimits {
    card_min_v: -10.0,
    card_max_v: 10.0,
    max_abs_v: None,
};

fn schedule(v: serde_json::Value) -> Schedule {
    serde_json::from_value(v).unwrap()
}

#[test]
fn a_schedule_within_the_limits_is_compiled_with_its_voltage_and_ticks() {
    let s = schedule(json!({"duration_s": 2, "faults": [
        {"kind": "abrupt", "target": "actuator", "start_s": 0.5, "magnitude": -1.5}]}));
    let p = prepare(&s, 6.0, PERIOD_S, CARD).unwrap();
    // No voltage in the schedule: the default; 2 s at 5 ms is 400 ticks.
    assert_eq!((p.voltage_v(), p.ticks()), (6.0, 400));
    assert_eq!((p.command().min_v, p.command().min_t_s), (4.5, 0.5));
    assert_eq!(p.command().max_v, 6.0);
    assert_eq!(p.faults().period_s(), Some(PERIOD_S));
    // The schedule's own voltage wins over the default.
    let s = schedule(json!({"duration_s": 1, "voltage_v": -3, "faults": []}));
    assert_eq!(prepare(&s, 6.0, PERIOD_S, CARD).unwrap().voltage_v(), -3.0);
}

#[test]
fn each_refusal_names_the_key_to_change() {
    // An invalid schedule: the validation's key.
    let e = prepare(
        &schedule(json!({"duration_s": 0, "faults": []})),
        6.0,
        PERIOD_S,
        CARD,
    )
    .unwrap_err();
    assert!(matches!(e, PrepareError::Schedule(_)), "{e}");
    assert_eq!(e.field(), "duration_s");
    // The experiment's voltage outside the card.
    let e = prepare(
        &schedule(json!({"duration_s": 1, "voltage_v": 10.5, "faults": []})),
        6.0,
        PERIOD_S,
        CARD,
    )
    .unwrap_err();
    assert!(matches!(e, PrepareError::Voltage(_)), "{e}");
    assert_eq!(e.field(), "voltage_v");
    // An actuator fault taking a voltage inside the card outside it.
    let e = prepare(
        &schedule(json!({"duration_s": 2, "faults": [
            {"kind": "abrupt", "target": "actuator", "start_s": 0.5, "magnitude": 5}]})),
        6.0,
        PERIOD_S,
        CARD,
    )
    .unwrap_err();
    assert!(matches!(e, PrepareError::Output(_)), "{e}");
    assert_eq!(e.field(), "faults[0].magnitude");
    assert!(e.to_string().contains("commands 11 V at t = 0.5 s"), "{e}");
}

#[test]
fn max_voltage_narrows_the_card_range() {
    let limits = card_limits(VoltRange::BIPOLAR_10V, Some(7.0));
    let s = schedule(json!({"duration_s": 1, "voltage_v": 7, "faults": []}));
    assert!(prepare(&s, 6.0, PERIOD_S, limits).is_ok());
    let s = schedule(json!({"duration_s": 1, "voltage_v": 7.5, "faults": []}));
    let e = prepare(&s, 6.0, PERIOD_S, limits).unwrap_err();
    assert!(matches!(e, PrepareError::Voltage(_)), "{e}");
    assert!(e.to_string().contains("loop.max_voltage_v = 7"), "{e}");
    // Without the narrowing, the card alone allows it.
    assert!(prepare(&s, 6.0, PERIOD_S, card_limits(VoltRange::BIPOLAR_10V, None)).is_ok());
}

#[test]
fn a_refusal_offline_is_the_same_refusal() {
    let s = setup("default.toml");
    let mut e = engine(&s, sim(&s));
    let bad = schedule(json!({"duration_s": 2, "faults": [
        {"kind": "abrupt", "target": "actuator", "start_s": 0.5, "magnitude": 5}]}));
    let offline = run_unpaced(&mut e, &bad, 6.0, |_| {}).unwrap_err();
    let RunError::Output(offline) = offline else {
        panic!("{offline}")
    };
    let PrepareError::Output(prepared) = prepare(&bad, 6.0, PERIOD_S, CARD).unwrap_err() else {
        panic!("not an output error")
    };
    assert_eq!(offline, prepared);
    assert_eq!(e.card().output_v(), 0.0, "nothing was written");
}

#[test]
fn a_prepared_run_is_the_unpaced_run_and_the_loops_start() {
    let s = setup("paper.toml");
    let schedule = Scenario::Intermittent.schedule();
    let mut a = Vec::new();
    run_unpaced(&mut engine(&s, sim(&s)), &schedule, 6.0, |o| a.push(*o)).unwrap();
    let mut b = Vec::new();
    let p = prepare(&schedule, 6.0, PERIOD_S, CARD).unwrap();
    let ticks = run_prepared(&mut engine(&s, sim(&s)), p, |o| b.push(*o)).unwrap();
    assert_eq!(ticks, a.len() as u64);
    assert!(
        a.iter()
            .zip(&b)
            .all(|(x, y)| x.r.to_bits() == y.r.to_bits() && x.u_applied == y.u_applied)
    );
    // The loop's start from the same schedule: same voltage, ticks and command.
    let from_new = ExperimentStart::new(7, &schedule, PERIOD_S, 6.0).unwrap();
    let from_prepared =
        ExperimentStart::prepared(7, prepare(&schedule, 6.0, PERIOD_S, CARD).unwrap());
    assert_eq!(
        (from_new.ticks, from_new.voltage_v, from_new.command),
        (
            from_prepared.ticks,
            from_prepared.voltage_v,
            from_prepared.command
        )
    );
}
