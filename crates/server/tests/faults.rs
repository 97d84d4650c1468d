//! Fault tests of the daemon on real sockets on 127.0.0.1 (issue 4, "Fault tests"):
//!
//! - the webhook receiver is down while alarms happen and the daemon is restarted
//!   meanwhile: afterwards every alarm arrives, once per `webhook-id`, signed;
//! - WebSocket clients that stop reading: the reading client, the loop and the REST
//!   API are unaffected, and the daemon's memory stays bounded;
//! - a receiver that answers 500 and then recovers: the deliveries are retried with
//!   the same `webhook-id` and end delivered.
//!
//! The tests run one at a time (they measure the process's memory and the loop's
//! missed periods, which the others would disturb). Every wait is bounded in time
//! and so in polls.

use std::collections::{BTreeSet, HashMap, HashSet};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use axum::http::{HeaderMap, StatusCode};
use futures_util::StreamExt;
use motorlab_fdd::Scenario;
use serde_json::{Value, json};
use tokio::net::{TcpSocket, TcpStream};
use tokio::task::JoinHandle;
use tokio_tungstenite::WebSocketStream;
use tokio_tungstenite::tungstenite::Message;

mod common;

/// The Standard Webhooks example secret.
const SECRET: &str = "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw";

/// One test at a time: see the module documentation.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

// ---------------------------------------------------------------- the daemon

/// The default configuration (the simulated card), `free`: experiments unpaced,
/// plus `extra` TOML.
fn setup(free: bool, extra: &str) -> motorlab_config::Setup {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let mut text = std::fs::read_to_string(&path).expect("config/default.toml");
    if free {
        text = text.replacen("[loop]", "[loop]\npace = \"free\"", 1);
    }
    motorlab_config::parse(&format!("{text}\n{extra}"), &path).expect("the test configuration")
}

fn webhook_toml(url: &str) -> String {
    // The alarms' raises and clearings, as the WebSocket has them (not their
    // diagnoses), and the experiments' ends.
    format!(
        "[[webhooks]]\nurl = \"{url}\"\nsecret = \"{SECRET}\"\nevents = [\"alarm.raised\", \"alarm.cleared\", \"experiment.finished\"]\n"
    )
}

/// A daemon started on 127.0.0.1:0 and an HTTP client for it.
struct Lab {
    server: motorlab_server::Server,
    base: String,
    http: reqwest::Client,
}

async fn lab(setup: motorlab_config::Setup, storage: &Path) -> Lab {
    // The daemon's log, shown for a failing test.
    let _ = tracing_subscriber::fmt().with_test_writer().try_init();
    let server = motorlab_server::start(
        setup,
        motorlab_server::RunOptions {
            listen: Some("127.0.0.1:0".parse().expect("address")),
            storage_dir: Some(storage.to_path_buf()),
            web_dir: None,
        },
    )
    .await
    .expect("the daemon starts");
    Lab {
        base: format!("http://{}", server.addr),
        server,
        http: reqwest::Client::builder()
            .timeout(Duration::from_secs(60))
            .build()
            .expect("HTTP client"),
    }
}

impl Lab {
    async fn get(&self, path: &str) -> Value {
        let r = self
            .http
            .get(format!("{}{path}", self.base))
            .send()
            .await
            .unwrap_or_else(|e| panic!("GET {path}: {e}"));
        assert!(r.status().is_success(), "GET {path}: {}", r.status());
        r.json().await.unwrap_or_else(|e| panic!("GET {path}: {e}"))
    }

    /// Posts an experiment; its id.
    async fn experiment(&self, body: Value) -> i64 {
        let r = self
            .http
            .post(format!("{}/api/experiments", self.base))
            .json(&body)
            .send()
            .await
            .expect("POST /api/experiments");
        assert_eq!(r.status().as_u16(), 201, "POST /api/experiments {body}");
        let created: Value = r.json().await.expect("the created experiment");
        created["id"].as_i64().expect("an id")
    }

    /// The experiment once it is neither queued nor running (≤ 120 s, a failure bound).
    async fn wait_final(&self, id: i64) -> Value {
        common::poll(
            &format!("experiment {id} to end"),
            common::WAIT,
            async || {
                let e = self.get(&format!("/api/experiments/{id}")).await;
                match e["state"].as_str() {
                    Some("queued" | "running") => Err(e.to_string()),
                    _ => Ok(e),
                }
            },
        )
        .await
    }

