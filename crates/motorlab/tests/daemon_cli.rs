//! `motorlab run` as a process: it serves, it stops cleanly on SIGTERM (experiment
//! stopped, output at 0 V, exit 0), and after `kill -9` mid-experiment (mid-chunk)
//! the next start finds the database sound, the experiment `interrupted` with its
//! flushed samples, and every tick recorded before the kill once, in order.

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
    start_with_token(storage, None)
}

/// A daemon with `MOTORLAB_TOKEN` set to `token`, or unset.
fn start_with_token(storage: &Path, token: Option<&str>) -> Proc {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_motorlab"));
    cmd.args(["run", "--config"])
        .arg(repo("config/default.toml"))
        .args(["--listen", "127.0.0.1:0", "--storage"])
        .arg(storage)
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    match token {
        Some(t) => cmd.env("MOTORLAB_TOKEN", t),
        None => cmd.env_remove("MOTORLAB_TOKEN"),
    };
    let mut child = cmd.spawn().expect("the daemon starts");
    let base = util::listening_address(&mut child);
    Proc { child, base }
}

/// A minimal HTTP client on loopback (the tests need no HTTP library). It speaks
/// HTTP/1.0, so that every answer, a streamed download too, comes whole and
/// unchunked, delimited by the close.
fn http(base: &str, method: &str, path: &str, body: &str) -> (u16, String) {
    http_as(base, None, method, path, body)
}

/// [`http`] with `Authorization: Bearer token`.
fn http_as(base: &str, token: Option<&str>, method: &str, path: &str, body: &str) -> (u16, String) {
    util::http_as(base, token, method, path, body)
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn wait_for(what: &str, mut f: impl FnMut() -> bool) {
    let since = Instant::now();
    while !f() {
        assert!(
            since.elapsed() < Duration::from_secs(60),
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
    // Until it has recorded a while: several batches committed (a paced run of 30 s
    // cannot end meanwhile).
    wait_for("200 samples committed", || {
        json(&http(&p.base, "GET", &format!("/api/experiments/{id}"), "").1)["samples"].as_u64()
            >= Some(200)
    });
    p.child.kill().unwrap(); // SIGKILL: no chance to clean up
    p.child.wait().unwrap();

    let p = start(dir.path());
    let e = json(&http(&p.base, "GET", &format!("/api/experiments/{id}"), "").1);
    assert_eq!(e["state"], "interrupted", "{e}");
    let recorded = e["samples"].as_u64().unwrap();
    assert!(
        recorded >= 200,
        "the committed samples are kept: {recorded}"
    );
    let (status, csv) = http(
        &p.base,
        "GET",
        &format!("/api/experiments/{id}/samples?format=csv"),
        "",
    );
    assert_eq!(status, 200);
    // What was committed is intact: every row from tick 0 on, in order, each hole
    // in the ticks a period the loop missed (its next row says so: `late`).
    let rows: Vec<(u64, bool)> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap(), f[8] == "1")
        })
        .collect();
    assert!(csv.starts_with("tick,loop_tick,t_s,u_v,y,y_hat,r,alarm,late,"));
    assert_eq!(rows.len() as u64, recorded);
    assert_eq!(rows[0].0, 0);
    for w in rows.windows(2) {
        let ((a, _), (b, late)) = (w[0], w[1]);
        assert!(
            b == a + 1 || (b > a && late),
            "tick {b} after {a} (late: {late})"
        );
    }
    // The monitoring and the run before the kill, and the new daemon's ticks after
    // it: every loop tick of the killed daemon up to its last write, once, in
    // order; then a segment of the new one.
    wait_for("the new daemon's first ticks recorded", || {
        let (_, b) = http(
            &p.base,
            "GET",
            "/api/provenance?from_unix_ms=0&to_unix_ms=1e16",
            "",
        );
        json(&b)["segments"]
            .as_array()
            .is_some_and(|s| s.len() == 2)
    });
    let (status, all) = http(
        &p.base,
        "GET",
        "/api/samples?from_unix_ms=0&to_unix_ms=1e16",
        "",
    );
    assert_eq!(status, 200);
    let all = json(&all);
    let rows = all["samples"].as_array().unwrap();
    let first_segment = rows[0]["segment"].as_i64().unwrap();
    let old: Vec<&serde_json::Value> = rows
        .iter()
        .filter(|r| r["segment"] == first_segment)
        .collect();
    assert_eq!(old[0]["loop_tick"], 0);
    for w in old.windows(2) {
        let (a, b) = (
            w[0]["loop_tick"].as_u64().unwrap(),
            w[1]["loop_tick"].as_u64().unwrap(),
        );
        assert_eq!(
            b,
            a + 1 + w[1]["missed_before"].as_u64().unwrap(),
            "tick {b} after {a}"
        );
    }
    let in_run = old.iter().filter(|r| r["experiment_id"] == id).count() as u64;
    assert_eq!(in_run, recorded, "the interrupted run's ticks in the range");
    assert!(
        rows.iter().any(|r| r["segment"] != first_segment),
        "the new daemon records"
    );
    stop(p);
    let opened = motorlab_server::store::Store::open(dir.path()).unwrap();
    assert_eq!(opened.store.integrity_check().unwrap(), "ok");
}

