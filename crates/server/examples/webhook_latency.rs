//! How soon after an alarm its webhook's first attempt arrives: a daemon on the
//! simulated card (experiments accelerated) with a webhook receiver on 127.0.0.1 runs
//! the paper's intermittent scenario N times (24 alarm transitions each with
//! config/default.toml's band and two detectors). For every
//! `alarm.*` delivery, latency = arrival at the receiver − the alarm's `unix_ms` (the
//! moment the daemon's hub took the event from the loop). The peer in the same run:
//! the same alarms' frames on a WebSocket client, measured the same way.
//!
//! `cargo run --release -p motorlab-server --example webhook_latency -- [RUNS]`

#[path = "support/latency.rs"]
mod latency;

use latency::{
    daemon, hook_latencies, hook_receiver, intermittent_runs, summary, wait_until,
    ws_alarm_latencies,
};

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let runs: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(20);
    let (hook, arrivals) = hook_receiver().await;
    let (server, _dir) = daemon(&hook, true, "").await;
    let ws_alarms = ws_alarm_latencies(&server).await;
    let http = reqwest::Client::new();
    let base = format!("http://{}", server.addr);
    intermittent_runs(&http, &base, runs).await;
    let expected = ws_alarms.lock().unwrap().len();
    wait_until("the last webhook deliveries", async || {
        arrivals.lock().unwrap().len() >= expected
    })
    .await;
    summary(
        "webhook first attempt after the alarm",
        hook_latencies(&arrivals),
    );
    summary(
        "the same alarms' WebSocket frames (peer)",
        ws_alarms.lock().unwrap().clone(),
    );
    server.shutdown().await.unwrap();
}
