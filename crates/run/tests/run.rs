//! From a configuration to a loop: the engine every run builds, the loop's settings,
//! and the JSON reports (whose exact bytes `crates/motorlab/tests/cli.rs` checks
//! through `motorlab model --json` and `simulate --json`).

use std::path::Path;

use motorlab_config::Setup;
use motorlab_daq::{AnalogInput, AnalogOutput, SimCard};
use motorlab_fdd::{AlarmConfig, Band, EpisodeLog, Scenario, score};
use motorlab_rt::{Pace, run_unpaced};
use motorlab_run::report::{alarm_json, design_json, scoring_json};
use motorlab_run::{engine, loop_config};

fn config_text(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(name);
    std::fs::read_to_string(path).unwrap()
}

/// `config/<name>` with `replace` applied to its text.
fn setup_with(name: &str, replace: &[(&str, &str)]) -> Setup {
    let mut text = config_text(name);
    for (from, to) in replace {
        assert!(text.contains(from), "{name} has no {from:?}");
        text = text.replace(from, to);
    }
    motorlab_config::parse(&text, Path::new(name)).unwrap()
}

fn sim(setup: &Setup) -> SimCard {
    let motorlab_config::CardSetup::Sim(cfg) = &setup.card else {
        panic!("not a simulated card")
    };
    SimCard::new(cfg.clone()).unwrap()
}

#[test]
fn the_engine_runs_the_configurations_observer_band_channels_and_tach_gain() {
    // A tachogenerator gain other than 1, so that a wrong one shows in the speed.
    let s = setup_with(
        "default.toml",
        &[("tach_v_per_rad_s = 1.0", "tach_v_per_rad_s = 0.5")],
    );
    let e = engine(&s, sim(&s), None);
    assert_eq!(*e.detector().alarm_config(), s.alarm);
    assert_eq!(e.detector().period_s(), s.design.period_s());
    assert_eq!(e.channels().tach, AnalogInput(0));
    assert_eq!(e.channels().motor, AnalogOutput(0));
    assert_eq!(e.channels(), s.card.channels());
    // 600 ticks at 6 V: the speed read back through the 0.5 V per rad/s gain is
    // the motor's (about 5 rad/s), not twice or half of it.
    let mut e = e;
    let mut last = None;
    let schedule = motorlab_fdd::Schedule {
        duration_s: 3.0,
        voltage_v: None,
        faults: Vec::new(),
    };
    run_unpaced(&mut e, &schedule, 6.0, |o| last = Some(*o)).unwrap();
    let y = last.unwrap().y;
    let truth = e.card().speed_rad_s();
    assert!((y - truth).abs() < 0.05, "read {y} rad/s, motor at {truth}");
}

#[test]
fn an_alarm_override_replaces_only_the_band() {
    let s = setup_with("default.toml", &[]);
    let kept = AlarmConfig {
        band: Band {
            lower: -0.25,
            upper: 0.125,
        },
        ..s.alarm
    };
    let e = engine(&s, sim(&s), Some(kept));
    assert_eq!(*e.detector().alarm_config(), kept);
    assert_ne!(kept, s.alarm);
}

#[test]
fn the_loop_settings_follow_the_file() {
    let s = setup_with("default.toml", &[]);
    let c = loop_config(&s);
    assert_eq!(c.pace, Pace::Periodic);
    assert_eq!(
        (c.realtime.priority, c.realtime.lock_memory, c.realtime.cpu),
        (Some(80), true, None)
    );
    assert_eq!(c.deadman_misses, 1000);
    // No over-speed trip configured: none.
    assert_eq!(c.max_speed_rad_s, f64::INFINITY);
    // autostart defaults to on for the simulated card: the loop starts at 6 V.
    assert_eq!(c.voltage_v, s.config.loop_.voltage_v);
    assert_eq!(c.voltage_v, 6.0);
    assert_eq!(c.first_loop_tick, 0);

    let s = setup_with(
        "default.toml",
        &[
            (
                "deadman_misses = 1000",
                "deadman_misses = 7\npace = \"free\"\nmax_speed_rad_s = 9.5",
            ),
            ("[scoring]", "[monitor]\nautostart = false\n\n[scoring]"),
        ],
    );
    let c = loop_config(&s);
    assert_eq!(c.pace, Pace::Accelerated);
    assert_eq!(c.deadman_misses, 7);
    assert_eq!(c.max_speed_rad_s, 9.5);
    // Without autostart the loop starts idle.
    assert_eq!(c.voltage_v, 0.0);
}

#[test]
fn the_reports_carry_the_design_the_band_and_the_score() {
    let s = setup_with("paper.toml", &[]);
    let d = design_json(&s.design);
    assert_eq!(d["period_s"], s.design.period_s());
    assert_eq!(d["A"].as_array().unwrap().len(), 2);
    assert_eq!(d["Ad"][1][1], s.design.discrete().Ad[(1, 1)]);
    assert_eq!(d["L"].as_array().unwrap().len(), 2);
    assert_eq!(d["observer_poles_z"][0].as_array().unwrap().len(), 2);
    assert_eq!(d["sensor_bias_gain"], s.design.sensor_bias_gain());

    let a = alarm_json(&s.alarm);
    assert_eq!(a["lower"], s.alarm.band.lower);
    assert_eq!(a["upper"], s.alarm.band.upper);
    assert_eq!(a["raise_after"], s.alarm.raise_after);

    // A scored abrupt run: one fault, detected, with its alarm in seconds.
    let schedule = Scenario::Abrupt.schedule();
    let mut e = engine(&s, sim(&s), None);
    let mut log = EpisodeLog::new();
    let ticks = run_unpaced(&mut e, &schedule, 6.0, |o| log.record(o)).unwrap();
    let period_s = s.design.period_s();
    let sc = score(
        &schedule,
        period_s,
        log.episodes(),
        s.config.scoring.settle_s,
    );
    let v = scoring_json(period_s, ticks, 6.0, &schedule, log.episodes(), &sc);
    assert_eq!(v["ticks"], ticks);
    assert_eq!(v["voltage_v"], 6.0);
    assert_eq!(v["faults"].as_array().unwrap().len(), 1);
    assert!(v["faults"][0]["detected_at_s"].is_number(), "{v}");
    let first = &v["alarms"][0];
    assert_eq!(
        first["start_s"],
        log.episodes()[0].start_tick as f64 * period_s
    );
    assert_eq!(v["false_alarms"], sc.false_alarms);
}
