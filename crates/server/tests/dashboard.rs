//! The dashboard as the binary ships it: the committed bundle `web/dist/` is what
//! `web/`'s sources build to, and the binary serves exactly that bundle.
//!
//! Key decision: `web/dist/` is committed (building the daemon needs no Node.js,
//! see `build.rs`), so nothing but this test notices a change in `web/src` that was
//! not rebuilt. It builds the sources again, from a copy holding only the build's
//! inputs, with the packages `npm ci` installed in `web/node_modules` (`cargo xtask
//! setup` runs it), and compares every file's bytes with the committed bundle; the
//! build is reproducible (Vite's hashed names come from the content, and nothing of
//! the machine, the path or the time is written), so any difference is real.
//!
//! The serving test needs no Node.js.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;
use std::time::Duration;

mod common;

/// What of `web/` the build reads (`public/` only once it exists).
const INPUTS: [&str; 7] = [
    "package.json",
    "package-lock.json",
    "index.html",
    "lab.html",
    "vite.config.js",
    "src",
    "public",
];

/// How to get a fresh bundle, for every message that finds the committed one stale.
const REBUILD: &str = "rebuild it with `cd web && npm ci && npm run build`, then commit web/dist";

/// A failure bound only: the build takes about a second, many on a loaded machine.
const BUILD_LIMIT: Duration = Duration::from_secs(300);

fn web() -> PathBuf {
    motorlab_testkit::node::web_dir()
}

/// Every file under `dir`, by its path relative to `dir` with `/` separators.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        let entries =
            std::fs::read_dir(dir).unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()));
        for entry in entries {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                let rel = path.strip_prefix(root).unwrap();
                let rel = rel.to_string_lossy().replace('\\', "/");
                out.insert(rel, std::fs::read(&path).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        let target = to.join(path.file_name().unwrap());
        if path.is_dir() {
            copy_dir(&path, &target);
        } else {
            std::fs::copy(&path, &target).unwrap();
        }
    }
}

/// Runs `cmd` to its end, or fails once `limit` has passed.
fn output_within(mut cmd: Command, limit: Duration, what: &str) -> Output {
    let child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{what}: {e}"));
    let pid = child.id();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(limit) {
        Ok(out) => out.unwrap_or_else(|e| panic!("{what}: {e}")),
        Err(_) => {
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
            panic!("{what} did not finish within {} s", limit.as_secs());
        }
    }
}

/// `vite build` on a copy of the build's inputs; the built files.
fn fresh_build(web: &Path) -> BTreeMap<String, Vec<u8>> {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("web");
    std::fs::create_dir(&root).unwrap();
    for name in INPUTS {
        let from = web.join(name);
        if from.is_dir() {
            copy_dir(&from, &root.join(name));
        } else if from.is_file() {
            std::fs::copy(&from, root.join(name)).unwrap();
        }
    }
    // The packages `npm ci` installed, as they are: the copy leaves out whatever
    // else lies in web/ (an old dist/, editor files), not the tools.
    std::os::unix::fs::symlink(web.join("node_modules"), root.join("node_modules")).unwrap();
    let out = root.join("fresh");
    let mut cmd = motorlab_testkit::tools::command("node");
    cmd.arg(root.join("node_modules/vite/bin/vite.js"))
        .args(["build", "--logLevel", "warn", "--outDir"])
        .arg(&out)
        .arg("--emptyOutDir")
        .current_dir(&root)
        // `npm run build` as a developer runs it; a NODE_ENV or VITE_* variable of
        // this shell must not make this build differ.
        .env_remove("NODE_ENV");
    for (k, _) in std::env::vars_os() {
        if k.to_string_lossy().starts_with("VITE_") {
            cmd.env_remove(k);
        }
    }
    let o = output_within(cmd, BUILD_LIMIT, "vite build of a copy of web/");
    assert!(
        o.status.success(),
        "vite build of a copy of web/ failed:\n{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    files(&out)
}

#[test]
fn the_committed_bundle_is_what_the_sources_build() {
    let web = web();
    motorlab_testkit::node::require_web_package("vite", "the dashboard bundle tests");
    let dist = web.join("dist");
    assert!(
        dist.join("index.html").is_file(),
        "web/dist/index.html is missing: {REBUILD}"
    );
    let committed = files(&dist);
    let fresh = fresh_build(&web);
    let mut differ = Vec::new();
    for (name, bytes) in &committed {
        match fresh.get(name) {
            None => differ.push(format!("{name} (only in web/dist)")),
            Some(b) if b != bytes => differ.push(format!("{name} (other bytes)")),
            Some(_) => {}
        }
    }
    for name in fresh.keys().filter(|n| !committed.contains_key(*n)) {
        differ.push(format!("{name} (only in the fresh build)"));
    }
    assert!(
        differ.is_empty(),
        "web/dist is stale: a fresh build of web/'s sources differs in {}; {REBUILD}",
        differ.join(", ")
    );
}

// The binary embeds the committed bundle, not an empty or an older page: `/` is
// web/dist/index.html byte for byte, and so is every file of web/dist at its path.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_binary_serves_the_committed_bundle_byte_for_byte() {
    let bundle = files(&web().join("dist"));
    let index = std::str::from_utf8(&bundle["index.html"]).expect("index.html is UTF-8");
    // The page loads its code from the bundle: every asset it names is in it.
    let named: Vec<&str> = index
        .split('"')
        .filter_map(|p| p.strip_prefix('/'))
        .filter(|p| p.starts_with("assets/"))
        .collect();
    assert!(
        named.iter().any(|a| a.ends_with(".js")),
        "web/dist/index.html names no script: {REBUILD}"
    );
    for a in &named {
        assert!(
            bundle.contains_key(*a),
            "web/dist/index.html names /{a}, which is not in web/dist: {REBUILD}"
        );
    }

    let d = common::daemon("").await;
    let get = |path: String| {
        let req = d.http.get(format!("{}/{path}", d.base));
        async move {
            let r = req.send().await.unwrap();
            (r.status().as_u16(), r.bytes().await.unwrap())
        }
    };
    let (status, body) = get(String::new()).await;
    assert_eq!(status, 200, "/");
    assert!(
        body == bundle["index.html"],
        "/ is not web/dist/index.html ({} bytes served, {} committed): the binary embeds another page",
        body.len(),
        bundle["index.html"].len()
    );
    for (name, bytes) in &bundle {
        let (status, body) = get(name.clone()).await;
        assert_eq!(status, 200, "/{name}");
        assert!(
            body == bytes,
            "/{name}: {} bytes served, web/dist has {} other bytes",
            body.len(),
            bytes.len()
        );
    }
    d.server.shutdown().await.unwrap();
}
