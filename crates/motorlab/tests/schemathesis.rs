//! schemathesis against a live daemon: the binary on the simulated card with
//! experiments unpaced and a token set, tested from its own `/api/openapi.json`
//! with every check schemathesis has (server errors, undocumented status codes,
//! response schemas and content types, schema-valid data refused, schema-invalid
//! data accepted, deleted resources still there, auth ignored, unsupported methods,
//! slow responses), on a fixed seed and a bounded budget. Afterwards the daemon
//! must still be healthy, must not have panicked, and must stop cleanly.
//!
//! Needs schemathesis 4.32.5 (`crates/motorlab/tests/requirements.txt`): `cargo xtask
//! setup` installs it into `target/xtask/venv`, whose python3 is used first
//! (`motorlab_testkit::tools`); the test says so when it is missing. Per-operation
//! exceptions are in `tests/schemathesis.toml`.

mod util;

use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use motorlab_testkit::tools;
use util::repo;

/// The schemathesis release this test is written for (its options and checks).
const SCHEMATHESIS: &str = "4.32.5";
const INSTALL: &str =
    "run `cargo xtask setup` (it installs schemathesis==4.32.5 into target/xtask/venv)";
/// What schemathesis may spend generating and sending requests (s).
const BUDGET_S: u64 = 100;
/// The whole run, start-up, the stateful phase and shrinking included, is killed
/// after this: a failure bound, not a pace. 170 s was beaten once on a clean clone
/// (the two runs of this file share two cores, and the recording's range downloads
/// of a debug build are the heaviest answers), where a run takes about 107 s here.
const HARD_LIMIT: Duration = Duration::from_secs(360);
const TOKEN: &str = "schemathesis-token-0123456789";

/// Runs schemathesis' CLI through python3 (the xtask venv's when it is there), so no
/// console script needs to be on PATH.
fn schemathesis() -> Command {
    let mut c = tools::command("python3");
    c.args([
        "-c",
        "import sys; from schemathesis.cli import schemathesis; sys.argv[0] = 'schemathesis'; sys.exit(schemathesis())",
    ]);
    c
}

/// Fails with the install command unless the pinned release is importable.
fn require_schemathesis() {
    let out = tools::command("python3")
        .args([
            "-c",
            "import importlib.metadata as m, schemathesis.cli; print(m.version('schemathesis'))",
        ])
        .output();
    let version = match out {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).trim().to_string(),
        Ok(o) => panic!(
            "schemathesis is not installed for python3 ({}): {INSTALL}",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => panic!("python3 does not run ({e}): {INSTALL}"),
    };
    assert_eq!(
        version, SCHEMATHESIS,
        "schemathesis {version} is installed; this test is written for {SCHEMATHESIS}: {INSTALL}"
    );
}

struct Daemon {
    child: Child,
    base: String,
}

