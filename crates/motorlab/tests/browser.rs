//! The dashboard in a real browser: runs `web/e2e/dashboard.test.mjs` (Node's test
//! runner, playwright-core driving Debian's Chromium) against this crate's `motorlab`
//! binary, with the dashboard it embeds. The scenarios themselves are in that file.
//!
//! Needs Node.js and Chromium (`.ci/run` installs both when missing); the
//! playwright-core package is installed into `web/node_modules` from the lockfile the
//! first time. Screenshots of each step are written to
//! `target/tmp/dashboard-screenshots/`.

mod util;

use std::path::Path;
use std::process::Command;

use util::repo;

/// What a developer must install, said once, instead of a failure deep in a script.
fn require(cmd: &str, args: &[&str], hint: &str) {
    let ok = Command::new(cmd)
        .args(args)
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(ok, "`{cmd}` is needed for the browser tests: {hint}");
}

fn chromium() -> String {
    if let Ok(path) = std::env::var("CHROMIUM") {
        return path;
    }
    ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .into_iter()
        .find(|p| Path::new(p).exists())
        .unwrap_or_else(|| {
            panic!(
                "Chromium is needed for the browser tests: `sudo apt-get install -y chromium` \
                 (.ci/run does it), or set CHROMIUM to its path"
            )
        })
        .to_string()
}

#[test]
fn dashboard_in_chromium() {
    let web = repo("web");
    require(
        "node",
        &["--version"],
        "install Node.js 20 or newer (.ci/run does it)",
    );
    let browser = chromium();
    if !web
        .join("node_modules/playwright-core/package.json")
        .is_file()
    {
        // The developer install of web/ (gitignored), from the committed lockfile.
        let out = Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund", "--loglevel=error"])
            .current_dir(&web)
            .output()
            .expect("npm runs");
        assert!(
            out.status.success(),
            "npm ci in web/ failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let shots = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard-screenshots");
    let out = Command::new("node")
        .args([
            "--test",
            "--test-reporter=spec",
            "--test-timeout=120000",
            "e2e/dashboard.test.mjs",
        ])
        .current_dir(&web)
        .env("MOTORLAB_BIN", env!("CARGO_BIN_EXE_motorlab"))
        .env("MOTORLAB_SCREENSHOTS", &shots)
        .env("CHROMIUM", &browser)
        // The embedded dashboard is what is tested, not a developer's web/dist.
        .env_remove("MOTORLAB_E2E_WEB_DIR")
        .output()
        .expect("node runs");
    let report = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "browser tests failed:\n{report}");
    println!("{report}");
    println!("screenshots: {}", shots.display());
}
