//! The OpenAPI document held to the daemon where schemathesis cannot reach: every
//! request a daemon sends to a `[[webhooks]]` endpoint in a run is what the
//! `webhooks` section of its own `/api/openapi.json` says, body and headers, and
//! its signature verifies; and the alarm API's answers on an alarm that exists
//! (listed, acknowledged twice, shelving started and ended) are what its responses
//! say, each status documented.
//!
//! Key decision: the judge is independent of the daemon's code, as for the
//! WebSocket frames (tests/asyncapi.rs): `jsonschema_rs` (the JSON Schema
//! validator schemathesis brings, in the venv `cargo xtask setup` makes) checks
//! each body against its schema with the document as its root, so `$ref`s resolve
//! as a reader of the document resolves them, and each header against its
//! parameter's schema. Every object of an event and of an alarm answer is closed:
//! a field the document does not list fails.
//!
//! The webhook run: an alarm raised in monitoring by a band the noise leaves
//! (`PUT /api/residual`), cleared by the band put back, acknowledged; an experiment
//! whose sensor fault raises and clears an alarm, the bulk acknowledgement of it;
//! an experiment stopped. A second daemon latches: its alarm's clearing waits for
//! the acknowledgement. Every wait is on a condition, bounded.

use std::time::{SystemTime, UNIX_EPOCH};

use serde_json::{Value, json};

mod common;
use common::Receiver;

/// The Standard Webhooks example secret.
const SECRET: &str = common::WEBHOOK_SECRET;
/// Every event type, all subscribed.
const EVENTS: [&str; 5] = [
    "alarm.raised",
    "alarm.cleared",
    "alarm.acknowledged",
    "alarm.diagnosed",
    "experiment.finished",
];
const INSTALL: &str =
    "run `cargo xtask setup` (schemathesis==4.32.5 brings jsonschema_rs into target/xtask/venv)";

/// Checks each hook against the document's `webhooks`, body and headers: one line
/// per failure (empty when all are valid).
const SCRIPT: &str = r##"
import json, re, sys
import jsonschema_rs

doc = json.load(open(sys.argv[1]))
hooks = [json.loads(l) for l in open(sys.argv[2]) if l.strip()]
root = dict(doc)
root["$schema"] = "https://json-schema.org/draft/2020-12/schema"

def validator(pointer):
    schema = dict(root)
    schema["$ref"] = pointer
    return jsonschema_rs.validator_for(schema)

failures = []
for i, h in enumerate(hooks):
    body = json.loads(h["body"])
    kind = body.get("type") if isinstance(body, dict) else None
    op = doc.get("webhooks", {}).get(kind, {}).get("post")
    if op is None:
        failures.append(f"hook {i}: event type {kind!r} is not in the document's webhooks")
        continue
    pointer = "#/webhooks/%s/post/requestBody/content/application~1json/schema" % kind.replace("~", "~0").replace("/", "~1")
    for e in validator(pointer).iter_errors(body):
        failures.append(f"hook {i} ({kind}): body at /{'/'.join(map(str, e.instance_path))}: {e.message}: {h['body'][:300]}")
    content = op["requestBody"]["content"]
    if h["headers"].get("content-type") not in content:
        failures.append(f"hook {i} ({kind}): content-type {h['headers'].get('content-type')!r}, documented {list(content)}")
    for j, p in enumerate(op.get("parameters", [])):
        assert p["in"] == "header", p
        value = h["headers"].get(p["name"].lower())
        if value is None:
            if p.get("required"):
                failures.append(f"hook {i} ({kind}): no {p['name']} header")
            continue
        # A header is text: an integer parameter is one written in digits.
        if p["schema"].get("type") == "integer" and re.fullmatch(r"-?[0-9]+", value):
            value = int(value)
        for e in validator(f"#/webhooks/{kind}/post/parameters/{j}/schema").iter_errors(value):
            failures.append(f"hook {i} ({kind}): header {p['name']} = {value!r}: {e.message}")
for f in failures:
    print(f)
"##;

