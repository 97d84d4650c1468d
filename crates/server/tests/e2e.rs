//! The daemon end to end, on real sockets on 127.0.0.1 and a real SQLite file: each of
//! the paper's runs started over REST gives the alarms of `motorlab simulate`, its
//! alarms arrive over a WebSocket within one tick of the fault, its samples download
//! as CSV; bad requests get one JSON error and change nothing; a slow WebSocket client
//! hurts nobody; shutdown stops the experiment and leaves 0 V.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use motorlab_fdd::{EpisodeLog, Scenario, TickOutput};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

mod common;

use common::{Daemon, daemon, daemon_with, setup};

/// `config/default.toml` with `[loop] voltage_v = 6.0` followed by `loop_keys`.
fn default_with_loop_keys(loop_keys: &str) -> motorlab_config::Setup {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text = std::fs::read_to_string(&path).unwrap().replacen(
        "voltage_v = 6.0",
        &format!("voltage_v = 6.0\n{loop_keys}"),
        1,
    );
    motorlab_config::parse(&text, &path).unwrap()
}

impl Daemon {
    async fn post(&self, path: &str, body: &str) -> (u16, Value) {
        let r = self
            .http
            .post(format!("{}{path}", self.base))
            .header("content-type", "application/json")
            .body(body.to_string())
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    async fn get(&self, path: &str) -> (u16, Value) {
        let r = self
            .http
            .get(format!("{}{path}", self.base))
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    /// `GET path` until `done` holds for its answer (≤ 60 s, as a failure bound).
    async fn wait_for(&self, path: &str, done: impl Fn(&Value) -> bool) -> Value {
        let since = Instant::now();
        loop {
            let (_, v) = self.get(path).await;
            if done(&v) {
                return v;
            }
            assert!(
                since.elapsed() < Duration::from_secs(60),
                "{path} never got there: {v}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    async fn wait_final(&self, id: i64) -> Value {
        let since = Instant::now();
        loop {
            let (_, e) = self.get(&format!("/api/experiments/{id}")).await;
            let state = e["state"].as_str().unwrap_or("").to_string();
            if !["queued", "running"].contains(&state.as_str()) {
                return e;
            }
            assert!(
                since.elapsed() < Duration::from_secs(60),
                "experiment {id} never ended: {e}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

/// The alarm episodes of an offline run: start (s) and side.
fn episodes(outs: &[TickOutput]) -> Vec<(f64, Option<&'static str>)> {
    let mut log = EpisodeLog::new();
    for o in outs {
        log.record(o);
    }
    log.episodes()
        .iter()
        .map(|ep| (ep.start_tick as f64 * 0.005, ep.side.map(|x| x.as_str())))
        .collect()
}

/// Every text frame of a WebSocket, read by a task of its own: the client keeps
/// reading (and so answering the daemon's pings) whatever the test does meanwhile,
/// as a browser does.
fn collect_frames(
    mut ws: tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
) -> Arc<Mutex<Vec<Value>>> {
    let frames: Arc<Mutex<Vec<Value>>> = Arc::default();
    let store = Arc::clone(&frames);
    tokio::spawn(async move {
        while let Some(Ok(m)) = ws.next().await {
            if let Message::Text(t) = m {
                store
                    .lock()
                    .unwrap()
                    .push(serde_json::from_str(&t).unwrap());
            }
        }
    });
    frames
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_paper_run_over_rest_and_websocket_matches_simulate() {
    let d = daemon("").await;
    let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", d.server.addr))
        .await
        .unwrap();
    let frames = collect_frames(ws);

    let s = setup("");
    let mut ids = Vec::new();
    for scenario in Scenario::ALL {
        let body = json!({"name": scenario.name(), "duration_s": 10.0, "faults": scenario.schedule().faults});
        let (status, created) = d.post("/api/experiments", &body.to_string()).await;
        assert_eq!(status, 201, "{created}");
        let id = created["id"].as_i64().unwrap();
        let done = d.wait_final(id).await;
        assert_eq!(done["state"], "finished", "{done}");

        // The same alarms as simulate, from the daemon's own scoring.
        let outs = common::offline(&s, &scenario.schedule());
        let expected = episodes(&outs);
        let got: Vec<(f64, Option<String>)> = done["score"]["alarms"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| {
                (
                    a["start_s"].as_f64().unwrap(),
                    a["side"].as_str().map(String::from),
                )
            })
            .collect();
        assert_eq!(
            got.len(),
            expected.len(),
            "{scenario:?}: {got:?} vs {expected:?}"
        );
        for ((t, side), (te, se)) in got.iter().zip(&expected) {
            assert!((t - te).abs() < 1e-9, "{scenario:?}: {t} vs {te}");
            assert_eq!(side.as_deref(), *se);
        }
        // Step faults are seen within one tick (a ramp takes its time to cross).
        if scenario != Scenario::Incipient {
            for f in done["score"]["faults"].as_array().unwrap() {
                assert!(
                    f["delay_s"].as_f64().unwrap() <= 0.005 + 1e-9,
                    "{scenario:?}: {f}"
                );
            }
        }
        ids.push((scenario, id));

        // Its samples are simulate's, tick for tick and bit for bit.
        let (status, recorded) = d.get(&format!("/api/experiments/{id}/samples")).await;
        assert_eq!(status, 200, "{recorded}");
        let recorded = recorded["samples"].as_array().unwrap();
        assert_eq!(recorded.len(), outs.len(), "{scenario:?}: one row per tick");
        for (row, o) in recorded.iter().zip(&outs) {
            assert_eq!(row["tick"], o.tick, "{scenario:?}");
            for (name, want) in [
                ("u_v", o.u_applied),
                ("y", o.y),
                ("y_hat", o.y_hat),
                ("r", o.r),
            ] {
                assert_eq!(
                    common::num(&row[name]).to_bits(),
                    want.to_bits(),
                    "{scenario:?} tick {}: {name} = {} recorded, {want} offline",
                    o.tick,
                    row[name]
                );
            }
            assert_eq!(row["alarm"], o.alarm(), "{scenario:?} tick {}", o.tick);
        }

        // And as CSV: a header and one row per tick.
        let csv = d
            .http
            .get(format!(
                "{}/api/experiments/{id}/samples?format=csv",
                d.base
            ))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        assert_eq!(csv.lines().count(), 2001, "{scenario:?}");
        assert!(csv.starts_with("tick,loop_tick,t_s,u_v,y,y_hat,r,alarm"));
    }

    // The WebSocket saw every run end (the hello first), and each run's alarms, each
    // within one tick of its fault.
    let since = Instant::now();
    let frames = loop {
        let seen = frames.lock().unwrap().clone();
        let finished = seen
            .iter()
            .filter(|v| v["type"] == "experiment" && v["state"] == "finished")
            .count();
        if finished == Scenario::ALL.len() {
            break seen;
        }
        assert!(
            since.elapsed() < Duration::from_secs(60),
            "{finished} of the runs' ends arrived over the WebSocket"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(frames[0]["type"], "hello");
    assert_eq!(frames[0]["period_s"], 0.005);
    assert!(
        frames.iter().all(|v| v["type"] != "gap"),
        "a reading client misses nothing"
    );
    let raised_ticks: Vec<u64> = frames
        .iter()
        .filter(|v| v["type"] == "alarm" && v["state"] == "raised")
        .map(|v| v["tick"].as_u64().unwrap())
        .collect();
    let alarms: Vec<&Value> = frames
        .iter()
        .filter(|v| v["type"] == "alarm" && v["state"] == "raised" && !v["experiment_id"].is_null())
        .collect();
    for (scenario, id) in ids {
        let first = alarms
            .iter()
            .filter(|a| a["experiment_id"] == id)
            .filter_map(|a| a["t_s"].as_f64())
            .reduce(f64::min);
        match scenario {
            Scenario::FaultFree => assert_eq!(first, None, "{alarms:?}"),
            Scenario::Incipient => assert!(first.is_some_and(|t| t > 3.0), "{first:?}"),
            // The abrupt step, the first pulse and the disconnection all start at 3 s.
            _ => assert!(
                first.is_some_and(|t| (3.0..=3.005 + 1e-9).contains(&t)),
                "{scenario:?}: first alarm at {first:?}"
            ),
        }
    }
    // The status counts every raise the stream announced and names the loop tick of
    // the last one it counted (a dashboard adds the raises it sees after that tick).
    let (_, st) = d.get("/api/status").await;
    let counted = st["alarms_raised"].as_u64().unwrap();
    let last = st["last_alarm_raised_tick"].as_u64().unwrap();
    assert!(counted >= raised_ticks.len() as u64, "{st}");
    assert!(last >= *raised_ticks.iter().max().unwrap(), "{st}");
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_one_json_error_and_change_nothing() {
    let d = daemon("").await;
    let cases: [(&str, u16, Option<&str>); 8] = [
        ("{not json", 400, None),
        (
            r#"{"duration_s": 5, "faults": [], "colour": 1}"#,
            422,
            Some("colour"),
        ),
        (r#"{"duration_s": "five", "faults": []}"#, 422, None),
        (
            r#"{"duration_s": -1, "faults": []}"#,
            422,
            Some("duration_s"),
        ),
        (
            r#"{"duration_s": 5, "voltage_v": 24, "faults": []}"#,
            422,
            Some("voltage_v"),
        ),
        (
            r#"{"duration_s": 5, "faults": [{"kind":"abrupt","target":"sensor","start_s":7,"magnitude":1}]}"#,
            422,
            Some("faults[0].start_s"),
        ),
        ("[1, 2]", 422, None),
        (
            r#"{"duration_s": 5, "faults": [], "name": 7}"#,
            422,
            Some("name"),
        ),
    ];
    for (body, status, field) in cases {
        let (got, err) = d.post("/api/experiments", body).await;
        assert_eq!(got, status, "{body}: {err}");
        assert!(
            err["error"].is_string() && err["message"].is_string(),
            "{body}: {err}"
        );
        if let Some(f) = field {
            assert_eq!(err["field"], f, "{body}: {err}");
        }
    }
    let huge = format!(
        r#"{{"duration_s": 5, "faults": [], "name": "{}"}}"#,
        "x".repeat(100_000)
    );
    let (got, err) = d.post("/api/experiments", &huge).await;
    assert_eq!(got, 413, "{err}");
    // Nothing was created.
    let (_, list) = d.get("/api/experiments").await;
    assert_eq!(list["total"], 0, "{list}");
    for (path, status) in [
        ("/api/experiments/99", 404),
        ("/api/experiments/abc", 400),
        ("/api/nothing", 404),
        ("/api/experiments?limit=0", 422),
    ] {
        let (got, err) = d.get(path).await;
        assert_eq!(got, status, "{path}: {err}");
        assert!(err["error"].is_string(), "{path}: {err}");
    }
    let (got, err) = d
        .http
        .put(format!("{}/api/residual", d.base))
        .header("content-type", "application/json")
        .body(r#"{"lower": 1, "upper": -1}"#)
        .send()
        .await
        .map(|r| r.status().as_u16())
        .map(|s| (s, ()))
        .unwrap();
    assert_eq!(got, 422, "{err:?}");
    let (_, band) = d.get("/api/residual").await;
    assert_eq!(band["lower"], -0.05, "the band is unchanged");
    d.server.shutdown().await.unwrap();
}

// With `pace = "free"` the loop outruns SQLite: the status counts the recorder's
// backlog, which never exceeds the hub's bound (the rows it waits at, plus one ring
// of samples: what one hub pass hands over), and drains to 0 once the run is
// committed, with every sample recorded. The peak is the recorder's own high-water
// mark, so no sampled status can miss it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_accelerated_run_keeps_the_recorder_backlog_bounded_and_records_every_sample() {
    let d = daemon("").await;
    let (status, e) = d
        .post("/api/experiments", r#"{"duration_s": 600, "faults": []}"#)
        .await;
    assert_eq!(status, 201, "{e}");
    let id = e["id"].as_i64().unwrap();
    let mut seen_backlog = false;
    let since = Instant::now();
    loop {
        let (_, st) = d.get("/api/status").await;
        seen_backlog |= st["recorder"]["backlog_rows"].as_u64().unwrap() > 0;
        let (_, e) = d.get(&format!("/api/experiments/{id}")).await;
        if e["state"] != "queued" && e["state"] != "running" {
            assert_eq!(e["state"], "finished", "{e}");
            break;
        }
        assert!(since.elapsed() < Duration::from_secs(300), "{e}");
    }
    assert!(
        seen_backlog,
        "the status never showed rows waiting to be committed"
    );
    assert!(d.server.daemon.recorder.flush(Duration::from_secs(30)));
    let (_, st) = d.get("/api/status").await;
    // Monitoring goes on being recorded after the run: no exact 0 to wait for, but
    // nothing lost. The bound: the ticks the hub lets wait, a ring more (a pass),
    // and the open chunk the recorder has taken and writes at its interval.
    assert_eq!(st["storage"]["samples_lost"], 0, "{st}");
    let bound = motorlab_server::daemon::ACCELERATED_BACKLOG_ROWS
        + motorlab_rt::LoopConfig::default().sample_capacity as u64
        + (motorlab_server::store::CHUNK_S / 0.005) as u64;
    let peak = st["recorder"]["backlog_peak_rows"].as_u64().unwrap();
    assert!(
        peak <= bound,
        "the backlog peaked at {peak} rows, above {bound}"
    );
    let (_, e) = d.get(&format!("/api/experiments/{id}")).await;
    assert_eq!(e["samples"], 120_000, "{e}");
    assert_eq!(st["loop"]["sample_drops"], 0, "{st}");
    d.server.shutdown().await.unwrap();
}

// The provenance record keeps the band in force when the experiment was queued: a
// later change of the band does not rewrite history (the dashboard's replay draws it).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn provenance_keeps_the_band_an_experiment_ran_with() {
    let d = daemon("").await;
    let put = |body: &'static str| {
        d.http
            .put(format!("{}/api/residual", d.base))
            .header("content-type", "application/json")
            .body(body)
            .send()
    };
    assert_eq!(
        put(r#"{"lower": -0.2, "upper": 0.3}"#)
            .await
            .unwrap()
            .status(),
        200
    );
    let (status, e) = d
        .post(
            "/api/experiments",
            r#"{"duration_s": 0.5, "faults": [], "name": "with a wide band"}"#,
        )
        .await;
    assert_eq!(status, 201, "{e}");
    let id = e["id"].as_i64().unwrap();
    d.wait_final(id).await;
    assert_eq!(
        put(r#"{"lower": -0.05, "upper": 0.05}"#)
            .await
            .unwrap()
            .status(),
        200
    );
    let (status, p) = d.get(&format!("/api/experiments/{id}/provenance")).await;
    assert_eq!(status, 200, "{p}");
    assert_eq!(p["thresholds"]["lower"], -0.2, "{p}");
    assert_eq!(p["thresholds"]["upper"], 0.3, "{p}");
    assert_eq!(p["schedule"]["duration_s"], 0.5, "{p}");
    assert_eq!(p["card"]["kind"], "sim", "{p}");
    let (status, err) = d.get("/api/experiments/77/provenance").await;
    assert_eq!((status, err["field"].as_str()), (404, Some("id")), "{err}");
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_band_is_read_and_set_live() {
    let d = daemon("").await;
    let r = d
        .http
        .put(format!("{}/api/residual", d.base))
        .header("content-type", "application/json")
        .body(r#"{"lower": -0.2, "upper": 0.3}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let (_, band) = d.get("/api/residual").await;
    assert_eq!(
        (band["lower"].as_f64(), band["upper"].as_f64()),
        (Some(-0.2), Some(0.3))
    );
    assert_eq!(band["raise_after"], 2, "unspecified keys keep their values");
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_token_guards_every_change() {
    let d = daemon("[server]\ntoken = \"a-very-long-lab-token\"").await;
    let (status, err) = d
        .post("/api/experiments", r#"{"duration_s": 1, "faults": []}"#)
        .await;
    assert_eq!(status, 401, "{err}");
    let r = d
        .http
        .post(format!("{}/api/experiments", d.base))
        .bearer_auth("a-very-long-lab-token")
        .header("content-type", "application/json")
        .body(r#"{"duration_s": 1, "faults": []}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    // Reading needs no token.
    assert_eq!(d.get("/api/status").await.0, 200);
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queue_stop_and_delete() {
    // Paced (not accelerated): experiments take their real time.
    let d = daemon_with(default_with_loop_keys("")).await;
    let body = r#"{"duration_s": 30, "faults": []}"#;
    let (_, a) = d.post("/api/experiments", body).await;
    let (_, b) = d.post("/api/experiments", body).await;
    let (_, c) = d.post("/api/experiments", body).await;
    assert_eq!(
        (
            a["position"].as_u64(),
            b["position"].as_u64(),
            c["position"].as_u64()
        ),
        (Some(0), Some(1), Some(2))
    );
    assert_eq!(b["state"], "queued");
    let (bid, cid) = (b["id"].as_i64().unwrap(), c["id"].as_i64().unwrap());
    let r = d
        .http
        .delete(format!("{}/api/experiments/{cid}", d.base))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    assert_eq!(d.get(&format!("/api/experiments/{cid}")).await.0, 404);
    let (_, list) = d.get("/api/experiments").await;
    let ids: Vec<i64> = list["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_i64().unwrap())
        .collect();
    assert_eq!(ids, vec![bid, a["id"].as_i64().unwrap()], "newest first");

    // Stopped once it has recorded samples (its 30 s cannot end meanwhile: the
    // loop is paced in real time).
    let aid = a["id"].as_i64().unwrap();
    d.wait_for(&format!("/api/experiments/{aid}"), |e| {
        e["samples"].as_u64() > Some(0)
    })
    .await;
    let (status, _) = d.post(&format!("/api/experiments/{aid}/stop"), "").await;
    assert_eq!(status, 200);
    let done = d.wait_final(aid).await;
    assert_eq!(done["state"], "stopped", "{done}");
    assert!(done["samples"].as_u64().unwrap() > 0);
    // The next one starts by itself; deleting it now is refused.
    d.wait_for(&format!("/api/experiments/{bid}"), |e| {
        e["state"] == "running"
    })
    .await;
    let r = d
        .http
        .delete(format!("{}/api/experiments/{bid}", d.base))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 409);
    // Shutdown stops it and marks it so.
    let store_dir = d.dir.path().to_path_buf();
    d.server.shutdown().await.unwrap();
    let opened = motorlab_server::store::Store::open(&store_dir).unwrap();
    let row = opened.store.get(bid).unwrap().unwrap();
    assert_eq!(
        row.state,
        motorlab_server::model::ExperimentState::Stopped,
        "{row:?}"
    );
    assert_eq!(opened.store.integrity_check().unwrap(), "ok");
}

// A client that never reads: the others keep receiving every sample, and the loop
// loses nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_stops_reading_hurts_nobody() {
    let d = daemon_with(default_with_loop_keys("")).await;

    let url = format!("ws://{}/ws", d.server.addr);
    let (slow, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    let (mut good, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    // 3 s of the stream, counted in ticks (a loaded machine's missed periods
    // count too), not in seconds of the test's own clock.
    let mut last: Option<u64> = None;
    let mut first_seen: Option<u64> = None;
    let mut lost = 0;
    while last.zip(first_seen).is_none_or(|(l, f)| l - f < 600) {
        let Ok(Some(Ok(Message::Text(t)))) =
            tokio::time::timeout(Duration::from_secs(10), good.next()).await
        else {
            panic!("the reading client stopped receiving");
        };
        let v: Value = serde_json::from_str(&t).unwrap();
        if v["type"] == "samples" {
            let first = v["first_tick"].as_u64().unwrap();
            let n = v["t_s"].as_array().unwrap().len() as u64;
            if let Some(l) = last {
                lost += first.saturating_sub(l + 1);
            }
            first_seen.get_or_insert(first);
            last = Some(first + n - 1);
        }
    }
    // Every sample the loop took reached the reading client: the only holes in its
    // ticks are periods the loop itself missed (a loaded test machine), none dropped.
    let st = d.server.daemon.status.snapshot();
    assert!(
        lost <= st.missed_periods,
        "lost {lost}, loop missed {}",
        st.missed_periods
    );
    assert_eq!(st.sample_drops, 0);
    drop(slow);
    let mut good = good;
    let _ = good.close(None).await;
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reconnecting_client_resumes_from_its_tick() {
    let d = daemon("").await;
    let url = format!("ws://{}/ws", d.server.addr);
    // A first connection learns a tick that exists: the second sample of a frame
    // (a frame holds consecutive ticks; the loop may have missed the periods
    // between two frames).
    let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    let next_text = async |ws: &mut tokio_tungstenite::WebSocketStream<_>| -> Value {
        loop {
            match ws.next().await.unwrap().unwrap() {
                Message::Text(t) => return serde_json::from_str(&t).unwrap(),
                _ => continue,
            }
        }
    };
    assert_eq!(next_text(&mut ws).await["type"], "hello");
    let since = loop {
        let frame = next_text(&mut ws).await;
        assert_eq!(frame["type"], "samples");
        if frame["t_s"].as_array().unwrap().len() >= 2 {
            break frame["first_tick"].as_u64().unwrap() + 1;
        }
    };
    let _ = ws.send(Message::Close(None)).await;

    let (mut ws, _) = tokio_tungstenite::connect_async(format!("{url}?since_tick={since}"))
        .await
        .unwrap();
    assert_eq!(next_text(&mut ws).await["type"], "hello");
    let v = next_text(&mut ws).await;
    assert_eq!(v["type"], "samples");
    assert_eq!(
        v["first_tick"], since,
        "the stream resumes at the asked tick"
    );
    let _ = ws.send(Message::Close(None)).await;
    d.server.shutdown().await.unwrap();
}

/// A webhook receiver on 127.0.0.1: records (headers, body) of every POST.
async fn receiver() -> (
    String,
    std::sync::Arc<std::sync::Mutex<Vec<(axum::http::HeaderMap, String)>>>,
) {
    use std::sync::{Arc, Mutex};
    let got: Arc<Mutex<Vec<(axum::http::HeaderMap, String)>>> = Arc::default();
    let store = Arc::clone(&got);
    let app = axum::Router::new().route(
        "/hook",
        axum::routing::post(move |headers: axum::http::HeaderMap, body: String| {
            let store = Arc::clone(&store);
            async move {
                store.lock().unwrap().push((headers, body));
                axum::http::StatusCode::NO_CONTENT
            }
        }),
    );
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}/hook", listener.local_addr().unwrap());
    tokio::spawn(async move { axum::serve(listener, app).await });
    (url, got)
}

// An alarm and the experiment's end reach a webhook receiver, signed per Standard
// Webhooks; the signature verifies with the configured secret.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn alarms_reach_the_webhook_signed() {
    const SECRET: &str = "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw";
    let (url, got) = receiver().await;
    let d = daemon(&format!(
        "[[webhooks]]\nurl = \"{url}\"\nsecret = \"{SECRET}\"\n"
    ))
    .await;
    let body = json!({"duration_s": 5.0, "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 3.0, "magnitude": 0.5}]});
    let (_, created) = d.post("/api/experiments", &body.to_string()).await;
    let id = created["id"].as_i64().unwrap();
    d.wait_final(id).await;
    let since = Instant::now();
    let (raised, finished) = loop {
        let all = got.lock().unwrap().clone();
        let find = |t: &str| {
            all.iter()
                .find(|(_, b)| {
                    // The band's alarm (the default's detectors raise theirs too).
                    serde_json::from_str::<Value>(b).is_ok_and(|v| {
                        v["type"] == t
                            && (v["data"]["experiment_id"] == id || v["data"]["id"] == id)
                            && (t != "alarm.raised" || v["data"]["detector"] == "band")
                    })
                })
                .cloned()
        };
        if let (Some(r), Some(f)) = (find("alarm.raised"), find("experiment.finished")) {
            break (r, f);
        }
        if since.elapsed() > Duration::from_secs(60) {
            let (_, log) = d.get("/api/webhooks/deliveries").await;
            let (_, st) = d.get("/api/status").await;
            panic!("deliveries: {all:?}\nlog: {log}\nstatus: {st}");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    for (headers, body) in [&raised, &finished] {
        let h = |k: &str| headers.get(k).unwrap().to_str().unwrap().to_string();
        let ts: i64 = h("webhook-timestamp").parse().unwrap();
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs() as i64;
        assert!(motorlab_server::webhook::verify(
            SECRET,
            &h("webhook-id"),
            ts,
            body.as_bytes(),
            &h("webhook-signature"),
            now,
            300
        ));
    }
    let alarm: Value = serde_json::from_str(&raised.1).unwrap();
    assert_eq!(alarm["data"]["side"], "upper");
    // default.toml raises after two samples outside the band: 3.005 s.
    assert_eq!(alarm["data"]["t_s"], 3.005);
    // The alarm clears after the run ended; its clearing names the raise it ends.
    let since = Instant::now();
    let cleared = loop {
        let all = got.lock().unwrap().clone();
        if let Some(c) = all.iter().find_map(|(_, b)| {
            serde_json::from_str::<Value>(b)
                .ok()
                .filter(|v| v["type"] == "alarm.cleared" && v["data"]["detector"] == "band")
        }) {
            break c;
        }
        assert!(
            since.elapsed() < Duration::from_secs(60),
            "no clearing: {all:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(cleared["data"]["raised_experiment_id"], id, "{cleared}");
    assert_eq!(
        cleared["data"]["raised_tick"], alarm["data"]["tick"],
        "{cleared}"
    );
    let fin: Value = serde_json::from_str(&finished.1).unwrap();
    assert_eq!(fin["data"]["state"], "finished");
    assert_eq!(fin["data"]["score"]["faults"][0]["delay_s"], 0.005);
    let (_, log) = d.get("/api/webhooks/deliveries").await;
    assert!(
        log["items"]
            .as_array()
            .unwrap()
            .iter()
            .all(|x| x["state"] == "delivered"),
        "{log}"
    );
    d.server.shutdown().await.unwrap();
}

// The paper's threshold calibration: fault-free runs, a proposed band around the
// residual's extremes; applying it is a separate request, and with it a fault-free
// run raises nothing while the abrupt fault is still caught. The simulated card
// restarts its noise with every experiment, so the runs that check the band are on
// other noise seeds (daemons of their own): with the calibration's own seed they
// would repeat its runs sample for sample, and pass whatever the band.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn calibration_proposes_a_band_and_applies_it_on_request() {
    let d = daemon("").await;
    let (status, cal) = d
        .post(
            "/api/calibrations",
            r#"{"runs": 3, "duration_s": 5, "margin": 0.5}"#,
        )
        .await;
    assert_eq!(status, 201, "{cal}");
    let id = cal["id"].as_u64().unwrap();
    let since = Instant::now();
    let cal = loop {
        let (_, c) = d.get(&format!("/api/calibrations/{id}")).await;
        if c["state"] != "running" {
            break c;
        }
        assert!(since.elapsed() < Duration::from_secs(120), "{c}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(cal["state"], "finished", "{cal}");
    let p = &cal["proposal"];
    let (lo, hi) = (p["lower"].as_f64().unwrap(), p["upper"].as_f64().unwrap());
    let (rmin, rmax) = (
        p["residual_min"].as_f64().unwrap(),
        p["residual_max"].as_f64().unwrap(),
    );
    assert!(lo < rmin && rmin < rmax && rmax < hi, "{p}");
    // The residual's extremes come from the runs' recorded samples after settling.
    let mut seen = (f64::INFINITY, f64::NEG_INFINITY);
    for e in cal["experiments"].as_array().unwrap() {
        let (_, s) = d.get(&format!("/api/experiments/{e}/samples")).await;
        for x in s["samples"].as_array().unwrap() {
            if x["t_s"].as_f64().unwrap() >= cal["settle_s"].as_f64().unwrap()
                && let Some(r) = x["r"].as_f64()
            {
                seen = (seen.0.min(r), seen.1.max(r));
            }
        }
    }
    assert_eq!(seen, (rmin, rmax));
    // Not applied until asked.
    let (_, band) = d.get("/api/residual").await;
    assert_eq!(band["lower"], -0.05);
    let (status, _) = d.post(&format!("/api/calibrations/{id}/apply"), "").await;
    assert_eq!(status, 200);
    let (_, band) = d.get("/api/residual").await;
    assert_eq!(
        (band["lower"].as_f64(), band["upper"].as_f64()),
        (Some(lo), Some(hi))
    );

    let (status, err) = d.post("/api/calibrations", r#"{"runs": 0}"#).await;
    assert_eq!((status, err["field"].as_str()), (422, Some("runs")));
    let first = cal["experiments"][0].as_i64().unwrap();
    let (_, calibration_run) = d.get(&format!("/api/experiments/{first}/samples")).await;
    d.server.shutdown().await.unwrap();

    let band = json!({"lower": lo, "upper": hi}).to_string();
    for seed in 1..=3 {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
        let text = std::fs::read_to_string(&path)
            .unwrap()
            .replacen("[loop]", "[loop]\npace = \"free\"", 1)
            .replacen("seed = 0", &format!("seed = {seed}"), 1);
        let d = daemon_with(motorlab_config::parse(&text, &path).unwrap()).await;
        let r = d
            .http
            .put(format!("{}/api/residual", d.base))
            .header("content-type", "application/json")
            .body(band.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 200);
        for (faults, alarms) in [
            (json!([]), 0),
            (
                json!([{"kind": "abrupt", "target": "sensor", "start_s": 3.0, "magnitude": 0.5}]),
                1,
            ),
        ] {
            let (_, e) = d
                .post(
                    "/api/experiments",
                    &json!({"duration_s": 5.0, "faults": faults}).to_string(),
                )
                .await;
            let done = d.wait_final(e["id"].as_i64().unwrap()).await;
            assert_eq!(
                done["score"]["alarms"].as_array().unwrap().len(),
                alarms,
                "seed {seed}: {done}"
            );
        }
        // Not the calibration's noise: its fault-free run's residual is another.
        let (_, checked) = d.get("/api/experiments/1/samples").await;
        let residuals = |v: &Value| -> Vec<Option<f64>> {
            v["samples"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x["r"].as_f64())
                .collect()
        };
        assert_ne!(
            residuals(&checked),
            residuals(&calibration_run),
            "seed {seed}"
        );
        d.server.shutdown().await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_are_prometheus_text_and_cors_is_closed() {
    let d = daemon("").await;
    d.wait_for("/api/status", |st| {
        st["loop"]["loop_tick"].as_u64() >= Some(1)
    })
    .await;
    let r = d
        .http
        .get(format!("{}/metrics", d.base))
        .send()
        .await
        .unwrap();
    assert!(
        r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/plain")
    );
    let text = r.text().await.unwrap();
    for name in [
        "motorlab_loop_ticks_total",
        "motorlab_loop_overruns_total",
        "motorlab_loop_sample_drops_total",
        "motorlab_loop_wakeup_latency_seconds{quantile=\"0.99\"}",
        "motorlab_alarms_raised_total",
        "motorlab_ws_clients",
        "motorlab_webhook_deliveries_total{outcome=\"delivered\"}",
    ] {
        assert!(
            text.lines().any(|l| l.starts_with(name)),
            "{name} missing in\n{text}"
        );
    }
    let ticks: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("motorlab_loop_ticks_total "))
        .unwrap()
        .parse()
        .unwrap();
    assert!(ticks > 0.0);
    // No CORS headers unless origins are configured: a browser on another origin is refused.
    let r = d
        .http
        .get(format!("{}/api/status", d.base))
        .header("origin", "http://elsewhere.example")
        .send()
        .await
        .unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());
    // A page from another origin may not open the stream.
    let mut req = tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(
        format!("ws://{}/ws", d.server.addr),
    )
    .unwrap();
    req.headers_mut()
        .insert("origin", "http://elsewhere.example".parse().unwrap());
    assert!(tokio_tungstenite::connect_async(req).await.is_err());
    d.server.shutdown().await.unwrap();
}

// Every path and method the OpenAPI document lists is served (not the fallback 404),
// and answers one of the statuses it documents.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_openapi_document_matches_what_is_served() {
    let d = daemon("").await;
    let (status, doc) = d.get("/api/openapi.json").await;
    assert_eq!(status, 200);
    assert_eq!(doc["openapi"], "3.1.0");
    let paths = doc["paths"].as_object().unwrap();
    assert!(paths.len() >= 15, "{}", paths.len());
    for (path, ops) in paths {
        let concrete = path.replace("{id}", "1");
        for (method, op) in ops.as_object().unwrap() {
            let m = reqwest::Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
            let r = d
                .http
                .request(m, format!("{}{concrete}", d.base))
                .header("content-type", "application/json")
                .body(if method == "get" || method == "delete" {
                    ""
                } else {
                    "{}"
                })
                .send()
                .await
                .unwrap();
            let code = r.status().as_u16().to_string();
            let body = r.text().await.unwrap_or_default();
            assert!(
                !body.contains("no such endpoint"),
                "{method} {path}: not served"
            );
            assert!(
                op["responses"].get(&code).is_some(),
                "{method} {path}: answered {code}, documented {:?}: {body}",
                op["responses"]
                    .as_object()
                    .unwrap()
                    .keys()
                    .collect::<Vec<_>>()
            );
        }
    }
    d.server.shutdown().await.unwrap();
}

// `[loop] max_voltage_v` caps what an experiment may ask for, below the card's range.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn experiments_above_max_voltage_are_refused() {
    let d = daemon_with(default_with_loop_keys(
        "max_voltage_v = 7.0\npace = \"free\"",
    ))
    .await;
    let (status, err) = d
        .post(
            "/api/experiments",
            r#"{"duration_s": 1, "voltage_v": 8, "faults": []}"#,
        )
        .await;
    assert_eq!(
        (status, err["field"].as_str()),
        (422, Some("voltage_v")),
        "{err}"
    );
    assert!(
        err["message"]
            .as_str()
            .unwrap()
            .contains("max_voltage_v = 7")
    );
    let (status, _) = d
        .post(
            "/api/experiments",
            r#"{"duration_s": 1, "voltage_v": 7, "faults": []}"#,
        )
        .await;
    assert_eq!(status, 201);
    d.server.shutdown().await.unwrap();
}

// The loop trips (over-speed) while the daemon runs: health says so, the output is at
// 0 V, experiments are refused with a reason, and the daemon still shuts down cleanly.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tripped_loop_is_reported_and_refuses_experiments() {
    let d = daemon_with(default_with_loop_keys("max_speed_rad_s = 2.0")).await;
    let since = Instant::now();
    let health = loop {
        let (status, h) = d.get("/api/health").await;
        if status == 503 {
            break h;
        }
        assert!(
            since.elapsed() < Duration::from_secs(60),
            "never tripped: {h}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert!(
        health["reason"].as_str().unwrap().contains("over-speed"),
        "{health}"
    );
    let (_, st) = d.get("/api/status").await;
    assert_eq!(st["mode"], "stopped");
    assert_eq!(st["loop"]["output_v"], 0.0);
    let (status, err) = d
        .post("/api/experiments", r#"{"duration_s": 1, "faults": []}"#)
        .await;
    assert_eq!(
        (status, err["error"].as_str()),
        (409, Some("loop_stopped")),
        "{err}"
    );
    d.server.shutdown().await.unwrap();
}

// With --web-dir the dashboard's files are served (/ is its index.html), unknown API
// paths stay JSON errors; a directory without index.html is refused at start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_web_dir_is_served_and_a_missing_build_is_refused() {
    let web = tempfile::tempdir().unwrap();
    std::fs::write(
        web.path().join("index.html"),
        "<!doctype html><title>dash</title>",
    )
    .unwrap();
    std::fs::create_dir(web.path().join("assets")).unwrap();
    std::fs::write(web.path().join("assets/app.js"), "console.log(1)").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let start = |web_dir: std::path::PathBuf, storage: std::path::PathBuf| {
        motorlab_server::start(
            setup(""),
            motorlab_server::RunOptions {
                listen: Some("127.0.0.1:0".parse().unwrap()),
                storage_dir: Some(storage),
                web_dir: Some(web_dir),
            },
        )
    };
    let empty = tempfile::tempdir().unwrap();
    let err = start(empty.path().to_path_buf(), dir.path().to_path_buf())
        .await
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("no index.html") && err.contains("npm run build"),
        "{err}"
    );

    let server = start(web.path().to_path_buf(), dir.path().to_path_buf())
        .await
        .unwrap();
    let base = format!("http://{}", server.addr);
    let get = |p: &str| reqwest::get(format!("{base}{p}"));
    let r = get("/").await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(r.text().await.unwrap().contains("<title>dash</title>"));
    let r = get("/assets/app.js").await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let r = get("/api/nothing").await.unwrap();
    assert_eq!(r.status().as_u16(), 404);
    assert_eq!(r.json::<Value>().await.unwrap()["error"], "not_found");
    assert_eq!(get("/api/status").await.unwrap().status().as_u16(), 200);
    server.shutdown().await.unwrap();
}

// The dashboard is in the binary: / is its page, and every asset the page names is
// served with its type. No file is fetched from anywhere but the daemon.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_embedded_dashboard_is_served() {
    let d = daemon("").await;
    let r = d.http.get(format!("{}/", d.base)).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(
        r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/html")
    );
    let page = r.text().await.unwrap();
    assert!(page.contains("data-testid=\"ws-state\""), "{page}");
    assert!(
        !page.contains("http://") && !page.contains("https://"),
        "an external reference: {page}"
    );
    let assets: Vec<&str> = page
        .split('"')
        .filter(|p| p.starts_with("/assets/"))
        .collect();
    assert!(assets.iter().any(|a| a.ends_with(".js")), "{page}");
    for a in assets {
        let r = d.http.get(format!("{}{a}", d.base)).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200, "{a}");
        let ty = r.headers()["content-type"].to_str().unwrap().to_string();
        assert!(
            (a.ends_with(".js") && ty.starts_with("text/javascript"))
                || (a.ends_with(".css") && ty.starts_with("text/css")),
            "{a}: {ty}"
        );
    }
    let r = d
        .http
        .get(format!("{}/nothing.html", d.base))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 404);
    d.server.shutdown().await.unwrap();
}

// Every experiment keeps what is needed to reproduce it: the whole configuration,
// the design as `motorlab model --json` prints it, the thresholds in force, the
// schedule and the software version.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_experiment_records_its_provenance() {
    let d = daemon("").await;
    let r = d
        .http
        .put(format!("{}/api/residual", d.base))
        .header("content-type", "application/json")
        .body(r#"{"lower": -0.07, "upper": 0.08}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let (_, e) = d
        .post("/api/experiments", r#"{"duration_s": 2, "faults": []}"#)
        .await;
    let id = e["id"].as_i64().unwrap();
    d.wait_final(id).await;
    let p = d.server.daemon.store.provenance(id).unwrap().unwrap();
    // The design, against scipy's for the same motor, period and poles
    // (crates/fdd/tests/reference/make_reference.py), not against the code that
    // wrote it.
    let reference: Value = serde_json::from_str(
        &std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../fdd/tests/reference/designs.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let scipy = reference
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "paper_s_-15_-115")
        .unwrap();
    assert_eq!(p["config"]["motor"], scipy["motor"], "the same motor");
    for key in [
        "A",
        "B",
        "C",
        "Ad",
        "Bd",
        "L",
        "plant_poles_s",
        "observer_poles_z",
        "sensor_bias_gain",
    ] {
        if key.ends_with("poles_s") || key.ends_with("poles_z") {
            assert_close(
                &sorted_pairs(&p["design"][key]),
                &sorted_pairs(&scipy[key]),
                key,
            );
        } else {
            assert_close(&p["design"][key], &scipy[key], key);
        }
    }
    assert_eq!(p["thresholds"]["lower"], -0.07);
    assert_eq!(p["thresholds"]["upper"], 0.08);
    assert_eq!(p["schedule"]["duration_s"], 2);
    assert_eq!(p["config"]["loop"]["period_s"], 0.005);
    assert_eq!(p["software"]["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(p["card"]["kind"], "sim");
    d.server.shutdown().await.unwrap();
}

/// Numbers, or nested arrays of them, equal to 1e-9 relative (1e-12 absolute).
fn assert_close(got: &Value, want: &Value, what: &str) {
    match (got, want) {
        (Value::Array(g), Value::Array(w)) => {
            assert_eq!(g.len(), w.len(), "{what}: {got} vs {want}");
            for (g, w) in g.iter().zip(w) {
                assert_close(g, w, what);
            }
        }
        _ => {
            let (g, w) = (got.as_f64().unwrap(), want.as_f64().unwrap());
            assert!(
                (g - w).abs() <= 1e-12 + 1e-9 * w.abs(),
                "{what}: {got} vs scipy's {want}"
            );
        }
    }
}

/// Complex numbers (`[re, im]` pairs) in order of real, then imaginary part.
fn sorted_pairs(v: &Value) -> Value {
    let mut pairs: Vec<(f64, f64)> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
        .collect();
    pairs.sort_by(|a, b| a.partial_cmp(b).unwrap());
    json!(pairs.iter().map(|&(re, im)| [re, im]).collect::<Vec<_>>())
}

// Monitoring time restarts at an experiment's end, on the loop's own tick: the
// first sample after an accelerated run is at t = 0 of monitoring. (The manager,
// which learns of the end later, used to set it: the ticks in between were timed
// from the monitoring before the run.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn monitoring_time_counts_from_the_end_of_an_experiment() {
    let d = daemon("").await;
    let url = d.base.replacen("http://", "ws://", 1) + "/ws";
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    let frames: Arc<Mutex<Vec<Value>>> = Arc::default();
    let into = Arc::clone(&frames);
    let reader = tokio::spawn(async move {
        while let Some(Ok(m)) = ws.next().await {
            if let Message::Text(t) = m {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["type"] == "samples" {
                    into.lock().unwrap().push(v);
                }
            }
        }
    });
    let done = d.run(json!({"duration_s": 2.0})).await;
    assert_eq!(done["state"], "finished", "{done}");
    let id = done["id"].as_i64().unwrap();
    // The run's last tick, then the t_s the stream gave the tick after it.
    let (last, first_after) = common::poll("the samples after the run", common::WAIT, async || {
        let got = frames.lock().unwrap().clone();
        let ticks = |f: &Value| {
            let first = f["first_tick"].as_u64().unwrap();
            let n = f["t_s"].as_array().unwrap().len() as u64;
            (first, n)
        };
        let last = got
            .iter()
            .filter(|f| f["experiment_id"] == id)
            .map(|f| {
                let (first, n) = ticks(f);
                first + n - 1
            })
            .max()
            .ok_or("no sample of the run yet")?;
        let after = got
            .iter()
            .filter(|f| f["experiment_id"].is_null())
            .find_map(|f| {
                let (first, n) = ticks(f);
                (first..first + n)
                    .contains(&(last + 1))
                    .then(|| f["t_s"][(last + 1 - first) as usize].as_f64().unwrap())
            })
            .ok_or("no sample after the run yet")?;
        Ok::<_, String>((last, after))
    })
    .await;
    reader.abort();
    assert_eq!(first_after, 0.0, "monitoring time at tick {}", last + 1);
}

// A sensor step still injected when a run ends: its removal is a change the
// default's CUSUM raises on, at the first monitoring tick, and the diagnosis sees
// the run's ticks before it (an experiment's end is no restart of the motor, unlike
// its start): a −0.5 rad/s sensor step.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_end_of_an_injected_step_is_diagnosed_from_the_run_before_it() {
    let d = daemon("").await;
    let missed = async || {
        let (_, s) = d.send("GET", "/api/status", None).await;
        s["loop"]["missed_periods"].as_u64().unwrap()
    };
    let missed_before = missed().await;
    let done = d
        .run(json!({"duration_s": 5.0, "faults": [
            {"kind": "abrupt", "target": "sensor", "start_s": 2.0, "magnitude": 0.5}
        ]}))
        .await;
    assert_eq!(done["state"], "finished", "{done}");
    let alarm = d
        .wait_status("/api/alarms?limit=50", |_, page| {
            page["items"].as_array().is_some_and(|items| {
                items.iter().any(|a| {
                    a["experiment_id"].is_null()
                        && a["side"] == "lower"
                        && a["diagnosis"].is_object()
                })
            })
        })
        .await["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["experiment_id"].is_null() && a["side"] == "lower")
        .unwrap()
        .clone();
    let x = &alarm["diagnosis"];
    assert_eq!(x["kind"], "abrupt", "{alarm}");
    // Which of sensor and actuator shows in the ticks after the raise. A window is
    // cut at a missed period (a gap would shift every signature), so when the
    // monitoring loop, not real-time here, skipped one on a loaded machine, fewer
    // ticks may leave it ambiguous; never the actuator.
    if missed().await == missed_before {
        assert_eq!(x["target"], "sensor", "{alarm}");
    } else {
        assert_ne!(x["target"], "actuator", "{alarm}");
    }
    let m = x["magnitude"].as_f64().unwrap();
    assert!((m + 0.5).abs() < 0.05, "{alarm}");
}
