//! The command line as a user runs it: the paper's five experiments reproduced, the
//! JSON and CSV outputs tools rely on, and one clear error for every kind of bad input.

mod util;

use std::path::Path;

use serde_json::Value;
use util::{fails, motorlab, ok_json, repo};

fn simulate(config: &str, scenario: &str) -> Value {
    let cfg = repo(config);
    ok_json(&[
        "simulate",
        "--config",
        cfg.to_str().unwrap(),
        "--scenario",
        scenario,
        "--json",
    ])
}

const ONE_TICK: f64 = 0.005 + 1e-9;

fn delay(v: &Value, i: usize) -> f64 {
    v["faults"][i]["delay_s"].as_f64().expect("detected")
}

// Figure 4: the fault-free run stays inside the paper's band.
#[test]
fn paper_fault_free_raises_nothing() {
    let v = simulate("config/paper.toml", "fault-free");
    assert_eq!(v["scenario"], "fault-free");
    assert_eq!(v["ticks"], 2000);
    assert_eq!(v["alarms"].as_array().unwrap().len(), 0);
    assert_eq!(v["false_alarms"], 0);
}

// Figure 5: the abrupt sensor fault is detected within one tick of its onset.
#[test]
fn paper_abrupt_is_detected_within_one_tick() {
    let v = simulate("config/paper.toml", "abrupt");
    assert_eq!(v["faults"][0]["kind"], "abrupt");
    assert_eq!(v["faults"][0]["target"], "sensor");
    assert_eq!(v["faults"][0]["start_s"], 3.0);
    assert!(delay(&v, 0) <= ONE_TICK);
    assert_eq!(v["alarms"][0]["side"], "upper");
    assert_eq!(v["false_alarms"], 0);
}

// Figure 6: the incipient ramp crosses the band at 3.5 s, half a second after its
// onset; this run (noise seed 0) raises within one tick of that.
#[test]
fn paper_incipient_is_detected_half_a_second_late() {
    let v = simulate("config/paper.toml", "incipient");
    let d = delay(&v, 0);
    assert!((d - 0.5).abs() <= ONE_TICK, "delay {d}");
    assert_eq!(v["false_alarms"], 0);
}

// Figure 7: every pulse of the intermittent fault is detected within one tick.
#[test]
fn paper_intermittent_pulses_are_each_detected_within_one_tick() {
    let v = simulate("config/paper.toml", "intermittent");
    let pulses = v["faults"][0]["pulses"].as_array().unwrap();
    assert_eq!(pulses.len(), 3);
    for (p, start) in pulses.iter().zip([3.0, 5.0, 7.0]) {
        assert_eq!(p["start_s"], start);
        assert!(p["delay_s"].as_f64().unwrap() <= ONE_TICK, "{p}");
    }
    assert_eq!(v["false_alarms"], 0);
}

// Figure 8: a disconnected sensor drives the residual below the lower threshold at once.
#[test]
fn paper_sensor_failure_is_detected_within_one_tick_below_the_band() {
    let v = simulate("config/paper.toml", "sensor-failure");
    assert!(delay(&v, 0) <= ONE_TICK);
    assert_eq!(v["alarms"][0]["side"], "lower");
    assert_eq!(v["alarms"][0]["start_s"], 3.0);
    assert_eq!(v["false_alarms"], 0);
}

// The default configuration (what the README runs) detects every fault and raises
// nothing without one.
#[test]
fn default_config_detects_every_scenario_and_nothing_else() {
    for scenario in [
        "fault-free",
        "abrupt",
        "incipient",
        "intermittent",
        "sensor-failure",
    ] {
        let v = simulate("config/default.toml", scenario);
        assert_eq!(v["false_alarms"], 0, "{scenario}");
        for f in v["faults"].as_array().unwrap() {
            assert!(f["detected_at_s"].is_f64(), "{scenario}: {f}");
        }
        if scenario == "fault-free" {
            assert!(v["alarms"].as_array().unwrap().is_empty());
        }
    }
}