/// `config/default.toml` with experiments unpaced and a token, started on an
/// ephemeral port, recording in `dir`, its log in `dir/daemon.log`.
fn start(dir: &Path) -> Daemon {
    let text = std::fs::read_to_string(repo("config/default.toml")).unwrap();
    let text = text.replacen("[loop]", "[loop]\npace = \"free\"", 1);
    let config = dir.join("config.toml");
    std::fs::write(&config, format!("{text}\n[server]\ntoken = \"{TOKEN}\"\n")).unwrap();
    let log = std::fs::File::create(dir.join("daemon.log")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_motorlab"))
        .args(["run", "--config"])
        .arg(&config)
        .args(["--listen", "127.0.0.1:0", "--storage"])
        .arg(dir.join("data"))
        .env_remove("MOTORLAB_TOKEN")
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .expect("the daemon starts");
    let base = util::listening_address(&mut child);
    Daemon { child, base }
}

/// One GET on loopback: the status line's code.
fn get_status(base: &str, path: &str) -> u16 {
    use std::io::Write;
    let addr = base.strip_prefix("http://").unwrap();
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    out.get(9..12).and_then(|c| c.parse().ok()).unwrap_or(0)
}

fn tail(text: &str, lines: usize) -> String {
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Runs schemathesis to its end (killed after [`HARD_LIMIT`]): its exit status, or
/// None when it was killed, and what it printed.
fn finish(mut cmd: Command) -> (Option<std::process::ExitStatus>, String, String) {
    let mut run = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs schemathesis");
    // Read both streams on their own threads, so a full pipe never blocks it.
    let mut stdout = run.stdout.take().unwrap();
    let mut stderr = run.stderr.take().unwrap();
    let out = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stdout.read_to_string(&mut s);
        s
    });
    let err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let since = Instant::now();
    let status = loop {
        if let Some(status) = run.try_wait().unwrap() {
            break Some(status);
        }
        if since.elapsed() > HARD_LIMIT {
            let _ = run.kill();
            let _ = run.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    (status, out.join().unwrap(), err.join().unwrap())
}

#[test]
fn schemathesis_finds_nothing_against_the_live_daemon() {
    require_schemathesis();
    let dir = tempfile::tempdir().unwrap();
    let mut daemon = start(dir.path());
    let report = dir.path().join("report");
    let mut run = schemathesis();
    run.arg("--config-file")
        .arg(repo("crates/motorlab/tests/schemathesis.toml"))
        .arg("run")
        .arg(format!("{}/api/openapi.json", daemon.base))
        .args(["--header", &format!("Authorization: Bearer {TOKEN}")])
        .args(["--checks", "all"])
        .args(["--max-examples", "30"])
        .args(["--max-time", &BUDGET_S.to_string()])
        .args(["--seed", "20260501"])
        // No example database: every run starts from the seed alone.
        .args(["--generation-database", "none"])
        .args(["--workers", "1"])
        .args(["--request-timeout", "10"])
        // A slow answer is a finding too (the daemon answers in milliseconds).
        .args(["--max-response-time", "5"])
        .args(["--no-color", "--report", "junit", "--report-dir"])
        .arg(&report)
        .current_dir(dir.path());
    let (status, out, err) = finish(run);

    // The daemon survived all of it: still healthy, no panic in its log, and it
    // stops cleanly.
    let health = get_status(&daemon.base, "/api/health");
    let pid = daemon.child.id().to_string();
    let _ = Command::new("kill").args(["-TERM", &pid]).status();
    let stopped_at = Instant::now();
    let exit = loop {
        if let Some(s) = daemon.child.try_wait().unwrap() {
            break Some(s);
        }
        if stopped_at.elapsed() > Duration::from_secs(30) {
            let _ = daemon.child.kill();
            let _ = daemon.child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let log = std::fs::read_to_string(dir.path().join("daemon.log")).unwrap_or_default();

    let report_text = format!("{out}\n{err}");
    let Some(status) = status else {
        panic!(
            "schemathesis did not finish within {} s:\n{}",
            HARD_LIMIT.as_secs(),
            tail(&report_text, 80)
        );
    };
    assert!(
        status.success(),
        "schemathesis found failures ({status}):\n{report_text}"
    );
    assert_eq!(
        health,
        200,
        "the daemon is not healthy after schemathesis; its log:\n{}",
        tail(&log, 40)
    );
    assert!(
        !log.contains("panicked"),
        "the daemon panicked under schemathesis:\n{}",
        tail(&log, 60)
    );
    assert!(
        exit.is_some_and(|s| s.success()),
        "the daemon did not stop cleanly on SIGTERM ({exit:?}):\n{}",
        tail(&log, 40)
    );
    // What it ran, for the log of a passing run.
    println!("{}", tail(&out, 30));
}

/// Experiments the daemon has recorded (`total` of `GET /api/experiments`).
fn experiments_total(base: &str) -> u64 {
    let (_, body) = util::http_as(base, None, "GET", "/api/experiments", "");
    let v: serde_json::Value =
        serde_json::from_str(&body).unwrap_or_else(|e| panic!("{e}: {body}"));
    v["total"].as_u64().unwrap()
}

/// The access rules (issue 12) under schemathesis: every operation of the API,
/// generated from its own document with valid data and the token, sent once as a
/// rebound DNS name would (`Host: evil.example`: 421 everywhere) and once as a page
/// of another origin would (`Origin: http://evil.example`, `Sec-Fetch-Site:
/// cross-site`: 403 for every change). The custom check is
/// `tests/schemathesis_foreign.py`; the answers must also match the document, and
/// afterwards the daemon has recorded no experiment and is healthy.
#[test]
fn schemathesis_as_a_foreign_page_changes_nothing() {
    require_schemathesis();
    let dir = tempfile::tempdir().unwrap();
    let mut daemon = start(dir.path());
    // The document from a file: a foreign Host could not even fetch it.
    let doc = dir.path().join("openapi.json");
    let (status, body) = util::http_as(&daemon.base, None, "GET", "/api/openapi.json", "");
    assert_eq!(status, 200, "{body}");
    std::fs::write(&doc, body).unwrap();
    let port = daemon.base.rsplit(':').next().unwrap().to_string();
    // Every operation the document names, and how many of them change something.
    let document: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&doc).unwrap()).unwrap();
    let methods: Vec<String> = document["paths"]
        .as_object()
        .unwrap()
        .values()
        .flat_map(|item| item.as_object().unwrap().keys().cloned())
        .filter(|m| ["get", "post", "put", "patch", "delete"].contains(&m.as_str()))
        .collect();
    let all_operations = methods.len();
    let changes = methods.iter().filter(|m| m.as_str() != "get").count();
    assert!(changes >= 8, "{methods:?}");
    let before = experiments_total(&daemon.base);
    const REBOUND: &str = "a rebound name";
    let runs: [(&str, Vec<String>); 2] = [
        (REBOUND, vec![format!("Host: evil.example:{port}")]),
        (
            "a page of another origin",
            vec![
                "Origin: http://evil.example".to_string(),
                "Sec-Fetch-Site: cross-site".to_string(),
            ],
        ),
    ];
    for (n, (as_what, headers)) in runs.into_iter().enumerate() {
        let log = dir.path().join(format!("judged-{n}.txt"));
        let mut run = schemathesis();
        run.arg("run")
            .arg(&doc)
            .args(["--url", &daemon.base])
            .args(["--header", &format!("Authorization: Bearer {TOKEN}")]);
        for h in &headers {
            run.args(["--header", h]);
        }
        run.args([
            "--checks",
            "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance,foreign_requests_are_refused",
        ])
        // Valid data only: the refusal must not be the data's.
        .args(["--mode", "positive"])
        .args(["--max-examples", "10"])
        .args(["--max-time", "30"])
        .args(["--seed", "20261219"])
        .args(["--generation-database", "none"])
        .args(["--workers", "1"])
        .args(["--request-timeout", "10"])
        .arg("--no-color")
        .env("SCHEMATHESIS_HOOKS", "schemathesis_foreign")
        .env("PYTHONPATH", repo("crates/motorlab/tests"))
        .env("MOTORLAB_FOREIGN_LOG", &log)
        .current_dir(dir.path());
        let (status, out, err) = finish(run);
        let report = format!("{out}\n{err}");
        let Some(status) = status else {
            panic!(
                "schemathesis as {as_what} did not finish:\n{}",
                tail(&report, 80)
            );
        };
        assert!(
            status.success(),
            "schemathesis as {as_what} found failures ({status}):\n{report}"
        );
        // What the check judged: every operation, each answer the refusal.
        let judged = std::fs::read_to_string(&log).unwrap_or_default();
        let mut operations = std::collections::BTreeSet::new();
        for line in judged.lines() {
            let mut f = line.split(' ');
            let (method, path, status) = (f.next().unwrap(), f.next().unwrap(), f.next().unwrap());
            let change = ["POST", "PUT", "PATCH", "DELETE"].contains(&method);
            match as_what {
                REBOUND => assert_eq!(status, "421", "{line}"),
                _ if change => assert_eq!(status, "403", "{line}"),
                _ => {}
            }
            if as_what == REBOUND || change {
                operations.insert(format!("{method} {path}"));
            }
        }
        let expected = if as_what == REBOUND {
            all_operations
        } else {
            changes
        };
        assert!(
            operations.len() >= expected,
            "the check judged only {} operations as {as_what} ({operations:?}):\n{}",
            operations.len(),
            tail(&out, 40)
        );
        println!(
            "as {as_what}: {} requests judged over {} operations",
            judged.lines().count(),
            operations.len()
        );
    }
    assert_eq!(
        experiments_total(&daemon.base),
        before,
        "a foreign request recorded an experiment"
    );
    assert_eq!(get_status(&daemon.base, "/api/health"), 200);
    let _ = daemon.child.kill();
    let _ = daemon.child.wait();
}
