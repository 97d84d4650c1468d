//! The dashboard's Node.js tools, for the tests that run them (the bundle check in
//! `crates/server/tests/dashboard.rs`, the browser tests in `crates/motorlab`).
//!
//! Key decision: the tests never install anything. `web/node_modules` comes from
//! `npm ci` in `web/` (what `cargo xtask setup` runs); a test that finds it missing,
//! installed from another lockfile, or a Node.js that the package refuses, stops
//! with one line saying so and how to fix it, instead of failing deep in a script.
//! Node.js itself is the one [`crate::tools`] finds (setup's local copy, else PATH),
//! so the tests should run it with `tools::command("node")` too.

use std::path::{Path, PathBuf};

use serde_json::Value;

/// How to get the packages, ending every message about them.
pub const SETUP: &str = "run `cargo xtask setup` (it runs `npm ci` in web/)";

/// How to get Node.js: the setup installs Debian's, or a project-local copy when
/// that one is too old (`crate::tools` finds it).
const SETUP_NODE: &str =
    "run `cargo xtask setup` (it installs a Node.js the tests can use and runs `npm ci` in web/)";

/// The repository's `web/`.
pub fn web_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../web")
}

/// `node`, as [`crate::tools`] finds it, working in `web/`: the test adds its
/// script, arguments and environment, then [`report`] runs it.
pub fn node() -> std::process::Command {
    let mut c = crate::tools::command("node");
    c.current_dir(web_dir());
    c
}

/// Runs `cmd` and returns what it printed (stdout, then stderr); panics with that,
/// headed `failed`, when it exits unsuccessfully.
pub fn report(cmd: &mut std::process::Command, failed: &str) -> String {
    let out = cmd.output().expect("node runs");
    let report = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{failed}:\n{report}");
    report
}

fn read_json(path: &Path) -> Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `x.y.z`, a leading `v` allowed (as `node --version` prints it), missing minor and
/// patch 0.
pub fn parse_version(s: &str) -> Option<[u64; 3]> {
    let mut parts = s.trim().trim_start_matches('v').split('.');
    let mut v = [0; 3];
    v[0] = parts.next()?.parse().ok()?;
    for slot in &mut v[1..] {
        if let Some(p) = parts.next() {
            *slot = p.parse().ok()?;
        }
    }
    Some(v)
}

/// Whether `version` is in an npm `engines` range made of `^x.y.z` and `>=x.y.z`
/// alternatives joined by `||` (what Vite and playwright-core declare). Any other
/// form is an error rather than a guess.
pub fn satisfies(version: [u64; 3], range: &str) -> Result<bool, String> {
    let mut any = false;
    for alt in range.split("||").map(str::trim) {
        let bad = || format!("cannot read {alt:?} (only ^x.y.z and >=x.y.z)");
        any |= if let Some(v) = alt.strip_prefix(">=") {
            version >= parse_version(v).ok_or_else(bad)?
        } else if let Some(v) = alt.strip_prefix('^') {
            // ^20.19.0: from 20.19.0 up to, not including, 21.
            let min = parse_version(v).ok_or_else(bad)?;
            version >= min && version[0] == min[0]
        } else {
            return Err(bad());
        };
    }
    Ok(any)
}

/// Makes sure `node` runs and `web/node_modules/<package>` is installed from the
/// committed lockfile, with a Node.js that the package's `engines.node` accepts;
/// otherwise panics with one line naming what is missing. `purpose` names, in the
/// plural, what runs them ("the browser tests").
pub fn require_web_package(package: &str, purpose: &str) {
    let web = web_dir();
    // The node the tests run: `cargo xtask setup`'s local copy first, else PATH's.
    let node = match crate::tools::command("node").arg("--version").output() {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).trim().to_string(),
        _ => panic!(
            "`node --version` did not run, and {purpose} need Node.js {}: {SETUP_NODE}",
            read_json(&web.join("package.json"))["engines"]["node"]
                .as_str()
                .unwrap_or("")
        ),
    };
    let manifest = web.join("node_modules").join(package).join("package.json");
    if !manifest.is_file() {
        panic!("web/node_modules is missing: {SETUP}");
    }
    let manifest = read_json(&manifest);
    let range = manifest["engines"]["node"].as_str().unwrap_or(">=0");
    let version = parse_version(&node).unwrap_or_else(|| panic!("`node --version` said {node:?}"));
    let ok = satisfies(version, range)
        .unwrap_or_else(|e| panic!("{package}'s engines.node {range:?}: {e}"));
    if !ok {
        panic!(
            "Node.js {node} is too old for {purpose} ({package} {} needs node {range}): \
             {SETUP_NODE}",
            manifest["version"].as_str().unwrap_or("?")
        );
    }
    // A web/node_modules left from an older lockfile runs other versions than the
    // ones committed: say so, instead of a puzzling difference later.
    let lock = read_json(&web.join("package-lock.json"));
    let mut wrong = Vec::new();
    for (key, entry) in lock["packages"].as_object().into_iter().flatten() {
        if !key.starts_with("node_modules/") {
            continue;
        }
        let want = entry["version"].as_str().unwrap_or("");
        let installed = web.join(key).join("package.json");
        let have = if installed.is_file() {
            read_json(&installed)["version"]
                .as_str()
                .unwrap_or("")
                .to_string()
        } else if entry["optional"] == true {
            continue; // another platform's binary (esbuild's, rollup's)
        } else {
            "none".to_string()
        };
        if have != want {
            let name = key.trim_start_matches("node_modules/");
            wrong.push(format!("{name} {have} installed, {want} locked"));
        }
    }
    if !wrong.is_empty() {
        panic!(
            "web/node_modules does not match web/package-lock.json ({}): {SETUP}",
            wrong.join("; ")
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_read_as_npm_reads_them() {
        let vite = "^20.19.0 || >=22.12.0";
        for (v, want) in [
            ([20, 19, 0], true),
            ([20, 20, 2], true),
            ([20, 18, 9], false),
            ([21, 0, 0], false),
            ([22, 11, 0], false),
            ([22, 12, 0], true),
            ([24, 1, 0], true),
            ([18, 19, 1], false),
        ] {
            assert_eq!(satisfies(v, vite), Ok(want), "{v:?}");
        }
        assert_eq!(satisfies([20, 0, 0], ">=20"), Ok(true));
        assert_eq!(satisfies([19, 9, 9], ">=20"), Ok(false));
        assert!(satisfies([20, 0, 0], "~20.1").is_err());
        assert_eq!(parse_version("v20.20.2\n"), Some([20, 20, 2]));
        assert_eq!(parse_version("20"), Some([20, 0, 0]));
        assert_eq!(parse_version("x"), None);
    }
}