    /// The whole delivery log (newest first).
    async fn deliveries(&self) -> Vec<Value> {
        let log = self.get("/api/webhooks/deliveries?limit=500").await;
        log["items"].as_array().expect("items").clone()
    }
}

// ---------------------------------------------------------------- the receiver

/// One request the receiver got, and what it answered.
#[derive(Debug, Clone)]
struct Hit {
    id: String,
    timestamp: String,
    signature: String,
    body: String,
    answered: u16,
}

impl Hit {
    fn json(&self) -> Value {
        serde_json::from_str(&self.body).unwrap_or(Value::Null)
    }

    fn verifies(&self) -> bool {
        let Ok(ts) = self.timestamp.parse::<i64>() else {
            return false;
        };
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_secs() as i64);
        motorlab_server::webhook::verify(
            SECRET,
            &self.id,
            ts,
            self.body.as_bytes(),
            &self.signature,
            now,
            300,
        )
    }
}

/// A webhook receiver on `addr`: records every POST to `/hook`; answers 500 to the
/// first `fail_first` requests of each `webhook-id` and 204 after that.
struct Receiver {
    url: String,
    hits: Arc<Mutex<Vec<Hit>>>,
    task: JoinHandle<()>,
}

impl Receiver {
    async fn start(addr: SocketAddr, fail_first: usize) -> Receiver {
        // SO_REUSEADDR, and a few tries: the reserved port may linger in TIME_WAIT.
        let since = Instant::now();
        let listener = loop {
            let socket = TcpSocket::new_v4().expect("socket");
            socket.set_reuseaddr(true).expect("SO_REUSEADDR");
            match socket.bind(addr).and_then(|()| socket.listen(128)) {
                Ok(l) => break l,
                Err(e) => {
                    assert!(
                        since.elapsed() < Duration::from_secs(5),
                        "cannot bind the receiver on {addr}: {e}"
                    );
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        };
        let addr = listener.local_addr().expect("receiver address");
        let hits: Arc<Mutex<Vec<Hit>>> = Arc::default();
        let store = Arc::clone(&hits);
        let app = axum::Router::new().route(
            "/hook",
            axum::routing::post(move |headers: HeaderMap, body: String| {
                let store = Arc::clone(&store);
                async move {
                    let h = |k: &str| {
                        headers
                            .get(k)
                            .and_then(|v| v.to_str().ok())
                            .unwrap_or("")
                            .to_string()
                    };
                    let id = h("webhook-id");
                    let mut hits = store.lock().expect("receiver log");
                    let seen = hits.iter().filter(|x| x.id == id).count();
                    let answer = if seen < fail_first {
                        StatusCode::INTERNAL_SERVER_ERROR
                    } else {
                        StatusCode::NO_CONTENT
                    };
                    hits.push(Hit {
                        id,
                        timestamp: h("webhook-timestamp"),
                        signature: h("webhook-signature"),
                        body,
                        answered: answer.as_u16(),
                    });
                    answer
                }
            }),
        );
        let task = tokio::spawn(async move {
            let _ = axum::serve(listener, app).await;
        });
        Receiver {
            url: format!("http://{addr}/hook"),
            hits,
            task,
        }
    }

    fn hits(&self) -> Vec<Hit> {
        self.hits.lock().expect("receiver log").clone()
    }
}

impl Drop for Receiver {
    fn drop(&mut self) {
        self.task.abort();
    }
}

// ---------------------------------------------------------------- WebSocket helpers

/// Records the `alarm` frames of a WebSocket until the server closes it (≤ 60 s).
fn record_alarms(
    mut ws: WebSocketStream<
        impl tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
    >,
) -> Arc<Mutex<Vec<Value>>> {
    let alarms: Arc<Mutex<Vec<Value>>> = Arc::default();
    let store = Arc::clone(&alarms);
    tokio::spawn(async move {
        let since = Instant::now();
        while since.elapsed() < Duration::from_secs(60) {
            let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(10), ws.next()).await
            else {
                break;
            };
            if let Message::Text(t) = m {
                let v: Value = serde_json::from_str(&t).unwrap_or(Value::Null);
                if v["type"] == "alarm" {
                    store.lock().expect("alarm log").push(v);
                }
            }
        }
    });
    alarms
}

/// A WebSocket client on a socket with a tiny receive buffer, so that a client that
/// does not read stalls the server's sends within a few kilobytes.
async fn stalled_client(addr: SocketAddr) -> WebSocketStream<TcpStream> {
    let socket = TcpSocket::new_v4().expect("socket");
    socket.set_recv_buffer_size(2048).expect("SO_RCVBUF");
    let stream = socket.connect(addr).await.expect("connect");
    let (ws, _) = tokio_tungstenite::client_async(format!("ws://{addr}/ws"), stream)
        .await
        .expect("WebSocket handshake");
    ws
}

/// This process's resident set (KiB): the daemon runs in it.
fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .expect("/proc/self/status")
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS")
}

