//! The alarm history as an operator uses it, on real sockets of 127.0.0.1: an alarm
//! raised in monitoring (a band narrowed with `PUT /api/residual`) is in the log,
//! after a restart too, with the samples around it; an acknowledgement records who
//! and why once; shelving silences the webhooks but not the log or the stream, and
//! ends by itself; a latched alarm stays raised until someone acknowledges it.
//! Every wait is for a condition (a log entry, a frame, a received webhook).

use std::sync::{Arc, Mutex};

use futures_util::StreamExt;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

mod common;
use common::{Api, Receiver, WAIT, poll};

/// A band the residual of the running motor (noise of some mrad/s) leaves at once.
const NARROW: &str = r#"{"lower": -1e-9, "upper": 1e-9}"#;
/// The shipped band: the residual comes back into it.
const WIDE: &str = r#"{"lower": -0.05, "upper": 0.05}"#;

/// The frames of one WebSocket connection, parsed, as they arrive.
type Frames = Arc<Mutex<Vec<Value>>>;

async fn watch(api: &Api) -> (Frames, tokio::task::JoinHandle<()>) {
    let url = api.base.replacen("http://", "ws://", 1) + "/ws";
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    let frames: Frames = Arc::default();
    let kept = Arc::clone(&frames);
    let task = tokio::spawn(async move {
        while let Some(Ok(m)) = ws.next().await {
            match m {
                Message::Text(t) => {
                    let v: Value = serde_json::from_str(&t).unwrap();
                    if v["type"] != "samples" {
                        kept.lock().unwrap().push(v);
                    }
                }
                Message::Close(_) => break,
                _ => {}
            }
        }
    });
    (frames, task)
}

/// Waits for a frame that `pick` accepts; returns it.
async fn frame(frames: &Frames, what: &str, pick: impl Fn(&Value) -> bool) -> Value {
    poll(what, WAIT, async || {
        let got = frames.lock().unwrap();
        got.iter()
            .find(|f| pick(f))
            .cloned()
            .ok_or_else(|| format!("{:?}", *got))
    })
    .await
}

/// The episodes `GET /api/alarms{query}` lists.
async fn alarms(api: &Api, query: &str) -> Vec<Value> {
    let (status, page) = api.get(&format!("/api/alarms{query}")).await;
    assert_eq!(status, 200, "{page}");
    page["items"].as_array().unwrap().clone()
}

/// Waits until the log has an episode `pick` accepts; returns it.
async fn episode(api: &Api, what: &str, pick: impl Fn(&Value) -> bool) -> Value {
    poll(what, WAIT, async || {
        let items = alarms(api, "?limit=500").await;
        items
            .iter()
            .find(|a| pick(a))
            .cloned()
            .ok_or_else(|| format!("{items:?}"))
    })
    .await
}

async fn band(api: &Api, body: &str) {
    let (status, v) = api.send("PUT", "/api/residual", Some(body)).await;
    assert_eq!(status, 200, "{v}");
}

/// Raises a monitoring alarm and waits for it in the log: its record.
async fn raise(api: &Api) -> Value {
    let before: Vec<i64> = alarms(api, "?limit=500")
        .await
        .iter()
        .map(|a| a["id"].as_i64().unwrap())
        .collect();
    band(api, NARROW).await;
    episode(api, "a new open alarm", |a| {
        a["state"] == "open" && !before.contains(&a["id"].as_i64().unwrap())
    })
    .await
}

/// Widens the band back and waits until episode `id`'s condition has cleared.
async fn clear(api: &Api, id: i64) -> Value {
    band(api, WIDE).await;
    episode(api, "its condition to clear", |a| {
        a["id"] == id && a["cleared_unix_ms"].is_number()
    })
    .await
}

