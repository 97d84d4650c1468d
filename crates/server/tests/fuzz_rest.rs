//! Property-based fuzzing of the REST API (proptest, fixed case counts): a daemon
//! in-process on 127.0.0.1:0 with a token, driven with arbitrary bodies, paths and
//! query strings. For every request:
//! - the status is never 5xx;
//! - a 4xx body is the API's error shape `{"error", "message", "field"}` (JSON);
//! - a 4xx changes nothing: no experiment created, the band as it was;
//! - a 422 for a JSON object names the field;
//! - what is accepted is valid: a queued schedule validates and commands no voltage
//!   outside the card's range at any instant, a new band is non-empty and within
//!   its bounds;
//! - no request stops the loop: random actuator-fault schedules either run to their
//!   end (the card never refuses a voltage) or are 422 naming the field, and
//!   `/api/health` stays 200 (issue 12, finding 1).
//!
//! Accepted experiments and calibrations are stopped at once, so the run stays
//! bounded (about 600 requests in all).

use std::path::Path;
use std::time::{Duration, Instant};

use motorlab_fdd::{Scenario, Schedule};
use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use serde_json::{Value, json};

const TOKEN: &str = "fuzz-token-0123456789abcdef";
/// The default configuration's output: the card's ±10 V, no `max_voltage_v`.
const LIMITS: motorlab_fdd::OutputLimits = motorlab_fdd::OutputLimits {
    card_min_v: -10.0,
    card_max_v: 10.0,
    max_abs_v: None,
};

fn cases(n: u32) -> Config {
    motorlab_testkit::fixed_cases(n)
}

/// One daemon and the runtime it lives on, for one property.
struct Fixture {
    rt: tokio::runtime::Runtime,
    server: Option<motorlab_server::Server>,
    base: String,
    http: reqwest::Client,
    /// An experiment that ran to its end, with samples.
    finished: i64,
    _dir: tempfile::TempDir,
}

struct Reply {
    status: u16,
    content_type: String,
    body: Vec<u8>,
}

impl Reply {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or(Value::Null)
    }
}

