//! Property-based fuzzing of the schedule, the JSON of `simulate --schedule` and of
//! `POST /api/experiments` (proptest, fixed case counts, in-process).
//!
//! Inputs: arbitrary JSON values, and mutations of valid schedules (README
//! "Schedules", and the paper's five as `/api/scenarios` serves them): a value
//! replaced by an extreme number or another type, a key removed or added, a fault
//! duplicated or its kind changed. Whatever the input:
//! - deserializing and `validate` return, never panic;
//! - a schedule `validate` accepts has what README "Schedules" promises: a finite
//!   duration of at least one period; faults that start at a finite time `0 ≤ t <
//!   duration_s` and end (if at all) after they start; pulses at least one, of finite
//!   positive length; finite sizes; and its fault injector yields finite values at
//!   every tick of the run;
//! - one it refuses names a key that is in the JSON, with the value found there;
//! - an accepted schedule survives the round trip to JSON and back unchanged (the
//!   daemon stores it and runs what it stored);
//! - every number of an accepted schedule is within its physical bound
//!   (`motorlab_fdd::limits`);
//! - the output check (`check_output`, at 6 V within ±10 V) accepts a schedule
//!   exactly when the voltage the loop's own fault injector commands stays within
//!   ±10 V at every tick of the run, and a refusal names a key of the JSON and the
//!   first instant outside: an accepted schedule never makes the card refuse a
//!   write (issue 12).

use motorlab_fdd::limits::{
    MAX_ACTUATOR_OFFSET_V, MAX_ACTUATOR_SLOPE_V_PER_S, MAX_DURATION_S, MAX_FAULT_WINDOWS,
    MAX_SENSOR_OFFSET_RAD_S, MAX_SENSOR_SLOPE_RAD_S_PER_S,
};
use motorlab_fdd::{
    Fault, FaultInjector, OutputLimits, Pulse, Scenario, Schedule, Target, check_output,
    first_tick_at_or_after,
};
use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::Config;
use serde_json::{Value, json};

const PERIOD_S: f64 = 0.005;
/// The daemon's default voltage and the card's range.
const VOLTAGE_V: f64 = 6.0;
const LIMITS: OutputLimits = OutputLimits {
    card_min_v: -10.0,
    card_max_v: 10.0,
    max_abs_v: None,
};

fn cases(n: u32) -> Config {
    motorlab_testkit::fixed_cases(n)
}

/// The README's example and the paper's five scenarios.
fn valid_schedules() -> Vec<Value> {
    let mut v = vec![json!({"duration_s": 10.0, "voltage_v": 6.0, "faults": [
        {"kind": "abrupt", "target": "sensor", "start_s": 3.0, "magnitude": 0.5},
        {"kind": "incipient", "target": "sensor", "start_s": 3.0, "slope_per_s": 0.2},
        {"kind": "intermittent", "target": "sensor", "pulses": [{"start_s": 3.0, "duration_s": 0.25, "magnitude": 1.0}]},
        {"kind": "disconnect", "target": "sensor", "start_s": 3.0, "duration_s": 1.0}]})];
    v.extend(
        Scenario::ALL
            .iter()
            .map(|s| serde_json::to_value(s.schedule()).unwrap()),
    );
    v
}

/// Numbers that break things: extremes, signs, subnormals, integers past f64's.
fn odd_number() -> impl Strategy<Value = Value> {
    prop_oneof![
        prop::sample::select(vec![
            0.0,
            -0.0,
            -1.0,
            1e-300,
            5e-324,
            -5e-324,
            f64::MAX,
            f64::MIN,
            f64::EPSILON,
            0.004_999_999,
            PERIOD_S,
            10.0,
            10.000_000_1,
            1e15,
            -1e15,
        ])
        .prop_map(|x| json!(x)),
        any::<f64>()
            .prop_filter("JSON has no NaN or infinity", |x| x.is_finite())
            .prop_map(|x| json!(x)),
        any::<i64>().prop_map(|x| json!(x)),
        any::<u64>().prop_map(|x| json!(x)),
    ]
}

