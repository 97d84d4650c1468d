//! Issue 12, finding 1 and the re-arm: no request can stop the real-time loop, and a
//! loop that stopped can be re-armed without restarting the daemon.
//!
//! - Every schedule is checked against the voltage it commands at every instant
//!   (`voltage_v` plus actuator faults): the audit's four requests are 422 naming the
//!   field, and the loop runs on (`/api/health` 200, a following experiment finishes).
//!   Absurd numbers (±1e308) in schedules and bands are 422 naming the field.
//! - `POST /api/loop/start` re-arms a stopped loop after the card's self-check.
//!
//! Real daemons on 127.0.0.1, real SQLite files; every wait is bounded.

use std::time::Duration;

use futures_util::StreamExt;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

mod common;

use common::Daemon;

impl Daemon {
    async fn health(&self) -> (u16, Value) {
        self.send("GET", "/api/health", None).await
    }
}

// The audit's four requests (finding 1), each answered 201 on main, after which the
// card refused the voltage mid-run and the loop stayed stopped until a restart. Now
// each is 422 naming the field, and the loop runs on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schedules_commanding_outside_the_output_are_refused_and_the_loop_runs_on() {
    let d = common::daemon("").await;
    let abrupt = |voltage_v: Option<f64>, magnitude: f64| {
        let mut s = json!({"duration_s": 2, "faults": [{"kind": "abrupt", "target": "actuator",
            "start_s": 0.5, "magnitude": magnitude}]});
        if let Some(v) = voltage_v {
            s["voltage_v"] = json!(v);
        }
        s
    };
    let requests = [
        // 6 V (the configuration's) + 5 V = 11 V at 0.5 s.
        (abrupt(None, 5.0), "faults[0].magnitude", Some("11 V")),
        (
            abrupt(Some(10.0), 0.01),
            "faults[0].magnitude",
            Some("10.01 V"),
        ),
        (
            json!({"duration_s": 2, "faults": [{"kind": "intermittent", "target": "actuator",
                "pulses": [{"start_s": 0.5, "duration_s": 0.25, "magnitude": -17}]}]}),
            "faults[0].pulses[0].magnitude",
            Some("-11 V"),
        ),
        (abrupt(None, 1e308), "faults[0].magnitude", None),
        (abrupt(None, -1e308), "faults[0].magnitude", None),
    ];
    for (body, field, voltage) in requests {
        let (status, err) = d.send("POST", "/api/experiments", Some(body.clone())).await;
        assert_eq!(
            (status, err["field"].as_str()),
            (422, Some(field)),
            "{body}: {err}"
        );
        let message = err["message"].as_str().unwrap();
        if let Some(v) = voltage {
            for part in [v, "t = 0.5 s", "[-10, 10] V"] {
                assert!(message.contains(part), "{part} missing: {message}");
            }
        } else {
            assert!(message.contains("limit"), "{message}");
        }
    }
    // Exactly at the edge is accepted and runs to its end at 10 V.
    let e = d.run(abrupt(None, 4.0)).await;
    assert_eq!(e["state"], "finished", "{e}");
    let (status, h) = d.health().await;
    assert_eq!(status, 200, "{h}");
    let e = d.run(json!({"duration_s": 1})).await;
    assert_eq!(e["state"], "finished", "{e}");
    d.server.shutdown().await.unwrap();
}

// `[loop] max_voltage_v` bounds the command at every instant too, faults included.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn max_voltage_bounds_the_command_with_its_faults() {
    let setup = {
        let mut s = common::setup("");
        s.config.loop_.max_voltage_v = Some(7.0);
        s
    };
    let d = common::daemon_with(setup).await;
    let body = json!({"duration_s": 1, "faults": [{"kind": "abrupt", "target": "actuator",
        "start_s": 0.5, "magnitude": 1.5}]});
    let (status, err) = d.send("POST", "/api/experiments", Some(body)).await;
    assert_eq!(
        (status, err["field"].as_str()),
        (422, Some("faults[0].magnitude")),
        "{err}"
    );
    assert!(
        err["message"]
            .as_str()
            .unwrap()
            .contains("loop.max_voltage_v = 7"),
        "{err}"
    );
    let e = d
        .run(
            json!({"duration_s": 1, "faults": [{"kind": "abrupt", "target": "actuator",
            "start_s": 0.5, "magnitude": 1}]}),
        )
        .await;
    assert_eq!(e["state"], "finished", "{e}");
    d.server.shutdown().await.unwrap();
}

