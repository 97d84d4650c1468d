//! `cargo xtask test [ARGS…]`: setup, then `cargo test --workspace --locked
//! --no-fail-fast [ARGS…]` with the project's tools first on PATH, its exit status
//! passed through, and the totals of every test binary at the end.
//!
//! The test output passes through this process line by line (it is read for the
//! `test result:` lines): cargo's last such line is a doc-test binary with 0 tests,
//! so the run closes with the sums, which read as what the run was.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};

use crate::Workspace;
use crate::setup;

/// The arguments of the `cargo` command: `--workspace` unless the caller names
/// packages itself (`-p`/`--package`), since cargo's `--workspace` would override
/// them. Everything the caller gives comes last, in order.
pub fn cargo_args(user: &[String]) -> Vec<String> {
    let before_harness = user.iter().take_while(|a| a.as_str() != "--");
    let names_packages = before_harness
        .clone()
        .any(|a| a == "--package" || a.starts_with("--package=") || a.starts_with("-p"));
    let mut args = vec!["test".to_string()];
    if !names_packages {
        args.push("--workspace".to_string());
    }
    args.extend(["--locked", "--no-fail-fast"].map(String::from));
    args.extend(user.iter().cloned());
    args
}

/// The sums of the `test result:` lines of a run.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Totals {
    /// Tests passed.
    pub passed: u64,
    /// Tests failed.
    pub failed: u64,
    /// `test result:` lines seen (test binaries that ran).
    pub binaries: u64,
}

impl Totals {
    /// Adds a line of output when it is a `test result:` line, such as
    /// `test result: ok. 12 passed; 0 failed; 1 ignored; 0 measured; …`.
    pub fn add_line(&mut self, line: &str) {
        let Some(rest) = line.trim_start().strip_prefix("test result:") else {
            return;
        };
        let count = |word: &str| {
            rest.split([';', '.'])
                .find_map(|part| part.trim().strip_suffix(word)?.trim().parse::<u64>().ok())
                .unwrap_or(0)
        };
        self.passed += count(" passed");
        self.failed += count(" failed");
        self.binaries += 1;
    }
}

/// Runs the whole suite; cargo's exit status.
pub fn run(ws: &Workspace, user: &[String]) -> Result<i32, String> {
    let tools = setup::run(ws)?;
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let args = cargo_args(user);
    crate::step(
        "test",
        &format!(
            "cargo {} (with {} first on PATH)",
            args.join(" "),
            tools
                .dirs()
                .iter()
                .map(|d| ws.rel(d))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    );
    let mut cmd = Command::new(&cargo);
    cmd.args(&args).current_dir(&ws.root).stdout(Stdio::piped());
    tools.apply(ws, &mut cmd);
    let mut child = cmd
        .spawn()
        .map_err(|e| format!("cannot run {}: {e}", cargo.to_string_lossy()))?;
    let mut totals = Totals::default();
    if let Some(stdout) = child.stdout.take() {
        let mut reader = BufReader::new(stdout);
        let mut out = std::io::stdout();
        let mut line = Vec::new();
        // Bytes, not String lines: a test may print something that is not UTF-8.
        while reader.read_until(b'\n', &mut line).is_ok_and(|n| n > 0) {
            totals.add_line(&String::from_utf8_lossy(&line));
            let _ = out.write_all(&line);
            let _ = out.flush();
            line.clear();
        }
    }
    let status = child
        .wait()
        .map_err(|e| format!("waiting for cargo test: {e}"))?;
    println!("tests: {} passed, {} failed", totals.passed, totals.failed);
    // A test run killed by a signal has no code: fail the way a shell would say it.
    Ok(status.code().unwrap_or(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(a: &[&str]) -> Vec<String> {
        cargo_args(&a.iter().map(|s| s.to_string()).collect::<Vec<_>>())
    }

    #[test]
    fn the_whole_workspace_with_the_callers_arguments_last() {
        assert_eq!(
            args(&[]),
            ["test", "--workspace", "--locked", "--no-fail-fast"]
        );
        assert_eq!(
            args(&["--release", "--", "--nocapture"]),
            [
                "test",
                "--workspace",
                "--locked",
                "--no-fail-fast",
                "--release",
                "--",
                "--nocapture"
            ]
        );
        // After `--` the arguments are the harness's: `-p` there is not a package.
        assert_eq!(args(&["--", "-p"])[1], "--workspace");
    }

    #[test]
    fn named_packages_replace_the_workspace() {
        for named in [
            &["-p", "motorlab", "--test", "clients"][..],
            &["-pmotorlab"],
            &["--package", "xtask"],
            &["--package=xtask"],
        ] {
            let a = args(named);
            assert!(!a.contains(&"--workspace".to_string()), "{named:?}: {a:?}");
            assert!(a.ends_with(&named.iter().map(|s| s.to_string()).collect::<Vec<_>>()));
        }
    }

    #[test]
    fn totals_sum_the_result_lines_only() {
        let mut t = Totals::default();
        for line in [
            "running 3 tests",
            "test a ... ok",
            "test result: ok. 12 passed; 0 failed; 1 ignored; 0 measured; 0 filtered out; finished in 0.01s",
            "test result: FAILED. 3 passed; 2 failed; 0 ignored; 0 measured; 0 filtered out; finished in 1.20s",
            "test result: ok. 0 passed; 0 failed; 0 ignored; 0 measured; 0 filtered out; finished in 0.00s",
            "some test printed: 99 passed; 99 failed",
        ] {
            t.add_line(line);
        }
        assert_eq!(
            t,
            Totals {
                passed: 15,
                failed: 2,
                binaries: 3
            }
        );
    }
}