/// Runs `script` on `doc` and `lines` (one JSON value a line) with the venv's
/// python3: what it printed, asserted empty (each line a failure), with `what`.
fn judge(script: &str, doc: &Value, lines: &[String], what: &str) {
    let probe = motorlab_testkit::tools::command("python3")
        .args(["-c", "import jsonschema_rs"])
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "jsonschema_rs is not installed for python3 ({}): {INSTALL}",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => panic!("python3 does not run ({e}): {INSTALL}"),
    }
    let dir = tempfile::tempdir().unwrap();
    let doc_path = dir.path().join("openapi.json");
    std::fs::write(&doc_path, doc.to_string()).unwrap();
    let lines_path = dir.path().join("lines.jsonl");
    std::fs::write(&lines_path, lines.join("\n")).unwrap();
    let out = motorlab_testkit::tools::command("python3")
        .arg("-c")
        .arg(script)
        .arg(&doc_path)
        .arg(&lines_path)
        .output()
        .expect("python3 runs");
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && report.trim().is_empty(),
        "{what} are not what the document says:\n{report}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Every hook is valid against `doc`'s webhooks, and signed: fails naming each
/// hook that is not.
fn check(doc: &Value, hooks: &[common::Hook]) {
    let lines: Vec<String> = hooks
        .iter()
        .map(|h| {
            let headers: serde_json::Map<String, Value> = h
                .headers
                .iter()
                .map(|(n, v)| (n.clone(), Value::from(v.as_str())))
                .collect();
            json!({"headers": headers, "body": String::from_utf8_lossy(&h.body)}).to_string()
        })
        .collect();
    judge(SCRIPT, doc, &lines, "the webhook events");
    // The signature the headers describe verifies, with the configured secret.
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs() as i64;
    for h in hooks {
        let ts: i64 = h.header("webhook-timestamp").parse().unwrap();
        assert!(
            motorlab_server::webhook::verify(
                SECRET,
                h.header("webhook-id"),
                ts,
                &h.body,
                h.header("webhook-signature"),
                now,
                600
            ),
            "a hook whose signature does not verify: {:?}",
            h
        );
    }
}

/// Checks each answer against the response the document has for its operation
/// and status (`{"path": template, "method", "status", "body"}` a line): one line
/// per failure.
const ANSWERS: &str = r##"
import json, sys, urllib.parse
import jsonschema_rs

doc = json.load(open(sys.argv[1]))
answers = [json.loads(l) for l in open(sys.argv[2]) if l.strip()]
root = dict(doc)
root["$schema"] = "https://json-schema.org/draft/2020-12/schema"

def esc(p):
    # A JSON pointer's token, in a URI fragment ({id} percent-encoded).
    return urllib.parse.quote(p.replace("~", "~0").replace("/", "~1"), safe="~")

failures = []
for a in answers:
    what = f"{a['method'].upper()} {a['path']} {a['status']}"
    responses = doc["paths"].get(a["path"], {}).get(a["method"], {}).get("responses")
    if responses is None:
        failures.append(f"{what}: no such operation in the document")
        continue
    status = str(a["status"])
    if status not in responses:
        failures.append(f"{what}: status not documented (documented: {sorted(responses)})")
        continue
    schema = responses[status].get("content", {}).get("application/json", {}).get("schema")
    if schema is None:
        failures.append(f"{what}: no JSON schema for it")
        continue
    s = dict(root)
    s["$ref"] = "#/paths/%s/%s/responses/%s/content/application~1json/schema" % (esc(a["path"]), a["method"], status)
    for e in jsonschema_rs.validator_for(s).iter_errors(a["body"]):
        failures.append(f"{what}: at /{'/'.join(map(str, e.instance_path))}: {e.message}: {json.dumps(a['body'])[:300]}")
for f in failures:
    print(f)
"##;

/// The answers of one daemon, kept to be judged against its document.
struct Answers<'a> {
    d: &'a common::Daemon,
    token: Option<&'a str>,
    kept: Vec<String>,
}