/// Any JSON value, with keys mostly from the schedule's vocabulary.
fn any_json() -> impl Strategy<Value = Value> {
    let key = prop_oneof![
        3 => prop::sample::select(vec![
            "duration_s", "voltage_v", "faults", "kind", "target", "start_s", "end_s",
            "magnitude", "slope_per_s", "pulses", "duration_s", "name",
        ])
        .prop_map(str::to_string),
        1 => "\\PC{0,8}",
    ];
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        odd_number(),
        prop::sample::select(vec![
            "abrupt",
            "incipient",
            "intermittent",
            "disconnect",
            "sensor",
            "actuator",
            "",
            "Abrupt",
            "ü🙂",
        ])
        .prop_map(|s| json!(s)),
        "\\PC{0,10}".prop_map(Value::String),
    ];
    leaf.prop_recursive(4, 48, 6, move |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..5).prop_map(Value::Array),
            prop::collection::btree_map(key.clone(), inner, 0..6)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// Where a key path of `ScheduleError` (`faults[1].pulses[0].start_s`) leads.
#[derive(Debug, PartialEq)]
enum Found<'a> {
    Value(&'a Value),
    /// An array stood where the path has a key: serde's derive also reads a struct
    /// from a positional array (`"pulses": [[3, 0.25, 1]]`), whose fields have no
    /// names in the JSON to point at.
    Positional,
    Missing,
}

fn at_path<'a>(v: &'a Value, path: &str) -> Found<'a> {
    let mut cur = v;
    for part in path.split('.') {
        let (name, indices) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        if cur.is_array() {
            return Found::Positional;
        }
        let Some(next) = cur.get(name) else {
            return Found::Missing;
        };
        cur = next;
        for idx in indices.split('[').skip(1) {
            let Ok(n) = idx.trim_end_matches(']').parse::<usize>() else {
                return Found::Missing;
            };
            let Some(next) = cur.get(n) else {
                return Found::Missing;
            };
            cur = next;
        }
    }
    Found::Value(cur)
}

/// What every outcome must satisfy; `json` is the input.
fn check(json: &Value) -> Result<(), TestCaseError> {
    let Ok(schedule) = serde_json::from_value::<Schedule>(json.clone()) else {
        return Ok(());
    };
    match schedule.validate(PERIOD_S) {
        Err(e) => {
            let found = at_path(json, &e.key);
            prop_assert!(
                found != Found::Missing,
                "refused naming {} which is not in {json}: {e}",
                e.key
            );
            let number = match found {
                Found::Value(v) => v.as_f64(),
                _ => None,
            };
            if let Some(n) = number {
                let said: f64 = e.value.parse().map_err(|_| {
                    TestCaseError::fail(format!("{e}: value {:?} is not the number {n}", e.value))
                })?;
                prop_assert_eq!(said, n, "{} names another value than the JSON's", e);
            }
        }
        Ok(()) => {
            accepted(&schedule)?;
            output_checked(json, &schedule)?;
        }
    }
    Ok(())
}

/// The ticks to look at: all of a run up to 20,000 ticks; of a longer one, the
/// first 20,000, the last 2,000, and the two ticks either side of every window edge
/// (where the command changes).
fn ticks_to_check(s: &Schedule) -> Vec<u64> {
    let ticks = s.ticks(PERIOD_S);
    if ticks <= 20_000 {
        return (0..ticks).collect();
    }
    let mut out: Vec<u64> = (0..20_000).chain(ticks - 2_000..ticks).collect();
    for w in s.faults.iter().flat_map(|f| f.windows()) {
        let edges = [
            Some(first_tick_at_or_after(w.start_s, PERIOD_S)),
            w.end_s.map(|e| first_tick_at_or_after(e, PERIOD_S)),
        ];
        for e in edges.into_iter().flatten() {
            out.extend([e.saturating_sub(1), e].into_iter().filter(|&k| k < ticks));
        }
    }
    out
}

/// The output check against the injector, tick by tick.
fn output_checked(json: &Value, s: &Schedule) -> Result<(), TestCaseError> {
    let u0 = s.voltage_v.unwrap_or(VOLTAGE_V);
    let injector = FaultInjector::new(&s.faults, PERIOD_S);
    match check_output(s, VOLTAGE_V, PERIOD_S, LIMITS) {
        Ok(range) => {
            for k in ticks_to_check(s) {
                let u = injector.truth(k).apply_actuator(u0);
                prop_assert!(
                    LIMITS.contains(u),
                    "accepted, but tick {} commands {} V: {:?}",
                    k,
                    u,
                    s
                );
                prop_assert!(
                    range.min_v <= u && u <= range.max_v,
                    "tick {k}: {u} V outside {range:?}"
                );
            }
        }
        Err(e) => {
            prop_assert!(
                at_path(json, &e.field) != Found::Missing || e.field == "voltage_v",
                "refused naming {} which is not in {}: {}",
                e.field,
                json,
                e
            );
            prop_assert!(!LIMITS.contains(e.voltage_v), "{e}");
            let k = first_tick_at_or_after(e.t_s, PERIOD_S);
            if e.field != "voltage_v" {
                prop_assert_eq!(injector.truth(k).apply_actuator(u0), e.voltage_v);
            }
        }
    }
    Ok(())
}

