//! Property-based fuzzing of `motorlab_config::parse` (proptest, a fixed number of
//! cases per property, in-process: cargo-fuzz would need a nightly toolchain).
//!
//! Inputs: arbitrary text, TOML-looking text, and the shipped files `config/*.toml`
//! mutated line by line (lines deleted, duplicated, swapped, inserted; values
//! replaced by other types, huge, negative, NaN, infinite, subnormal numbers and
//! unicode; the file cut short). Whatever the input:
//! - `parse` returns, never panics;
//! - an error names the file, and either a key of the configuration or the TOML
//!   position (line and column) of what it could not read;
//! - an accepted file satisfies what README "Configuration" promises: a period in
//!   (0, 1] s, a voltage inside the card's range, a non-empty finite band, counts of
//!   at least 1, and a finite design (Ad, Bd, L, g).

use std::path::{Path, PathBuf};

use motorlab_config::{CardSetup, ConfigError, Setup, parse};
use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::Config;

/// Every table and key the configuration has: an error must name one of them (or a
/// TOML position).
const KEYS: &[&str] = &[
    "detectors",
    "name",
    "sigma_rad_s",
    "mean_rad_s",
    "drift_k",
    "threshold_h",
    "arl0_h",
    "window",
    "threshold",
    "motor",
    "loop",
    "observer",
    "residual",
    "scoring",
    "card",
    "server",
    "monitor",
    "storage",
    "webhooks",
    "resistance_ohm",
    "inductance_h",
    "back_emf_v_s_per_rad",
    "torque_constant_nm_per_a",
    "inertia_kg_m2",
    "damping_nm_s_per_rad",
    "period_s",
    "voltage_v",
    "pace",
    "priority",
    "lock_memory",
    "cpu",
    "deadman_misses",
    "max_speed_rad_s",
    "max_voltage_v",
    "poles_s",
    "poles_z",
    "upper",
    "lower",
    "raise_after",
    "clear_after",
    "arm_after_s",
    "settle_s",
    "kind",
    "sim",
    "comedi",
    "tach_v_per_rad_s",
    "noise_std_rad_s",
    "seed",
    "quantize",
    "plant",
    "listen",
    "token",
    "allowed_origins",
    "allowed_hosts",
    "max_connections",
    "autostart",
    "dir",
    "url",
    "secret",
    "events",
    "timeout_s",
    "device",
    "board",
    "ai_subdevice",
    "ai_channel",
    "ai_range",
    "ai_aref",
    "ao_subdevice",
    "ao_channel",
    "ao_range",
    "calibration",
];

/// The proptest settings of this file: a fixed case count, no failure files in
/// the source tree (a failing case is printed, shrunk, with its seed).
fn cases(n: u32) -> Config {
    motorlab_testkit::fixed_cases(n)
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(path)
}

const FILES: [&str; 3] = ["default.toml", "paper.toml", "pci6229.toml"];

fn shipped(i: usize) -> (PathBuf, String) {
    let path = repo(&format!("config/{}", FILES[i % FILES.len()]));
    let text = std::fs::read_to_string(&path).unwrap();
    (path, text)
}

/// Whether `message` names a configuration key as a word (not inside another word).
fn names_a_key(message: &str) -> bool {
    let words = message.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'));
    words.into_iter().any(|w| KEYS.contains(&w))
}

/// Whether `message` gives a TOML position ("line 3, column 7").
fn names_a_position(message: &str) -> bool {
    message
        .split("line ")
        .skip(1)
        .any(|rest| rest.starts_with(|c: char| c.is_ascii_digit()))
}

