//! Fault schedules as users write them (JSON), their validation messages, and what the
//! compiled injector does at each tick.

use approx::assert_relative_eq;
use motorlab_fdd::{Fault, FaultInjector, Pulse, Schedule, Target, Window};

const TS: f64 = 0.005;

const EXAMPLE: &str = r#"{"duration_s": 10.0, "voltage_v": 6.0, "faults": [
  {"kind": "abrupt", "target": "sensor", "start_s": 3.0, "magnitude": 0.5},
  {"kind": "incipient", "target": "sensor", "start_s": 3.0, "slope_per_s": 0.2},
  {"kind": "intermittent", "target": "sensor", "pulses": [{"start_s": 3.0, "duration_s": 0.25, "magnitude": 1.0}]},
  {"kind": "disconnect", "target": "sensor", "start_s": 3.0, "duration_s": 1.0}]}"#;

fn parse(json: &str) -> Result<Schedule, serde_json::Error> {
    serde_json::from_str(json)
}

fn schedule(faults: Vec<Fault>) -> Schedule {
    Schedule {
        duration_s: 10.0,
        voltage_v: None,
        faults,
    }
}

fn abrupt(target: Target, start_s: f64, end_s: Option<f64>, magnitude: f64) -> Fault {
    Fault::Abrupt {
        target,
        start_s,
        end_s,
        magnitude,
    }
}

fn pulse(start_s: f64, duration_s: f64, magnitude: f64) -> Pulse {
    Pulse {
        start_s,
        duration_s,
        magnitude,
    }
}

/// Validates and returns the error's key and message.
fn error_of(s: &Schedule) -> (String, String) {
    let e = s.validate(TS).expect_err("schedule must be rejected");
    (e.key.clone(), e.to_string())
}

// --- JSON -----------------------------------------------------------------------------

// The documented schedule format parses into the four fault kinds.
#[test]
fn example_schedule_parses() {
    let s = parse(EXAMPLE).unwrap();
    assert_eq!(s.duration_s, 10.0);
    assert_eq!(s.voltage_v, Some(6.0));
    assert_eq!(
        s.faults,
        vec![
            abrupt(Target::Sensor, 3.0, None, 0.5),
            Fault::Incipient {
                target: Target::Sensor,
                start_s: 3.0,
                end_s: None,
                slope_per_s: 0.2
            },
            Fault::Intermittent {
                target: Target::Sensor,
                pulses: vec![pulse(3.0, 0.25, 1.0)]
            },
            Fault::Disconnect {
                target: Target::Sensor,
                start_s: 3.0,
                duration_s: 1.0
            },
        ]
    );
    assert_eq!(s.validate(TS), Ok(()));
    let kinds: Vec<&str> = s.faults.iter().map(Fault::kind).collect();
    assert_eq!(kinds, ["abrupt", "incipient", "intermittent", "disconnect"]);
    // Round trip.
    let back = parse(&serde_json::to_string(&s).unwrap()).unwrap();
    assert_eq!(back, s);
}

