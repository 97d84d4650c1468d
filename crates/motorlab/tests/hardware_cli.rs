//! The commands for a real bench, as a user runs them: `check-config` on the
//! PCI-6229 configuration, broken `[card.comedi]` and real-time `[loop]` keys,
//! `safe-state`, and `loop-bench` on the simulated card.

mod util;

use serde_json::Value;
use util::{fails, repo, stdout_of};

fn pci6229_with(replace: &str, with: &str) -> String {
    let text = std::fs::read_to_string(repo("config/pci6229.toml")).unwrap();
    assert!(text.contains(replace), "{replace}");
    text.replacen(replace, with, 1)
}

#[test]
fn the_pci6229_configuration_is_valid_and_explained() {
    let cfg = repo("config/pci6229.toml");
    let text = stdout_of(&["check-config", cfg.to_str().unwrap()]);
    for needle in [
        "card: Comedi device /dev/comedi0 (expects board pci-6229)",
        "analog input 0 (range 0, aref diff)",
        "analog output 0",
        "SCHED_FIFO priority 80",
        "memory locked",
        "over-speed trip above 12 rad/s",
        "records in /var/lib/motorlab",
        "stays at 0 V until an experiment runs",
    ] {
        assert!(text.contains(needle), "expected `{needle}` in\n{text}");
    }
}

#[test]
fn broken_hardware_keys_name_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "aref",
            pci6229_with("ai_aref = \"diff\"", "ai_aref = \"differential\""),
            "ai_aref",
        ),
        (
            "no-section",
            pci6229_with("[card.comedi]", "[card.comedy]"),
            "comedy",
        ),
        (
            "tach",
            pci6229_with("tach_v_per_rad_s = 1.0", "tach_v_per_rad_s = 0.0"),
            "card.comedi.tach_v_per_rad_s = 0",
        ),
        (
            "priority",
            pci6229_with("priority = 80", "priority = 120"),
            "loop.priority = 120",
        ),
        (
            "deadman",
            pci6229_with("deadman_misses = 20", "deadman_misses = 0"),
            "loop.deadman_misses = 0",
        ),
        (
            "overspeed",
            pci6229_with("max_speed_rad_s = 12.0", "max_speed_rad_s = -1.0"),
            "loop.max_speed_rad_s = -1",
        ),
        (
            "open-listen",
            pci6229_with("[card]", "[server]\nlisten = \"0.0.0.0:8080\"\n\n[card]"),
            "listening beyond this machine needs server.token",
        ),
        (
            "short-token",
            pci6229_with("[card]", "[server]\ntoken = \"abc\"\n\n[card]"),
            "server.token: must be at least 16 characters",
        ),
        (
            "webhook-secret",
            pci6229_with(
                "[card]",
                "[[webhooks]]\nurl = \"http://127.0.0.1:9/x\"\nsecret = \"plain\"\n\n[card]",
            ),
            "webhooks[0].secret",
        ),
        (
            "webhook-short-key",
            pci6229_with(
                "[card]",
                "[[webhooks]]\nurl = \"http://127.0.0.1:9/x\"\nsecret = \"whsec_c2hvcnRzaG9ydHNob3J0\"\n\n[card]",
            ),
            "is 15 bytes; use at least 16",
        ),
        (
            "webhook-twice",
            pci6229_with(
                "[card]",
                "[[webhooks]]\nurl = \"http://127.0.0.1:9/x\"\nsecret = \"whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw\"\n[[webhooks]]\nurl = \"http://127.0.0.1:9/x\"\nsecret = \"whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw\"\n\n[card]",
            ),
            "webhooks[1].url = \"http://127.0.0.1:9/x\": this endpoint is configured twice",
        ),
        (
            "max-voltage",
            pci6229_with(
                "max_speed_rad_s = 12.0",
                "max_speed_rad_s = 12.0\nmax_voltage_v = 5.0",
            ),
            "loop.voltage_v = 6: above loop.max_voltage_v = 5",
        ),
        (
            "free-hardware",
            pci6229_with("priority = 80", "priority = 80\npace = \"free\""),
            "only the simulated card can run unpaced",
        ),
    ];
    for (name, text, needle) in cases {
        let path = dir.path().join(format!("{name}.toml"));
        std::fs::write(&path, text).unwrap();
        let path = path.to_str().unwrap();
        let err = fails(&["check-config", path]);
        assert!(err.contains(path), "{name}: {err}");
        assert!(err.contains(needle), "{name}: expected `{needle}` in {err}");
    }
}

