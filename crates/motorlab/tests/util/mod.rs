//! Running the `motorlab` binary as a user would, for the command-line tests.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output};
use std::time::{Duration, Instant};

use serde_json::Value;

/// A path inside the repository.
pub fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(path)
}

/// Runs the binary.
pub fn motorlab(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_motorlab"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// Runs and expects success; returns stdout.
pub fn stdout_of(args: &[&str]) -> String {
    let out = motorlab(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Runs, expects success and exactly one JSON object on stdout.
pub fn ok_json(args: &[&str]) -> Value {
    serde_json::from_str(&stdout_of(args)).expect("stdout is exactly one JSON object")
}

/// Runs and expects failure: exit status 1, one error on stderr, no panic.
pub fn fails(args: &[&str]) -> String {
    let out = motorlab(args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
    assert!(stderr.starts_with("motorlab: error: "), "{stderr}");
    assert!(
        !stderr.contains("panicked") && !stderr.contains("backtrace"),
        "{stderr}"
    );
    assert!(out.stdout.is_empty(), "nothing on stdout when failing");
    stderr
}

/// How long a child may take to say where it listens, or to stop once told: a
/// failure bound, never a pace.
pub const CHILD_BOUND: Duration = Duration::from_secs(60);

/// The base URL (`http://127.0.0.1:PORT`) of a `motorlab run` child started with
/// piped stdout, from its first line.
pub fn listening_address(child: &mut Child) -> String {
    first_line_after(child, "motorlab: listening on ")
}

/// The rest of `child`'s first line on stdout (piped), which must start with
/// `prefix`; a child that prints nothing within [`CHILD_BOUND`] is killed and
/// the test fails, instead of waiting for ever.
pub fn first_line_after(child: &mut Child, prefix: &str) -> String {
    let stdout = child.stdout.take().expect("stdout is piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let Ok(line) = rx.recv_timeout(CHILD_BOUND) else {
        let _ = child.kill();
        let _ = child.wait();
        panic!("no first line within {CHILD_BOUND:?}");
    };
    line.trim()
        .strip_prefix(prefix)
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .to_string()
}

/// Sends `signal` (`-TERM`, `-INT`) to `child` and waits for its exit, at most
/// [`CHILD_BOUND`] (then it is killed and the test fails).
pub fn stop(child: &mut Child, signal: &str) -> ExitStatus {
    let _ = Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status();
    exited(child, CHILD_BOUND, &format!("after {signal}"))
}

/// Waits for `child`'s exit, at most `bound` (a failure bound): past it the child
/// is killed and the test fails, saying it was still running `what`.
pub fn exited(child: &mut Child, bound: Duration, what: &str) -> ExitStatus {
    let since = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if since.elapsed() > bound {
            let _ = child.kill();
            let _ = child.wait();
            panic!("still running {bound:?} {what}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// One HTTP/1.0 request on loopback (with the bearer `token` when given, the body
/// as JSON): the status and the whole answer's body, delimited by the close.
pub fn http_as(
    base: &str,
    token: Option<&str>,
    method: &str,
    path: &str,
    body: &str,
) -> (u16, String) {
    use std::io::{Read, Write};
    let addr = base.strip_prefix("http://").unwrap();
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .unwrap();
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    write!(
        s,
        "{method} {path} HTTP/1.0\r\nHost: {addr}\r\n{auth}Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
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
