//! `motorlab run` as a process: it serves, it stops cleanly on SIGTERM (experiment
//! stopped, output at 0 V, exit 0), and after `kill -9` mid-experiment the next start
//! finds the database sound and the experiment `interrupted` with its flushed samples.

mod util;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use util::repo;

/// A daemon process on an ephemeral port; its address from its first stdout line.
struct Proc {
    child: Child,
    base: String,
}

fn start(storage: &Path) -> Proc {
    let mut child = Command::new(env!("CARGO_BIN_EXE_motorlab"))
        .args(["run", "--config"])
        .arg(repo("config/default.toml"))
        .args(["--listen", "127.0.0.1:0", "--storage"])
        .arg(storage)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("the daemon starts");
    let base = util::listening_address(&mut child);
    Proc { child, base }
}

/// A minimal HTTP client on loopback (the tests need no HTTP library). It speaks
/// HTTP/1.0, so that every answer, a streamed download too, comes whole and
/// unchunked, delimited by the close.
fn http(base: &str, method: &str, path: &str, body: &str) -> (u16, String) {
    use std::io::{Read, Write};
    let addr = base.strip_prefix("http://").unwrap();
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.0\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    let status = out[9..12].parse().unwrap();
    let body = out
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (status, body)
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn wait_for(what: &str, mut f: impl FnMut() -> bool) {
    let since = Instant::now();
    while !f() {
        assert!(
            since.elapsed() < Duration::from_secs(20),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn sigterm_stops_the_experiment_and_exits_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let mut p = start(dir.path());
    let (status, body) = http(
        &p.base,
        "POST",
        "/api/experiments",
        r#"{"duration_s": 30, "faults": []}"#,
    );
    assert_eq!(status, 201, "{body}");
    let id = json(&body)["id"].as_i64().unwrap();
    wait_for("the experiment to run", || {
        json(&http(&p.base, "GET", &format!("/api/experiments/{id}"), "").1)["phase"] == "running"
    });
    let pid = p.child.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success()
    );
    let exit = p.child.wait().unwrap();
    assert!(exit.success(), "exit status {exit:?}");

    let p = start(dir.path());
    let e = json(&http(&p.base, "GET", &format!("/api/experiments/{id}"), "").1);
    assert_eq!(e["state"], "stopped", "{e}");
    assert!(e["samples"].as_u64().unwrap() > 0);
    stop(p);
}

// Found by the packaging tests: the daemon said it listened before it caught
// SIGTERM, so a service manager's stop in that moment killed it without its 0 V path
// (9 of 20 tries). A SIGTERM straight after the line must take the clean exit.
#[test]
fn sigterm_right_after_listening_takes_the_clean_exit() {
    for _ in 0..5 {
        let dir = tempfile::tempdir().unwrap();
        let mut p = start(dir.path());
        assert!(
            Command::new("kill")
                .args(["-TERM", &p.child.id().to_string()])
                .status()
                .unwrap()
                .success()
        );
        let exit = p.child.wait().unwrap();
        assert!(exit.success(), "exit status {exit:?}: killed by the signal");
    }
}

#[test]
fn kill_9_mid_experiment_leaves_a_sound_database_and_an_interrupted_experiment() {
    let dir = tempfile::tempdir().unwrap();
    let mut p = start(dir.path());
    let (_, body) = http(
        &p.base,
        "POST",
        "/api/experiments",
        r#"{"duration_s": 30, "faults": []}"#,
    );
    let id = json(&body)["id"].as_i64().unwrap();
    // Let it record for a while (several batches committed).
    std::thread::sleep(Duration::from_millis(1500));
    p.child.kill().unwrap(); // SIGKILL: no chance to clean up
    p.child.wait().unwrap();

    let p = start(dir.path());
    let e = json(&http(&p.base, "GET", &format!("/api/experiments/{id}"), "").1);
    assert_eq!(e["state"], "interrupted", "{e}");
    let recorded = e["samples"].as_u64().unwrap();
    assert!(recorded >= 100, "the flushed samples are kept: {recorded}");
    let (status, csv) = http(
        &p.base,
        "GET",
        &format!("/api/experiments/{id}/samples?format=csv"),
        "",
    );
    assert_eq!(status, 200);
    // Contiguous from tick 0: what was committed is intact.
    let ticks: Vec<u64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(ticks.len() as u64, recorded);
    assert!(ticks.iter().enumerate().all(|(i, &t)| t == i as u64));
    stop(p);
    let opened = motorlab_server::store::Store::open(dir.path()).unwrap();
    assert_eq!(opened.store.integrity_check().unwrap(), "ok");
}

fn stop(mut p: Proc) {
    let pid = p.child.id().to_string();
    let _ = Command::new("kill").args(["-TERM", &pid]).status();
    let _ = p.child.wait();
}
