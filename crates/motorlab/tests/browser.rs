//! The dashboard in a real browser: runs `web/e2e/dashboard.test.mjs` (Node's test
//! runner, playwright-core driving Debian's Chromium) against this crate's `motorlab`
//! binary, with the dashboard it embeds. The scenarios themselves are in that file.
//!
//! Needs Node.js, `web/node_modules` (playwright-core, installed from the lockfile
//! by `cargo xtask setup`, which runs `npm ci` in web/) and Chromium. The test
//! installs nothing itself: without one of them it fails with one line saying what
//! is missing. Screenshots of each step are written to
//! `target/tmp/dashboard-screenshots/`.

use std::path::Path;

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

/// `node --test` of one of `web/e2e`'s files, driving this build's daemon in
/// `browser`. The embedded dashboard is what is tested, not a developer's web/dist.
fn node_test(file: &str, browser: &str) -> std::process::Command {
    let mut c = motorlab_testkit::node::node();
    // Node 20 applies --test-timeout to each file's process as a whole, not to each
    // test: it bounds the whole file (a dozen tests, a minute on an idle machine; a
    // clean-clone CI with other test binaries beside it took over 120 s). Each wait
    // inside a test has its own bound (until, waitFor, poll), which catches a hang.
    c.args([
        "--test",
        "--test-reporter=spec",
        "--test-timeout=900000",
        file,
    ])
    .env("MOTORLAB_BIN", env!("CARGO_BIN_EXE_motorlab"))
    .env("CHROMIUM", browser)
    .env_remove("MOTORLAB_E2E_WEB_DIR");
    c
}

#[test]
fn dashboard_in_chromium() {
    // Node.js, web/node_modules as the lockfile says, and a Node.js that
    // playwright-core accepts (its engines.node), or one line saying what is missing.
    motorlab_testkit::node::require_web_package("playwright-core", "the browser tests");
    let browser = chromium();
    let shots = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard-screenshots");
    let report = motorlab_testkit::node::report(
        node_test("e2e/dashboard.test.mjs", &browser).env("MOTORLAB_SCREENSHOTS", &shots),
        "browser tests failed",
    );
    println!("{report}");
    println!("screenshots: {}", shots.display());
}

// Cross-site request forgery and DNS rebinding as Chromium sends them, from a page
// of another origin and from a foreign name resolving to 127.0.0.1 (issue 12,
// finding 3): `web/e2e/security.test.mjs`.
#[test]
fn forged_and_rebound_requests_in_chromium() {
    motorlab_testkit::node::require_web_package("playwright-core", "the browser tests");
    let browser = chromium();
    let report = motorlab_testkit::node::report(
        &mut node_test("e2e/security.test.mjs", &browser),
        "browser security tests failed",
    );
    println!("{report}");
}

// The lab view (`motorlab lab`): three bench daemons on a real nats-server, the
// page reading them through its WebSocket listener: `web/e2e/lab.test.mjs`.
#[test]
fn lab_view_in_chromium() {
    motorlab_testkit::node::require_web_package("playwright-core", "the browser tests");
    motorlab_testkit::node::require_web_package("@nats-io/nats-core", "the lab view");
    let browser = chromium();
    let shots = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard-screenshots");
    let report = motorlab_testkit::node::report(
        node_test("e2e/lab.test.mjs", &browser).env("MOTORLAB_SCREENSHOTS", &shots),
        "lab view browser tests failed",
    );
    println!("{report}");
}