/// `(experiment_id, loop tick, state)` of an alarm frame or webhook's data.
fn alarm_key(v: &Value) -> (i64, u64, String) {
    (
        v["experiment_id"].as_i64().unwrap_or(-1),
        v["tick"].as_u64().unwrap_or(u64::MAX),
        v["state"].as_str().unwrap_or("?").to_string(),
    )
}

// ---------------------------------------------------------------- 1. receiver down

// The receiver is down (connections refused) while two experiments raise and clear
// alarms; the daemon is shut down with those deliveries pending and failed once or
// more, the receiver comes up on the same port, a new daemon on the same storage
// delivers everything: each webhook-id exactly once, signed, every alarm of the
// experiments (as the WebSocket saw them) among them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn alarms_survive_a_dead_receiver_and_a_restart_and_arrive_once() {
    let _serial = SERIAL.lock().await;
    let t0 = Instant::now();
    // A port nothing listens on (yet).
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("reserve a port")
        .port();
    let hook: SocketAddr = ([127, 0, 0, 1], port).into();
    let config = || setup(true, &webhook_toml(&format!("http://{hook}/hook")));
    let dir = tempfile::tempdir().expect("tempdir");

    let first = lab(config(), dir.path()).await;
    let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", first.server.addr))
        .await
        .expect("WebSocket");
    let seen = record_alarms(ws);
    let mut runs = Vec::new();
    for scenario in [Scenario::Intermittent, Scenario::Abrupt] {
        let s = scenario.schedule();
        let body = json!({"name": scenario.name(), "duration_s": s.duration_s, "faults": s.faults});
        runs.push(first.experiment(body).await);
    }
    let mut raised_expected = HashMap::new();
    for &id in &runs {
        let done = first.wait_final(id).await;
        assert_eq!(done["state"], "finished", "{done}");
        let episodes = done["score"]["alarms"].as_array().expect("alarms").len();
        raised_expected.insert(id, episodes);
    }
    assert_eq!(
        raised_expected[&runs[0]], 3,
        "the intermittent run has three pulses, three alarms"
    );

    // Every message of both runs is in the outbox, pending, each refused at least
    // once (experiment.finished is queued after the run's alarms), one of them twice.
    let pending = common::poll(
        "both runs' deliveries pending after a failed attempt",
        Duration::from_secs(60),
        async || {
            let log = first.deliveries().await;
            let finished = log
                .iter()
                .filter(|d| d["event_type"] == "experiment.finished")
                .count();
            let all_tried = log
                .iter()
                .all(|d| d["state"] == "pending" && d["attempts"].as_u64() >= Some(1));
            // And one retry refused too, so the backoff survives the restart.
            let retried = log.iter().any(|d| d["attempts"].as_u64() >= Some(2));
            if finished == runs.len() && all_tried && retried {
                Ok(log)
            } else {
                Err(Value::from(log).to_string())
            }
        },
    )
    .await;
    for d in &pending {
        assert!(d["last_status"].is_null(), "refused, no answer: {d}");
        assert!(d["last_error"].is_string(), "{d}");
    }
    let ws_alarms: BTreeSet<(i64, u64, String)> = seen
        .lock()
        .expect("alarm log")
        .iter()
        // The band's (the score's fields are the band's; the default's detectors
        // raise alarms of their own, each delivered too).
        .filter(|a| {
            runs.contains(&a["experiment_id"].as_i64().unwrap_or(-1)) && a["detector"] == "band"
        })
        .map(alarm_key)
        .collect();
    for &id in &runs {
        let raised = ws_alarms
            .iter()
            .filter(|(e, _, s)| *e == id && s == "raised")
            .count();
        assert_eq!(
            raised, raised_expected[&id],
            "experiment {id}: the WebSocket's alarms match the score: {ws_alarms:?}"
        );
    }
    assert!(
        ws_alarms.len() >= 7,
        "3 raised + 3 cleared + 1 raised at least: {ws_alarms:?}"
    );
    // A refused connection ends an attempt at once, so none is in flight here.
    first.server.shutdown().await.expect("clean shutdown");
    let downtime = t0.elapsed();

    // The receiver comes up; a new daemon on the same storage picks up the outbox.
    let receiver = Receiver::start(hook, 0).await;
    assert_eq!(receiver.url, format!("http://{hook}/hook"));
    let second = lab(config(), dir.path()).await;
    let wanted: HashSet<String> = pending
        .iter()
        .map(|d| d["webhook_id"].as_str().expect("webhook_id").to_string())
        .collect();
    let log = common::poll(
        "every pending delivery delivered after the restart",
        Duration::from_secs(60),
        async || {
            let log = second.deliveries().await;
            let got: HashSet<String> = receiver.hits().into_iter().map(|h| h.id).collect();
            if wanted.is_subset(&got) && log.iter().all(|d| d["state"] == "delivered") {
                Ok(log)
            } else {
                Err(format!(
                    "{} of {} arrived; log {}",
                    wanted.intersection(&got).count(),
                    wanted.len(),
                    Value::from(log)
                ))
            }
        },
    )
    .await;
    let status = second.get("/api/status").await;
    assert_eq!(status["webhooks"]["queue_depth"], 0, "{status}");
    // The log once more, after every delivery: it lists whatever was sent.
    let logged: HashSet<String> = second
        .deliveries()
        .await
        .iter()
        .map(|d| d["webhook_id"].as_str().expect("webhook_id").to_string())
        .collect();
    // Shut down, so nothing is in flight any more: what the receiver has now is
    // all it will ever get, and a duplicate would be among it.
    second.server.shutdown().await.expect("clean shutdown");
    let hits = receiver.hits();

    // Once per webhook-id, each signed.
    let mut per_id: HashMap<&str, usize> = HashMap::new();
    for h in &hits {
        *per_id.entry(&h.id).or_default() += 1;
        assert!(h.verifies(), "signature of {h:?}");
        assert_eq!(h.answered, 204);
    }
    let duplicated: Vec<_> = per_id.iter().filter(|(_, n)| **n > 1).collect();
    assert!(duplicated.is_empty(), "duplicates: {duplicated:?}");
    let received: HashSet<String> = per_id.keys().map(|k| k.to_string()).collect();
    assert!(
        received.is_subset(&logged),
        "the receiver got only the log's messages"
    );
    let delivered: HashSet<String> = log
        .iter()
        .map(|d| d["webhook_id"].as_str().expect("webhook_id").to_string())
        .collect();
    assert!(
        delivered.is_subset(&received),
        "every message the log calls delivered arrived"
    );

    // Every alarm of both runs arrived, as the WebSocket saw it.
    let hooked_alarms: BTreeSet<(i64, u64, String)> = hits
        .iter()
        .map(Hit::json)
        .filter(|v| {
            v["type"].as_str().is_some_and(|t| t.starts_with("alarm."))
                && runs.contains(&v["data"]["experiment_id"].as_i64().unwrap_or(-1))
                && v["data"]["detector"] == "band"
        })
        .map(|v| {
            let key = alarm_key(&v["data"]);
            assert_eq!(v["type"], format!("alarm.{}", key.2), "{v}");
            key
        })
        .collect();
    assert_eq!(hooked_alarms, ws_alarms, "every alarm of the runs arrived");
    // And every other alarm the first daemon broadcast (the abrupt run's alarm
    // clears after the run, in monitoring).
    let every_hooked: BTreeSet<(i64, u64, String)> = hits
        .iter()
        .map(Hit::json)
        .filter(|v| v["type"].as_str().is_some_and(|t| t.starts_with("alarm.")))
        .map(|v| alarm_key(&v["data"]))
        .collect();
    let every_seen: BTreeSet<(i64, u64, String)> = seen
        .lock()
        .expect("alarm log")
        .iter()
        .map(alarm_key)
        .collect();
    assert!(
        every_seen.is_subset(&every_hooked),
        "missing: {:?}",
        every_seen.difference(&every_hooked).collect::<Vec<_>>()
    );
    let finished: HashSet<i64> = hits
        .iter()
        .map(Hit::json)
        .filter(|v| v["type"] == "experiment.finished")
        .filter_map(|v| v["data"]["id"].as_i64())
        .collect();
    assert_eq!(
        finished,
        runs.iter().copied().collect(),
        "both ends arrived"
    );

    // The log: delivered, after the refused attempt(s) before the restart.
    for d in &log {
        let before = pending.iter().any(|p| p["id"] == d["id"]);
        assert_eq!(d["state"], "delivered", "{d}");
        assert_eq!(d["last_status"], 204, "{d}");
        if before {
            assert!(d["attempts"].as_u64() >= Some(2), "{d}");
        }
    }
    eprintln!(
        "receiver down {:.1} s; {} messages ({} alarms of the runs) delivered after the restart in {:.1} s",
        downtime.as_secs_f64(),
        hits.len(),
        hooked_alarms.len(),
        t0.elapsed().as_secs_f64() - downtime.as_secs_f64()
    );
}

