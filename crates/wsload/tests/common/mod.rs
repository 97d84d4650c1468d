//! What the tool's end-to-end tests share: the binary, run with its output read
//! by threads, and its JSON report.
#![allow(dead_code)]

use std::io::Read;
use std::process::{Child, Command, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde_json::Value;

/// The tool, running, its output read by threads (so a full pipe never stalls it).
pub struct Tool {
    child: Child,
    out: JoinHandle<String>,
    err: JoinHandle<String>,
}

impl Tool {
    pub fn start<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Tool {
        let mut child = Command::new(env!("CARGO_BIN_EXE_motorlab-wsload"))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let read = |mut r: Box<dyn Read + Send>| {
            std::thread::spawn(move || {
                let mut s = String::new();
                let _ = r.read_to_string(&mut s);
                s
            })
        };
        let out = read(Box::new(child.stdout.take().unwrap()));
        let err = read(Box::new(child.stderr.take().unwrap()));
        Tool { child, out, err }
    }

    /// Waits for the exit, at most `limit` (then kills it and fails); the exit
    /// code, stdout and stderr.
    pub fn finish(mut self, limit: Duration) -> (Option<i32>, String, String) {
        let t0 = Instant::now();
        let status = loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                break st;
            }
            if t0.elapsed() > limit {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!("motorlab-wsload still running after {limit:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        (
            status.code(),
            self.out.join().unwrap(),
            self.err.join().unwrap(),
        )
    }
}

/// The tool's `--json` report on `stdout`.
pub fn json_of(stdout: &str) -> Value {
    serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("not one JSON object ({e}): {stdout}"))
}

/// Runs the tool with `args` to its end, at most `limit`: (exit code, stdout,
/// stderr).
pub fn run_tool<S: AsRef<std::ffi::OsStr>>(
    args: &[S],
    limit: Duration,
) -> (Option<i32>, String, String) {
    Tool::start(args).finish(limit)
}
