//! What the daemon's integration tests share: the default configuration with
//! experiments accelerated (or paced, as shipped), a daemon on it on an ephemeral
//! port of 127.0.0.1, recording in a fresh directory, and a webhook receiver. Each
//! test file adds the requests it needs.
#![allow(dead_code)]

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

/// `[nats]` for `bench` on the server at `url`, with `extra` lines.
pub fn nats_toml(url: &str, bench: &str, extra: &str) -> String {
    format!("[nats]\nurl = \"{url}\"\nbench = \"{bench}\"\n{extra}\n")
}

/// Blocking work (a nats-py reader, a server's start or stop) off the test's
/// async workers.
pub fn blocking<T>(f: impl FnOnce() -> T) -> T {
    tokio::task::block_in_place(f)
}

/// The default configuration with experiments accelerated (the simulated card's
/// experiments run as fast as the daemon records them).
pub fn setup(extra: &str) -> motorlab_config::Setup {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text =
        std::fs::read_to_string(&path)
            .unwrap()
            .replacen("[loop]", "[loop]\npace = \"free\"", 1);
    motorlab_config::parse(&format!("{text}\n{extra}"), &path).unwrap()
}

/// The offline run of `simulate` on `s` (its simulated card, its seed): every
/// tick's output, what a daemon's experiment of `schedule` must record bit for bit.
pub fn offline(
    s: &motorlab_config::Setup,
    schedule: &motorlab_fdd::Schedule,
) -> Vec<motorlab_fdd::TickOutput> {
    let motorlab_daq::CardSetup::Sim(cfg) = &s.card else {
        panic!("the tests' configurations use the simulated card")
    };
    let mut e = motorlab_rt::Engine::new(
        motorlab_daq::SimCard::new(cfg.clone()).unwrap(),
        motorlab_fdd::Detector::new(&s.design.observer, s.alarm).with_sequential(s.sequential()),
        motorlab_daq::Channels::default(),
        cfg.tach_v_per_rad_s,
    );
    let mut outs = Vec::new();
    motorlab_rt::run_unpaced(&mut e, schedule, 6.0, |o| outs.push(*o)).unwrap();
    outs
}

/// A JSON number, or NaN for the `null` NaN is written as.
pub fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// How long a wait may take before the test fails: a failure bound, not a pace.
pub const WAIT: Duration = Duration::from_secs(120);