fn stop(mut p: Proc) {
    let pid = p.child.id().to_string();
    let _ = Command::new("kill").args(["-TERM", &pid]).status();
    let _ = p.child.wait();
}

// The token can come from the environment (a container's secret need not be in its
// configuration file): then every change needs it, and reading does not.
#[test]
fn motorlab_token_from_the_environment_guards_every_change() {
    const TOKEN: &str = "a-token-from-the-environment";
    let dir = tempfile::tempdir().unwrap();
    let p = start_with_token(dir.path(), Some(TOKEN));
    let body = r#"{"duration_s": 1, "faults": []}"#;
    let (status, answer) = http(&p.base, "POST", "/api/experiments", body);
    assert_eq!(status, 401, "{answer}");
    let (status, answer) = http_as(
        &p.base,
        Some("a-wrong-token"),
        "POST",
        "/api/experiments",
        body,
    );
    assert_eq!(status, 401, "{answer}");
    let (status, answer) = http_as(&p.base, Some(TOKEN), "POST", "/api/experiments", body);
    assert_eq!(status, 201, "{answer}");
    assert_eq!(http(&p.base, "GET", "/api/status", "").0, 200);
    stop(p);
}

/// `motorlab run` on config/default.toml with the real-time rights taken away:
/// no `RLIMIT_RTPRIO` nor locked memory, and as root also no `CAP_SYS_NICE` nor
/// `CAP_IPC_LOCK` (util-linux's `prlimit` and `setpriv`). Its stderr goes to `log`.
fn start_without_realtime(storage: &Path, log: &Path) -> Proc {
    let mut cmd = Command::new("prlimit");
    cmd.args(["--rtprio=0:0", "--memlock=65536:65536", "--"]);
    let root = std::fs::read_to_string("/proc/self/status")
        .unwrap()
        .lines()
        .any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(1) == Some("0"));
    if root {
        cmd.args([
            "setpriv",
            "--inh-caps=-sys_nice,-ipc_lock",
            "--bounding-set=-sys_nice,-ipc_lock",
            "--",
        ]);
    }
    cmd.arg(env!("CARGO_BIN_EXE_motorlab"))
        .args(["run", "--config"])
        .arg(repo("config/default.toml"))
        .args(["--listen", "127.0.0.1:0", "--storage"])
        .arg(storage)
        .env_remove("MOTORLAB_TOKEN")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(log).unwrap());
    let mut child = cmd.spawn().expect("prlimit and setpriv (util-linux) run");
    let base = util::listening_address(&mut child);
    Proc { child, base }
}

// config/default.toml asks for SCHED_FIFO and mlockall. Where the system grants
// them (root here), the loop is real-time, and the status says so; where it
// refuses them, the daemon runs anyway: its log and its status say which request
// was refused and why, and an experiment runs to its end.
#[test]
fn the_default_configuration_is_real_time_and_a_refusal_never_stops_the_run() {
    use motorlab_testkit::privileges::{may_lock_all_memory, may_run_fifo};
    let dir = tempfile::tempdir().unwrap();
    let p = start(dir.path());
    let st = json(&http(&p.base, "GET", "/api/status", "").1);
    let granted = may_run_fifo(80) && may_lock_all_memory();
    assert_eq!(st["loop"]["realtime"], granted, "{}", st["loop"]);
    stop(p);

    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("stderr.log");
    let p = start_without_realtime(&dir.path().join("data"), &log);
    let st = json(&http(&p.base, "GET", "/api/status", "").1);
    let settings = &st["loop"]["realtime_settings"];
    assert_eq!(st["loop"]["realtime"], false, "{settings}");
    for key in ["fifo", "memory_locked"] {
        assert_eq!(settings[key]["state"], "failed", "{key}: {settings}");
        let why = settings[key]["detail"].as_str().unwrap_or("");
        assert!(
            why.contains("not permitted") || why.contains("Cannot allocate"),
            "{key}: {settings}"
        );
    }
    let (status, body) = http(
        &p.base,
        "POST",
        "/api/experiments",
        r#"{"duration_s": 0.5, "faults": []}"#,
    );
    assert_eq!(status, 201, "{body}");
    let id = json(&body)["id"].as_i64().unwrap();
    wait_for("the experiment to finish", || {
        json(&http(&p.base, "GET", &format!("/api/experiments/{id}"), "").1)["state"] == "finished"
    });
    stop(p);
    let log = std::fs::read_to_string(&log).unwrap();
    for name in ["SCHED_FIFO", "mlockall"] {
        assert!(
            log.lines().any(|l| l.contains(name)
                && l.contains("not in effect")
                && l.contains("running without it")),
            "no warning about {name}:\n{log}"
        );
    }
}