// Optional keys: voltage_v, faults and end_s may be left out; actuator targets parse.
#[test]
fn optional_keys() {
    let s = parse(r#"{"duration_s": 2.0}"#).unwrap();
    assert_eq!((s.voltage_v, s.faults.len()), (None, 0));
    let s = parse(
        r#"{"duration_s": 2.0, "faults": [{"kind": "abrupt", "target": "actuator", "start_s": 0.5, "end_s": 1.0, "magnitude": -1.5}]}"#,
    )
    .unwrap();
    assert_eq!(
        s.faults,
        vec![abrupt(Target::Actuator, 0.5, Some(1.0), -1.5)]
    );
}

// A misspelt fault kind is an error that names it.
#[test]
fn unknown_kind_is_rejected_by_name() {
    let e = parse(r#"{"duration_s": 10.0, "faults": [{"kind": "spike", "target": "sensor", "start_s": 3.0}]}"#)
        .unwrap_err();
    assert!(e.to_string().contains("spike"), "{e}");
}

// Unknown keys are rejected at every level, not silently ignored.
#[test]
fn unknown_fields_are_rejected() {
    for (json, key) in [
        (r#"{"duration_s": 10.0, "durration_s": 1.0}"#, "durration_s"),
        (
            r#"{"duration_s": 10.0, "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 3.0, "magnitude": 0.5, "magnitud": 1.0}]}"#,
            "magnitud",
        ),
        (
            r#"{"duration_s": 10.0, "faults": [{"kind": "intermittent", "target": "sensor", "pulses": [{"start_s": 3.0, "duration_s": 0.25, "magnitude": 1.0, "width_s": 1.0}]}]}"#,
            "width_s",
        ),
        (
            r#"{"duration_s": 10.0, "faults": [{"kind": "disconnect", "target": "sensor", "start_s": 3.0, "duration_s": 1.0, "magnitude": 1.0}]}"#,
            "magnitude",
        ),
    ] {
        let e = parse(json).unwrap_err();
        assert!(e.to_string().contains(key), "{key}: {e}");
    }
    // An unknown target, too.
    assert!(parse(r#"{"duration_s": 10.0, "faults": [{"kind": "abrupt", "target": "motor", "start_s": 3.0, "magnitude": 0.5}]}"#).is_err());
}

// --- validation -----------------------------------------------------------------------

// The run length must be positive and at least one period; the message names the key.
#[test]
fn bad_duration_is_rejected() {
    for d in [-1.0, 0.0, f64::NAN, 0.001] {
        let s = Schedule {
            duration_s: d,
            voltage_v: None,
            faults: vec![],
        };
        let (key, msg) = error_of(&s);
        assert_eq!(key, "duration_s");
        assert!(msg.contains("duration_s"), "{msg}");
    }
    let s = Schedule {
        duration_s: 10.0,
        voltage_v: Some(f64::NAN),
        faults: vec![],
    };
    assert_eq!(error_of(&s).0, "voltage_v");
}

// A fault that starts at or after the end of the run is rejected (names faults[i].start_s).
#[test]
fn start_outside_run_is_rejected() {
    for start in [10.0, 12.0, -0.5] {
        let s = schedule(vec![
            abrupt(Target::Sensor, 3.0, None, 0.5),
            abrupt(Target::Sensor, start, None, 0.5),
        ]);
        let (key, msg) = error_of(&s);
        assert_eq!(key, "faults[1].start_s");
        assert!(msg.contains("faults[1].start_s"), "{msg}");
    }
    let s = schedule(vec![Fault::Disconnect {
        target: Target::Sensor,
        start_s: 10.0,
        duration_s: 1.0,
    }]);
    assert_eq!(error_of(&s).0, "faults[0].start_s");
    let s = schedule(vec![Fault::Incipient {
        target: Target::Sensor,
        start_s: 11.0,
        end_s: None,
        slope_per_s: 0.2,
    }]);
    assert_eq!(error_of(&s).0, "faults[0].start_s");
}

// An end at or before the start is rejected (names faults[i].end_s).
#[test]
fn end_before_start_is_rejected() {
    for end in [2.0, 3.0, f64::NAN] {
        let s = schedule(vec![abrupt(Target::Sensor, 3.0, Some(end), 0.5)]);
        let (key, msg) = error_of(&s);
        assert_eq!(key, "faults[0].end_s");
        assert!(msg.contains("faults[0].end_s"), "{msg}");
    }
    let s = schedule(vec![Fault::Incipient {
        target: Target::Sensor,
        start_s: 3.0,
        end_s: Some(1.0),
        slope_per_s: 0.2,
    }]);
    assert_eq!(error_of(&s).0, "faults[0].end_s");
}

// An intermittent fault needs pulses, each with a positive length.
#[test]
fn bad_pulses_are_rejected() {
    let s = schedule(vec![Fault::Intermittent {
        target: Target::Sensor,
        pulses: vec![],
    }]);
    let (key, msg) = error_of(&s);
    assert_eq!(key, "faults[0].pulses");
    assert!(msg.contains("faults[0].pulses"), "{msg}");

    for dur in [0.0, -0.25, f64::NAN] {
        let s = schedule(vec![Fault::Intermittent {
            target: Target::Sensor,
            pulses: vec![pulse(3.0, 0.25, 1.0), pulse(5.0, dur, 1.0)],
        }]);
        let (key, msg) = error_of(&s);
        assert_eq!(key, "faults[0].pulses[1].duration_s");
        assert!(msg.contains("faults[0].pulses[1].duration_s"), "{msg}");
    }
    let s = schedule(vec![Fault::Intermittent {
        target: Target::Sensor,
        pulses: vec![pulse(10.5, 0.25, 1.0)],
    }]);
    assert_eq!(error_of(&s).0, "faults[0].pulses[0].start_s");
    let s = schedule(vec![Fault::Intermittent {
        target: Target::Sensor,
        pulses: vec![pulse(3.0, 0.25, f64::INFINITY)],
    }]);
    assert_eq!(error_of(&s).0, "faults[0].pulses[0].magnitude");
}

// Non-positive disconnect length and non-finite sizes are rejected by key.
#[test]
fn bad_sizes_are_rejected() {
    let s = schedule(vec![Fault::Disconnect {
        target: Target::Sensor,
        start_s: 3.0,
        duration_s: 0.0,
    }]);
    assert_eq!(error_of(&s).0, "faults[0].duration_s");
    let s = schedule(vec![abrupt(Target::Sensor, 3.0, None, f64::NAN)]);
    assert_eq!(error_of(&s).0, "faults[0].magnitude");
    let s = schedule(vec![Fault::Incipient {
        target: Target::Sensor,
        start_s: 3.0,
        end_s: None,
        slope_per_s: f64::NAN,
    }]);
    assert_eq!(error_of(&s).0, "faults[0].slope_per_s");
}

// A 10 s run at 5 ms is 2000 ticks.
#[test]
fn run_length_in_ticks() {
    assert_eq!(schedule(vec![]).ticks(TS), 2000);
}

// Windows as scoring sees them: one per fault, one per pulse sorted by start.
#[test]
fn fault_windows() {
    let f = Fault::Intermittent {
        target: Target::Sensor,
        pulses: vec![pulse(7.0, 0.25, 2.0), pulse(3.0, 0.25, 1.0)],
    };
    assert_eq!(
        f.windows(),
        vec![
            Window {
                start_s: 3.0,
                end_s: Some(3.25)
            },
            Window {
                start_s: 7.0,
                end_s: Some(7.25)
            }
        ]
    );
    assert_eq!(f.start_s(), 3.0);
    let d = Fault::Disconnect {
        target: Target::Actuator,
        start_s: 3.0,
        duration_s: 1.0,
    };
    assert_eq!(
        d.windows(),
        vec![Window {
            start_s: 3.0,
            end_s: Some(4.0)
        }]
    );
    assert_eq!(d.target(), Target::Actuator);
}

// --- injector -------------------------------------------------------------------------

// An abrupt fault is a step on [start, end), or to the end of the run without an end.
#[test]
fn abrupt_step_with_and_without_end() {
    let inj = FaultInjector::new(&[abrupt(Target::Sensor, 3.0, None, 0.5)], TS);
    assert_eq!(inj.truth(599).sensor_offset, 0.0);
    assert_eq!(inj.truth(600).sensor_offset, 0.5);
    assert_eq!(inj.truth(1999).sensor_offset, 0.5);
    assert_eq!(inj.truth(600).apply_sensor(4.0), 4.5);
    assert!(!inj.truth(599).any() && inj.truth(600).any());

    let inj = FaultInjector::new(&[abrupt(Target::Sensor, 3.0, Some(4.0), 0.5)], TS);
    assert_eq!(inj.truth(799).sensor_offset, 0.5);
    assert_eq!(inj.truth(800).sensor_offset, 0.0); // the sensor is repaired at 4.0 s
    assert!(!inj.truth(800).any());
}

// An incipient fault is the ramp slope·(t - start) from its start.
#[test]
fn incipient_ramp() {
    let inj = FaultInjector::new(
        &[Fault::Incipient {
            target: Target::Sensor,
            start_s: 3.0,
            end_s: Some(5.0),
            slope_per_s: 0.2,
        }],
        TS,
    );
    assert_eq!(inj.truth(599).sensor_offset, 0.0);
    assert_relative_eq!(inj.truth(600).sensor_offset, 0.0, epsilon = 1e-12);
    for k in [601_u64, 700, 800, 999] {
        let t = k as f64 * TS;
        assert_relative_eq!(inj.truth(k).sensor_offset, 0.2 * (t - 3.0), epsilon = 1e-12);
    }
    assert_relative_eq!(inj.truth(700).sensor_offset, 0.1, epsilon = 1e-12); // 0.5 s in
    assert_eq!(inj.truth(1000).sensor_offset, 0.0); // ended at 5.0 s
    // A start between ticks: the ramp is measured from the true start, not the tick.
    let inj = FaultInjector::new(
        &[Fault::Incipient {
            target: Target::Sensor,
            start_s: 3.0025,
            end_s: None,
            slope_per_s: 1.0,
        }],
        TS,
    );
    assert_eq!(inj.truth(600).sensor_offset, 0.0);
    assert_relative_eq!(inj.truth(601).sensor_offset, 0.0025, epsilon = 1e-12);
}

// Intermittent pulses are active exactly on their windows; overlapping pulses add up.
#[test]
fn intermittent_pulses() {
    let inj = FaultInjector::new(
        &[Fault::Intermittent {
            target: Target::Sensor,
            pulses: vec![
                pulse(5.0, 0.25, 1.5),
                pulse(3.0, 0.25, 1.0),
                pulse(3.1, 0.05, 0.25),
            ],
        }],
        TS,
    );
    let off = |k| inj.truth(k).sensor_offset;
    assert_eq!(off(599), 0.0);
    assert_eq!(off(600), 1.0);
    assert_eq!(off(619), 1.0);
    assert_eq!(off(620), 1.25); // overlap 3.10..3.15
    assert_eq!(off(629), 1.25);
    assert_eq!(off(630), 1.0);
    assert_eq!(off(649), 1.0); // last tick of the 0.25 s pulse
    assert_eq!(off(650), 0.0);
    assert_eq!(off(999), 0.0);
    assert_eq!(off(1000), 1.5);
    assert_eq!(off(1049), 1.5);
    assert_eq!(off(1050), 0.0);
    // Each 0.25 s pulse lasts exactly 50 ticks.
    assert_eq!((0..2000).filter(|&k| off(k) == 1.5).count(), 50);
}

// A disconnected sensor reads 0 whatever else is added, and only while disconnected.
#[test]
fn disconnect_reads_zero_and_overrides_additive_faults() {
    let inj = FaultInjector::new(
        &[
            abrupt(Target::Sensor, 2.0, None, 0.5),
            Fault::Disconnect {
                target: Target::Sensor,
                start_s: 3.0,
                duration_s: 1.0,
            },
        ],
        TS,
    );
    assert_eq!(inj.truth(599).apply_sensor(5.0), 5.5);
    for k in [600, 700, 799] {
        let t = inj.truth(k);
        assert!(t.sensor_disconnected);
        assert_eq!(t.apply_sensor(5.0), 0.0);
        assert_eq!(t.apply_sensor(f64::NAN), 0.0);
    }
    assert!(!inj.truth(800).sensor_disconnected);
    assert_eq!(inj.truth(800).apply_sensor(5.0), 5.5);
    // A sensor fault never touches the voltage.
    assert_eq!(inj.truth(700).apply_actuator(6.0), 6.0);
}

// Actuator faults change the voltage written, not the measurement.
#[test]
fn actuator_faults_apply_to_u() {
    let inj = FaultInjector::new(
        &[
            abrupt(Target::Actuator, 1.0, None, -1.0),
            Fault::Incipient {
                target: Target::Actuator,
                start_s: 1.0,
                end_s: None,
                slope_per_s: 2.0,
            },
            Fault::Disconnect {
                target: Target::Actuator,
                start_s: 5.0,
                duration_s: 1.0,
            },
        ],
        TS,
    );
    let t = inj.truth(300); // 1.5 s: -1 + 2·0.5 = 0
    assert_relative_eq!(t.actuator_offset, 0.0, epsilon = 1e-12);
    let t = inj.truth(400); // 2.0 s: -1 + 2·1 = 1
    assert_relative_eq!(t.apply_actuator(6.0), 7.0, epsilon = 1e-12);
    assert_eq!(t.apply_sensor(4.0), 4.0);
    assert_eq!(t.sensor_offset, 0.0);
    let t = inj.truth(1000); // 5.0 s: motor unplugged
    assert!(t.actuator_disconnected);
    assert_eq!(t.apply_actuator(6.0), 0.0);
    assert!(!inj.truth(1200).actuator_disconnected);
}

// No faults: nothing changes.
#[test]
fn no_faults() {
    let inj = FaultInjector::none();
    let t = inj.truth(12345);
    assert!(!t.any());
    assert_eq!((t.apply_sensor(4.2), t.apply_actuator(6.0)), (4.2, 6.0));
}

// The ground truth marks a fault as present from its first tick, even where a ramp's
// value is still exactly 0; and not before or after its window.
#[test]
fn truth_is_active_over_the_whole_window() {
    let inj = FaultInjector::new(
        &[Fault::Incipient {
            target: Target::Sensor,
            start_s: 1.0,
            end_s: Some(2.0),
            slope_per_s: 0.2,
        }],
        0.005,
    );
    assert!(!inj.truth(199).any());
    let first = inj.truth(200);
    assert!(first.any());
    assert_eq!(first.sensor_offset, 0.0);
    assert!(inj.truth(399).any());
    assert!(!inj.truth(400).any());
}
