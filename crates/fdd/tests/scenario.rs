//! The paper's five experiments: names, schedules, and an end-to-end simulated run of
//! each (plant = model, so the fault is the only thing the residual sees).

mod util;

use approx::assert_relative_eq;
use motorlab_fdd::{Detector, EpisodeLog, FaultInjector, Scenario, Score, Side, TickOutput, score};
use std::str::FromStr;
use util::{TS, alarm, paper_design};

// The command-line names parse to the five scenarios and print back the same.
#[test]
fn names_round_trip() {
    let names = [
        "fault-free",
        "abrupt",
        "incipient",
        "intermittent",
        "sensor-failure",
    ];
    for (name, sc) in names.iter().zip(Scenario::ALL) {
        assert_eq!(Scenario::from_str(name), Ok(sc));
        assert_eq!(sc.name(), *name);
        assert_eq!(sc.to_string(), *name);
    }
}

// An unknown name is an error that repeats it and lists the valid names.
#[test]
fn unknown_name_is_rejected() {
    for bad in ["sensor_failure", "Abrupt", ""] {
        let e = Scenario::from_str(bad).unwrap_err();
        assert_eq!(e.0, bad);
        let msg = e.to_string();
        assert!(msg.contains(&format!("`{bad}`")), "{msg}");
        assert!(
            msg.contains("sensor-failure") && msg.contains("fault-free"),
            "{msg}"
        );
    }
}

// Every scenario is a valid 10 s schedule at the paper's 5 ms with its faults at 3 s.
#[test]
fn schedules_validate_at_5_ms() {
    for sc in Scenario::ALL {
        let s = sc.schedule();
        assert_eq!(s.validate(TS), Ok(()), "{sc}");
        assert_eq!(s.duration_s, 10.0);
        assert_eq!(s.ticks(TS), 2000);
        assert_eq!(
            s.faults.len(),
            usize::from(sc != Scenario::FaultFree),
            "{sc}"
        );
        for f in &s.faults {
            assert_eq!(f.start_s(), 3.0, "{sc}");
            assert_eq!(f.target(), motorlab_fdd::Target::Sensor, "{sc}");
            assert_eq!(
                f.kind(),
                if sc == Scenario::SensorFailure {
                    "disconnect"
                } else {
                    sc.name()
                }
            );
        }
    }
    // The paper's pulses: 1, 1.5 and 2 at 3, 5 and 7 s, 0.25 s each.
    let w = Scenario::Intermittent.schedule().faults[0].windows();
    let starts: Vec<(f64, Option<f64>)> = w.iter().map(|w| (w.start_s, w.end_s)).collect();
    assert_eq!(
        starts,
        [(3.0, Some(3.25)), (5.0, Some(5.25)), (7.0, Some(7.25))]
    );
}

/// Runs a scenario on a perfect-model plant at 6 V from rest and scores it.
fn simulate(sc: Scenario) -> (Vec<TickOutput>, Score) {
    let design = paper_design();
    let m = *design.discrete();
    let schedule = sc.schedule();
    let mut det = Detector::new(&design.observer, alarm(-0.05, 0.05, 1, 1, 0.0));
    det.start(FaultInjector::new(&schedule.faults, TS)).unwrap();
    let mut x = nalgebra::Vector2::zeros();
    let mut log = EpisodeLog::new();
    let mut outs = Vec::new();
    for _ in 0..schedule.ticks(TS) {
        let y = (m.C * x)[0];
        let out = det.step(y, 6.0);
        x = m.Ad * x + m.Bd * out.u_applied;
        log.record(&out);
        outs.push(out);
    }
    let s = score(&schedule, TS, log.episodes(), 0.5);
    (outs, s)
}

// Fault-free: the residual stays in the band and there is no alarm (Fig. 4).
#[test]
fn fault_free_run_is_quiet() {
    let (outs, s) = simulate(Scenario::FaultFree);
    assert!(outs.iter().all(|o| o.r.abs() < 1e-9 && !o.alarm()));
    assert_eq!(s.false_alarms, 0);
    // The speed reached the paper's steady state.
    assert!((outs.last().unwrap().y - 4.973).abs() < 1e-3);
}

// Abrupt: caught at the onset tick; the residual settles at g·a (the observer partly
// tracks the bias, as PAPER.md explains).
#[test]
fn abrupt_caught_at_onset() {
    let (outs, s) = simulate(Scenario::Abrupt);
    assert_eq!(s.faults[0].delay_s, Some(0.0));
    assert_eq!(outs[600].residual_alarm, Some(Side::Upper));
    assert_eq!(s.false_alarms, 0);
    let g = paper_design().sensor_bias_gain();
    assert_relative_eq!(outs.last().unwrap().r, g * 0.5, max_relative = 1e-6);
}

// Incipient: the 0.12 rad/s² sensor ramp leaves the ±0.05 band at the tick scipy
// computes for the same observer's error system (tests/reference/ramp.json, made
// by make_reference.py): 0.775 s after onset here, where the paper's bench band
// and noise give about 0.5 s (Fig. 6; the `simulate` tests check that one).
#[test]
fn incipient_caught_at_the_tick_scipy_computes() {
    let reference: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/ramp.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let schedule = Scenario::Incipient.schedule();
    let motorlab_fdd::Fault::Incipient {
        slope_per_s,
        start_s,
        ..
    } = schedule.faults[0]
    else {
        panic!("{schedule:?}")
    };
    assert_eq!(reference["slope_per_s"], slope_per_s, "the same ramp");
    assert_eq!(reference["start_s"], start_s);
    let (outs, s) = simulate(Scenario::Incipient);
    let crossing = reference["crossing_tick"].as_u64().unwrap() as usize;
    assert_eq!(
        s.faults[0].delay_s,
        reference["delay_s"].as_f64(),
        "raised at tick {crossing}"
    );
    assert_eq!(outs[crossing].residual_alarm, Some(Side::Upper));
    assert_eq!(outs[crossing - 1].residual_alarm, None);
    for (tick, key) in [
        (crossing - 1, "r_before"),
        (crossing, "r_at"),
        (outs.len() - 1, "r_end"),
    ] {
        let want = reference[key].as_f64().unwrap();
        assert_relative_eq!(outs[tick].r, want, max_relative = 1e-9);
    }
    assert_eq!(s.false_alarms, 0);
}

// Intermittent: each pulse is caught at its onset (Fig. 7), without false alarms.
#[test]
fn intermittent_each_pulse_caught() {
    let (_, s) = simulate(Scenario::Intermittent);
    let pulses = s.faults[0].pulses.as_ref().unwrap();
    assert_eq!(pulses.len(), 3);
    assert!(pulses.iter().all(|p| p.delay_s == Some(0.0)), "{pulses:?}");
    assert_eq!(s.false_alarms, 0, "{:?}", s.false_alarm_starts_s);
}

// Sensor failure: the residual falls below the lower threshold while disconnected
// (Fig. 8).
#[test]
fn sensor_failure_goes_below_lower() {
    let (outs, s) = simulate(Scenario::SensorFailure);
    assert_eq!(s.faults[0].delay_s, Some(0.0));
    assert!(
        outs[600..800]
            .iter()
            .all(|o| o.y == 0.0 && o.residual_alarm == Some(Side::Lower))
    );
    assert!(outs[600].r < -4.0);
    assert_eq!(s.false_alarms, 0, "{:?}", s.false_alarm_starts_s);
}