/// What every outcome of `parse` must satisfy.
fn check(path: &Path, text: &str, result: Result<Setup, ConfigError>) -> Result<(), TestCaseError> {
    match result {
        Err(e) => {
            let shown = e.to_string();
            let file = path.display().to_string();
            prop_assert_eq!(&e.file, &file);
            prop_assert!(
                shown.starts_with(&format!("{file}: ")),
                "the error does not start with the file: {shown}"
            );
            prop_assert!(
                names_a_key(&e.message) || names_a_position(&e.message),
                "the error names neither a key nor a position: {}\n--- input ---\n{text}",
                e.message
            );
        }
        Ok(s) => {
            let l = &s.config.loop_;
            prop_assert!(l.period_s.is_finite() && l.period_s > 0.0 && l.period_s <= 1.0);
            prop_assert!(l.voltage_v.is_finite() && l.voltage_v.abs() <= 10.0);
            let band = s.alarm.band;
            prop_assert!(band.lower.is_finite() && band.upper.is_finite());
            prop_assert!(band.lower < band.upper, "empty band accepted: {text}");
            prop_assert!(s.alarm.raise_after >= 1 && s.alarm.clear_after >= 1);
            prop_assert!(s.alarm.arm_after_s.is_finite() && s.alarm.arm_after_s >= 0.0);
            prop_assert!(s.config.scoring.settle_s.is_finite() && s.config.scoring.settle_s >= 0.0);
            let m = s.design.discrete();
            prop_assert!(
                m.Ad.iter().chain(m.Bd.iter()).all(|v| v.is_finite()),
                "non-finite Ad/Bd accepted: {text}"
            );
            prop_assert!(
                s.design.observer.gain.iter().all(|v| v.is_finite()),
                "non-finite L accepted: {text}"
            );
            prop_assert!(s.design.sensor_bias_gain().is_finite());
            if let CardSetup::Sim(c) = &s.card {
                prop_assert!(c.tach_v_per_rad_s.is_finite() && c.tach_v_per_rad_s > 0.0);
                prop_assert!(c.noise_std_rad_s.is_finite() && c.noise_std_rad_s >= 0.0);
                prop_assert!(c.plant.validate().is_ok());
            }
        }
    }
    Ok(())
}

/// A TOML value of another type or an extreme size.
fn odd_value() -> impl Strategy<Value = String> {
    let fixed = prop::sample::select(vec![
        "nan",
        "+nan",
        "-nan",
        "inf",
        "-inf",
        "1e308",
        "1.7976931348623157e308",
        "5e-324",
        "-5e-324",
        "0",
        "-0.0",
        "-1",
        "1e-300",
        "9223372036854775807",
        "-9223372036854775808",
        "18446744073709551616",
        "0x7fffffff",
        "1_000",
        "true",
        "\"\"",
        "\"text\"",
        "\"ü🙂\\u0000\"",
        "'literal'",
        "[]",
        "[1, 2]",
        "[[1, 2], [3]]",
        "[-15.0, -115.0, -200.0]",
        "[[-15.0, 5.0], [-15.0, -5.0]]",
        "{}",
        "{ a = 1 }",
        "1979-05-27T07:32:00Z",
        "\"\"\"multi\nline\"\"\"",
        "\"sim\"",
        "\"comedi\"",
        "\"free\"",
        "\"0.0.0.0:80\"",
    ])
    .prop_map(str::to_string);
    let float = any::<f64>().prop_map(|v| {
        if v.is_nan() {
            "nan".to_string()
        } else if v.is_infinite() {
            if v > 0.0 { "inf" } else { "-inf" }.to_string()
        } else {
            format!("{v:e}")
        }
    });
    let int = any::<i64>().prop_map(|v| v.to_string());
    let text = "\\PC{0,12}".prop_map(|s| format!("{s:?}"));
    prop_oneof![4 => fixed, 3 => float, 2 => int, 1 => text]
}