// The minor item of finding 9: sensor fault sizes and bands of ±1e308 were accepted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn absurd_sizes_and_bands_are_refused_naming_the_field() {
    let d = common::daemon("").await;
    for (body, field) in [
        (
            json!({"duration_s": 2, "faults": [{"kind": "abrupt", "target": "sensor",
                "start_s": 0.5, "magnitude": 1e308}]}),
            "faults[0].magnitude",
        ),
        (
            json!({"duration_s": 2, "faults": [{"kind": "incipient", "target": "sensor",
                "start_s": 0.5, "slope_per_s": -1e308}]}),
            "faults[0].slope_per_s",
        ),
        (
            json!({"duration_s": 2, "faults": [{"kind": "abrupt", "target": "sensor",
                "start_s": 0.5, "end_s": 1e308, "magnitude": 1}]}),
            "faults[0].end_s",
        ),
        (
            json!({"duration_s": 2, "faults": [{"kind": "disconnect", "target": "sensor",
                "start_s": 0.5, "duration_s": 1e308}]}),
            "faults[0].duration_s",
        ),
    ] {
        let (status, err) = d.send("POST", "/api/experiments", Some(body.clone())).await;
        assert_eq!(
            (status, err["field"].as_str()),
            (422, Some(field)),
            "{body}: {err}"
        );
    }
    let (_, before) = d.send("GET", "/api/residual", None).await;
    for (body, field) in [
        (json!({"lower": -1e308, "upper": 0.1}), "lower"),
        (json!({"lower": -0.1, "upper": 1e308}), "upper"),
        (
            json!({"lower": -0.1, "upper": 0.1, "arm_after_s": 1e308}),
            "arm_after_s",
        ),
        (
            json!({"lower": -0.1, "upper": 0.1, "raise_after": 4000000000u32}),
            "raise_after",
        ),
    ] {
        let (status, err) = d.send("PUT", "/api/residual", Some(body.clone())).await;
        assert_eq!(
            (status, err["field"].as_str()),
            (422, Some(field)),
            "{body}: {err}"
        );
    }
    let (_, after) = d.send("GET", "/api/residual", None).await;
    assert_eq!(before, after, "a refused band changed nothing");
    let (status, _) = d
        .send(
            "PUT",
            "/api/residual",
            Some(json!({"lower": -1000, "upper": 1000})),
        )
        .await;
    assert_eq!(status, 200, "the bounds themselves are accepted");
    d.server.shutdown().await.unwrap();
}

/// The default configuration (monitoring at 6 V from start-up, experiments
/// accelerated) with an over-speed trip at 2 rad/s, below the 5 rad/s of 6 V: the
/// loop trips within a second of start-up. `extra` is more TOML.
fn tripping(extra: &str) -> motorlab_config::Setup {
    let mut s = common::setup(extra);
    s.config.loop_.max_speed_rad_s = Some(2.0);
    s
}

impl Daemon {
    async fn wait_tripped(&self) -> Value {
        self.wait_status("/api/health", |status, _| status == 503)
            .await
    }

    async fn rearm(&self, token: Option<&str>) -> (u16, Value) {
        let mut req = self
            .http
            .post(format!("{}/api/loop/start", self.base))
            .header("content-type", "application/json")
            .body("{}");
        if let Some(t) = token {
            req = req.bearer_auth(t);
        }
        let r = req.send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }
}