impl Answers<'_> {
    /// `method path` (`template` is its path in the document) with `body`: its
    /// status and answer, kept.
    async fn send(
        &mut self,
        method: &str,
        template: &str,
        path: &str,
        body: Option<Value>,
    ) -> (u16, Value) {
        let m = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
        let mut req = self.d.http.request(m, format!("{}{path}", self.d.base));
        if let Some(t) = self.token {
            req = req.bearer_auth(t);
        }
        if let Some(b) = body {
            req = req
                .header("content-type", "application/json")
                .body(b.to_string());
        }
        let r = req.send().await.unwrap();
        let status = r.status().as_u16();
        let answer: Value = r.json().await.unwrap_or(Value::Null);
        self.kept.push(
            json!({"path": template, "method": method.to_lowercase(), "status": status,
                "body": answer})
            .to_string(),
        );
        (status, answer)
    }
}

// The alarm API on an alarm that exists: what schemathesis, with none, does not
// get to see.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_alarm_answers_are_in_the_document() {
    const TOKEN: &str = "a-very-long-lab-token";
    let d = common::daemon(&format!("[server]\ntoken = \"{TOKEN}\"")).await;
    let (_, doc) = d.send("GET", "/api/openapi.json", None).await;
    let mut a = Answers {
        d: &d,
        token: Some(TOKEN),
        kept: Vec::new(),
    };
    let (_, shipped) = a.send("GET", "/api/residual", "/api/residual", None).await;
    let (status, _) = a
        .send("PUT", "/api/residual", "/api/residual", Some(narrow()))
        .await;
    assert_eq!(status, 200);
    let first = d
        .wait_status("/api/alarms", |_, p| p["total"].as_u64() > Some(0))
        .await;
    let id = first["items"][0]["id"].as_i64().unwrap();
    let list = "/api/alarms";
    let one = "/api/alarms/{id}";
    let ack = "/api/alarms/{id}/ack";
    for query in [
        "",
        "?state=open&acknowledged=false&from_unix_ms=0&to_unix_ms=1e13&limit=5&offset=0",
        "?experiment_id=1",
        "?state=nope",
        "?limit=0",
        "?acknowledged=maybe",
    ] {
        a.send("GET", list, &format!("{list}{query}"), None).await;
    }
    let (status, open) = a.send("GET", one, &format!("/api/alarms/{id}"), None).await;
    assert_eq!(status, 200, "{open}");
    a.send("GET", one, "/api/alarms/999999", None).await;
    a.send("GET", "/api/status", "/api/status", None).await;

    // Acknowledged while open, twice; refused ones.
    let path = format!("/api/alarms/{id}/ack");
    let (status, _) = a
        .send(
            "POST",
            ack,
            &path,
            Some(json!({"by": "ana", "comment": "seen"})),
        )
        .await;
    assert_eq!(status, 200);
    let (status, again) = a.send("POST", ack, &path, Some(json!({"by": "bo"}))).await;
    assert_eq!(status, 409, "{again}");
    for body in [
        json!({"by": "  "}),
        json!({"comment": "x"}),
        json!({"by": "ana", "comment": "x".repeat(1001)}),
    ] {
        let (status, e) = a.send("POST", ack, &path, Some(body)).await;
        assert_eq!(status, 422, "{e}");
    }
    a.send(
        "POST",
        ack,
        "/api/alarms/999999/ack",
        Some(json!({"by": "ana"})),
    )
    .await;
    a.send(
        "POST",
        "/api/alarms/ack",
        "/api/alarms/ack",
        Some(json!({"by": "ana"})),
    )
    .await;

    // Shelved, shown, refused, ended.
    let shelve = "/api/shelve";
    let (status, s) = a
        .send(
            "POST",
            shelve,
            shelve,
            Some(json!({"for_s": 600, "by": "ana", "reason": "bearing work"})),
        )
        .await;
    assert_eq!(status, 200, "{s}");
    a.send("GET", shelve, shelve, None).await;
    a.send("GET", "/api/status", "/api/status", None).await;
    for body in [
        json!({"until_unix_ms": 1, "by": "ana", "reason": "r"}),
        json!({"for_s": 1, "until_unix_ms": 1e13, "by": "ana", "reason": "r"}),
        json!({"for_s": 1, "by": "ana"}),
    ] {
        let (status, e) = a.send("POST", shelve, shelve, Some(body)).await;
        assert_eq!(status, 422, "{e}");
    }
    let (status, _) = a.send("DELETE", shelve, shelve, None).await;
    assert_eq!(status, 200);
    let (status, _) = a.send("DELETE", shelve, shelve, None).await;
    assert_eq!(status, 404);
    a.send("GET", shelve, shelve, None).await;

    // The band put back: the episode ends, with its record's end.
    let (status, _) = a
        .send("PUT", "/api/residual", "/api/residual", Some(shipped))
        .await;
    assert_eq!(status, 200);
    d.wait_status(&format!("/api/alarms/{id}"), |_, r| r["state"] == "cleared")
        .await;
    a.send("GET", one, &format!("/api/alarms/{id}"), None).await;
    a.send("GET", list, "/api/alarms?state=cleared", None).await;

    judge(ANSWERS, &doc, &a.kept, "the alarm API's answers");
    println!("{} answers valid", a.kept.len());
    d.server.shutdown().await.unwrap();
}

