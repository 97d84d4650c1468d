//! How soon after an alarm its webhook's first attempt arrives: a daemon on the
//! simulated card (experiments accelerated) with a webhook receiver on 127.0.0.1 runs
//! the paper's intermittent scenario N times (6 alarm transitions each). For every
//! `alarm.*` delivery, latency = arrival at the receiver − the alarm's `unix_ms` (the
//! moment the daemon's hub took the event from the loop). The peer in the same run:
//! the same alarms' frames on a WebSocket client, measured the same way.
//!
//! `cargo run --release -p motorlab-server --example webhook_latency -- [RUNS]`

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::{Value, json};

fn now_ms() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
        * 1000.0
}

fn summary(name: &str, mut v: Vec<f64>) {
    v.sort_by(f64::total_cmp);
    let pct = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    println!(
        "{name}: {} alarms, p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        v.len(),
        pct(0.5),
        pct(0.99),
        v[v.len() - 1]
    );
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let runs: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(20);
    let arrivals: Arc<Mutex<Vec<(Value, f64)>>> = Arc::default();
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

    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text =
        std::fs::read_to_string(&path)
            .unwrap()
            .replacen("[loop]", "[loop]\npace = \"free\"", 1);
    let text = format!(
        "{text}\n[[webhooks]]\nurl = \"{hook}\"\nsecret = \"whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw\"\nevents = [\"alarm.raised\", \"alarm.cleared\"]\n"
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

    let http = reqwest::Client::new();
    let base = format!("http://{}", server.addr);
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
        loop {
            let e: Value = http
                .get(format!("{base}/api/experiments/{id}"))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            if e["state"] != "queued" && e["state"] != "running" {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
    let since = Instant::now();
    while arrivals.lock().unwrap().len() < runs * 6 && since.elapsed() < Duration::from_secs(10) {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let hooks: Vec<f64> = arrivals
        .lock()
        .unwrap()
        .iter()
        .filter_map(|(v, t)| v["data"]["unix_ms"].as_f64().map(|u| t - u))
        .collect();
    summary("webhook first attempt after the alarm", hooks);
    summary(
        "the same alarms' WebSocket frames (peer)",
        ws_alarms.lock().unwrap().clone(),
    );
    server.shutdown().await.unwrap();
}
