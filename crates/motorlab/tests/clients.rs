//! The example clients in `crates/motorlab/examples/clients/`, run for real against
//! a live daemon, so that they cannot rot: the Python WebSocket follower, the curl
//! walk-through of the REST API and the webhook receiver. Each test asserts what
//! the client prints, which is what a lab user reading it would rely on.
//!
//! They need `python3`, `curl`, `bash` and Python's `websockets` package: `cargo
//! xtask setup` installs them (websockets into `target/xtask/venv`, whose python3 is
//! used first: `motorlab_testkit::tools`).

mod util;

use std::fs::File;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use motorlab_testkit::tools;
use serde_json::Value;
use util::repo;

/// The bound on every wait in these tests.
const WAIT: Duration = Duration::from_secs(60);
/// The clients' own `--timeout`: shorter than [`WAIT`], so that a client that gives
/// up says so itself before the test stops waiting for it.
const CLIENT_TIMEOUT: &str = "45";
/// The daemon's `[server] token` (mutating requests need it).
const TOKEN: &str = "clients-test-token-0123456789";
/// The webhook endpoint's secret: `whsec_` + base64 of "motorlab-clients-test-k1".
const SECRET: &str = "whsec_bW90b3JsYWItY2xpZW50cy10ZXN0LWsx";
/// Someone else's key, for the forged request.
const OTHER_SECRET: &str = "whsec_c29tZW9uZS1lbHNlLXNpZ25pbmcta2V5";

fn clients_dir() -> PathBuf {
    repo("crates/motorlab/examples/clients")
}