impl Fixture {
    fn new() -> Fixture {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
        let text = std::fs::read_to_string(&path).unwrap().replacen(
            "[loop]",
            "[loop]\npace = \"free\"",
            1,
        );
        let setup =
            motorlab_config::parse(&format!("{text}\n[server]\ntoken = \"{TOKEN}\"\n"), &path)
                .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let server = rt
            .block_on(motorlab_server::start(
                setup,
                motorlab_server::RunOptions {
                    listen: Some("127.0.0.1:0".parse().unwrap()),
                    storage_dir: Some(dir.path().to_path_buf()),
                    web_dir: None,
                },
            ))
            .unwrap();
        let mut f = Fixture {
            base: format!("http://{}", server.addr),
            server: Some(server),
            rt,
            http: reqwest::Client::builder()
                .timeout(Duration::from_secs(20))
                .build()
                .unwrap(),
            finished: 0,
            _dir: dir,
        };
        let r = f.send(
            "POST",
            "/api/experiments",
            Some(br#"{"duration_s": 0.5}"#),
            true,
        );
        assert_eq!(r.status, 201);
        f.finished = r.json()["id"].as_i64().unwrap();
        let since = Instant::now();
        while f.get(&format!("/api/experiments/{}", f.finished)).json()["state"] != "finished" {
            assert!(
                since.elapsed() < Duration::from_secs(30),
                "the first run never ended"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        f
    }

    fn send(&self, method: &str, path: &str, body: Option<&[u8]>, auth: bool) -> Reply {
        let url = format!("{}{path}", self.base);
        let method = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
        self.rt.block_on(async {
            let mut req = self.http.request(method, url);
            if auth {
                req = req.bearer_auth(TOKEN);
            }
            if let Some(b) = body {
                req = req
                    .header("content-type", "application/json")
                    .body(b.to_vec());
            }
            let r = req.send().await.expect("the daemon answers");
            let status = r.status().as_u16();
            let content_type = r
                .headers()
                .get("content-type")
                .and_then(|v| v.to_str().ok())
                .unwrap_or("")
                .to_string();
            let body = r.bytes().await.map(|b| b.to_vec()).unwrap_or_default();
            Reply {
                status,
                content_type,
                body,
            }
        })
    }

    fn get(&self, path: &str) -> Reply {
        self.send("GET", path, None, false)
    }

    fn total(&self) -> i64 {
        self.get("/api/experiments?limit=1").json()["total"]
            .as_i64()
            .unwrap()
    }

    fn band(&self) -> Value {
        self.get("/api/residual").json()
    }

    /// Ends a queued or running experiment (accepted by a case), so none piles up.
    fn end(&self, id: i64) {
        let r = self.send("DELETE", &format!("/api/experiments/{id}"), None, true);
        if r.status != 204 {
            self.send("POST", &format!("/api/experiments/{id}/stop"), None, true);
        }
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        if let Some(s) = self.server.take() {
            let _ = self.rt.block_on(s.shutdown());
        }
    }
}

/// Never 5xx; a 4xx is the error shape; `what` describes the request.
fn well_formed(r: &Reply, what: &str) -> Result<(), TestCaseError> {
    prop_assert!(
        r.status < 500,
        "{what}: {} {}",
        r.status,
        String::from_utf8_lossy(&r.body)
    );
    if (400..500).contains(&r.status) {
        prop_assert!(
            r.content_type.starts_with("application/json"),
            "{what}: {} with content-type {:?}: {}",
            r.status,
            r.content_type,
            String::from_utf8_lossy(&r.body)
        );
        let e = r.json();
        prop_assert!(
            e["error"].is_string()
                && e["message"].is_string()
                && (e["field"].is_null() || e["field"].is_string())
                && e.as_object().is_some_and(|o| o.len() == 3),
            "{what}: {} not the error shape: {}",
            r.status,
            String::from_utf8_lossy(&r.body)
        );
    }
    Ok(())
}

// ---- bodies ----

fn odd_number() -> impl Strategy<Value = Value> {
    prop_oneof![
        prop::sample::select(vec![
            0.0,
            -0.0,
            -1.0,
            5e-324,
            1e-300,
            0.005,
            0.5,
            1.0,
            3.0,
            10.0,
            11.0,
            600.0,
            601.0,
            86_400.0,
            86_400.5,
            1e300,
            -1e300,
            f64::MAX
        ])
        .prop_map(|x| json!(x)),
        any::<f64>()
            .prop_filter("JSON numbers are finite", |x| x.is_finite())
            .prop_map(|x| json!(x)),
        any::<i64>().prop_map(|x| json!(x)),
        any::<u64>().prop_map(|x| json!(x)),
        (0u32..30).prop_map(|x| json!(x)),
    ]
}

fn any_json(keys: Vec<&'static str>) -> impl Strategy<Value = Value> {
    let key = prop_oneof![
        3 => prop::sample::select(keys).prop_map(str::to_string),
        1 => "\\PC{0,6}",
    ];
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        odd_number(),
        prop::sample::select(vec![
            "abrupt",
            "intermittent",
            "sensor",
            "actuator",
            "",
            "🙂"
        ])
        .prop_map(|s| json!(s)),
        "\\PC{0,8}".prop_map(Value::String),
    ];
    leaf.prop_recursive(3, 32, 5, move |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(Value::Array),
            prop::collection::btree_map(key.clone(), inner, 0..5)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// A valid schedule with one value replaced or one key removed or added.
fn mutated_schedule() -> impl Strategy<Value = Value> {
    let starts: Vec<Value> = Scenario::ALL
        .iter()
        .map(|s| serde_json::to_value(s.schedule()).unwrap())
        .chain([json!({"duration_s": 2.0, "voltage_v": 6.0, "name": "x", "faults": [
            {"kind": "abrupt", "target": "actuator", "start_s": 0.5, "end_s": 1.0, "magnitude": 0.5},
            {"kind": "disconnect", "target": "sensor", "start_s": 1.0, "duration_s": 0.5}]})])
        .collect();
    (
        prop::sample::select(starts),
        any::<Index>(),
        prop_oneof![
            3 => odd_number().prop_map(Some),
            1 => any_json(vec!["start_s", "kind", "target"]).prop_map(Some),
            1 => Just(None),
        ],
        prop::option::of(prop::sample::select(vec![
            "colour", "end_s", "pulses", "name",
        ])),
    )
        .prop_map(|(mut v, at, new, extra)| {
            // The scalars of the schedule, by a path of keys and indices.
            let mut leaves = Vec::new();
            collect(&v, &mut Vec::new(), &mut leaves);
            if !leaves.is_empty() {
                let path = leaves[at.index(leaves.len())].clone();
                replace(&mut v, &path, new);
            }
            if let (Some(k), Some(o)) = (extra, v.as_object_mut()) {
                o.insert(k.to_string(), json!(1));
            }
            v
        })
}

fn collect(v: &Value, path: &mut Vec<Value>, out: &mut Vec<Vec<Value>>) {
    match v {
        Value::Object(m) => {
            for (k, c) in m {
                path.push(json!(k));
                collect(c, path, out);
                path.pop();
            }
        }
        Value::Array(a) => {
            for (i, c) in a.iter().enumerate() {
                path.push(json!(i));
                collect(c, path, out);
                path.pop();
            }
        }
        _ => out.push(path.clone()),
    }
}

/// Sets (or with `None` removes) the value at `path`.
fn replace(v: &mut Value, path: &[Value], new: Option<Value>) {
    let Some((last, parent)) = path.split_last() else {
        return;
    };
    let mut cur = v;
    for p in parent {
        cur = match p {
            Value::String(k) => &mut cur[k.as_str()],
            _ => &mut cur[p.as_u64().unwrap() as usize],
        };
    }
    match (last, new) {
        (Value::String(k), Some(n)) => cur[k.as_str()] = n,
        (Value::String(k), None) => {
            if let Some(o) = cur.as_object_mut() {
                o.remove(k);
            }
        }
        (i, Some(n)) => cur[i.as_u64().unwrap() as usize] = n,
        (i, None) => {
            if let Some(a) = cur.as_array_mut() {
                a.remove(i.as_u64().unwrap() as usize);
            }
        }
    }
}

/// A request body: raw bytes, JSON text of any shape, or a mutated valid one.
fn body(
    valid: impl Strategy<Value = Value> + 'static,
    keys: Vec<&'static str>,
) -> BoxedStrategy<Vec<u8>> {
    prop_oneof![
        1 => prop::collection::vec(any::<u8>(), 0..64),
        1 => "\\PC{0,40}".prop_map(String::into_bytes),
        3 => any_json(keys).prop_map(|v| v.to_string().into_bytes()),
        5 => valid.prop_map(|v| v.to_string().into_bytes()),
        // Trailing garbage after a valid value.
        1 => Just(br#"{"duration_s": 1} x"#.to_vec()),
        // Larger than the 64 KiB limit.
        1 => Just(format!(r#"{{"name": "{}"}}"#, "x".repeat(70_000)).into_bytes()),
    ]
    .boxed()
}

/// Does the body parse as one JSON value, and is it an object?
fn json_kind(body: &[u8]) -> (bool, bool) {
    match serde_json::from_slice::<Value>(body) {
        Ok(v) => (true, v.is_object()),
        Err(_) => (false, false),
    }
}

#[test]
fn post_experiments_answers_every_body_and_changes_nothing_on_4xx() {
    let f = Fixture::new();
    let mut runner = TestRunner::new(cases(200));
    let keys = vec![
        "duration_s",
        "voltage_v",
        "faults",
        "name",
        "kind",
        "target",
        "start_s",
    ];
    let strategy = (body(mutated_schedule(), keys), any::<bool>(), 0u8..10);
    runner
        .run(&strategy, |(body, _, auth_roll)| {
            let auth = auth_roll > 0;
            let before = f.total();
            let r = f.send("POST", "/api/experiments", Some(&body), auth);
            let what = format!("POST /api/experiments {}", String::from_utf8_lossy(&body));
            well_formed(&r, &what)?;
            let (is_json, is_object) = json_kind(&body);
            match r.status {
                201 => {
                    let e = r.json();
                    let id = e["id"].as_i64().unwrap();
                    let after = f.total();
                    f.end(id);
                    prop_assert_eq!(after, before + 1);
                    prop_assert!(auth && is_object, "{what}: accepted");
                    let s: Schedule = serde_json::from_value(e["schedule"].clone())
                        .map_err(|err| TestCaseError::fail(format!("{what}: stored {err}")))?;
                    prop_assert!(s.validate(0.005).is_ok(), "{what}: invalid schedule queued");
                    prop_assert!(
                        motorlab_fdd::check_output(&s, 6.0, 0.005, LIMITS).is_ok(),
                        "{what}: queued a schedule commanding outside the card's range"
                    );
                    prop_assert!(s.duration_s <= motorlab_server::http::MAX_DURATION_S);
                }
                _ => {
                    prop_assert_eq!(f.total(), before, "{}: {} created one", what, r.status);
                    let e = r.json();
                    if !auth {
                        prop_assert_eq!(r.status, 401, "{}", what);
                    } else if body.len() > motorlab_server::http::MAX_BODY {
                        prop_assert_eq!(r.status, 413, "{}", what);
                    } else if !is_json {
                        prop_assert_eq!(r.status, 400, "{}: {}", what, e);
                    } else {
                        prop_assert_eq!(r.status, 422, "{}: {}", what, e);
                        if is_object {
                            prop_assert!(
                                e["field"].as_str().is_some_and(|s| !s.is_empty()),
                                "{what}: a 422 that names no field: {e}"
                            );
                        }
                    }
                }
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

/// A short schedule with up to three actuator faults of any kind, sizes up to ±25 V:
/// about as often within the card's ±10 V as outside it.
fn actuator_schedule() -> impl Strategy<Value = Value> {
    let fault = prop_oneof![
        (0.0..0.3f64, -25.0..25.0f64).prop_map(|(start_s, magnitude)| json!({
            "kind": "abrupt", "target": "actuator", "start_s": start_s, "magnitude": magnitude})),
        (0.0..0.3f64, -150.0..150.0f64).prop_map(|(start_s, slope)| json!({
            "kind": "incipient", "target": "actuator", "start_s": start_s, "slope_per_s": slope})),
        prop::collection::vec((0.0..0.3f64, 0.001..0.1f64, -25.0..25.0f64), 1..3).prop_map(
            |p| json!({"kind": "intermittent", "target": "actuator", "pulses": p.into_iter()
                .map(|(s, d, m)| json!({"start_s": s, "duration_s": d, "magnitude": m}))
                .collect::<Vec<_>>()})
        ),
        (0.0..0.3f64, 0.001..0.1f64).prop_map(|(start_s, d)| json!({
            "kind": "disconnect", "target": "actuator", "start_s": start_s, "duration_s": d})),
    ];
    (
        prop::option::of(-10.0..10.0f64),
        prop::collection::vec(fault, 0..4),
    )
        .prop_map(|(voltage_v, faults)| {
            let mut v = json!({"duration_s": 0.4, "faults": faults});
            if let Some(u) = voltage_v {
                v["voltage_v"] = json!(u);
            }
            v
        })
}

#[test]
fn no_schedule_stops_the_loop() {
    let f = Fixture::new();
    let mut runner = TestRunner::new(cases(40));
    runner
        .run(&actuator_schedule(), |body| {
            let text = body.to_string();
            let what = format!("POST /api/experiments {text}");
            let r = f.send("POST", "/api/experiments", Some(text.as_bytes()), true);
            well_formed(&r, &what)?;
            match r.status {
                201 => {
                    let id = r.json()["id"].as_i64().unwrap();
                    let since = Instant::now();
                    let e = loop {
                        let e = f.get(&format!("/api/experiments/{id}")).json();
                        if !["queued", "running"].contains(&e["state"].as_str().unwrap_or("")) {
                            break e;
                        }
                        prop_assert!(
                            since.elapsed() < Duration::from_secs(30),
                            "{what}: never ended"
                        );
                        std::thread::sleep(Duration::from_millis(10));
                    };
                    prop_assert_eq!(&e["state"], "finished", "{}: {}", what, e);
                }
                422 => {
                    let e = r.json();
                    let field = e["field"].as_str().unwrap_or("");
                    prop_assert!(
                        field == "voltage_v" || field.starts_with("faults["),
                        "{what}: {e}"
                    );
                }
                other => prop_assert!(false, "{what}: {other} {}", r.json()),
            }
            let h = f.get("/api/health");
            prop_assert_eq!(h.status, 200, "{}: the loop stopped: {}", what, h.json());
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

#[test]
fn put_residual_answers_every_body_and_keeps_the_band_on_4xx() {
    let f = Fixture::new();
    let original = f.band();
    let mut runner = TestRunner::new(cases(150));
    let valid = (
        odd_number(),
        odd_number(),
        prop::option::of(0u32..5),
        prop::option::of(odd_number()),
    )
        .prop_map(|(lower, upper, raise, arm)| {
            let mut v = json!({"lower": lower, "upper": upper});
            if let Some(r) = raise {
                v["raise_after"] = json!(r);
            }
            if let Some(a) = arm {
                v["arm_after_s"] = a;
            }
            v
        });
    let keys = vec![
        "lower",
        "upper",
        "raise_after",
        "clear_after",
        "arm_after_s",
    ];
    runner
        .run(&body(valid, keys), |body| {
            let before = f.band();
            let r = f.send("PUT", "/api/residual", Some(&body), true);
            let what = format!("PUT /api/residual {}", String::from_utf8_lossy(&body));
            well_formed(&r, &what)?;
            if r.status == 200 {
                let b = r.json();
                prop_assert_eq!(&f.band(), &b, "{}: GET disagrees with the PUT", what);
                let (lo, hi) = (b["lower"].as_f64().unwrap(), b["upper"].as_f64().unwrap());
                prop_assert!(lo.is_finite() && hi.is_finite() && lo < hi, "{what}: {b}");
                let max = motorlab_fdd::limits::MAX_BAND_RAD_S;
                prop_assert!(lo.abs() <= max && hi.abs() <= max, "{what}: {b}");
                prop_assert!(b["raise_after"].as_u64().unwrap() >= 1);
                let restore = f.send(
                    "PUT",
                    "/api/residual",
                    Some(original.to_string().as_bytes()),
                    true,
                );
                prop_assert_eq!(restore.status, 200);
            } else {
                prop_assert_eq!(
                    &f.band(),
                    &before,
                    "{}: {} changed the band",
                    what,
                    r.status
                );
                let (is_json, is_object) = json_kind(&body);
                if body.len() <= motorlab_server::http::MAX_BODY && is_json && is_object {
                    prop_assert_eq!(r.status, 422, "{}", what);
                    prop_assert!(
                        r.json()["field"].is_string(),
                        "{what}: no field: {}",
                        r.json()
                    );
                }
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

#[test]
fn post_calibrations_answers_every_body_and_creates_nothing_on_4xx() {
    let f = Fixture::new();
    let mut runner = TestRunner::new(cases(100));
    let valid = (
        prop::option::of(prop_oneof![0u32..3, 19u32..22].prop_map(|x| json!(x))),
        prop::option::of(prop_oneof![odd_number(), (1u32..3).prop_map(|x| json!(x))]),
        prop::option::of(odd_number()),
        prop::option::of(odd_number()),
    )
        .prop_map(|(runs, duration, settle, margin)| {
            let mut v = json!({});
            for (k, x) in [
                ("runs", runs),
                ("duration_s", duration),
                ("settle_s", settle),
                ("margin", margin),
            ] {
                if let Some(x) = x {
                    v[k] = x;
                }
            }
            v
        });
    let keys = vec!["runs", "duration_s", "settle_s", "margin"];
    runner
        .run(&body(valid, keys), |body| {
            let before = f.total();
            let r = f.send("POST", "/api/calibrations", Some(&body), true);
            let what = format!("POST /api/calibrations {}", String::from_utf8_lossy(&body));
            well_formed(&r, &what)?;
            if r.status == 201 {
                let c = r.json();
                let ids: Vec<i64> = c["experiments"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter_map(Value::as_i64)
                    .collect();
                let after = f.total();
                for &id in &ids {
                    f.end(id);
                }
                prop_assert!((1..=20).contains(&ids.len()), "{what}: {c}");
                prop_assert_eq!(after, before + ids.len() as i64);
            } else {
                prop_assert_eq!(f.total(), before, "{}: {} created runs", what, r.status);
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

/// A query-string value: numbers of every size and sign, words, and bytes that
/// need escaping.
fn query_value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|x| x.to_string()),
        any::<u64>().prop_map(|x| x.to_string()),
        (0u32..300).prop_map(|x| x.to_string()),
        prop::sample::select(vec![
            "", "json", "csv", "CSV", "1e3", "0x10", "-0", "%ZZ", "%FF", "1%00", "+1"
        ])
        .prop_map(str::to_string),
        "[a-z0-9%&=+._~-]{0,12}",
    ]
}

#[test]
fn listing_and_samples_answer_every_query() {
    let f = Fixture::new();
    let mut runner = TestRunner::new(cases(150));
    let query = prop::collection::vec(
        (
            prop::sample::select(vec!["limit", "offset", "format", "extra", ""]),
            query_value(),
        ),
        0..4,
    )
    .prop_map(|pairs| {
        pairs
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join("&")
    });
    let id = prop_oneof![
        Just(None),
        any::<i64>().prop_map(|x| Some(x.to_string())),
        prop::sample::select(vec![
            "abc",
            "1.5",
            "%FF",
            "%2e%2e",
            "-1",
            "0",
            "99999999999999999999",
            "1%20"
        ])
        .prop_map(|s| Some(s.to_string())),
    ];
    runner
        .run(&(query, id, any::<bool>()), |(q, id, samples)| {
            let finished = f.finished.to_string();
            if samples {
                let id = id.unwrap_or(finished);
                let path = format!("/api/experiments/{id}/samples?{q}");
                let r = f.get(&path);
                well_formed(&r, &path)?;
                if r.status == 200 {
                    prop_assert_eq!(&id, &f.finished.to_string(), "{}", path);
                    if r.content_type.starts_with("text/csv") {
                        let text = String::from_utf8_lossy(&r.body);
                        prop_assert!(text.starts_with("tick,"), "{}", path);
                        prop_assert_eq!(
                            text.lines().count(),
                            101,
                            "{}: 0.5 s is 100 samples",
                            path
                        );
                    } else {
                        prop_assert_eq!(
                            r.json()["samples"].as_array().map(Vec::len),
                            Some(100),
                            "{}",
                            path
                        );
                    }
                }
            } else {
                let path = format!("/api/experiments?{q}");
                let r = f.get(&path);
                well_formed(&r, &path)?;
                if r.status == 200 {
                    let page = r.json();
                    let limit = page["limit"].as_u64().unwrap();
                    prop_assert!((1..=200).contains(&limit), "{path}: {page}");
                    prop_assert!(page["items"].as_array().unwrap().len() as u64 <= limit);
                    prop_assert!(page["total"].as_u64().is_some());
                }
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

#[test]
fn any_method_on_any_api_path_gets_a_json_answer() {
    let f = Fixture::new();
    let total = f.total();
    let band = f.band();
    let mut runner = TestRunner::new(cases(150));
    let segment = prop_oneof![
        prop::sample::select(vec![
            "experiments",
            "residual",
            "calibrations",
            "status",
            "health",
            "scenarios",
            "webhooks",
            "deliveries",
            "stop",
            "samples",
            "provenance",
            "apply",
            "retry",
            "openapi.json",
            "1",
            "0",
            "-1",
            "99999999999999999999",
            "%FF",
            "%C3%28",
            "..",
            "%2F",
            "",
        ])
        .prop_map(str::to_string),
        "[A-Za-z0-9._~%-]{0,10}",
    ];
    let path = prop::collection::vec(segment, 1..5).prop_map(|s| s.join("/"));
    let method = prop::sample::select(vec![
        "GET", "POST", "PUT", "DELETE", "PATCH", "OPTIONS", "TRACE",
    ]);
    let body = prop_oneof![
        Just(None),
        Just(Some(b"{}".to_vec())),
        Just(Some(b"{".to_vec()))
    ];
    runner
        .run(&(method, path, body), |(method, path, body)| {
            let p = format!("/api/{path}");
            // Only reads, and the changes that cannot start anything: no token.
            let r = f.send(method, &p, body.as_deref(), false);
            let what = format!("{method} {p}");
            well_formed(&r, &what)?;
            if method != "GET" && method != "OPTIONS" {
                prop_assert!(
                    r.status == 401 || r.status == 404 || r.status == 405,
                    "{what}: {}",
                    r.status
                );
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        f.total(),
        total,
        "requests without the token changed nothing"
    );
    assert_eq!(f.band(), band);
}

/// One HTTP/1.1 request with exactly these headers (plus `Content-Length` for a
/// body and `Connection: close`), on a socket of its own: reqwest would set `Host`
/// itself. Status and body.
fn raw(f: &Fixture, method: &str, path: &str, headers: &[(String, String)], body: &[u8]) -> Reply {
    use std::io::{Read, Write};
    let addr = f.base.strip_prefix("http://").unwrap();
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let mut req = format!("{method} {path} HTTP/1.1\r\nConnection: close\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    if !body.is_empty() {
        req.push_str(&format!("Content-Length: {}\r\n", body.len()));
    }
    req.push_str("\r\n");
    let mut bytes = req.into_bytes();
    bytes.extend_from_slice(body);
    s.write_all(&bytes).unwrap();
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).to_string();
    let status = text.get(9..12).and_then(|s| s.parse().ok()).unwrap_or(0);
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let content_type = head
        .lines()
        .find_map(|l| {
            l.split_once(':')
                .filter(|(k, _)| k.eq_ignore_ascii_case("content-type"))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_default();
    Reply {
        status,
        content_type,
        body: body.as_bytes().to_vec(),
    }
}

// The access rules (crate::access) over every combination a browser, a rebinding
// page or a client can send: Host, Origin, Sec-Fetch-Site, Content-Type, body,
// token. The answer is exactly what the rules say, in their order (421, 403, 415,
// then the token's 401), and nothing is created unless every rule passes.
#[test]
fn access_rules_hold_for_every_host_origin_and_content_type() {
    let f = Fixture::new();
    let port = f.base.rsplit(':').next().unwrap().to_string();
    let own_hosts = vec![
        format!("127.0.0.1:{port}"),
        format!("localhost:{port}"),
        format!("LocalHost:{port}"),
        format!("[::1]:{port}"),
    ];
    let foreign_hosts = vec![
        format!("evil.example:{port}"),
        format!("127.0.0.1:{}", port.parse::<u16>().unwrap().wrapping_add(1)),
        "127.0.0.1".to_string(),
        format!("localhost.evil.example:{port}"),
        format!("user@127.0.0.1:{port}"),
        "".to_string(),
    ];
    let host = prop_oneof![
        3 => prop::sample::select(own_hosts.clone()).prop_map(|h| (Some(h), true)),
        2 => prop::sample::select(foreign_hosts).prop_map(|h| (Some(h), false)),
        1 => "[a-z]{1,8}\\.[a-z]{2,4}(:[0-9]{1,5})?".prop_map(|h| (Some(h), false)),
    ];
    let origin = prop_oneof![
        2 => Just((None, true)),
        2 => prop::sample::select(own_hosts).prop_map(|h| (Some(format!("http://{h}")), true)),
        1 => Just((Some("http://evil.example".to_string()), false)),
        1 => Just((Some("null".to_string()), false)),
        1 => Just((Some(format!("http://127.0.0.1:{}", port.parse::<u16>().unwrap().wrapping_add(1))), false)),
        1 => Just((Some(format!("https://evil.example:{port}")), false)),
    ];
    let fetch_site = prop::sample::select(vec![
        None,
        Some("same-origin"),
        Some("none"),
        Some("same-site"),
        Some("cross-site"),
    ]);
    let content_type = prop_oneof![
        3 => Just((Some("application/json".to_string()), true)),
        1 => Just((Some("application/json; charset=utf-8".to_string()), true)),
        1 => Just((Some("APPLICATION/JSON".to_string()), true)),
        2 => Just((None, false)),
        1 => prop::sample::select(vec![
            "text/plain",
            "text/plain; charset=utf-8",
            "application/x-www-form-urlencoded",
            "multipart/form-data; boundary=x",
            "application/jsonp",
            "json",
            "",
        ])
        .prop_map(|c| (Some(c.to_string()), false)),
    ];
    let has_body = any::<bool>();
    let auth = 0u8..4;
    runner_run(
        &f,
        (host, origin, fetch_site, content_type, has_body, auth),
        |f, ((host, host_ok), (origin, origin_ok), site, (ct, ct_json), has_body, auth)| {
            let auth = auth > 0;
            let body: &[u8] = if has_body {
                br#"{"duration_s": 0.2}"#
            } else {
                b""
            };
            let mut headers = Vec::new();
            if let Some(h) = &host {
                headers.push(("Host".to_string(), h.clone()));
            }
            if let Some(o) = &origin {
                headers.push(("Origin".to_string(), o.clone()));
            }
            if let Some(s) = site {
                headers.push(("Sec-Fetch-Site".to_string(), s.to_string()));
            }
            if let Some(c) = &ct {
                headers.push(("Content-Type".to_string(), c.clone()));
            }
            if auth {
                headers.push(("Authorization".to_string(), format!("Bearer {TOKEN}")));
            }
            let before = f.total();
            let r = raw(f, "POST", "/api/experiments", &headers, body);
            let what = format!("POST /api/experiments {headers:?} body {has_body}");
            // An empty Host is a malformed request to hyper (400) or a foreign one.
            let empty_host = host.as_deref() == Some("");
            let cross = matches!(site, Some("same-site" | "cross-site"));
            let expected = if !host_ok {
                if empty_host { None } else { Some(421) }
            } else if !origin_ok || (cross && origin.is_none()) {
                Some(403)
            } else if !(ct_json || (ct.is_none() && !has_body)) {
                Some(415)
            } else if !auth {
                Some(401)
            } else if !has_body {
                Some(400)
            } else {
                Some(201)
            };
            match expected {
                Some(code) => prop_assert_eq!(
                    r.status,
                    code,
                    "{}: {}",
                    what,
                    String::from_utf8_lossy(&r.body)
                ),
                None => prop_assert!(r.status == 400 || r.status == 421, "{}: {}", what, r.status),
            }
            well_formed(&r, &what)?;
            if r.status == 201 {
                // Counted before it is ended: ending a still-queued experiment
                // deletes it, and whether it has started by then is a race.
                prop_assert_eq!(f.total(), before + 1);
                f.end(r.json()["id"].as_i64().unwrap());
            } else {
                prop_assert_eq!(f.total(), before, "{}: {} created one", what, r.status);
            }
            Ok(())
        },
    );
}

/// Runs a property on its fixture with the file's fixed case count.
fn runner_run<S: Strategy>(
    f: &Fixture,
    strategy: S,
    test: impl Fn(&Fixture, S::Value) -> Result<(), TestCaseError>,
) {
    TestRunner::new(cases(200))
        .run(&strategy, |v| test(f, v))
        .unwrap_or_else(|e| panic!("{e}"));
}
