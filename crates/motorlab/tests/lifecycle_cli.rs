//! `motorlab run` as processes (issue 12, findings 4 and 9): a second daemon on the
//! same storage exits at once naming the lock and its holder, while the first runs
//! on; after `kill -9` the next start is not blocked by the dead one's lock and
//! closes what it left open: the running experiment `interrupted`, ended at its last
//! sample, the queued ones `not_run`, and one end event for each of them and for the
//! alarm left raised (`"closed_by": "restart"`).
//!
//! Every wait polls a condition with a bounded deadline.

mod util;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;
use util::repo;

const WAIT: Duration = Duration::from_secs(60);

struct Proc {
    child: Child,
    base: String,
}

fn command(config: &Path, storage: &Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_motorlab"));
    cmd.args(["run", "--config"])
        .arg(config)
        .args(["--listen", "127.0.0.1:0", "--storage"])
        .arg(storage)
        .env_remove("MOTORLAB_TOKEN")
        .stdout(Stdio::piped());
    cmd
}

fn start(config: &Path, storage: &Path) -> Proc {
    let mut child = command(config, storage)
        .stderr(Stdio::null())
        .spawn()
        .expect("the daemon starts");
    let base = util::listening_address(&mut child);
    Proc { child, base }
}

fn stop(mut p: Proc) {
    let _ = Command::new("kill")
        .args(["-TERM", &p.child.id().to_string()])
        .status();
    let _ = p.child.wait();
}

/// HTTP/1.0 on loopback: the answer's JSON (null when it is none).
fn http(base: &str, method: &str, path: &str, body: &str) -> (u16, Value) {
    let (status, text) = util::http_as(base, None, method, path, body);
    (status, serde_json::from_str(&text).unwrap_or(Value::Null))
}

fn http_text(base: &str, path: &str) -> String {
    util::http_as(base, None, "GET", path, "").1
}