/// `motorlab run` on config/default.toml (loopback, no token) with `extra` args and
/// `MOTORLAB_TOKEN` as given, expected to refuse to start: its exit status and
/// stderr. A daemon that starts instead fails the test (and is killed).
fn refused_start(storage: &Path, extra: &[&str], token: Option<&str>) -> String {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_motorlab"));
    cmd.args(["run", "--config"])
        .arg(repo("config/default.toml"))
        .arg("--storage")
        .arg(storage)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    match token {
        Some(t) => cmd.env("MOTORLAB_TOKEN", t),
        None => cmd.env_remove("MOTORLAB_TOKEN"),
    };
    let mut child = cmd.spawn().expect("the daemon starts");
    let status = util::exited(
        &mut child,
        Duration::from_secs(30),
        &format!("as motorlab run {extra:?} (MOTORLAB_TOKEN={token:?}): it should have refused"),
    );
    let mut stdout = String::new();
    let mut stderr = String::new();
    use std::io::Read;
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    assert!(!status.success(), "{stdout}{stderr}");
    assert!(
        !stdout.contains("listening"),
        "it must not have listened: {stdout}"
    );
    stderr
}

// The token guard checks the address the daemon really listens on and the token it
// really has: `--listen 0.0.0.0` on a loopback configuration file started
// unauthenticated (issue 12, finding 2).
#[test]
fn the_token_guard_checks_the_effective_listen_address() {
    let dir = tempfile::tempdir().unwrap();
    let err = refused_start(dir.path(), &["--listen", "0.0.0.0:0"], None);
    assert!(
        err.contains("0.0.0.0") && err.contains("needs a token") && err.contains("MOTORLAB_TOKEN"),
        "{err}"
    );
}

// `MOTORLAB_TOKEN=` (set, empty) passed the guard and then disabled auth;
// `MOTORLAB_TOKEN=abc` was taken though a file token needs 16 characters.
#[test]
fn an_empty_or_short_motorlab_token_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    for short in ["", "abc"] {
        for listen in [["--listen", "0.0.0.0:0"], ["--listen", "127.0.0.1:0"]] {
            let err = refused_start(dir.path(), &listen, Some(short));
            assert!(
                err.contains("MOTORLAB_TOKEN") && err.contains("at least 16 characters"),
                "MOTORLAB_TOKEN={short:?} {listen:?}: {err}"
            );
        }
    }
}

// A proper token from the environment: the daemon starts beyond loopback, and
// every change needs that token.
#[test]
fn a_long_motorlab_token_opens_every_address_and_is_required() {
    const TOKEN: &str = "sixteen-chars-ok";
    let dir = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_motorlab"));
    cmd.args(["run", "--config"])
        .arg(repo("config/default.toml"))
        .args(["--listen", "0.0.0.0:0", "--storage"])
        .arg(dir.path())
        .env("MOTORLAB_TOKEN", TOKEN)
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    let mut child = cmd.spawn().unwrap();
    let listening = util::listening_address(&mut child);
    let port = listening.rsplit(':').next().unwrap();
    let p = Proc {
        child,
        base: format!("http://127.0.0.1:{port}"),
    };
    let body = r#"{"duration_s": 1, "faults": []}"#;
    let (status, answer) = http(&p.base, "POST", "/api/experiments", body);
    assert_eq!(status, 401, "{answer}");
    let (status, answer) = http_as(&p.base, Some(TOKEN), "POST", "/api/experiments", body);
    assert_eq!(status, 201, "{answer}");
    stop(p);
}