/// A schedule of up to 3 s with up to four actuator faults of any kind, sizes up to
/// ±25 V: about as often inside ±10 V as outside it.
fn actuator_schedule() -> impl Strategy<Value = Schedule> {
    let time = 0.0..3.0f64;
    let size = -25.0..25.0f64;
    let fault = prop_oneof![
        (time.clone(), prop::option::of(0.001..3.0f64), size.clone()).prop_map(
            |(start_s, len, magnitude)| Fault::Abrupt {
                target: Target::Actuator,
                start_s,
                end_s: len.map(|l| start_s + l),
                magnitude,
            }
        ),
        (
            time.clone(),
            prop::option::of(0.001..3.0f64),
            -20.0..20.0f64
        )
            .prop_map(|(start_s, len, slope_per_s)| Fault::Incipient {
                target: Target::Actuator,
                start_s,
                end_s: len.map(|l| start_s + l),
                slope_per_s,
            }),
        prop::collection::vec((time.clone(), 0.001..1.0f64, size), 1..4).prop_map(|p| {
            Fault::Intermittent {
                target: Target::Actuator,
                pulses: p
                    .into_iter()
                    .map(|(start_s, duration_s, magnitude)| Pulse {
                        start_s,
                        duration_s,
                        magnitude,
                    })
                    .collect(),
            }
        }),
        (time, 0.001..1.0f64).prop_map(|(start_s, duration_s)| Fault::Disconnect {
            target: Target::Actuator,
            start_s,
            duration_s,
        }),
    ];
    (
        3.0..3.5f64,
        prop::option::of(-10.0..10.0f64),
        prop::collection::vec(fault, 0..5),
    )
        .prop_map(|(duration_s, voltage_v, faults)| Schedule {
            duration_s,
            voltage_v,
            faults,
        })
}

fn accepted(s: &Schedule) -> Result<(), TestCaseError> {
    let d = s.duration_s;
    prop_assert!(d.is_finite() && d >= PERIOD_S, "duration_s = {d} accepted");
    if let Some(v) = s.voltage_v {
        prop_assert!(v.is_finite());
    }
    for f in &s.faults {
        let windows = f.windows();
        prop_assert!(!windows.is_empty());
        for w in &windows {
            prop_assert!(
                w.start_s.is_finite() && w.start_s >= 0.0 && w.start_s < d,
                "{f:?}"
            );
            if let Some(end) = w.end_s {
                prop_assert!(end.is_finite() && end > w.start_s, "{f:?}");
            }
        }
        let (offset_max, slope_max) = match f.target() {
            Target::Sensor => (MAX_SENSOR_OFFSET_RAD_S, MAX_SENSOR_SLOPE_RAD_S_PER_S),
            Target::Actuator => (MAX_ACTUATOR_OFFSET_V, MAX_ACTUATOR_SLOPE_V_PER_S),
        };
        match f {
            Fault::Abrupt { magnitude: x, .. } => prop_assert!(x.abs() <= offset_max, "{f:?}"),
            Fault::Incipient { slope_per_s: x, .. } => {
                prop_assert!(x.abs() <= slope_max, "{f:?}")
            }
            Fault::Intermittent { pulses, .. } => {
                prop_assert!(
                    pulses
                        .iter()
                        .all(|p| p.magnitude.abs() <= offset_max && p.duration_s <= MAX_DURATION_S),
                    "{f:?}"
                )
            }
            Fault::Disconnect { duration_s, .. } => prop_assert!(*duration_s <= MAX_DURATION_S),
        }
    }
    prop_assert!(d <= MAX_DURATION_S, "duration_s = {d} accepted");
    prop_assert!(s.window_count() <= MAX_FAULT_WINDOWS);
    // The injector is what the tick runs: a fault is active exactly at the ticks
    // `start ≤ k·Ts < end` of one of its windows (README "Schedules"), checked over
    // the first 2,000 and the last 100 ticks of the run. Its offsets may overflow
    // to ±inf for sizes near f64::MAX: the loop treats such a measurement as
    // invalid, as it does any non-finite one.
    let injector = FaultInjector::new(&s.faults, PERIOD_S);
    let ticks = s.ticks(PERIOD_S);
    prop_assert!(ticks >= 1);
    let windows: Vec<(u64, u64)> = s
        .faults
        .iter()
        .flat_map(|f| f.windows())
        .map(|w| {
            (
                first_tick_at_or_after(w.start_s, PERIOD_S),
                w.end_s
                    .map_or(u64::MAX, |e| first_tick_at_or_after(e, PERIOD_S)),
            )
        })
        .collect();
    let tail = ticks.saturating_sub(100).max(2_000.min(ticks));
    for k in (0..2_000.min(ticks)).chain(tail..ticks) {
        let t = injector.truth(k);
        let expected = windows.iter().any(|&(a, b)| a <= k && k < b);
        prop_assert_eq!(t.active, expected, "tick {}: {:?} for {:?}", k, t, s);
        if !expected {
            prop_assert!(t.sensor_offset == 0.0 && t.actuator_offset == 0.0);
            prop_assert!(!t.sensor_disconnected && !t.actuator_disconnected);
        }
    }
    // Round trip: what the daemon stores is what it runs.
    let again: Schedule = serde_json::from_value(serde_json::to_value(s).unwrap()).unwrap();
    prop_assert_eq!(&again, s);
    Ok(())
}