/// Fails the test with one message when a tool the clients need is missing.
fn require_tools() {
    let runs = |program: &str, args: &[&str]| {
        tools::command(program)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    let mut missing = Vec::new();
    // asyncio.timeout, which follow_alarms.py uses, is new in 3.11.
    if !runs(
        "python3",
        &["-c", "import sys; sys.exit(sys.version_info < (3, 11))"],
    ) {
        missing.push("python3 (Python 3.11 or newer)");
    } else if !runs("python3", &["-c", "import websockets.asyncio.client"]) {
        missing.push("Python's websockets package");
    }
    if !runs("curl", &["--version"]) {
        missing.push("curl");
    }
    if !runs("bash", &["--version"]) {
        missing.push("bash");
    }
    assert!(
        missing.is_empty(),
        "the example clients' tests need {}: not found (in target/xtask/venv nor on PATH): \
         {} (it installs curl and a venv with crates/motorlab/examples/clients/requirements.txt)",
        missing.join(", "),
        tools::SETUP
    );
}

/// A command with no proxy settings: everything here is on 127.0.0.1. The program,
/// and what the clients' scripts run (python3), are the xtask venv's when it is there.
fn command(program: &str) -> Command {
    let mut c = tools::command(program);
    for v in [
        "http_proxy",
        "https_proxy",
        "all_proxy",
        "HTTP_PROXY",
        "HTTPS_PROXY",
        "ALL_PROXY",
        "MOTORLAB_TOKEN",
    ] {
        c.env_remove(v);
    }
    c
}

fn python(script: &str) -> Command {
    let mut c = command("python3");
    c.arg(clients_dir().join(script));
    c
}

/// A running process: its stdout read line by line on a thread (so that waits are
/// bounded), its stderr in a file; killed when dropped.
struct Proc {
    name: String,
    child: Child,
    lines: Receiver<String>,
    stdout: Vec<String>,
    stderr: PathBuf,
}

impl Proc {
    fn spawn(name: &str, cmd: &mut Command, dir: &Path) -> Proc {
        let stderr = dir.join(format!("{}.stderr", name.replace(['/', ' '], "_")));
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(File::create(&stderr).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("{name} does not start: {e}"));
        let out = child.stdout.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Proc {
            name: name.to_string(),
            child,
            lines,
            stdout: Vec::new(),
            stderr,
        }
    }

    /// What it printed so far, for failure messages.
    fn transcript(&self) -> String {
        let err = std::fs::read_to_string(&self.stderr).unwrap_or_default();
        let err: Vec<&str> = err.lines().collect();
        let tail = &err[err.len().saturating_sub(30)..];
        format!(
            "--- {} stdout:\n{}\n--- {} stderr (last lines):\n{}",
            self.name,
            self.stdout.join("\n"),
            self.name,
            tail.join("\n")
        )
    }

    /// Waits (at most [`WAIT`]) for the next line that satisfies `pred`.
    fn expect_line(&mut self, what: &str, pred: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + WAIT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.stdout.push(line.clone());
                    if pred(&line) {
                        return line;
                    }
                }
                Err(RecvTimeoutError::Timeout) => panic!(
                    "{} did not print {what} within {} s\n{}",
                    self.name,
                    WAIT.as_secs(),
                    self.transcript()
                ),
                Err(RecvTimeoutError::Disconnected) => panic!(
                    "{} ended without printing {what}\n{}",
                    self.name,
                    self.transcript()
                ),
            }
        }
    }

    /// Waits (at most [`WAIT`]) for it to exit, then collects the rest of its output.
    fn finish(&mut self) -> ExitStatus {
        let deadline = Instant::now() + WAIT;
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() >= deadline {
                let _ = self.child.kill();
                panic!(
                    "{} still running after {} s\n{}",
                    self.name,
                    WAIT.as_secs(),
                    self.transcript()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        // The reader thread ends at the pipe's end, right after the exit.
        while let Ok(line) = self.lines.recv_timeout(Duration::from_secs(5)) {
            self.stdout.push(line);
        }
        status
    }

    fn stderr_text(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A daemon on the simulated card, on an ephemeral port, experiments at free pace,
/// with a token and optionally a webhook endpoint for the band's alarms (a
/// `[[webhooks]] detectors` filter: the receiver's test counts one run's events, and
/// the default's GLR and CUSUM raise and clear alarms of their own).
struct Daemon {
    /// Killed with it.
    _proc: Proc,
    /// `127.0.0.1:PORT`.
    addr: String,
}

impl Daemon {
    fn start(dir: &Path, webhook_url: Option<&str>) -> Daemon {
        Daemon::start_with(dir, webhook_url, "")
    }

    /// [`Daemon::start`] with `extra` appended to its configuration.
    fn start_with(dir: &Path, webhook_url: Option<&str>, extra: &str) -> Daemon {
        let default = std::fs::read_to_string(repo("config/default.toml")).unwrap();
        assert!(
            default.contains("[loop]\n") && !default.contains("[server]"),
            "config/default.toml changed shape: this test adds pace and a [server] section"
        );
        let mut config = default.replacen("[loop]\n", "[loop]\npace = \"free\"\n", 1);
        config.push_str(&format!("\n[server]\ntoken = \"{TOKEN}\"\n"));
        if let Some(url) = webhook_url {
            config.push_str(&format!(
                "\n[[webhooks]]\nurl = \"{url}\"\nsecret = \"{SECRET}\"\n\
                 events = [\"alarm.raised\", \"alarm.cleared\"]\ndetectors = [\"band\"]\ntimeout_s = 5\n"
            ));
        }
        config.push_str(extra);
        let path = dir.join("motorlab.toml");
        std::fs::write(&path, config).unwrap();
        let mut cmd = command(env!("CARGO_BIN_EXE_motorlab"));
        cmd.args(["run", "--config"])
            .arg(&path)
            .args(["--listen", "127.0.0.1:0", "--storage"])
            .arg(dir.join("data"));
        let mut proc = Proc::spawn("motorlab run", &mut cmd, dir);
        let line = proc.expect_line("its address", |_| true);
        let addr = line
            .strip_prefix("motorlab: listening on http://")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .to_string();
        Daemon { _proc: proc, addr }
    }

    fn base(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Queues the paper's abrupt scenario (as `/api/scenarios` gives it); its id.
    fn queue_abrupt(&self) -> i64 {
        let (status, body) = http(&self.addr, "GET", "/api/scenarios", &[], "");
        assert_eq!(status, 200, "{body}");
        let scenarios = json(&body);
        let abrupt = scenarios
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == "abrupt")
            .expect("an abrupt scenario");
        let auth = format!("Bearer {TOKEN}");
        let (status, body) = http(
            &self.addr,
            "POST",
            "/api/experiments",
            &[("Authorization", &auth)],
            &abrupt["schedule"].to_string(),
        );
        assert_eq!(status, 201, "{body}");
        json(&body)["id"].as_i64().unwrap()
    }

    fn get(&self, path: &str) -> Value {
        let (status, body) = http(&self.addr, "GET", path, &[], "");
        assert_eq!(status, 200, "GET {path}: {body}");
        json(&body)
    }
}

/// A minimal HTTP/1.1 client on loopback (the tests need no HTTP library).
fn http(
    addr: &str,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap_or_else(|e| panic!("connect {addr}: {e}"));
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\nConnection: close\r\n",
        body.len()
    );
    for (k, v) in headers {
        request.push_str(&format!("{k}: {v}\r\n"));
    }
    request.push_str("\r\n");
    request.push_str(body);
    s.write_all(request.as_bytes()).unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    let status = out
        .get(9..12)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("not an HTTP answer from {addr}: {out:?}"));
    let body = out
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (status, body)
}

fn json(text: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

/// A port on 127.0.0.1 that nothing listens on (just now).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The number after `prefix` in `line` (up to the next space or comma).
fn number_after(line: &str, prefix: &str) -> f64 {
    let rest = line
        .split_once(prefix)
        .unwrap_or_else(|| panic!("no {prefix:?} in {line:?}"))
        .1;
    let end = rest.find([' ', ',']).unwrap_or(rest.len());
    rest[..end]
        .parse()
        .unwrap_or_else(|e| panic!("{prefix:?} in {line:?}: {e}"))
}

// Two followers, each of one detector of config/default.toml: the band's (the
// paper's) and the ramp GLR's. Each prints its detector's raise, diagnosis and
// clearing of the abrupt run, and exits after those 3 lines.
#[test]
fn follower_prints_the_abrupt_runs_upper_alarm_with_its_experiment() {
    require_tools();
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(dir.path(), None);
    let url = format!("ws://{}/ws", daemon.addr);
    let follower = |detector: &str| {
        Proc::spawn(
            &format!("follow_alarms.py --detector {detector}"),
            python("follow_alarms.py").args([
                &url,
                "--detector",
                detector,
                "--count",
                "3",
                "--timeout",
                CLIENT_TIMEOUT,
            ]),
            dir.path(),
        )
    };
    let (mut band, mut ramp) = (follower("band"), follower("ramp"));
    // Connected (without an Origin header, which the daemon accepts) before the
    // experiment is queued, so none of its frames can be missed.
    for f in [&mut band, &mut ramp] {
        let hello = f.expect_line("the hello line", |l| l.starts_with("connected to "));
        assert_eq!(
            hello,
            format!("connected to {url}: period 0.005 s, band [-0.05, +0.05], mode monitoring")
        );
    }

    let id = daemon.queue_abrupt();
    let mut raised_at = Vec::new();
    for (name, f) in [("band", &mut band), ("ramp", &mut ramp)] {
        f.expect_line("the experiment starting", |l| {
            l == format!("experiment {id}: running")
        });
        let raised = f.expect_line("the raised alarm", |l| l.starts_with("alarm "));
        let prefix = format!("alarm raised: residual by {name}, upper side, residual +");
        assert!(raised.starts_with(&prefix), "{raised}");
        let residual = number_after(&raised, "side, residual ");
        assert!(residual > 0.05, "raised above the upper band: {raised}");
        assert!(
            raised.contains(&format!(", experiment {id} at t = ")),
            "{raised}"
        );
        raised_at.push(number_after(&raised, "at t = "));
        // Its diagnosis and its clearing, in whichever order (the diagnosis is made
        // on a thread of its own, 1.5 s of loop time after the raise).
        let mut rest = [
            f.expect_line("the diagnosis or the clearing", |l| l.starts_with("alarm ")),
            f.expect_line("the diagnosis or the clearing", |l| l.starts_with("alarm ")),
        ];
        rest.sort_by_key(|l| !l.contains(" diagnosed: "));
        let [diagnosed, cleared] = rest;
        assert!(
            diagnosed.contains(&format!(" by {name} diagnosed: abrupt on the sensor, +0.5")),
            "{diagnosed}"
        );
        assert!(
            cleared.starts_with(&format!("alarm cleared: residual by {name}, residual "))
                && cleared.ends_with(&format!("(raised in experiment {id})")),
            "{cleared}"
        );
        let status = f.finish();
        assert!(
            status.success(),
            "exits 0 after --count alarm lines: {status:?}\n{}",
            f.transcript()
        );
    }
    // The fault starts at 3 s: the band needs two samples outside (3.005 s), the
    // GLR raises on the step's first sample.
    let (band_t, ramp_t) = (raised_at[0], raised_at[1]);
    assert!(band_t > 3.0 && band_t <= 3.005 + 1e-9, "band at {band_t} s");
    assert!(ramp_t >= 3.0 && ramp_t <= band_t, "ramp GLR at {ramp_t} s");
}

#[test]
fn follower_names_the_url_when_it_cannot_connect_or_times_out() {
    require_tools();
    let dir = tempfile::tempdir().unwrap();
    let nobody = format!("ws://127.0.0.1:{}/ws", free_port());
    let mut f = Proc::spawn(
        "follow_alarms.py (nobody listening)",
        python("follow_alarms.py").args([&nobody, "--timeout", "30"]),
        dir.path(),
    );
    assert_eq!(f.finish().code(), Some(1), "{}", f.transcript());
    let err = f.stderr_text();
    assert!(
        err.starts_with(&format!("follow_alarms: cannot connect to {nobody}: ")),
        "{err}"
    );

    let daemon = Daemon::start(dir.path(), None);
    let url = format!("ws://{}/ws", daemon.addr);
    let mut f = Proc::spawn(
        "follow_alarms.py (no alarm coming)",
        python("follow_alarms.py").args([&url, "--count", "1", "--timeout", "1"]),
        dir.path(),
    );
    assert_eq!(f.finish().code(), Some(1), "{}", f.transcript());
    assert_eq!(
        f.stderr_text().trim(),
        format!("follow_alarms: timed out after 1 s waiting for 1 alarm(s) from {url}")
    );
}

#[test]
fn walkthrough_scores_the_abrupt_fault_and_downloads_every_sample() {
    require_tools();
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(dir.path(), None);
    let work = dir.path().join("walk");
    std::fs::create_dir(&work).unwrap();
    let script = clients_dir().join("rest_walkthrough.sh");
    let mut w = Proc::spawn(
        "rest_walkthrough.sh",
        command("bash")
            .arg(&script)
            .arg(daemon.base())
            .env("MOTORLAB_TOKEN", TOKEN)
            .env("MOTORLAB_WAIT_S", CLIENT_TIMEOUT)
            .current_dir(&work),
        dir.path(),
    );
    let status = w.finish();
    assert!(
        status.success(),
        "the walk-through should exit 0: {status:?}\n{}",
        w.transcript()
    );
    let out = w.stdout.clone();
    let line = |what: &str, pred: &dyn Fn(&str) -> bool| -> String {
        out.iter()
            .find(|l| pred(l))
            .unwrap_or_else(|| panic!("the walk-through printed no {what}\n{}", w.transcript()))
            .clone()
    };
    // Every step has its header.
    for header in [
        "== GET /api/health",
        "== GET /api/status",
        "== GET /api/scenarios",
        "== GET /api/residual",
        "== PUT /api/residual",
        "== POST /api/experiments",
        "== GET /api/experiments?limit=5",
    ] {
        line(header, &|l| l.starts_with(header));
    }
    let queued = line("queued experiment", &|l| {
        l.starts_with("queued experiment ")
    });
    let id = number_after(&queued, "queued experiment ") as i64;
    let delay = line("detection delay", &|l| {
        l.starts_with("abrupt fault on the sensor at t = 3.0 s: detection delay: ")
    });
    let delay_s = number_after(&delay, "detection delay: ");
    assert!(delay_s > 0.0 && delay_s <= 0.005, "{delay}");
    let experiment = daemon.get(&format!("/api/experiments/{id}"));
    assert_eq!(experiment["state"], "finished", "{experiment}");
    let scored = experiment["score"]["faults"][0]["delay_s"].as_f64();
    assert_eq!(
        Some(delay_s),
        scored,
        "the daemon's own score: {experiment}"
    );
    let samples = experiment["samples"].as_u64().unwrap();
    assert!(samples > 0, "{experiment}");
    let rows = line("CSV row count", &|l| l.starts_with("CSV: "));
    assert_eq!(number_after(&rows, "CSV: ") as u64, samples, "{rows}");
    let csv = std::fs::read_to_string(work.join(format!("experiment-{id}.csv"))).unwrap();
    assert_eq!(
        csv.lines().count() as u64,
        samples + 1,
        "header + one row a sample"
    );
    line("history line", &|l| {
        l.starts_with(&format!("#{id} finished "))
    });

    // Without the token the daemon refuses the PUT: the walk stops there, saying so.
    let mut w = Proc::spawn(
        "rest_walkthrough.sh (no token)",
        command("bash")
            .arg(&script)
            .arg(daemon.base())
            .current_dir(&work),
        dir.path(),
    );
    assert_eq!(w.finish().code(), Some(1), "{}", w.transcript());
    let err = w.stderr_text();
    assert!(
        err.contains("rest_walkthrough: FAILED: curl -X PUT") && err.contains("\"unauthorized\""),
        "{err}"
    );
    assert!(
        !w.stdout.iter().any(|l| l.starts_with("== POST")),
        "nothing after the failed step\n{}",
        w.transcript()
    );
    assert_eq!(daemon.get("/api/experiments")["total"], 1);
}

#[test]
fn receiver_verifies_the_daemons_alarm_webhooks_and_rejects_forged_ones() {
    require_tools();
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut r = Proc::spawn(
        "webhook_receiver.py",
        python("webhook_receiver.py").args([
            "--port",
            &port.to_string(),
            "--secret",
            SECRET,
            "--count",
            "2",
            "--timeout",
            CLIENT_TIMEOUT,
        ]),
        dir.path(),
    );
    let receiver = format!("127.0.0.1:{port}");
    r.expect_line("its address", |l| {
        l == format!("listening on http://{receiver}/")
    });

    // Signed with another key: refused, and the receiver says why.
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs() as i64;
    let body = r#"{"type":"alarm.raised","timestamp":"2026-01-01T00:00:00.000Z","data":{"kind":"residual","side":"upper","residual":9.0,"experiment_id":99}}"#;
    let post = |id: &str, ts: i64, secret: &str| {
        let sig = motorlab_server::webhook::sign(secret, id, ts, body.as_bytes()).unwrap();
        let ts = ts.to_string();
        http(
            &receiver,
            "POST",
            "/",
            &[
                ("webhook-id", id),
                ("webhook-timestamp", &ts),
                ("webhook-signature", &sig),
            ],
            body,
        )
        .0
    };
    assert_eq!(post("msg_forged", now, OTHER_SECRET), 401);
    r.expect_line("the forged request's rejection", |l| {
        l.starts_with("rejected (401): msg_forged: no v1 signature matches")
    });
    // Signed with the right key ten minutes ago: a replay, refused.
    assert_eq!(post("msg_replayed", now - 600, SECRET), 401);
    r.expect_line("the replayed request's rejection", |l| {
        l.starts_with("rejected (401): msg_replayed: webhook-timestamp is +6")
    });

    // The daemon's own alarms of an abrupt run: verified and printed.
    let daemon = Daemon::start(dir.path(), Some(&format!("http://{receiver}/")));
    let id = daemon.queue_abrupt();
    let status = r.finish();
    assert!(
        status.success(),
        "the receiver should exit 0 after verifying the run's 2 alarm webhooks: {status:?}\n{}",
        r.transcript()
    );
    let has = |prefix: &str| r.stdout.iter().any(|l| l.starts_with(prefix));
    assert!(
        has("alarm.raised: residual by band, upper side, residual +0.")
            && has("alarm.cleared: residual by band, residual "),
        "{}",
        r.transcript()
    );
    let raised = r
        .stdout
        .iter()
        .find(|l| l.starts_with("alarm.raised"))
        .unwrap();
    assert!(
        raised.contains(&format!(", experiment {id} (msg_")),
        "{raised}"
    );
    assert!(
        !r.stdout.iter().any(|l| l.contains("experiment 99")),
        "the forged alarm is not reported as an event\n{}",
        r.transcript()
    );
    // And the daemon saw them answered 204 (it records the answer just after).
    let deadline = Instant::now() + WAIT;
    loop {
        let log = daemon.get("/api/webhooks/deliveries");
        let items = log["items"].as_array().unwrap();
        if items.len() == 2
            && items
                .iter()
                .all(|d| d["state"] == "delivered" && d["last_status"] == 204)
        {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "deliveries not recorded as delivered with 204: {log}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(daemon);
}

#[test]
fn lab_alarms_prints_every_benchs_alarms_live_then_as_history() {
    require_tools();
    let nats = motorlab_testkit::nats::NatsServer::start();
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start_with(
        dir.path(),
        None,
        &format!("\n[nats]\nurl = \"{}\"\nbench = \"bench-7\"\n", nats.url()),
    );
    // The bench is on the bus (its status in the bucket) before the follower looks.
    let since = std::time::Instant::now();
    while daemon.get("/api/status")["bus"]["status_sent"]
        .as_u64()
        .unwrap_or(0)
        == 0
    {
        assert!(
            since.elapsed() < Duration::from_secs(60),
            "the bench never reached the bus"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut live = Proc::spawn(
        "lab_alarms.py",
        python("lab_alarms.py").args([
            &nats.url(),
            "--history",
            "0",
            "--count",
            "3",
            "--timeout",
            CLIENT_TIMEOUT,
        ]),
        dir.path(),
    );
    let hello = live.expect_line("the connected line", |l| l.starts_with("connected to "));
    assert_eq!(
        hello,
        format!(
            "connected to {}: stream motorlab_events (0 events); benches: bench-7 monitoring",
            nats.url()
        )
    );
    daemon.queue_abrupt();
    let mut raised = Vec::new();
    for _ in 0..3 {
        raised.push(live.expect_line("a raise", |l| l.starts_with("bench-7 alarm ")));
    }
    raised.sort();
    let mut detectors: Vec<&str> = raised
        .iter()
        .map(|line| {
            let (_, after) = line
                .split_once(" raised by ")
                .unwrap_or_else(|| panic!("{line}"));
            let (detector, rest) = after.split_once(", ").unwrap();
            assert!(rest.starts_with("upper side, residual +0."), "{line}");
            detector
        })
        .collect();
    detectors.sort();
    assert_eq!(detectors, ["band", "cusum", "ramp"], "{raised:?}");
    assert!(
        live.finish().success(),
        "exits 0 after --count: {}",
        live.transcript()
    );

    // A late follower gets them from the stream.
    let mut late = Proc::spawn(
        "lab_alarms.py --history",
        python("lab_alarms.py").args([&nats.url(), "--history", "100", "--timeout", "1"]),
        dir.path(),
    );
    late.expect_line("the connected line", |l| l.starts_with("connected to "));
    let mut history = Vec::new();
    for _ in 0..3 {
        history.push(late.expect_line("a raise in the history", |l| {
            l.starts_with("history: bench-7 alarm ") && l.contains(" raised by ")
        }));
    }
    history.sort();
    let history: Vec<String> = history
        .iter()
        .map(|l| l["history: ".len()..].to_string())
        .collect();
    assert_eq!(history, raised, "the same raises, once each");
    assert!(late.finish().success(), "{}", late.transcript());
}

#[test]
fn lab_alarms_names_the_server_it_cannot_reach_or_that_refuses_it() {
    require_tools();
    let dir = tempfile::tempdir().unwrap();
    let nobody = format!("nats://127.0.0.1:{}", free_port());
    let mut f = Proc::spawn(
        "lab_alarms.py (nobody listening)",
        python("lab_alarms.py").args([&nobody, "--timeout", "5"]),
        dir.path(),
    );
    assert_eq!(f.finish().code(), Some(1), "{}", f.transcript());
    let err = f.stderr_text();
    assert!(
        err.starts_with(&format!("lab_alarms: cannot connect to {nobody}: ")),
        "{err}"
    );

    let nats = motorlab_testkit::nats::NatsServer::builder()
        .user("viewer", "viewer-secret")
        .start();
    let mut f = Proc::spawn(
        "lab_alarms.py (wrong password)",
        python("lab_alarms.py").args([
            &nats.url(),
            "--user",
            "viewer",
            "--password",
            "nope",
            "--timeout",
            "5",
        ]),
        dir.path(),
    );
    assert_eq!(f.finish().code(), Some(1), "{}", f.transcript());
    let err = f.stderr_text();
    assert!(
        err.starts_with(&format!("lab_alarms: cannot connect to {}: ", nats.url()))
            && err.to_lowercase().contains("authorization violation"),
        "{err}"
    );
}
