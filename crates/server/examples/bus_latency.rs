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

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use motorlab_testkit::nats::{Auth, NatsServer, Subscriber};
use serde_json::{Value, json};

/// The longest wait for any one condition (the bus connected, an experiment over,
/// the last deliveries): a bound, never a pause.
const WAIT: Duration = Duration::from_secs(60);
/// How often a wait looks again.
const POLL: Duration = Duration::from_millis(10);
/// Webhook and bus event types that are alarm transitions, as the WebSocket's
/// `alarm` frames are.
const TRANSITIONS: [&str; 2] = ["alarm.raised", "alarm.cleared"];

fn now_ms() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
        * 1000.0
}

/// A measure's figures, in milliseconds.
#[derive(Clone, Copy)]
struct Figures {
    p50_ms: f64,
    p99_ms: f64,
}

/// Prints one line for a measure (nearest-rank percentiles) and returns them;
/// `None` when nothing arrived.
fn summary(name: &str, mut v: Vec<f64>) -> Option<Figures> {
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
async fn wait_until(what: &str, mut done: impl AsyncFnMut() -> bool) {
    let since = Instant::now();
    while !done().await {
        assert!(since.elapsed() < WAIT, "{what}: not within {WAIT:?}");
        tokio::time::sleep(POLL).await;
    }
}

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
    let mut text = std::fs::read_to_string(&path).unwrap();
    if free {
        text = text.replacen("[loop]", "[loop]\npace = \"free\"", 1);
    }
    let text = format!(
        "{text}\n[[webhooks]]\nurl = \"{hook}\"\nsecret = \"whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw\"\nevents = [\"alarm.raised\", \"alarm.cleared\"]\n\
         \n[nats]\nurl = \"{}\"\nbench = \"bench-1\"\n",
        nats.url()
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

    let schedule = motorlab_fdd::Scenario::Intermittent.schedule();
    let started = Instant::now();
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
    let hooks: Vec<f64> = arrivals
        .lock()
        .unwrap()
        .iter()
        .filter_map(|(v, t)| v["data"]["unix_ms"].as_f64().map(|u| t - u))
        .collect();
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