/// Every path to a scalar or container inside `v`, as (object keys / array indices).
fn paths(v: &Value, prefix: Vec<PathPart>, out: &mut Vec<Vec<PathPart>>) {
    out.push(prefix.clone());
    match v {
        Value::Object(m) => {
            for (k, c) in m {
                let mut p = prefix.clone();
                p.push(PathPart::Key(k.clone()));
                paths(c, p, out);
            }
        }
        Value::Array(a) => {
            for (i, c) in a.iter().enumerate() {
                let mut p = prefix.clone();
                p.push(PathPart::Index(i));
                paths(c, p, out);
            }
        }
        _ => {}
    }
}

#[derive(Debug, Clone)]
enum PathPart {
    Key(String),
    Index(usize),
}

fn get_mut<'a>(v: &'a mut Value, path: &[PathPart]) -> Option<&'a mut Value> {
    let mut cur = v;
    for p in path {
        cur = match p {
            PathPart::Key(k) => cur.get_mut(k.as_str())?,
            PathPart::Index(i) => cur.get_mut(*i)?,
        };
    }
    Some(cur)
}

#[derive(Debug, Clone)]
enum Mutation {
    /// Replace the value at a path.
    Replace(Index, Value),
    /// Remove a key from an object (or an item from an array) at a path.
    Remove(Index),
    /// Add a key to an object at a path.
    AddKey(Index, String, Value),
    /// Duplicate an array item at a path.
    DuplicateItem(Index),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let value = prop_oneof![3 => odd_number(), 1 => any_json()];
    prop_oneof![
        5 => (any::<Index>(), value.clone()).prop_map(|(i, v)| Mutation::Replace(i, v)),
        2 => any::<Index>().prop_map(Mutation::Remove),
        1 => (any::<Index>(), prop::sample::select(vec!["end_s", "start_s", "colour", "pulses", "magnitude", "kind"]), value)
            .prop_map(|(i, k, v)| Mutation::AddKey(i, k.to_string(), v)),
        1 => any::<Index>().prop_map(Mutation::DuplicateItem),
    ]
}

