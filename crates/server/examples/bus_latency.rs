//! How soon after an alarm an independent NATS subscriber has it: a nats-server
//! (Debian's, on loopback ports, JetStream on) and a daemon on the simulated card
//! with `[nats]` and a webhook receiver on 127.0.0.1 run the paper's intermittent
//! scenario RUNS times (24 alarm transitions each with config/default.toml's band
//! and two detectors). For every `alarm.raised` and `alarm.cleared` on
//! `motorlab.*.alarm`, latency = the time nats-py received it − the alarm's
//! `data.unix_ms` (the moment the daemon's hub took the event from the loop). The
//! peers in the same run, measured the same way: the same alarms' frames on a
//! WebSocket client, and their webhooks' first attempts.
//!
//! Key decision: the loop is paced (`pace = "periodic"`, the shipped default: a
//! run takes its 10 s), not accelerated as in `webhook_latency`. The bus sends the
//! outbox's events one at a time, each after the stream acknowledged the one
//! before; unpaced, a run's transitions and diagnoses (seconds apart on the bench)
//! come within a few milliseconds of wall time, so each alarm would wait behind the
//! commits and acknowledgements of the ones before it, a queue a bench never builds
//! (its pulses are 2 s apart). `--free` runs it unpaced all the same, to see that
//! queue.
//!
//! `cargo run --release -p motorlab-server --example bus_latency -- [RUNS] [--free]`
//! (default 6 runs, about a minute paced).

#[path = "support/latency.rs"]
mod latency;

use latency::{
    Figures, daemon, hook_latencies, hook_receiver, intermittent_runs, summary, wait_until,
    ws_alarm_latencies,
};
use motorlab_testkit::nats::{Auth, NatsServer, Subscriber};
use serde_json::Value;

/// Webhook and bus event types that are alarm transitions, as the WebSocket's
/// `alarm` frames are.
const TRANSITIONS: [&str; 2] = ["alarm.raised", "alarm.cleared"];

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let free = args.iter().any(|a| a == "--free");
    let runs: usize = args
        .iter()
        .find_map(|a| a.parse().ok())
        .unwrap_or(6)
        .clamp(1, 1000);

    // The server and the independent subscriber: blocking starts, each bounded by
    // the testkit's ready timeout.
    let nats = tokio::task::block_in_place(NatsServer::start);
    let bus_sub = tokio::task::block_in_place(|| {
        Subscriber::start(&nats.url(), "motorlab.*.alarm", &Auth::None)
    });

    let (hook, arrivals) = hook_receiver().await;
    let (server, _dir) = daemon(
        &hook,
        free,
        &format!("\n[nats]\nurl = \"{}\"\nbench = \"bench-1\"\n", nats.url()),
    )
    .await;
    let http = reqwest::Client::new();
    let base = format!("http://{}", server.addr);
    let status = async || -> Value {
        http.get(format!("{base}/api/status"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap()
    };
    // The first alarm must not wait for the connection or the stream's creation.
    wait_until("the bus connected and its stream ready", async || {
        let bus = status().await["bus"].clone();
        bus["state"] == "connected" && bus["stream_ready"] == true
    })
    .await;

    let ws_alarms = ws_alarm_latencies(&server).await;
    let started = std::time::Instant::now();
    intermittent_runs(&http, &base, runs).await;
    let experiments_s = started.elapsed().as_secs_f64();
    let expected = ws_alarms.lock().unwrap().len();
    let bus_transitions = |messages: &[Value]| {
        messages
            .iter()
            .filter(|m| {
                m["data"]["type"]
                    .as_str()
                    .is_some_and(|t| TRANSITIONS.contains(&t))
            })
            .count()
    };
    wait_until(
        "the last alarms on the bus and at the webhook",
        async || {
            let bus = status().await["bus"].clone();
            bus["pending_events"] == 0
                && bus_transitions(&bus_sub.received()) >= expected
                && arrivals.lock().unwrap().len() >= expected
        },
    )
    .await;

    println!(
        "{runs} intermittent runs ({}), {experiments_s:.1} s; nats-server at {}",
        if free { "unpaced" } else { "paced at 200 Hz" },
        nats.url()
    );
    let bus: Vec<f64> = bus_sub
        .received()
        .iter()
        .filter(|m| {
            m["data"]["type"]
                .as_str()
                .is_some_and(|t| TRANSITIONS.contains(&t))
        })
        .filter_map(|m| Some(m["recv_unix_ms"].as_f64()? - m["data"]["data"]["unix_ms"].as_f64()?))
        .collect();
    let hooks = hook_latencies(&arrivals);
    let bus = summary(
        "bus: nats-py subscriber on motorlab.*.alarm after the alarm",
        bus,
    );
    let ws = summary(
        "peer: the same alarms' WebSocket frames",
        ws_alarms.lock().unwrap().clone(),
    );
    let hook = summary("peer: webhook first attempt after the alarm", hooks);
    let ratio = |name: &str, a: Option<Figures>, b: Option<Figures>| {
        if let (Some(a), Some(b)) = (a, b) {
            println!(
                "ratio {name}: p50 {:.1}x, p99 {:.1}x",
                a.p50_ms / b.p50_ms,
                a.p99_ms / b.p99_ms
            );
        }
    };
    ratio("bus/WebSocket", bus, ws);
    ratio("bus/webhook", bus, hook);
    server.shutdown().await.unwrap();
}