/// One edit of a file's lines.
#[derive(Debug, Clone)]
enum Mutation {
    Delete(Index),
    Duplicate(Index),
    Swap(Index, Index),
    /// The value of the first `key = value` line at or after the index.
    ReplaceValue(Index, String),
    Insert(Index, String),
    /// Cut the text at a fraction of its length (on a character boundary).
    Truncate(Index),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let line = prop_oneof![
        odd_value().prop_map(|v| format!("extra_key = {v}")),
        "\\PC{0,40}",
        prop::sample::select(vec![
            "[motor]",
            "[loop]",
            "[[webhooks]]",
            "[card.sim.plant]",
            "[server]",
            "[",
            "]]",
            "= 1",
            "\"unterminated",
        ])
        .prop_map(str::to_string),
    ];
    prop_oneof![
        2 => any::<Index>().prop_map(Mutation::Delete),
        1 => any::<Index>().prop_map(Mutation::Duplicate),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| Mutation::Swap(a, b)),
        5 => (any::<Index>(), odd_value()).prop_map(|(i, v)| Mutation::ReplaceValue(i, v)),
        2 => (any::<Index>(), line).prop_map(|(i, l)| Mutation::Insert(i, l)),
        1 => any::<Index>().prop_map(Mutation::Truncate),
    ]
}

fn is_key_value(line: &str) -> bool {
    let t = line.trim_start();
    !t.starts_with('#') && !t.starts_with('[') && t.contains('=')
}

fn apply(text: &str, mutations: &[Mutation]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    for m in mutations {
        if lines.is_empty() {
            lines.push(String::new());
        }
        let n = lines.len();
        match m {
            Mutation::Delete(i) => {
                lines.remove(i.index(n));
            }
            Mutation::Duplicate(i) => {
                let k = i.index(n);
                let l = lines[k].clone();
                lines.insert(k, l);
            }
            Mutation::Swap(a, b) => lines.swap(a.index(n), b.index(n)),
            Mutation::ReplaceValue(i, v) => {
                let start = i.index(n);
                if let Some(k) = (0..n)
                    .map(|j| (start + j) % n)
                    .find(|&k| is_key_value(&lines[k]))
                {
                    let key = lines[k].split('=').next().unwrap_or("").to_string();
                    lines[k] = format!("{key}= {v}");
                }
            }
            Mutation::Insert(i, l) => lines.insert(i.index(n + 1), l.clone()),
            Mutation::Truncate(i) => {
                let joined = lines.join("\n");
                let mut cut = i.index(joined.len() + 1);
                while !joined.is_char_boundary(cut) {
                    cut -= 1;
                }
                lines = joined[..cut].lines().map(str::to_string).collect();
            }
        }
    }
    lines.join("\n")
}