/// Polls `probe` until it gives `Ok`; fails after `limit` naming `what` and the
/// last thing `probe` saw (its `Err`). The one poll loop of these tests: every wait
/// is for a condition, and its interval (20 ms) is never what a test waits for.
pub async fn poll<T>(
    what: &str,
    limit: Duration,
    mut probe: impl AsyncFnMut() -> Result<T, String>,
) -> T {
    let since = Instant::now();
    loop {
        match probe().await {
            Ok(t) => return t,
            Err(seen) => assert!(
                since.elapsed() < limit,
                "timed out waiting for {what}: {seen}"
            ),
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A client of one daemon's API.
#[derive(Clone)]
pub struct Api {
    pub base: String,
    pub http: reqwest::Client,
}

impl Api {
    pub fn of(server: &motorlab_server::Server) -> Api {
        Api {
            base: format!("http://{}", server.addr),
            http: reqwest::Client::new(),
        }
    }

    /// One request (`body` sent as JSON): the status and the answer's JSON (null
    /// when it is none).
    pub async fn send(&self, method: &str, path: &str, body: Option<&str>) -> (u16, Value) {
        let m = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
        let mut req = self.http.request(m, format!("{}{path}", self.base));
        if let Some(b) = body {
            req = req
                .header("content-type", "application/json")
                .body(b.to_string());
        }
        let r = req.send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    pub async fn get(&self, path: &str) -> (u16, Value) {
        self.send("GET", path, None).await
    }

    /// `GET path` as text.
    pub async fn text(&self, path: &str) -> String {
        let r = self
            .http
            .get(format!("{}{path}", self.base))
            .send()
            .await
            .unwrap();
        r.text().await.unwrap()
    }

    /// Queues an experiment (201 asserted); its id.
    pub async fn post_experiment(&self, body: &str) -> i64 {
        let (status, e) = self.send("POST", "/api/experiments", Some(body)).await;
        assert_eq!(status, 201, "{e}");
        e["id"].as_i64().unwrap()
    }

    /// `GET path` until `done` holds for its status and answer (at most `limit`).
    pub async fn wait_for(
        &self,
        what: &str,
        path: &str,
        limit: Duration,
        done: impl Fn(u16, &Value) -> bool,
    ) -> Value {
        poll(what, limit, async || {
            let (status, v) = self.get(path).await;
            if done(status, &v) {
                Ok(v)
            } else {
                Err(format!("{status} {v}"))
            }
        })
        .await
    }

    /// Waits until experiment `id` is in one of `states`.
    pub async fn wait_state(&self, id: i64, states: &[&str]) -> Value {
        self.wait_for(
            &format!("experiment {id} in {states:?}"),
            &format!("/api/experiments/{id}"),
            WAIT,
            |_, e| states.contains(&e["state"].as_str().unwrap_or("")),
        )
        .await
    }

    /// Waits until experiment `id` has ended, whichever way.
    pub async fn wait_final(&self, id: i64) -> Value {
        self.wait_for(
            &format!("experiment {id} to end"),
            &format!("/api/experiments/{id}"),
            WAIT,
            |_, e| !matches!(e["state"].as_str(), Some("queued" | "running")),
        )
        .await
    }
}

pub struct Daemon {
    pub server: motorlab_server::Server,
    pub base: String,
    pub http: reqwest::Client,
    /// The storage directory, removed with the daemon.
    pub dir: tempfile::TempDir,
}

impl Daemon {
    /// This daemon's API.
    pub fn api(&self) -> Api {
        Api {
            base: self.base.clone(),
            http: self.http.clone(),
        }
    }

    /// One request (`body` sent as JSON): the status and the answer's JSON.
    pub async fn send(&self, method: &str, path: &str, body: Option<Value>) -> (u16, Value) {
        let body = body.map(|b| b.to_string());
        self.api().send(method, path, body.as_deref()).await
    }

    /// `GET path` until `done` holds for its status and answer (≤ 60 s, a failure
    /// bound).
    pub async fn wait_status(&self, path: &str, done: impl Fn(u16, &Value) -> bool) -> Value {
        let what = format!("{path} to get there");
        self.api()
            .wait_for(&what, path, Duration::from_secs(60), done)
            .await
    }

    /// Acknowledges alarm episode `id` with `body` (`{"by", "comment"}`), asserting
    /// 200: its record.
    pub async fn ack(&self, id: i64, body: Value) -> Value {
        let (status, record) = self
            .send("POST", &format!("/api/alarms/{id}/ack"), Some(body))
            .await;
        assert_eq!(status, 200, "{record}");
        record
    }

    /// Queues `schedule` and waits for its end; the final experiment.
    pub async fn run(&self, schedule: Value) -> Value {
        let (status, e) = self.send("POST", "/api/experiments", Some(schedule)).await;
        assert_eq!(status, 201, "{e}");
        let id = e["id"].as_i64().unwrap();
        self.wait_status(&format!("/api/experiments/{id}"), |_, e| {
            !["queued", "running"].contains(&e["state"].as_str().unwrap_or(""))
        })
        .await
    }
}

pub async fn daemon(extra: &str) -> Daemon {
    daemon_with(setup(extra)).await
}

/// A daemon on `setup`, on an ephemeral port, recording in a fresh directory.
pub async fn daemon_with(setup: motorlab_config::Setup) -> Daemon {
    // The daemon's log, shown for a failing test.
    let _ = tracing_subscriber::fmt().with_test_writer().try_init();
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
    Daemon {
        base: format!("http://{}", server.addr),
        server,
        http: reqwest::Client::new(),
        dir,
    }
}

/// Runs the AsyncAPI contract script (`web/contract/asyncapi.mjs`, `args` before
/// the document: `--bus` for the lab bus's) on `doc` and `lines`, one frame or
/// bus message a line: its report, or a panic with it headed `failed`.
pub fn asyncapi_contract(args: &[&str], doc: &Value, lines: &[String], failed: &str) -> String {
    motorlab_testkit::node::require_web_package("@asyncapi/parser", "the AsyncAPI tests");
    let dir = tempfile::tempdir().unwrap();
    let doc_path = dir.path().join("asyncapi.json");
    std::fs::write(&doc_path, doc.to_string()).unwrap();
    let lines_path = dir.path().join("lines.jsonl");
    std::fs::write(&lines_path, lines.join("\n")).unwrap();
    motorlab_testkit::node::report(
        motorlab_testkit::node::node()
            .arg("contract/asyncapi.mjs")
            .args(args)
            .arg(&doc_path)
            .args((!lines.is_empty()).then_some(&lines_path)),
        failed,
    )
}

/// The keys of an AsyncAPI document's messages: the types it documents.
pub fn documented_messages(doc: &Value) -> std::collections::BTreeSet<String> {
    doc["components"]["messages"]
        .as_object()
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default()
}

/// The default configuration as shipped (paced: experiments take their time).
pub fn paced(extra: &str) -> motorlab_config::Setup {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    motorlab_config::parse(&format!("{text}\n{extra}"), &path).unwrap()
}

/// A daemon on `setup`, on an ephemeral port, recording in `dir` (which the test
/// keeps, to start another daemon on it).
pub async fn start_on(
    setup: motorlab_config::Setup,
    dir: &Path,
) -> Result<motorlab_server::Server, motorlab_server::ServeError> {
    let _ = tracing_subscriber::fmt().with_test_writer().try_init();
    motorlab_server::start(
        setup,
        motorlab_server::RunOptions {
            listen: Some("127.0.0.1:0".parse().unwrap()),
            storage_dir: Some(dir.to_path_buf()),
            web_dir: None,
        },
    )
    .await
}

/// One request a [`Receiver`] got, headers and body as sent.
#[derive(Debug, Clone)]
pub struct Hook {
    pub headers: Vec<(String, String)>,
    pub body: axum::body::Bytes,
}

impl Hook {
    /// The value of header `name` ("" when absent).
    pub fn header(&self, name: &str) -> &str {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map_or("", |(_, v)| v.as_str())
    }

    /// The body as JSON (null when it is not).
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or(Value::Null)
    }
}

/// The signing secret of [`Receiver::config`].
pub const WEBHOOK_SECRET: &str = "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw";

/// A webhook receiver on 127.0.0.1 that keeps every POST to `/hook` (headers and
/// body as sent) and answers 204.
pub struct Receiver {
    pub url: String,
    got: Arc<Mutex<Vec<Hook>>>,
    task: tokio::task::JoinHandle<()>,
}

impl Receiver {
    pub async fn start() -> Receiver {
        let got: Arc<Mutex<Vec<Hook>>> = Arc::default();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let kept = Arc::clone(&got);
        let app = axum::Router::new().route(
            "/hook",
            axum::routing::post(
                move |headers: axum::http::HeaderMap, body: axum::body::Bytes| {
                    let kept = Arc::clone(&kept);
                    async move {
                        let headers = headers
                            .iter()
                            .map(|(n, v)| {
                                (n.as_str().to_string(), v.to_str().unwrap_or("").to_string())
                            })
                            .collect();
                        kept.lock().unwrap().push(Hook { headers, body });
                        axum::http::StatusCode::NO_CONTENT
                    }
                },
            ),
        );
        let task = tokio::spawn(async move {
            let _ = axum::serve(listener, app).await;
        });
        Receiver {
            url: format!("http://{addr}/hook"),
            got,
            task,
        }
    }

    /// The `[[webhooks]]` entry that sends the raises, clearings and experiment
    /// ends here.
    pub fn config(&self) -> String {
        self.config_for(&["alarm.raised", "alarm.cleared", "experiment.finished"])
    }

    /// The `[[webhooks]]` entry that sends `events` here.
    pub fn config_for(&self, events: &[&str]) -> String {
        let events: Vec<String> = events.iter().map(|e| format!("\"{e}\"")).collect();
        format!(
            "[[webhooks]]\nurl = \"{}\"\nsecret = \"{WEBHOOK_SECRET}\"\nevents = [{}]\n",
            self.url,
            events.join(", ")
        )
    }

    /// Every request received so far, in order.
    pub fn hooks(&self) -> Vec<Hook> {
        self.got.lock().unwrap().clone()
    }

    /// The `data` of every event of type `kind` received so far.
    pub fn of_type(&self, kind: &str) -> Vec<Value> {
        self.hooks()
            .iter()
            .map(Hook::json)
            .filter(|b| b["type"] == kind)
            .map(|b| b["data"].clone())
            .collect()
    }

    /// The `experiment.finished` events received for experiment `id`.
    pub fn ends_of(&self, id: i64) -> usize {
        self.of_type("experiment.finished")
            .iter()
            .filter(|d| d["id"] == id)
            .count()
    }

    /// Waits until `done` holds (at most `limit`, a failure bound).
    pub async fn wait_for(&self, what: &str, limit: Duration, done: impl Fn(&Receiver) -> bool) {
        poll(what, limit, async || {
            if done(self) {
                Ok(())
            } else {
                Err(format!("{} requests received", self.hooks().len()))
            }
        })
        .await
    }

    /// Waits until a body satisfies `found` (≤ [`WAIT`], a failure bound): that
    /// body's `data`.
    pub async fn wait_body(&self, what: &str, found: impl Fn(&Value) -> bool) -> Value {
        poll(what, WAIT, async || {
            let hooks = self.hooks();
            hooks
                .iter()
                .map(Hook::json)
                .find(|b| found(b))
                .map(|b| b["data"].clone())
                .ok_or_else(|| format!("{} requests received", hooks.len()))
        })
        .await
    }
}

impl Drop for Receiver {
    fn drop(&mut self) {
        self.task.abort();
    }
}
