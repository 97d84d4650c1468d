//! What the latency examples (`webhook_latency`, `bus_latency`) share: the clock,
//! the nearest-rank summary, a webhook receiver, a daemon on the shipped
//! configuration, a WebSocket client timing the alarm frames, and the runs.
//! Included by each example with `#[path]` (an example is a binary of its own).

#![allow(dead_code)]

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::{Value, json};

/// The longest wait for any one condition: a bound, never a pause.
pub const WAIT: Duration = Duration::from_secs(60);
/// How often a wait looks again.
pub const POLL: Duration = Duration::from_millis(10);

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
        * 1000.0
}

/// A measure's figures, in milliseconds.
#[derive(Clone, Copy)]
pub struct Figures {
    pub p50_ms: f64,
    pub p99_ms: f64,
}

/// Prints one line for a measure (nearest-rank percentiles) and returns them;
/// `None` when nothing arrived.
pub fn summary(name: &str, mut v: Vec<f64>) -> Option<Figures> {
    if v.is_empty() {
        println!("{name}: no alarms arrived");
        return None;
    }
    v.sort_by(f64::total_cmp);
    let pct = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    println!(
        "{name}: {} alarms, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        v.len(),
        pct(0.5),
        pct(0.99),
        v[v.len() - 1]
    );
    Some(Figures {
        p50_ms: pct(0.5),
        p99_ms: pct(0.99),
    })
}

/// Waits until `done` says so, at most [`WAIT`]; panics with `what` after that.
pub async fn wait_until(what: &str, mut done: impl AsyncFnMut() -> bool) {
    let since = Instant::now();
    while !done().await {
        assert!(since.elapsed() < WAIT, "{what}: not within {WAIT:?}");
        tokio::time::sleep(POLL).await;
    }
}

/// Every webhook body received, with when it arrived (Unix ms).
pub type Arrivals = Arc<Mutex<Vec<(Value, f64)>>>;

/// A webhook receiver on 127.0.0.1: its URL and what it got.
pub async fn hook_receiver() -> (String, Arrivals) {
    let arrivals: Arrivals = Arc::default();
    let sink = Arc::clone(&arrivals);
    let app = axum::Router::new().route(
        "/hook",
        axum::routing::post(move |body: String| {
            let sink = Arc::clone(&sink);
            async move {
                let t = now_ms();
                if let Ok(v) = serde_json::from_str::<Value>(&body) {
                    sink.lock().unwrap().push((v, t));
                }
                axum::http::StatusCode::NO_CONTENT
            }
        }),
    );
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let hook = format!("http://{}/hook", listener.local_addr().unwrap());
    tokio::spawn(async move { axum::serve(listener, app).await });
    (hook, arrivals)
}

/// Each arrival's latency after its alarm's `data.unix_ms`.
pub fn hook_latencies(arrivals: &Arrivals) -> Vec<f64> {
    arrivals
        .lock()
        .unwrap()
        .iter()
        .filter_map(|(v, t)| v["data"]["unix_ms"].as_f64().map(|u| t - u))
        .collect()
}

/// A daemon on config/default.toml (`free`: experiments unpaced) sending its
/// alarm transitions to `hook`, with `extra` appended; on 127.0.0.1, recording in
/// a temporary directory (kept with the daemon).
pub async fn daemon(
    hook: &str,
    free: bool,
    extra: &str,
) -> (motorlab_server::Server, tempfile::TempDir) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let mut text = std::fs::read_to_string(&path).unwrap();
    if free {
        text = text.replacen("[loop]", "[loop]\npace = \"free\"", 1);
    }
    let text = format!(
        "{text}\n[[webhooks]]\nurl = \"{hook}\"\nsecret = \"whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw\"\nevents = [\"alarm.raised\", \"alarm.cleared\"]\n{extra}"
    );
    let setup = motorlab_config::parse(&text, &path).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let server = motorlab_server::start(
        setup,
        motorlab_server::RunOptions {
            listen: Some("127.0.0.1:0".parse().unwrap()),
            storage_dir: Some(dir.path().to_path_buf()),
            web_dir: None,
        },
    )
    .await
    .unwrap();
    (server, dir)
}

/// A WebSocket client of `server`: each alarm frame's latency after its
/// `unix_ms`, as they come.
pub async fn ws_alarm_latencies(server: &motorlab_server::Server) -> Arc<Mutex<Vec<f64>>> {
    let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", server.addr))
        .await
        .unwrap();
    let ws_alarms: Arc<Mutex<Vec<f64>>> = Arc::default();
    let ws_sink = Arc::clone(&ws_alarms);
    tokio::spawn(async move {
        let mut ws = ws;
        while let Some(Ok(m)) = ws.next().await {
            let t = now_ms();
            if let Ok(text) = m.to_text()
                && let Ok(v) = serde_json::from_str::<Value>(text)
                && v["type"] == "alarm"
                && let Some(u) = v["unix_ms"].as_f64()
            {
                ws_sink.lock().unwrap().push(t - u);
            }
        }
    });
    ws_alarms
}

/// Runs the paper's intermittent scenario `runs` times on the daemon at `base`,
/// one after the other, each to its end.
pub async fn intermittent_runs(http: &reqwest::Client, base: &str, runs: usize) {
    let schedule = motorlab_fdd::Scenario::Intermittent.schedule();
    for _ in 0..runs {
        let r = http
            .post(format!("{base}/api/experiments"))
            // A body that is not declared JSON is refused (415).
            .header("content-type", "application/json")
            .body(json!({"duration_s": schedule.duration_s, "faults": schedule.faults}).to_string())
            .send()
            .await
            .unwrap();
        let id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        wait_until(&format!("experiment {id} to end"), async || {
            let e: Value = http
                .get(format!("{base}/api/experiments/{id}"))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            e["state"] != "queued" && e["state"] != "running"
        })
        .await;
    }
}