#[test]
fn the_shipped_files_parse() {
    // The mutations start from files that are valid: otherwise every mutant would
    // fail for the same reason.
    for i in 0..FILES.len() {
        let (path, text) = shipped(i);
        parse(&text, &path).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn the_error_checks_are_not_vacuous() {
    // A check that accepts everything would pass every property below.
    assert!(names_a_key("loop.period_s = 0: must be ..."));
    assert!(names_a_position("TOML parse error at line 3, column 7"));
    assert!(!names_a_key("something went wrong") && !names_a_position("something went wrong"));
}

/// Regression (found by the mutation property): `resistance_ohm = 1e50` made
/// `parse` never return (nalgebra's matrix exponential looped), so `check-config`
/// hung. Now it is refused, naming the motor table, at once.
#[test]
fn a_motor_value_out_of_scale_is_refused_at_once() {
    let (path, text) = shipped(0);
    for (key, value) in [
        ("resistance_ohm", "1e50"),
        ("back_emf_v_s_per_rad", "1e100"),
        ("inertia_kg_m2", "1e-50"),
        ("damping_nm_s_per_rad", "1e100"),
    ] {
        let line = text.lines().find(|l| l.starts_with(key)).unwrap();
        let mutated = text.replacen(line, &format!("{key} = {value}"), 1);
        let (tx, rx) = std::sync::mpsc::channel();
        let p = path.clone();
        std::thread::spawn(move || {
            let _ = tx.send(parse(&mutated, &p).map(|_| ()));
        });
        let result = rx
            .recv_timeout(std::time::Duration::from_secs(20))
            .unwrap_or_else(|_| panic!("{key} = {value}: parse did not return within 20 s"));
        let e = result.expect_err(key);
        assert!(
            e.message.starts_with("motor: ") && e.message.contains("[motor]"),
            "{key} = {value}: {}",
            e.message
        );
    }
}

proptest! {
    #![proptest_config(cases(1000))]

    #[test]
    fn arbitrary_text_never_panics_and_errors_say_where(text in "\\PC{0,300}") {
        let path = Path::new("fuzz/arbitrary.toml");
        check(path, &text, parse(&text, path))?;
    }

    #[test]
    fn toml_like_text_never_panics_and_errors_say_where(
        text in "(\\[[a-z_.]{0,12}\\]\n|[a-z_]{1,12} = ([0-9.e+-]{1,8}|\"[a-z]{0,5}\"|true|\\[[0-9., -]{0,12}\\])\n|#[^\n]{0,10}\n){0,14}"
    ) {
        let path = Path::new("fuzz/like.toml");
        check(path, &text, parse(&text, path))?;
    }
}

proptest! {
    #![proptest_config(cases(1500))]

    #[test]
    fn mutated_shipped_files_never_panic_and_errors_name_the_key(
        file in 0..FILES.len(),
        mutations in prop::collection::vec(mutation(), 1..5),
    ) {
        let (path, text) = shipped(file);
        let mutated = apply(&text, &mutations);
        check(&path, &mutated, parse(&mutated, &path))?;
    }

    #[test]
    fn one_value_replaced_is_refused_naming_that_key_or_its_line(
        file in 0..FILES.len(),
        at in any::<Index>(),
        value in odd_value(),
    ) {
        // A single bad value: if the file is refused, the error is about that key
        // (by name) or that line (by position). Any other key named would mean the
        // message points the user at the wrong place.
        let (path, text) = shipped(file);
        let lines: Vec<&str> = text.lines().collect();
        let n = lines.len();
        let start = at.index(n);
        let k = (0..n).map(|j| (start + j) % n).find(|&k| is_key_value(lines[k])).unwrap();
        let key = lines[k].split('=').next().unwrap().trim().to_string();
        let mutated = apply(&text, &[Mutation::ReplaceValue(at, value.clone())]);
        let result = parse(&mutated, &path);
        if let Err(e) = &result {
            let line = format!("line {}", k + 1);
            prop_assert!(
                e.message.contains(&key) || e.message.contains(&line)
                    // A value that is fine alone may break a rule between two keys
                    // (voltage above max_voltage_v, lower above upper, a pole's
                    // conjugate): then the error names the rule's other key.
                    || cross_key(&key, &e.message),
                "{key} = {value} (line {}) refused with an error about something else: {}",
                k + 1,
                e.message
            );
        }
        check(&path, &mutated, result)?;
    }
}

/// The rules that relate two keys, and for a key, the message of the other.
fn cross_key(key: &str, message: &str) -> bool {
    let pairs: &[(&str, &[&str])] = &[
        ("voltage_v", &["max_voltage_v"]),
        ("max_voltage_v", &["voltage_v"]),
        ("upper", &["lower"]),
        ("lower", &["upper"]),
        // The design: a motor value, the period or a pole makes the observer or the
        // discretization fail.
        ("period_s", &["observer", "poles_z"]),
        ("poles_s", &["observer"]),
        ("poles_z", &["observer"]),
        ("kind", &["card", "pace"]),
        ("pace", &["card"]),
    ];
    let motor_keys = [
        "resistance_ohm",
        "inductance_h",
        "back_emf_v_s_per_rad",
        "torque_constant_nm_per_a",
        "inertia_kg_m2",
        "damping_nm_s_per_rad",
    ];
    if motor_keys.contains(&key) && (message.contains("observer") || message.contains("period_s")) {
        return true;
    }
    pairs
        .iter()
        .any(|(k, others)| *k == key && others.iter().any(|o| message.contains(o)))
}