// ---------------------------------------------------------------- 2. stalled clients

/// Follows the ticks of one client's `samples` frames.
#[derive(Debug, Default)]
struct Ticks {
    first_frame: Option<String>,
    last: Option<u64>,
    /// Ticks skipped between consecutive frames.
    holes: u64,
    received: u64,
    gaps: u64,
    /// Ticks the `gap` frames said were missed.
    gap_missed: u64,
}

impl Ticks {
    fn frame(&mut self, v: &Value) {
        let kind = v["type"].as_str().unwrap_or("?");
        self.first_frame.get_or_insert_with(|| kind.to_string());
        match kind {
            "samples" => {
                let first = v["first_tick"].as_u64().expect("first_tick");
                let n = v["t_s"].as_array().expect("t_s").len() as u64;
                assert!(n > 0, "an empty samples frame: {v}");
                if let Some(l) = self.last {
                    assert!(first > l, "ticks go forward: {first} after {l}");
                    self.holes += first - (l + 1);
                }
                self.last = Some(first + n - 1);
                self.received += n;
            }
            "gap" => {
                self.gaps += 1;
                self.gap_missed += v["missed"].as_u64().unwrap_or(0);
            }
            _ => {}
        }
    }
}

// Five WebSocket clients that never read (on sockets with a tiny receive buffer)
// next to one that reads, for 8 s of the real-time 200 Hz stream (1600 ticks,
// counted in the stream, not on the test's clock) while an experiment runs: the
// reader gets every tick the loop made, the loop drops nothing, the REST API
// answers meanwhile, the process's memory stays flat, and a stalled client that
// reads again afterwards gets a coherent stream (or was disconnected): nothing was
// queued for it without bound.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_that_stop_reading_hurt_nobody_and_memory_stays_bounded() {
    const STALLED: usize = 5;
    /// 8 s of the stream.
    const RUN_TICKS: u64 = 1600;
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir().expect("tempdir");
    let d = lab(setup(false, ""), dir.path()).await;
    let addr = d.server.addr;
    let body = json!({"name": "stalled clients", "duration_s": 12.0,
        "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 3.0, "magnitude": 0.5}]});
    let id = d.experiment(body).await;

    let (mut good, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws"))
        .await
        .expect("WebSocket");
    let mut stalled = Vec::new();
    for _ in 0..STALLED {
        stalled.push(stalled_client(addr).await);
    }

    // The REST API, polled alongside.
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let poller = {
        let (http, base, stop) = (d.http.clone(), d.base.clone(), Arc::clone(&stop));
        tokio::spawn(async move {
            let mut slowest = Duration::ZERO;
            let mut clients = Vec::new();
            for _ in 0..200 {
                if stop.load(std::sync::atomic::Ordering::Relaxed) {
                    break;
                }
                let t = Instant::now();
                let st: Value = http
                    .get(format!("{base}/api/status"))
                    .send()
                    .await
                    .expect("GET /api/status")
                    .json()
                    .await
                    .expect("status JSON");
                slowest = slowest.max(t.elapsed());
                clients.push(st["ws_clients"].as_u64().unwrap_or(0));
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
            (slowest, clients)
        })
    };

    let mut rss_early = None;
    let mut reader = Ticks::default();
    let mut first_tick = None;
    let mut in_experiment = 0;
    // Ticks of the stream the reader has passed, received or missed by the loop.
    let passed = |r: &Ticks, first: Option<u64>| r.last.zip(first).map_or(0, |(l, f)| l - f + 1);
    while passed(&reader, first_tick) < RUN_TICKS {
        if rss_early.is_none() && passed(&reader, first_tick) >= RUN_TICKS / 4 {
            rss_early = Some(rss_kib());
        }
        let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(10), good.next()).await
        else {
            panic!("the reading client stopped receiving");
        };
        let Message::Text(t) = m else { continue };
        let v: Value = serde_json::from_str(&t).expect("JSON frame");
        reader.frame(&v);
        if v["type"] == "samples" {
            first_tick.get_or_insert(v["first_tick"].as_u64().expect("first_tick"));
        }
        if v["type"] == "samples" && v["experiment_id"] == id {
            in_experiment += v["t_s"].as_array().map_or(0, Vec::len);
        }
    }
    let rss_end = rss_kib();
    let st = d.server.daemon.status.snapshot();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (slowest, clients) = poller.await.expect("the status poller");

    // A stalled client reads again: it either was disconnected, or gets the stream
    // from where it stopped (hello, backfill, live) and catches up.
    let live = reader.last.expect("the reader got samples");
    let mut lagger = Ticks::default();
    let mut ended: Option<String> = None;
    let catch_up = Instant::now();
    while lagger.last.is_none_or(|l| l < live) {
        assert!(
            catch_up.elapsed() < Duration::from_secs(30),
            "the stalled client never caught up: {lagger:?} vs tick {live}"
        );
        match tokio::time::timeout(Duration::from_secs(10), stalled[0].next()).await {
            Ok(Some(Ok(Message::Text(t)))) => {
                lagger.frame(&serde_json::from_str(&t).expect("JSON frame"));
            }
            Ok(Some(Ok(Message::Close(c)))) => {
                ended = Some(format!("closed by the server: {c:?}"));
                break;
            }
            Ok(Some(Ok(_))) => {}
            Ok(Some(Err(e))) => {
                ended = Some(format!("connection ended: {e}"));
                break;
            }
            Ok(None) => {
                ended = Some("connection ended".to_string());
                break;
            }
            Err(_) => panic!("the stalled client got nothing for 10 s: {lagger:?}"),
        }
    }
    let after = d.get("/api/status").await["ws_clients"]
        .as_u64()
        .unwrap_or(0);

    let rss_early = rss_early.expect("an RSS reading after a quarter of the run");
    eprintln!(
        "reader: {} samples ({in_experiment} in the experiment), {} missing ticks, {} gaps; \
         loop: {} missed periods, {} late ticks, {} sample drops; GET /api/status ≤ {slowest:?}; \
         ws_clients {clients:?}, then {after}; stalled client: {} samples, {} gaps, {}; \
         RSS {rss_early} → {rss_end} KiB",
        reader.received,
        reader.holes,
        reader.gaps,
        st.missed_periods,
        st.late_ticks,
        st.sample_drops,
        lagger.received,
        lagger.gaps,
        ended.as_deref().unwrap_or("caught up")
    );
    assert_eq!(reader.first_frame.as_deref(), Some("hello"));
    assert_eq!(reader.gaps, 0, "the reading client never fell behind");
    assert!(
        reader.holes <= st.missed_periods,
        "{} ticks missing at the reading client, the loop missed {}",
        reader.holes,
        st.missed_periods
    );
    assert_eq!(st.sample_drops, 0, "the loop dropped samples");
    assert!(in_experiment > 0, "the experiment ran meanwhile");
    // Answered while every stalled client was connected (how fast is the load
    // tool's figure, crates/wsload, not a test's).
    assert!(
        clients.contains(&(1 + STALLED as u64)),
        "every client connected: {clients:?}"
    );
    assert!(
        clients.iter().all(|&n| n <= 1 + STALLED as u64),
        "{clients:?}"
    );
    if ended.is_none() {
        // Merely lagging: what it missed is accounted for.
        assert_eq!(lagger.first_frame.as_deref(), Some("hello"));
        assert!(
            lagger.holes <= st.missed_periods + lagger.gap_missed,
            "{lagger:?}; the loop missed {}",
            st.missed_periods
        );
    }
    assert!(
        rss_end.saturating_sub(rss_early) < 50 * 1024,
        "RSS grew from {rss_early} to {rss_end} KiB"
    );
    drop(stalled);
    drop(good);
    d.server.shutdown().await.expect("clean shutdown");
}

// ---------------------------------------------------------------- 3. 500, then recovery

// A receiver that answers 500 to the first two attempts of every message: each is
// retried with the same webhook-id and body (re-signed per attempt) and ends
// delivered after three attempts.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_receiver_answering_500_gets_every_message_after_it_recovers() {
    const FAILURES: usize = 2;
    let _serial = SERIAL.lock().await;
    let receiver = Receiver::start(([127, 0, 0, 1], 0).into(), FAILURES).await;
    let dir = tempfile::tempdir().expect("tempdir");
    let d = lab(setup(true, &webhook_toml(&receiver.url)), dir.path()).await;
    let body = json!({"duration_s": 5.0,
        "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 3.0, "magnitude": 0.5}]});
    let id = d.experiment(body).await;
    let done = d.wait_final(id).await;
    assert_eq!(done["state"], "finished", "{done}");
    let ran = Instant::now();

    let log = common::poll(
        "every delivery delivered after the 500s",
        Duration::from_secs(60),
        async || {
            let log = d.deliveries().await;
            let finished = log.iter().any(|x| x["event_type"] == "experiment.finished");
            if finished && log.iter().all(|x| x["state"] == "delivered") {
                Ok(log)
            } else {
                Err(Value::from(log).to_string())
            }
        },
    )
    .await;
    let delivered_after = ran.elapsed();
    let status = d.get("/api/status").await;
    assert_eq!(status["webhooks"]["queue_depth"], 0, "{status}");
    // The log once more, after every delivery: any request the receiver got is in
    // it.
    let later: HashSet<String> = d
        .deliveries()
        .await
        .iter()
        .map(|x| x["webhook_id"].as_str().expect("webhook_id").to_string())
        .collect();
    // Shut down, so nothing is in flight any more: an extra request would be among
    // what the receiver has now.
    d.server.shutdown().await.expect("clean shutdown");
    let hits = receiver.hits();
    assert!(
        log.iter().any(|x| x["event_type"] == "alarm.raised"),
        "the fault raised an alarm: {}",
        Value::from(log.clone())
    );
    let logged: HashSet<String> = log
        .iter()
        .map(|x| x["webhook_id"].as_str().expect("webhook_id").to_string())
        .collect();
    assert!(
        hits.iter().all(|h| later.contains(&h.id)),
        "unknown messages arrived"
    );
    for x in &log {
        let wid = x["webhook_id"].as_str().expect("webhook_id");
        let mine: Vec<&Hit> = hits.iter().filter(|h| h.id == wid).collect();
        let answers: Vec<u16> = mine.iter().map(|h| h.answered).collect();
        assert_eq!(answers, [500, 500, 204], "{wid}");
        assert!(mine.iter().all(|h| h.body == mine[0].body), "same body");
        assert!(mine.iter().all(|h| h.verifies()), "each attempt signed");
        assert_eq!(x["state"], "delivered", "{x}");
        assert_eq!(x["attempts"], FAILURES as u64 + 1, "{x}");
        assert_eq!(x["last_status"], 204, "{x}");
        assert!(x["last_error"].is_null(), "{x}");
    }
    assert_eq!(
        hits.iter().filter(|h| logged.contains(&h.id)).count(),
        logged.len() * (FAILURES + 1),
        "no extra requests"
    );
    eprintln!(
        "{} messages, each answered 500 twice then 204, all delivered {:.1} s after the run",
        log.len(),
        delivered_after.as_secs_f64()
    );
}