/// The default configuration (accelerated), with `[residual] latch = true` when
/// `latch`, sending every event to `receiver`.
fn setup(receiver: &Receiver, latch: bool) -> motorlab_config::Setup {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let mut text =
        std::fs::read_to_string(&path)
            .unwrap()
            .replacen("[loop]", "[loop]\npace = \"free\"", 1);
    if latch {
        text = text.replacen("[residual]", "[residual]\nlatch = true", 1);
    }
    motorlab_config::parse(&format!("{text}\n{}", receiver.config_for(&EVENTS)), &path).unwrap()
}

/// Sets the band, 200 asserted.
async fn band(d: &common::Daemon, band: &Value) {
    let (status, b) = d.send("PUT", "/api/residual", Some(band.clone())).await;
    assert_eq!(status, 200, "{b}");
}

/// A band about 0 that the sensor's noise leaves at once.
fn narrow() -> Value {
    json!({"lower": -1e-9, "upper": 1e-9})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_webhook_the_daemon_sends_is_in_the_document() {
    let rx = Receiver::start().await;
    let d = common::daemon_with(setup(&rx, false)).await;
    let (status, doc) = d.send("GET", "/api/openapi.json", None).await;
    assert_eq!(status, 200, "{doc}");
    let (_, shipped) = d.send("GET", "/api/residual", None).await;

    // Monitoring: raised by a narrow band, ended by the band put back, then
    // acknowledged.
    band(&d, &narrow()).await;
    let raised = rx
        .wait_body("a raise in monitoring", |b| {
            b["type"] == "alarm.raised" && b["data"]["experiment_id"].is_null()
        })
        .await;
    let id = raised["alarm_id"]
        .as_i64()
        .expect("the raise names its alarm");
    band(&d, &shipped).await;
    rx.wait_body("its end", |b| {
        b["type"] == "alarm.cleared" && b["data"]["alarm_id"] == id
    })
    .await;
    let (status, record) = d
        .send(
            "POST",
            &format!("/api/alarms/{id}/ack"),
            Some(json!({"by": "t"})),
        )
        .await;
    assert_eq!(status, 200, "{record}");
    rx.wait_body("its acknowledgement", |b| {
        b["type"] == "alarm.acknowledged" && b["data"]["id"] == id
    })
    .await;

    // An experiment whose sensor fault raises an alarm that clears (a clearing
    // with its ticks, in an experiment), then every alarm acknowledged at once.
    let e = d
        .run(
            json!({"duration_s": 3.0, "faults": [{"kind": "abrupt", "target": "sensor",
            "start_s": 1.0, "end_s": 2.0, "magnitude": 0.5}]}),
        )
        .await;
    assert_eq!(e["state"], "finished", "{e}");
    let eid = e["id"].as_i64().unwrap();
    rx.wait_body("the experiment's end", |b| {
        b["type"] == "experiment.finished" && b["data"]["id"] == eid
    })
    .await;
    let cleared = rx
        .wait_body("the experiment's alarm cleared", |b| {
            b["type"] == "alarm.cleared" && b["data"]["raised_experiment_id"] == eid
        })
        .await;
    // Its diagnosis (1.5 s of the run after the raise), an event of its own.
    rx.wait_body("the experiment's alarm diagnosed", |b| {
        b["type"] == "alarm.diagnosed" && b["data"]["id"] == cleared["alarm_id"]
    })
    .await;
    let (status, all) = d
        .send(
            "POST",
            "/api/alarms/ack",
            Some(json!({"by": "t", "comment": "the fault of the run"})),
        )
        .await;
    assert_eq!(status, 200, "{all}");
    rx.wait_body("the experiment's alarm acknowledged", |b| {
        b["type"] == "alarm.acknowledged" && b["data"]["id"] == cleared["alarm_id"]
    })
    .await;

    // An experiment stopped: its end has a message and no score.
    let (status, long) = d
        .send(
            "POST",
            "/api/experiments",
            Some(json!({"duration_s": 600.0})),
        )
        .await;
    assert_eq!(status, 201, "{long}");
    let lid = long["id"].as_i64().unwrap();
    d.api().wait_state(lid, &["running"]).await;
    let (status, stop) = d
        .send("POST", &format!("/api/experiments/{lid}/stop"), None)
        .await;
    assert_eq!(status, 200, "{stop}");
    rx.wait_body("the stopped experiment's end", |b| {
        b["type"] == "experiment.finished" && b["data"]["id"] == lid
    })
    .await;

    let hooks = rx.hooks();
    let seen: std::collections::BTreeSet<String> = hooks
        .iter()
        .map(|h| h.json()["type"].as_str().unwrap_or("").to_string())
        .collect();
    let documented: std::collections::BTreeSet<String> = doc["webhooks"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    assert_eq!(seen, documented, "every event type documented was sent");
    check(&doc, &hooks);
    println!("{} webhook requests valid: {seen:?}", hooks.len(),);
    d.server.shutdown().await.unwrap();
}

// A latched alarm: its condition ends without a webhook; its acknowledgement sends
// the clearing (`latched: true`) and the acknowledgement.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_latched_alarm_s_webhooks_are_in_the_document() {
    let rx = Receiver::start().await;
    let d = common::daemon_with(setup(&rx, true)).await;
    let (_, doc) = d.send("GET", "/api/openapi.json", None).await;
    let (_, shipped) = d.send("GET", "/api/residual", None).await;
    band(&d, &narrow()).await;
    let raised = rx
        .wait_body("a raise", |b| b["type"] == "alarm.raised")
        .await;
    let id = raised["alarm_id"]
        .as_i64()
        .expect("the raise names its alarm");
    band(&d, &shipped).await;
    // The condition's end is in the log; the episode stays open, held.
    d.wait_status(&format!("/api/alarms/{id}"), |_, a| {
        a["cleared_unix_ms"].is_number() && a["state"] == "open"
    })
    .await;
    assert!(
        rx.of_type("alarm.cleared").is_empty(),
        "no clearing before the acknowledgement: {:?}",
        rx.of_type("alarm.cleared")
    );
    let (status, record) = d
        .send(
            "POST",
            &format!("/api/alarms/{id}/ack"),
            Some(json!({"by": "t", "comment": "seen"})),
        )
        .await;
    assert_eq!(status, 200, "{record}");
    let clearing = rx
        .wait_body("the held clearing", |b| {
            b["type"] == "alarm.cleared" && b["data"]["alarm_id"] == id
        })
        .await;
    assert_eq!(clearing["latched"], true, "{clearing}");
    rx.wait_body("the acknowledgement", |b| {
        b["type"] == "alarm.acknowledged" && b["data"]["id"] == id
    })
    .await;
    check(&doc, &rx.hooks());
    d.server.shutdown().await.unwrap();
}