// `model --json` prints exactly one object with the documented keys and shapes.
#[test]
fn model_json_has_the_documented_keys() {
    let cfg = repo("config/paper.toml");
    let v = ok_json(&["model", "--config", cfg.to_str().unwrap(), "--json"]);
    assert_eq!(v["period_s"], 0.005);
    for (key, rows, cols) in [
        ("A", 2, 2),
        ("B", 2, 1),
        ("C", 1, 2),
        ("Ad", 2, 2),
        ("Bd", 2, 1),
        ("L", 2, 1),
    ] {
        let m = v[key].as_array().unwrap_or_else(|| panic!("{key}"));
        assert_eq!(m.len(), rows, "{key}");
        assert!(
            m.iter().all(|r| r.as_array().unwrap().len() == cols),
            "{key}"
        );
    }
    for key in ["plant_poles_s", "observer_poles_z"] {
        let p = v[key].as_array().unwrap();
        assert_eq!(p.len(), 2);
        assert!(p.iter().all(|c| c.as_array().unwrap().len() == 2));
    }
    // The placed poles mapped back to the s-plane are the configured ones.
    let s: Vec<f64> = v["observer_poles_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p[0].as_f64().unwrap())
        .collect();
    assert!(
        (s[0] + 15.0).abs() < 1e-9 && (s[1] + 115.0).abs() < 1e-9,
        "{s:?}"
    );
    let g = v["sensor_bias_gain"].as_f64().unwrap();
    assert!((g - 0.4924).abs() < 1e-4, "g = {g}");
    // Erratum 1: damping opposes motion.
    assert!(v["A"][1][1].as_f64().unwrap() < 0.0);
}

// The text forms name what they show.
#[test]
fn text_outputs_explain_the_design() {
    let cfg = repo("config/paper.toml");
    let out = motorlab(&["model", "--config", cfg.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("sensor-bias gain g:  0.49"), "{text}");
    let out = motorlab(&["check-config", cfg.to_str().unwrap()]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("valid"));
    assert!(
        text.contains("differs from the model in damping_nm_s_per_rad"),
        "{text}"
    );
    assert!(text.contains("inside the band"), "{text}");
}

// --csv writes one row per tick in the documented columns, and a custom schedule runs.
#[test]
fn csv_has_one_row_per_tick() {
    let dir = tempfile::tempdir().unwrap();
    let schedule = dir.path().join("s.json");
    std::fs::write(
        &schedule,
        r#"{"duration_s": 2.0, "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 1.5, "magnitude": 0.5}]}"#,
    )
    .unwrap();
    let csv = dir.path().join("run.csv");
    let cfg = repo("config/default.toml");
    let v = ok_json(&[
        "simulate",
        "--config",
        cfg.to_str().unwrap(),
        "--schedule",
        schedule.to_str().unwrap(),
        "--json",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert_eq!(v["scenario"], Value::Null);
    assert_eq!(v["ticks"], 400);
    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "t_s,u_v,y,y_hat,r,alarm");
    assert_eq!(lines.len(), 401);
    let row: Vec<f64> = lines[301].split(',').map(|c| c.parse().unwrap()).collect();
    assert_eq!(row.len(), 6);
    assert_eq!(row[0], 1.5);
    assert_eq!(row[1], 6.0);
    assert!((row[4] - (row[2] - row[3])).abs() < 1e-12, "r = y - y_hat");
    // The alarm column is any detector's alarm: 0 before the step, 1 from the first
    // detection (the earliest any detector reports) to the end, as the step stays.
    let first = lines[1..].iter().position(|l| l.ends_with(",1")).unwrap();
    assert!(
        lines[1 + first..].iter().all(|l| l.ends_with(",1")),
        "{text}"
    );
    let earliest = v["detectors"]
        .as_object()
        .unwrap()
        .values()
        .chain([&v])
        .map(|d| d["faults"][0]["detected_at_s"].as_f64().unwrap())
        .fold(f64::INFINITY, f64::min);
    let first_t: f64 = lines[1 + first].split(',').next().unwrap().parse().unwrap();
    assert_eq!(first_t, earliest);
    assert!(first_t >= 1.5, "no alarm before the fault: {first_t}");
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_string()
}

fn paper_with(replace: &str, with: &str) -> String {
    let text = std::fs::read_to_string(repo("config/paper.toml")).unwrap();
    assert!(text.contains(replace), "{replace}");
    text.replacen(replace, with, 1)
}

// Broken configurations: one message naming the file and the key.
#[test]
fn broken_configs_name_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("typo", paper_with("seed = 1", "sed = 1"), "sed"),
        (
            "negative",
            paper_with("resistance_ohm = 2.4021", "resistance_ohm = -1.0"),
            "motor.resistance_ohm = -1",
        ),
        (
            "string",
            paper_with("period_s = 0.005", "period_s = \"fast\""),
            "period_s",
        ),
        (
            "both",
            paper_with(
                "poles_s = [-15.0, -115.0]",
                "poles_s = [-15.0, -115.0]\npoles_z = [0.5, 0.6]",
            ),
            "poles_s and poles_z",
        ),
        (
            "unstable",
            paper_with("poles_s = [-15.0, -115.0]", "poles_s = [5.0, -115.0]"),
            "not inside the unit circle",
        ),
        (
            "conjugate",
            paper_with(
                "poles_s = [-15.0, -115.0]",
                "poles_s = [[-15.0, 3.0], -115.0]",
            ),
            "conjugate",
        ),
        (
            "unobservable",
            paper_with(
                "torque_constant_nm_per_a = 1.04",
                "torque_constant_nm_per_a = 1e-13",
            ),
            "not observable",
        ),
        (
            "band",
            paper_with("upper = -0.06", "upper = -0.2"),
            "residual.lower = -0.15 is not below upper = -0.2",
        ),
        // Issue 12: a band of ±1e308 was accepted.
        (
            "huge band",
            paper_with("lower = -0.15", "lower = -1e308"),
            "beyond the limit of 1000 rad/s",
        ),
        (
            "voltage",
            paper_with("voltage_v = 6.0", "voltage_v = 24.0"),
            "loop.voltage_v = 24",
        ),
        (
            "plant",
            paper_with(
                "damping_nm_s_per_rad = 0.0932",
                "damping_nm_s_per_rad = -0.1",
            ),
            "card.sim.plant.damping_nm_s_per_rad = -0.1",
        ),
        ("section", paper_with("[observer]", "[observr]"), "observr"),
    ];
    for (name, text, needle) in cases {
        let path = write(dir.path(), &format!("{name}.toml"), &text);
        for args in [
            vec!["check-config", path.as_str()],
            vec!["model", "--config", path.as_str()],
        ] {
            let err = fails(&args);
            assert!(err.contains(&path), "{name}: {err}");
            assert!(err.contains(needle), "{name}: expected `{needle}` in {err}");
        }
    }
    let err = fails(&["check-config", "/nonexistent/motorlab.toml"]);
    assert!(
        err.contains("/nonexistent/motorlab.toml") && err.contains("cannot read"),
        "{err}"
    );
}

// Broken schedules: one message naming the file and the key.
#[test]
fn broken_schedules_name_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = repo("config/default.toml");
    let cases = [
        ("negative", r#"{"duration_s": -1.0}"#, "duration_s = -1"),
        (
            "kind",
            r#"{"duration_s": 5, "faults": [{"kind": "explosion", "target": "sensor", "start_s": 1}]}"#,
            "explosion",
        ),
        (
            "outside",
            r#"{"duration_s": 5, "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 7, "magnitude": 1}]}"#,
            "faults[0].start_s = 7: the fault starts outside the run",
        ),
        (
            "pulse",
            r#"{"duration_s": 5, "faults": [{"kind": "intermittent", "target": "sensor", "pulses": [{"start_s": 1, "duration_s": 0, "magnitude": 1}]}]}"#,
            "faults[0].pulses[0].duration_s = 0",
        ),
        (
            "field",
            r#"{"duration_s": 5, "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 1, "magnitude": 1, "size": 2}]}"#,
            "size",
        ),
        ("json", r#"{"duration_s": 5,"#, "invalid schedule"),
        (
            "voltage",
            r#"{"duration_s": 5, "voltage_v": 30}"#,
            "voltage_v = 30",
        ),
        // Issue 12: the voltage plus an actuator fault, checked as the daemon checks
        // it (on main the run failed mid-way with the card's refusal).
        (
            "actuator",
            r#"{"duration_s": 2, "faults": [{"kind": "abrupt", "target": "actuator", "start_s": 0.5, "magnitude": 5}]}"#,
            "faults[0].magnitude = 5: commands 11 V at t = 0.5 s",
        ),
        (
            "huge",
            r#"{"duration_s": 2, "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 0.5, "magnitude": 1e308}]}"#,
            "faults[0].magnitude = 100000000",
        ),
    ];
    for (name, text, needle) in cases {
        let path = write(dir.path(), &format!("{name}.json"), text);
        let err = fails(&[
            "simulate",
            "--config",
            cfg.to_str().unwrap(),
            "--schedule",
            &path,
        ]);
        assert!(err.contains(needle), "{name}: expected `{needle}` in {err}");
    }
    let err = fails(&[
        "simulate",
        "--config",
        cfg.to_str().unwrap(),
        "--scenario",
        "meteor",
    ]);
    assert!(
        err.contains("unknown scenario `meteor`") && err.contains("sensor-failure"),
        "{err}"
    );
}

// check-config warns when the fault-free residual the plant mismatch implies would sit
// outside the band: every run would alarm.
#[test]
fn check_config_warns_when_the_residual_would_leave_the_band() {
    let dir = tempfile::tempdir().unwrap();
    let text =
        paper_with("upper = -0.06", "upper = 0.2").replacen("lower = -0.15", "lower = 0.1", 1);
    let path = write(dir.path(), "shifted.toml", &text);
    let out = motorlab(&["check-config", &path]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("OUTSIDE the band"), "{text}");
}

// check-config says who guards changes: the file's token, MOTORLAB_TOKEN (which the
// daemon honours in its place, e.g. from a systemd EnvironmentFile), or nobody.
#[test]
fn check_config_counts_motorlab_token_as_a_token() {
    let path = repo("config/default.toml");
    let run = |token: Option<&str>| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_motorlab"));
        cmd.arg("check-config")
            .arg(&path)
            .env_remove("MOTORLAB_TOKEN");
        if let Some(t) = token {
            cmd.env("MOTORLAB_TOKEN", t);
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success());
        String::from_utf8(out.stdout).unwrap()
    };
    assert!(run(None).contains("no token: anyone who can reach it may change things"));
    let with = run(Some("a-token-of-24-characters"));
    assert!(
        with.contains("changes need the bearer token (from MOTORLAB_TOKEN)"),
        "{with}"
    );
}

// check-config explains each [[detectors]] entry (the default's ramp GLR, and one
// added), with the threshold an arl0_h calibrated to.
#[test]
fn check_config_explains_the_detectors() {
    let dir = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(repo("config/default.toml")).unwrap();
    let path = write(
        dir.path(),
        "d.toml",
        &format!(
            "{base}\n[[detectors]]\nkind = \"cusum\"\nname = \"slow\"\nsigma_rad_s = 0.005\narl0_h = 100.0\n"
        ),
    );
    let out = motorlab(&["check-config", &path]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("detector \"ramp\": ramp GLR on (r - 0) / 0.005 rad/s over the last 200 ticks, threshold 20"),
        "{text}"
    );
    let line = text
        .lines()
        .find(|l| l.starts_with("detector \"slow\""))
        .unwrap();
    assert!(
        line.contains("calibrated for a false alarm every 100 h"),
        "{line}"
    );
    let h: f64 = line
        .split("threshold ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .unwrap()
        .parse()
        .unwrap();
    assert!((h - 12.5).abs() < 0.05, "{line}");
}

// simulate --json with the default's detectors (a ramp GLR and a CUSUM): each
// detector's scoring under its name, and every residual alarm diagnosed from the
// ticks around its raise (the paper's ramp: an incipient fault, on the sensor or too
// early to tell from the actuator). The text report says the same.
#[test]
fn simulate_json_scores_each_detector_and_diagnoses_every_alarm() {
    let cfg = repo("config/default.toml");
    let path = cfg.to_str().unwrap();
    let v = ok_json(&[
        "simulate",
        "--config",
        path,
        "--scenario",
        "incipient",
        "--json",
    ]);
    let band = delay(&v, 0);
    let mut alarms: Vec<&Value> = v["alarms"].as_array().unwrap().iter().collect();
    for name in ["ramp", "cusum"] {
        let d = &v["detectors"][name];
        let delay = d["faults"][0]["delay_s"].as_f64().unwrap();
        assert!(delay < band, "{name} {delay} s, the band {band} s");
        alarms.extend(d["alarms"].as_array().unwrap());
    }
    assert_eq!(alarms.len(), 3, "{v}");
    for a in alarms {
        let x = &a["diagnosis"];
        assert_eq!(x["kind"], "incipient", "{a}");
        assert!(x["target"] == "sensor" || x["target"] == "ambiguous", "{a}");
        assert!(x["onset_tick"].as_u64().unwrap() <= a["start_tick"].as_u64().unwrap());
        // The ramp starts at 3 s; the onset is found within a few ticks of it.
        let onset_s = x["onset_s"].as_f64().unwrap();
        assert!((onset_s - 3.0).abs() < 0.05, "{a}");
        assert_eq!(onset_s, x["onset_tick"].as_f64().unwrap() * 0.005);
    }
    // The text: the band's section, then each detector's, each alarm with its
    // diagnosis and each fault with that detector's delay.
    let text = String::from_utf8(
        motorlab(&["simulate", "--config", path, "--scenario", "incipient"]).stdout,
    )
    .unwrap();
    for name in ["ramp", "cusum"] {
        let section = text
            .split(&format!("detector \"{name}\":\n"))
            .nth(1)
            .unwrap_or_else(|| panic!("no {name} section: {text}"));
        let delay = v["detectors"][name]["faults"][0]["delay_s"]
            .as_f64()
            .unwrap();
        assert!(
            section.contains(&format!(
                "incipient on sensor from 3.000 s: detected at {:.3} s, delay {delay:.3} s",
                3.0 + delay
            )),
            "{text}"
        );
    }
    assert_eq!(
        text.matches("    diagnosis: incipient on sensor").count(),
        3,
        "{text}"
    );
}