fn wait_for(what: &str, mut f: impl FnMut() -> bool) {
    let since = Instant::now();
    while !f() {
        assert!(since.elapsed() < WAIT, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn post(base: &str, body: &str) -> i64 {
    let (status, e) = http(base, "POST", "/api/experiments", body);
    assert_eq!(status, 201, "{e}");
    e["id"].as_i64().unwrap()
}

fn experiment(base: &str, id: i64) -> Value {
    http(base, "GET", &format!("/api/experiments/{id}"), "").1
}

/// A webhook receiver on a thread: every POST body, answered 204 (the thread
/// blocks in accept and ends with the test process).
struct Receiver {
    url: String,
    bodies: Arc<Mutex<Vec<Value>>>,
}

impl Receiver {
    fn start() -> Receiver {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("http://{}/hook", listener.local_addr().unwrap());
        let bodies = Arc::new(Mutex::new(Vec::new()));
        let kept = Arc::clone(&bodies);
        std::thread::spawn(move || {
            for stream in listener.incoming() {
                let Ok(stream) = stream else { continue };
                let _ = stream.set_read_timeout(Some(Duration::from_secs(5)));
                let mut reader = BufReader::new(stream);
                let mut length = 0usize;
                let mut line = String::new();
                while reader.read_line(&mut line).is_ok_and(|n| n > 2) {
                    if let Some((k, v)) = line.split_once(':')
                        && k.eq_ignore_ascii_case("content-length")
                    {
                        length = v.trim().parse().unwrap_or(0);
                    }
                    line.clear();
                }
                let mut body = vec![0u8; length];
                if reader.read_exact(&mut body).is_ok()
                    && let Ok(v) = serde_json::from_slice::<Value>(&body)
                {
                    kept.lock().unwrap().push(v);
                }
                let _ = reader.get_mut().write_all(
                    b"HTTP/1.1 204 No Content\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
                );
            }
        });
        Receiver { url, bodies }
    }

    fn of_type(&self, kind: &str) -> Vec<Value> {
        self.bodies
            .lock()
            .unwrap()
            .iter()
            .filter(|b| b["type"] == kind)
            .map(|b| b["data"].clone())
            .collect()
    }
}

/// The default configuration with an endpoint for every event.
fn config_with_webhooks(dir: &Path, url: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo("config/default.toml")).unwrap();
    let path = dir.join("motorlab.toml");
    std::fs::write(
        &path,
        format!(
            "{text}\n[[webhooks]]\nurl = \"{url}\"\nsecret = \"whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw\"\nevents = [\"alarm.raised\", \"alarm.cleared\", \"experiment.finished\"]\n"
        ),
    )
    .unwrap();
    path
}

#[test]
fn a_second_daemon_on_the_same_storage_exits_naming_the_lock_and_its_holder() {
    let dir = tempfile::tempdir().unwrap();
    let config = repo("config/default.toml");
    let first = start(&config, dir.path());
    let id = post(&first.base, r#"{"duration_s": 2, "faults": []}"#);
    wait_for("the run", || {
        experiment(&first.base, id)["phase"] == "running"
    });

    let mut second = command(&config, dir.path())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = util::exited(
        &mut second,
        WAIT,
        "as a second daemon on the same storage: it should have refused",
    );
    let mut stderr = String::new();
    second
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    assert!(
        stderr.contains(&format!("storage directory {}", dir.path().display()))
            && stderr.contains("in use by another motorlab daemon")
            && stderr.contains(&format!("PID {}", first.child.id())),
        "{stderr}"
    );
    // The first one's run is untouched.
    assert_eq!(experiment(&first.base, id)["state"], "running");
    wait_for("the run to end", || {
        experiment(&first.base, id)["state"] != "running"
    });
    assert_eq!(experiment(&first.base, id)["state"], "finished");
    stop(first);
}

#[test]
fn after_kill_9_the_next_start_closes_what_was_left_open() {
    let dir = tempfile::tempdir().unwrap();
    let storage = dir.path().join("storage");
    let receiver = Receiver::start();
    let config = config_with_webhooks(dir.path(), &receiver.url);
    let mut p = start(&config, &storage);
    // A band the residual (near 0) stays below: an alarm raised for good.
    let (status, band) = http(
        &p.base,
        "PUT",
        "/api/residual",
        r#"{"lower": 1.0, "upper": 2.0}"#,
    );
    assert_eq!(status, 200, "{band}");
    let running = post(&p.base, r#"{"duration_s": 30, "faults": []}"#);
    let queued = [
        post(&p.base, r#"{"duration_s": 1, "faults": []}"#),
        post(&p.base, r#"{"duration_s": 1, "faults": []}"#),
    ];
    wait_for("200 samples committed and an alarm raised", || {
        experiment(&p.base, running)["samples"].as_u64() >= Some(200)
            && !receiver.of_type("alarm.raised").is_empty()
    });
    let old_pid = p.child.id();
    p.child.kill().unwrap(); // SIGKILL: no chance to clean up
    p.child.wait().unwrap();
    // The dead daemon's lock file is still there, naming it: no obstacle.
    let lock = std::fs::read_to_string(storage.join("motorlab.lock")).unwrap();
    assert_eq!(lock.trim(), old_pid.to_string());

    let p = start(&config, &storage);
    let e = experiment(&p.base, running);
    assert_eq!(e["state"], "interrupted", "{e}");
    // Its end is its last recorded sample (its start plus the sample's t_s), not
    // the restart.
    let csv = http_text(
        &p.base,
        &format!("/api/experiments/{running}/samples?format=csv"),
    );
    let last_t_s: f64 = csv
        .lines()
        .last()
        .and_then(|l| l.split(',').nth(2))
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no samples: {csv:.200}"));
    let started = e["started_ms"].as_i64().unwrap();
    let ended = e["ended_ms"].as_i64().unwrap();
    assert_eq!(ended, started + (last_t_s * 1000.0).round() as i64, "{e}");
    for id in queued {
        let e = experiment(&p.base, id);
        assert_eq!(e["state"], "not_run", "{e}");
        assert_eq!(e["message"], "never ran: the daemon stopped", "{e}");
    }

    // One end event per experiment, and the alarm left raised closed, all marked as
    // closed by the restart.
    let ids = [running, queued[0], queued[1]];
    wait_for("the end events", || {
        let ends = receiver.of_type("experiment.finished");
        ids.iter().all(|id| ends.iter().any(|e| e["id"] == *id))
            && receiver
                .of_type("alarm.cleared")
                .iter()
                .any(|c| c["closed_by"] == "restart")
    });
    let ends = receiver.of_type("experiment.finished");
    for id in ids {
        let mine: Vec<&Value> = ends.iter().filter(|e| e["id"] == id).collect();
        assert_eq!(mine.len(), 1, "one end for {id}: {ends:?}");
        assert_eq!(mine[0]["closed_by"], "restart", "{mine:?}");
    }

    // The alarm log kept the episode the dead daemon had open, closed now as
    // interrupted, at the last tick it recorded; its closing names it.
    let (status, page) = http(&p.base, "GET", "/api/alarms?state=interrupted", "");
    assert_eq!(status, 200, "{page}");
    let items = page["items"].as_array().unwrap();
    assert_eq!(items.len(), 1, "{page}");
    let a = &items[0];
    assert_eq!(a["experiment_id"], running, "{a}");
    assert_eq!(a["closed_by"], "restart", "{a}");
    assert_eq!(a["acknowledged"], false, "{a}");
    let ended = a["ended_unix_ms"].as_f64().unwrap();
    assert!(ended >= a["raised_unix_ms"].as_f64().unwrap(), "{a}");
    assert!(
        ended as i64 <= started + (last_t_s * 1000.0).round() as i64 + 1000,
        "{a}"
    );
    let closing = receiver
        .of_type("alarm.cleared")
        .into_iter()
        .find(|c| c["closed_by"] == "restart")
        .unwrap();
    assert_eq!(closing["alarm_id"], a["id"], "{closing}");
    assert_eq!(page["total"], 1);
    stop(p);
}