fn receiver_config(r: &Receiver) -> String {
    r.config_for(&["alarm.raised", "alarm.cleared", "alarm.acknowledged"])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_monitoring_alarm_is_listed_after_a_restart_with_its_samples() {
    let dir = tempfile::tempdir().unwrap();
    let server = common::start_on(common::paced(""), dir.path())
        .await
        .unwrap();
    let api = Api::of(&server);
    let raised = raise(&api).await;
    let id = raised["id"].as_i64().unwrap();
    assert_eq!(raised["kind"], "residual");
    assert_eq!(raised["experiment_id"], Value::Null);
    assert_eq!(raised["band"], json!({"lower": -1e-9, "upper": 1e-9}));
    assert_eq!(raised["acknowledged"], false);
    assert!(
        raised["side"] == "upper" || raised["side"] == "lower",
        "{raised}"
    );
    let cleared = clear(&api, id).await;
    assert_eq!(cleared["state"], "cleared", "{cleared}");
    assert_eq!(
        cleared["closed_by"],
        Value::Null,
        "a real clearing: {cleared}"
    );
    // The loop runs past the clearing before this daemon stops, so that ticks
    // after it are recorded (the clearing is logged the moment it happens).
    let after = cleared["cleared_tick"].as_u64().unwrap() + 10;
    api.wait_for("ticks after the clearing", "/api/status", WAIT, |_, s| {
        s["loop"]["loop_tick"].as_u64() > Some(after)
    })
    .await;
    let peak = cleared["peak_abs_r"].as_f64().unwrap();
    assert!(
        peak >= cleared["residual_at_raise"].as_f64().unwrap().abs() && peak > 1e-9,
        "{cleared}"
    );
    server.shutdown().await.unwrap();

    // The next daemon on the same storage lists it as it was.
    let server = common::start_on(common::paced(""), dir.path())
        .await
        .unwrap();
    let api = Api::of(&server);
    let mut listed = alarms(&api, "?state=cleared").await;
    // Its diagnosis may have come after the read above (it waits for the samples
    // after the raise, or for the stop): the rest is as it was.
    let mut cleared = cleared.clone();
    for a in listed.iter_mut().chain([&mut cleared]) {
        a.as_object_mut().unwrap().remove("diagnosis");
    }
    assert_eq!(listed, vec![cleared.clone()], "after the restart");
    let (status, one) = api.get(&format!("/api/alarms/{id}")).await;
    assert_eq!(status, 200, "{one}");
    let ctx = &one["context"];
    let raised_ms = cleared["raised_unix_ms"].as_f64().unwrap();
    let cleared_ms = cleared["cleared_unix_ms"].as_f64().unwrap();
    assert_eq!(ctx["from_unix_ms"].as_f64().unwrap(), raised_ms - 30_000.0);
    assert_eq!(ctx["to_unix_ms"].as_f64().unwrap(), cleared_ms + 30_000.0);

    // Its context: the recorded ticks around it, the alarm flag set from the
    // raise's tick to the one before the clearing's, the residual out of the band.
    let (status, samples) = api.get(ctx["samples"].as_str().unwrap()).await;
    assert_eq!(status, 200, "{samples}");
    let rows = samples["samples"].as_array().unwrap();
    let (from, to) = (
        cleared["raised_tick"].as_u64().unwrap(),
        cleared["cleared_tick"].as_u64().unwrap(),
    );
    let tick = |r: &Value| r["loop_tick"].as_u64().unwrap();
    assert!(
        rows.iter().any(|r| tick(r) < from),
        "samples before the raise"
    );
    assert!(
        rows.iter().any(|r| tick(r) > to),
        "samples after the clearing"
    );
    let during: Vec<&Value> = rows
        .iter()
        .filter(|r| (from..to).contains(&tick(r)))
        .collect();
    // (A loaded machine may skip periods: those ticks were never made.)
    assert!(!during.is_empty() && during.iter().all(|r| r["alarm"] == true));
    assert!(
        rows.iter()
            .filter(|r| tick(r) == to)
            .all(|r| r["alarm"] == false),
        "cleared at its clearing's tick"
    );
    let max_r = during
        .iter()
        .map(|r| r["r"].as_f64().unwrap().abs())
        .fold(0.0, f64::max);
    assert_eq!(max_r, peak, "the peak is the largest |r| of its ticks");
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_acknowledgement_records_who_and_why_once() {
    let receiver = Receiver::start().await;
    let d = common::daemon_with(common::paced(&receiver_config(&receiver))).await;
    let api = d.api();
    let (frames, _ws) = watch(&api).await;
    let a = raise(&api).await;
    let id = a["id"].as_i64().unwrap();
    let path = format!("/api/alarms/{id}/ack");

    // Bad input changes nothing and names the field.
    for (body, field) in [
        (r#"{"comment": "no name"}"#, "by"),
        (r#"{"by": "  "}"#, "by"),
        (&*format!(r#"{{"by": "{}"}}"#, "x".repeat(65)), "by"),
        (
            &*format!(r#"{{"by": "ana", "comment": "{}"}}"#, "y".repeat(1001)),
            "comment",
        ),
        (r#"{"by": "ana", "signed": true}"#, "signed"),
    ] {
        let (status, e) = api.send("POST", &path, Some(body)).await;
        assert_eq!((status, e["field"].as_str()), (422, Some(field)), "{e}");
    }
    let (status, e) = api
        .send("POST", "/api/alarms/999999/ack", Some(r#"{"by": "ana"}"#))
        .await;
    assert_eq!(status, 404, "{e}");
    let (status, e) = api.get("/api/alarms/999999").await;
    assert_eq!(status, 404, "{e}");
    assert_eq!(
        alarms(&api, "?acknowledged=true").await,
        Vec::<Value>::new()
    );

    let (status, acked) = api
        .send(
            "POST",
            &path,
            Some(r#"{"by": " ana ", "comment": "bearing noise, checked"}"#),
        )
        .await;
    assert_eq!(status, 200, "{acked}");
    assert_eq!(acked["acknowledged"], true);
    assert_eq!(acked["acknowledged_by"], "ana");
    assert_eq!(acked["comment"], "bearing noise, checked");
    let at = acked["acknowledged_unix_ms"].as_f64().unwrap();
    assert!(at >= a["raised_unix_ms"].as_f64().unwrap(), "{acked}");
    // Acknowledged is not cleared: its condition still holds.
    assert_eq!(acked["state"], "open");

    // A second acknowledgement is refused with the first one's record.
    let (status, again) = api
        .send("POST", &path, Some(r#"{"by": "bob", "comment": "me too"}"#))
        .await;
    assert_eq!(status, 409, "{again}");
    assert_eq!(again["error"], "already_acknowledged");
    assert_eq!(again["alarm"]["acknowledged_by"], "ana");
    assert_eq!(again["alarm"]["comment"], "bearing noise, checked");
    assert_eq!(again["alarm"]["acknowledged_unix_ms"].as_f64(), Some(at));

    // The stream and the receivers heard of it, with the same record.
    let f = frame(&frames, "the alarm_acknowledged frame", |f| {
        f["type"] == "alarm_acknowledged"
    })
    .await;
    assert_eq!(f["alarm"]["id"], id);
    assert_eq!(f["alarm"]["acknowledged_by"], "ana");
    receiver
        .wait_for("alarm.acknowledged", WAIT, |r| {
            !r.of_type("alarm.acknowledged").is_empty()
        })
        .await;
    let hook = &receiver.of_type("alarm.acknowledged")[0];
    assert_eq!(hook["id"], id);
    assert_eq!(hook["comment"], "bearing noise, checked");
    let raised_hook = &receiver.of_type("alarm.raised")[0];
    assert_eq!(raised_hook["alarm_id"], id, "{raised_hook}");

    // Every other unacknowledged episode at once: a second one, raised after the
    // first cleared.
    clear(&api, id).await;
    let b = raise(&api).await;
    let (_, status) = api.get("/api/status").await;
    assert_eq!(
        status["alarm_log"]["unacknowledged"], 1,
        "{}",
        status["alarm_log"]
    );
    let metrics = api.text("/metrics").await;
    assert!(
        metrics.contains("\nmotorlab_alarms_unacknowledged 1\n")
            && metrics.contains("\nmotorlab_alarms_open 1\n"),
        "{metrics}"
    );
    let (status, all) = api
        .send("POST", "/api/alarms/ack", Some(r#"{"by": "carl"}"#))
        .await;
    assert_eq!(status, 200, "{all}");
    let ids: Vec<&Value> = all["acknowledged"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| &a["id"])
        .collect();
    assert_eq!(ids, vec![&b["id"]], "only the unacknowledged one");
    assert_eq!(
        alarms(&api, "?acknowledged=false").await,
        Vec::<Value>::new()
    );
    let (_, status) = api.get("/api/status").await;
    assert_eq!(status["alarm_log"]["unacknowledged"], 0);
    // Nothing left to acknowledge: an empty answer, not an error.
    let (status, none) = api
        .send("POST", "/api/alarms/ack", Some(r#"{"by": "carl"}"#))
        .await;
    assert_eq!((status, none), (200, json!({"acknowledged": []})));
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shelving_silences_the_webhooks_not_the_log_or_the_stream_and_ends_by_itself() {
    let receiver = Receiver::start().await;
    let d = common::daemon_with(common::paced(&receiver_config(&receiver))).await;
    let api = d.api();
    let (frames, _ws) = watch(&api).await;

    // Bad shelvings, each refused naming the field.
    let now = motorlab_server::clock::now_ms_f64();
    for (body, field) in [
        (json!({"by": "ana", "reason": "r"}), "for_s"),
        (
            json!({"for_s": 60, "until_unix_ms": now + 60e3, "by": "ana", "reason": "r"}),
            "for_s",
        ),
        (json!({"for_s": 0, "by": "ana", "reason": "r"}), "for_s"),
        (
            json!({"for_s": 7.0 * 86400.0 + 1.0, "by": "ana", "reason": "r"}),
            "for_s",
        ),
        (
            json!({"until_unix_ms": now - 1000.0, "by": "ana", "reason": "r"}),
            "until_unix_ms",
        ),
        (
            json!({"until_unix_ms": now + 8.0 * 86400e3, "by": "ana", "reason": "r"}),
            "until_unix_ms",
        ),
        (json!({"for_s": 60, "reason": "r"}), "by"),
        (json!({"for_s": 60, "by": "ana"}), "reason"),
        (
            json!({"for_s": 60, "by": "ana", "reason": "r".repeat(1001)}),
            "reason",
        ),
    ] {
        let (status, e) = d.send("POST", "/api/shelve", Some(body.clone())).await;
        assert_eq!(
            (status, e["field"].as_str()),
            (422, Some(field)),
            "{body}: {e}"
        );
    }
    let (status, e) = api.send("DELETE", "/api/shelve", None).await;
    assert_eq!(status, 404, "nothing is shelved: {e}");

    // Shelved for an hour (longer than any machine takes to raise the alarm): an
    // alarm raised meanwhile is logged and streamed, marked.
    let (status, s) = d
        .send(
            "POST",
            "/api/shelve",
            Some(json!({"for_s": 3600, "by": "ana", "reason": "motor swap"})),
        )
        .await;
    assert_eq!(status, 200, "{s}");
    let (_, status) = api.get("/api/status").await;
    assert_eq!(status["shelving"], s, "the status shows it and its expiry");
    frame(&frames, "the shelving frame", |f| {
        f["type"] == "shelving" && f["shelving"] == s
    })
    .await;
    // A client connecting now is told in its hello; /metrics says it too.
    let (late, _late_ws) = watch(&api).await;
    let hello = frame(&late, "hello", |f| f["type"] == "hello").await;
    assert_eq!(hello["shelving"], s, "{hello}");
    let metrics = api.text("/metrics").await;
    assert!(
        metrics.contains("\nmotorlab_alarms_shelved 1\n"),
        "{metrics}"
    );
    let quiet = raise(&api).await;
    let quiet_id = quiet["id"].as_i64().unwrap();
    assert_eq!(quiet["shelved"], true, "{quiet}");
    let f = frame(&frames, "its raise frame", |f| {
        f["type"] == "alarm" && f["alarm_id"] == quiet_id && f["state"] == "raised"
    })
    .await;
    assert_eq!(f["shelved"], true);

    // Replaced by a shelving of a second, which ends by itself: the status and the
    // stream say so.
    let (status, short) = d
        .send(
            "POST",
            "/api/shelve",
            Some(json!({"for_s": 1, "by": "ana", "reason": "almost done"})),
        )
        .await;
    assert_eq!(status, 200, "{short}");
    let until = short["until_unix_ms"].as_f64().unwrap();
    poll("the shelving to expire", WAIT, async || {
        let (_, st) = api.get("/api/status").await;
        if st["shelving"].is_null() {
            Ok(())
        } else {
            Err(st["shelving"].to_string())
        }
    })
    .await;
    assert!(motorlab_server::clock::now_ms_f64() >= until);
    let metrics = api.text("/metrics").await;
    assert!(
        metrics.contains("\nmotorlab_alarms_shelved 0\n"),
        "{metrics}"
    );
    frame(&frames, "the shelving's end", |f| {
        f["type"] == "shelving" && f["shelving"].is_null()
    })
    .await;

    // The shelved episode's clearing is not sent either; the next alarm is. The
    // hub queues webhooks in the order things happen, so once the next raise has
    // arrived, anything of the shelved one would have too.
    clear(&api, quiet_id).await;
    frame(&frames, "the shelved episode's clearing", |f| {
        f["type"] == "alarm" && f["alarm_id"] == quiet_id && f["state"] == "cleared"
    })
    .await;
    let loud = raise(&api).await;
    assert_eq!(loud["shelved"], false);
    receiver
        .wait_for("the next alarm's raise", WAIT, |r| {
            r.of_type("alarm.raised")
                .iter()
                .any(|a| a["alarm_id"] == loud["id"])
        })
        .await;
    for kind in ["alarm.raised", "alarm.cleared", "alarm.acknowledged"] {
        assert!(
            !receiver
                .of_type(kind)
                .iter()
                .any(|a| a["alarm_id"] == quiet_id || a["id"] == quiet_id),
            "{kind} sent for a shelved alarm"
        );
    }

    // Unshelved on request before its time, too.
    let (status, _) = d
        .send(
            "POST",
            "/api/shelve",
            Some(json!({"until_unix_ms": motorlab_server::clock::now_ms_f64() + 3600e3, "by": "ana", "reason": "again"})),
        )
        .await;
    assert_eq!(status, 200);
    let (status, ended) = api.send("DELETE", "/api/shelve", None).await;
    assert_eq!(status, 200, "{ended}");
    assert_eq!(ended["ended"]["reason"], "again");
    let (_, shelve) = api.get("/api/shelve").await;
    assert_eq!(shelve, json!({"shelving": null}));
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_latched_alarm_stays_raised_until_acknowledged() {
    let receiver = Receiver::start().await;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text = std::fs::read_to_string(&path).unwrap().replacen(
        "[residual]",
        "[residual]\nlatch = true",
        1,
    );
    let setup =
        motorlab_config::parse(&format!("{text}\n{}", receiver_config(&receiver)), &path).unwrap();
    let d = common::daemon_with(setup).await;
    let api = d.api();
    let (_, residual) = api.get("/api/residual").await;
    assert_eq!(residual["latch"], true, "{residual}");
    let (frames, _ws) = watch(&api).await;
    let a = raise(&api).await;
    let id = a["id"].as_i64().unwrap();
    assert_eq!(a["latched"], true);

    // The residual comes back: the condition's clearing is recorded, the episode
    // stays open, and the stream says it is latched.
    let held = clear(&api, id).await;
    assert_eq!(held["state"], "open", "{held}");
    assert_eq!(held["ended_unix_ms"], Value::Null);
    assert!(held["cleared_tick"].is_u64(), "{held}");
    frame(&frames, "the latched frame", |f| {
        f["type"] == "alarm" && f["alarm_id"] == id && f["state"] == "latched"
    })
    .await;
    let (_, status) = api.get("/api/status").await;
    assert_eq!(status["alarm_log"]["open"], 1, "{}", status["alarm_log"]);
    // A client connecting now is told it is raised.
    let (late, _late_ws) = watch(&api).await;
    let hello = frame(&late, "hello", |f| f["type"] == "hello").await;
    assert!(
        hello["alarms"]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a["alarm_id"] == id),
        "{hello}"
    );

    // Acknowledged: it ends now, and its clearing goes out, once, marked.
    let (status, acked) = api
        .send(
            "POST",
            &format!("/api/alarms/{id}/ack"),
            Some(r#"{"by": "ana", "comment": "seen"}"#),
        )
        .await;
    assert_eq!(status, 200, "{acked}");
    assert_eq!(acked["state"], "cleared");
    assert_eq!(acked["ended_unix_ms"], acked["acknowledged_unix_ms"]);
    assert_eq!(
        acked["cleared_unix_ms"], held["cleared_unix_ms"],
        "both are kept"
    );
    receiver
        .wait_for("the acknowledgement and the held clearing", WAIT, |r| {
            !r.of_type("alarm.acknowledged").is_empty()
                && r.of_type("alarm.cleared")
                    .iter()
                    .any(|c| c["alarm_id"] == id)
        })
        .await;
    let clearings: Vec<Value> = receiver
        .of_type("alarm.cleared")
        .into_iter()
        .filter(|c| c["alarm_id"] == id)
        .collect();
    assert_eq!(clearings.len(), 1, "{clearings:?}");
    assert_eq!(clearings[0]["latched"], true);
    assert_eq!(clearings[0]["tick"], held["cleared_tick"]);
    let (_, status) = api.get("/api/status").await;
    assert_eq!(status["alarm_log"]["open"], 0);

    // Switched off live: the next alarm clears as it always did.
    band(&api, r#"{"lower": -0.05, "upper": 0.05, "latch": false}"#).await;
    let b = raise(&api).await;
    assert_eq!(b["latched"], false);
    let cleared = clear(&api, b["id"].as_i64().unwrap()).await;
    assert_eq!(cleared["state"], "cleared");
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shutdown_ends_what_is_open_and_the_list_filters() {
    let d = common::daemon_with(common::paced("")).await;
    let api = d.api();
    let a = raise(&api).await;
    let (status, e) = api.get("/api/alarms?state=raised").await;
    assert_eq!((status, e["field"].as_str()), (422, Some("state")), "{e}");
    let (status, e) = api.get("/api/alarms?limit=0").await;
    assert_eq!((status, e["field"].as_str()), (422, Some("limit")), "{e}");
    let (status, e) = api.get("/api/alarms?from_unix_ms=-1").await;
    assert_eq!(
        (status, e["field"].as_str()),
        (422, Some("from_unix_ms")),
        "{e}"
    );
    assert_eq!(alarms(&api, "?state=open").await.len(), 1);
    assert_eq!(alarms(&api, "?state=cleared").await.len(), 0);
    assert_eq!(alarms(&api, "?experiment_id=1").await.len(), 0);
    let raised = a["raised_unix_ms"].as_f64().unwrap();
    assert_eq!(
        alarms(&api, &format!("?to_unix_ms={}", raised - 1.0))
            .await
            .len(),
        0,
        "raised after the range"
    );
    assert_eq!(
        alarms(&api, &format!("?from_unix_ms={}", raised + 1.0))
            .await
            .len(),
        1,
        "still open: it overlaps any later range"
    );
    let dir = d.dir;
    d.server.shutdown().await.unwrap();
    let server = common::start_on(common::paced(""), dir.path())
        .await
        .unwrap();
    let api = Api::of(&server);
    let (status, closed) = api.get(&format!("/api/alarms/{}", a["id"])).await;
    assert_eq!(status, 200);
    assert_eq!(closed["state"], "cleared", "{closed}");
    assert_eq!(closed["closed_by"], "shutdown");
    assert_eq!(closed["acknowledged"], false, "still to be seen");
    let (_, status) = api.get("/api/status").await;
    assert_eq!(status["alarm_log"]["unacknowledged"], 1);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_acknowledgement_needs_the_token_when_one_is_set() {
    let d = common::daemon_with(common::paced(
        "[server]\ntoken = \"a-token-of-enough-characters-1234\"\n",
    ))
    .await;
    let api = d.api();
    for (method, path) in [
        ("POST", "/api/alarms/1/ack"),
        ("POST", "/api/alarms/ack"),
        ("POST", "/api/shelve"),
        ("DELETE", "/api/shelve"),
    ] {
        let (status, e) = api.send(method, path, Some(r#"{"by": "x"}"#)).await;
        assert_eq!(status, 401, "{method} {path}: {e}");
    }
    let (status, _) = api.get("/api/alarms").await;
    assert_eq!(status, 200, "reading needs no token");
    d.server.shutdown().await.unwrap();
}