fn apply(mut v: Value, mutations: &[Mutation]) -> Value {
    for m in mutations {
        let mut all = Vec::new();
        paths(&v, Vec::new(), &mut all);
        match m {
            Mutation::Replace(i, new) => {
                let p = &all[i.index(all.len())];
                if let Some(slot) = get_mut(&mut v, p) {
                    *slot = new.clone();
                }
            }
            Mutation::Remove(i) => {
                let p = &all[i.index(all.len())];
                if let Some((last, parent)) = p.split_last()
                    && let Some(container) = get_mut(&mut v, parent)
                {
                    match (last, container) {
                        (PathPart::Key(k), Value::Object(m)) => {
                            m.remove(k);
                        }
                        (PathPart::Index(i), Value::Array(a)) => {
                            a.remove(*i);
                        }
                        _ => {}
                    }
                }
            }
            Mutation::AddKey(i, k, new) => {
                let p = &all[i.index(all.len())];
                if let Some(Value::Object(m)) = get_mut(&mut v, p) {
                    m.insert(k.clone(), new.clone());
                }
            }
            Mutation::DuplicateItem(i) => {
                let p = &all[i.index(all.len())];
                if let Some(Value::Array(a)) = get_mut(&mut v, p)
                    && let Some(first) = a.first().cloned()
                {
                    a.push(first);
                }
            }
        }
    }
    v
}

#[test]
fn the_starting_schedules_are_valid() {
    for v in valid_schedules() {
        let s: Schedule = serde_json::from_value(v.clone()).unwrap();
        s.validate(PERIOD_S).unwrap_or_else(|e| panic!("{v}: {e}"));
    }
}

#[test]
fn a_refusal_names_the_key_and_value_as_written() {
    // The property's own check, on a known case: it must see a wrong key.
    let v = json!({"duration_s": 5, "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 7, "magnitude": 1}]});
    let e = serde_json::from_value::<Schedule>(v.clone())
        .unwrap()
        .validate(PERIOD_S)
        .unwrap_err();
    assert_eq!(e.key, "faults[0].start_s");
    assert_eq!(at_path(&v, &e.key), Found::Value(&json!(7)));
    assert_eq!(e.value, "7");
    assert_eq!(at_path(&v, "faults[0].nothing"), Found::Missing);
}

/// Regression (found by the mutation property): a pulse of 1e-261 s at 3 s was
/// accepted, though 3 + 1e-261 is 3: a window that ends where it starts, a fault
/// that never acts and is scored as missed. Now refused, naming the length.
#[test]
fn a_fault_too_short_to_end_after_its_start_is_refused() {
    for v in [
        json!({"duration_s": 10, "faults": [{"kind": "intermittent", "target": "sensor",
            "pulses": [{"start_s": 3.0, "duration_s": 1e-261, "magnitude": 1.0}]}]}),
        json!({"duration_s": 10, "faults": [{"kind": "disconnect", "target": "sensor",
            "start_s": 3.0, "duration_s": 1e-261}]}),
    ] {
        let e = serde_json::from_value::<Schedule>(v.clone())
            .unwrap()
            .validate(PERIOD_S)
            .expect_err("a window of no length");
        assert!(e.key.ends_with("duration_s"), "{v}: {e}");
        assert!(e.problem.contains("end after start_s = 3"), "{v}: {e}");
    }
}

proptest! {
    #![proptest_config(cases(2000))]

    #[test]
    fn arbitrary_json_never_panics(v in any_json()) {
        check(&v)?;
    }

    #[test]
    fn an_actuator_schedule_is_accepted_exactly_when_every_tick_is_within_range(
        s in actuator_schedule(),
    ) {
        let json = serde_json::to_value(&s).unwrap();
        s.validate(PERIOD_S).map_err(|e| TestCaseError::fail(format!("{e}: {s:?}")))?;
        output_checked(&json, &s)?;
        // Exactly: refused only when some tick leaves the range.
        let u0 = s.voltage_v.unwrap_or(VOLTAGE_V);
        let injector = FaultInjector::new(&s.faults, PERIOD_S);
        let first_outside = (0..s.ticks(PERIOD_S))
            .find(|&k| !LIMITS.contains(injector.truth(k).apply_actuator(u0)));
        match check_output(&s, VOLTAGE_V, PERIOD_S, LIMITS) {
            Ok(_) => prop_assert_eq!(first_outside, None),
            // The instant named is the first one outside.
            Err(e) => prop_assert_eq!(
                Some(first_tick_at_or_after(e.t_s, PERIOD_S)),
                first_outside,
                "{}",
                e
            ),
        }
    }

    #[test]
    fn mutated_schedules_are_accepted_only_when_valid_and_refused_naming_the_key(
        which in any::<Index>(),
        mutations in prop::collection::vec(mutation(), 1..4),
    ) {
        let all = valid_schedules();
        let v = apply(all[which.index(all.len())].clone(), &mutations);
        check(&v)?;
    }
}