// The re-arm: an over-speed trip stays latched (health 503, experiments 409) until
// POST /api/loop/start; then the loop runs again, idle at 0 V, health is 200 and an
// experiment runs to its end. On main the path did not exist (404) and only a restart
// of the daemon brought the loop back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tripped_loop_is_rearmed_on_request_and_runs_experiments_again() {
    let d = common::daemon_with(tripping("")).await;
    let h = d.wait_tripped().await;
    assert!(h["reason"].as_str().unwrap().contains("over-speed"), "{h}");
    // Latched: no automatic restart, experiments refused with the way out named.
    let (status, err) = d
        .send("POST", "/api/experiments", Some(json!({"duration_s": 1})))
        .await;
    assert_eq!(
        (status, err["error"].as_str()),
        (409, Some("loop_stopped")),
        "{err}"
    );
    assert!(
        err["message"]
            .as_str()
            .unwrap()
            .contains("POST /api/loop/start"),
        "{err}"
    );
    let (status, _) = d.health().await;
    assert_eq!(status, 503, "still latched");

    let (status, r) = d.rearm(None).await;
    assert_eq!(status, 200, "{r}");
    assert_eq!(r["status"], "running");
    assert!(
        r["was_stopped"].as_str().unwrap().contains("over-speed"),
        "{r}"
    );
    let (status, h) = d.health().await;
    assert_eq!((status, &h["status"]), (200, &json!("ok")), "{h}");
    // Idle at 0 V: the monitoring voltage that tripped it is not applied again.
    let st = d
        .wait_status("/api/status", |_, st| {
            st["loop"]["ticks"].as_u64() > Some(20)
        })
        .await;
    assert_eq!(st["mode"], "idle", "{st}");
    assert_eq!(st["loop"]["output_v"], 0.0, "{st}");
    assert!(st["loop"]["running"].as_bool().unwrap(), "{st}");
    // Once running, a second request is refused and changes nothing.
    let (status, err) = d.rearm(None).await;
    assert_eq!(
        (status, err["error"].as_str()),
        (409, Some("already_running")),
        "{err}"
    );
    // 1 V keeps the motor below the trip: the experiment runs to its end.
    let e = d.run(json!({"duration_s": 1, "voltage_v": 1.0})).await;
    assert_eq!(e["state"], "finished", "{e}");
    assert_eq!(e["samples"], 200, "{e}");
    let (status, _) = d.health().await;
    assert_eq!(status, 200);
    // The recording: the re-armed loop is a segment of its own, whose ticks go on
    // from the tripped loop's, and its run's ticks are in it.
    let p = d
        .wait_status("/api/provenance?from_unix_ms=0&to_unix_ms=1e16", |_, p| {
            p["segments"].as_array().is_some_and(|s| s.len() == 2)
        })
        .await;
    let second = &p["segments"][1];
    assert!(second["first_tick"].as_u64() > Some(0), "{p}");
    let id = e["id"].as_i64().unwrap();
    let (_, run) = d
        .send("GET", &format!("/api/experiments/{id}/samples"), None)
        .await;
    let first_run_tick = run["samples"][0]["loop_tick"].as_u64().unwrap();
    assert!(
        first_run_tick >= second["first_tick"].as_u64().unwrap(),
        "{p}"
    );
    let from = second["first_unix_ms"].as_f64().unwrap();
    let (_, range) = d
        .send(
            "GET",
            &format!("/api/samples?from_unix_ms={from}&to_unix_ms=1e16"),
            None,
        )
        .await;
    let rows = range["samples"].as_array().unwrap();
    assert_eq!(rows[0]["segment"], second["id"], "{}", rows[0]);
    assert_eq!(rows[0]["loop_tick"], second["first_tick"], "{}", rows[0]);
    assert_eq!(
        rows.iter().filter(|r| r["experiment_id"] == id).count(),
        200,
        "the run's ticks in the re-armed loop's segment"
    );
    // A trip of the re-armed loop latches again, and is re-armed again.
    let (status, e) = d
        .send(
            "POST",
            "/api/experiments",
            Some(json!({"duration_s": 5, "voltage_v": 6.0})),
        )
        .await;
    assert_eq!(status, 201, "{e}");
    d.wait_tripped().await;
    let (status, r) = d.rearm(None).await;
    assert_eq!(status, 200, "{r}");
    let e = d.run(json!({"duration_s": 0.5, "voltage_v": 1.0})).await;
    assert_eq!(e["state"], "finished", "{e}");
    d.server.shutdown().await.unwrap();
}