// simulate is offline and needs the simulated card: a hardware configuration says so.
#[test]
fn simulate_refuses_a_hardware_configuration() {
    let cfg = repo("config/pci6229.toml");
    let err = fails(&[
        "simulate",
        "--config",
        cfg.to_str().unwrap(),
        "--scenario",
        "abrupt",
    ]);
    assert!(err.contains("card.kind = \"comedi\""), "{err}");
}

// Whether or not this build has Comedi support, a card that is not there is one error
// naming the device, and nothing panics.
#[test]
fn safe_state_and_loop_bench_name_a_missing_device() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("absent.toml");
    std::fs::write(
        &path,
        pci6229_with(
            "device = \"/dev/comedi0\"",
            "device = \"/dev/comedi-absent7\"",
        ),
    )
    .unwrap();
    let path = path.to_str().unwrap();
    for args in [
        vec!["safe-state", "--config", path],
        vec!["loop-bench", "--config", path, "--seconds", "1"],
    ] {
        let err = fails(&args);
        assert!(err.contains("comedi card /dev/comedi-absent7"), "{err}");
    }
}

#[test]
fn safe_state_on_the_simulated_card_says_there_is_nothing_to_drive() {
    let cfg = repo("config/default.toml");
    let text = stdout_of(&["safe-state", "--config", cfg.to_str().unwrap()]);
    assert!(text.contains("simulated card"), "{text}");
}

// loop-bench runs the real paced loop and reports its figures (not judged here: a
// shared machine's timing belongs in the README's performance section).
#[test]
fn loop_bench_reports_latency_compute_and_overruns() {
    let cfg = repo("config/default.toml");
    let cfg = cfg.to_str().unwrap();
    let text = stdout_of(&["loop-bench", "--config", cfg, "--seconds", "0.2"]);
    for needle in [
        "loop-bench: ",
        "at 0.005 s (200 Hz), the tick limit was reached",
        "wake-up latency: p50 ",
        "p99.9 ",
        "compute per tick",
        "overruns: ",
        "drops: 0 samples, 0 events",
    ] {
        assert!(text.contains(needle), "expected `{needle}` in\n{text}");
    }

    let v: Value = serde_json::from_str(&stdout_of(&[
        "loop-bench",
        "--config",
        cfg,
        "--seconds",
        "0.1",
        "--period-s",
        "0.001",
        "--json",
    ]))
    .unwrap();
    assert_eq!(v["period_s"], 0.001);
    assert_eq!(v["ticks_planned"], 100);
    let done = v["ticks"].as_u64().unwrap() + v["missed_periods"].as_u64().unwrap();
    assert_eq!(done, 100, "{v}");
    for key in ["p50_ns", "p99_ns", "p999_ns", "max_ns"] {
        assert!(v["latency_ns"][key].is_u64(), "{key}: {v}");
    }
    assert_eq!(v["latency_ns"]["count"], v["ticks"]);
}

#[test]
fn loop_bench_refuses_bad_arguments() {
    let cfg = repo("config/default.toml");
    let cfg = cfg.to_str().unwrap();
    let err = fails(&["loop-bench", "--config", cfg, "--seconds", "0"]);
    assert!(err.contains("--seconds 0"), "{err}");
    let err = fails(&[
        "loop-bench",
        "--config",
        cfg,
        "--seconds",
        "1",
        "--period-s",
        "0",
    ]);
    assert!(err.contains("--period-s 0"), "{err}");
    let err = fails(&[
        "loop-bench",
        "--config",
        cfg,
        "--seconds",
        "1",
        "--voltage",
        "11",
    ]);
    assert!(err.contains("--voltage 11"), "{err}");
}