// The re-arm changes the bench: with a token configured it needs the token.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rearming_needs_the_token_when_one_is_set() {
    const TOKEN: &str = "rearm-token-0123456789";
    let d = common::daemon_with(tripping(&format!("[server]\ntoken = \"{TOKEN}\"\n"))).await;
    d.wait_tripped().await;
    let (status, err) = d.rearm(None).await;
    assert_eq!(
        (status, err["error"].as_str()),
        (401, Some("unauthorized")),
        "{err}"
    );
    let (status, err) = d.rearm(Some("wrong-token-0123456789")).await;
    assert_eq!(status, 401, "{err}");
    let (status, _) = d.health().await;
    assert_eq!(status, 503, "a refused request re-armed nothing");
    let (status, r) = d.rearm(Some(TOKEN)).await;
    assert_eq!(status, 200, "{r}");
    let (status, _) = d.health().await;
    assert_eq!(status, 200);
    d.server.shutdown().await.unwrap();
}

// A WebSocket client connected across the stop and the re-arm is told both (a
// `stopped` frame, then a `hello`) and gets the new loop's samples: its ticks go on
// from the old loop's (a client skips frames with ticks it already has, so ticks
// numbered from 0 again would never have reached it).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_websocket_client_follows_the_loop_across_a_rearm() {
    let d = common::daemon_with(tripping("")).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", d.server.addr))
        .await
        .unwrap();
    // Every frame until `done` holds for one (≤ 60 s, a failure bound).
    async fn until(
        ws: &mut tokio_tungstenite::WebSocketStream<
            tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
        >,
        done: impl Fn(&Value) -> bool,
    ) -> Vec<Value> {
        let mut seen = Vec::new();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
        loop {
            let m = tokio::time::timeout_at(deadline, ws.next())
                .await
                .expect("the frame never came")
                .expect("the stream ended")
                .unwrap();
            if let Message::Text(t) = m {
                let f: Value = serde_json::from_str(&t).unwrap();
                let stop = done(&f);
                seen.push(f);
                if stop {
                    return seen;
                }
            }
        }
    }
    // The trip comes within ticks of the start: the client may connect before it
    // (a `stopped` frame) or after it (a `hello` saying so).
    let mut before = until(&mut ws, |f| {
        f["type"] == "stopped" || (f["type"] == "hello" && f["mode"] == "stopped")
    })
    .await;
    let (status, r) = d.rearm(None).await;
    assert_eq!(status, 200, "{r}");
    // The old loop's last samples may follow its `stopped` frame; the new loop's
    // come after the `hello` of the re-arm.
    before.extend(until(&mut ws, |f| f["type"] == "hello").await);
    assert_eq!(before.last().unwrap()["mode"], "idle");
    let last_old = before
        .iter()
        .filter(|f| f["type"] == "samples")
        .map(|f| f["first_tick"].as_u64().unwrap() + f["t_s"].as_array().unwrap().len() as u64 - 1)
        .max()
        .expect("samples before the trip");
    let after = until(&mut ws, |f| f["type"] == "samples").await;
    let new = after.last().unwrap();
    assert_eq!(new["u_v"][0], 0.0, "idle: {new}");
    let first_new = new["first_tick"].as_u64().unwrap();
    assert!(
        first_new > last_old,
        "new ticks {first_new} after old {last_old}"
    );
    let (_, st) = d.send("GET", "/api/status", None).await;
    assert!(st["loop"]["loop_tick"].as_u64().unwrap() > last_old, "{st}");
    d.server.shutdown().await.unwrap();
}
