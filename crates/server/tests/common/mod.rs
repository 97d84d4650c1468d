//! What the daemon's integration tests share: the default configuration with
//! experiments accelerated, and a daemon on it on an ephemeral port of 127.0.0.1,
//! recording in a fresh directory. Each test file adds the requests it needs.
#![allow(dead_code)]

use std::path::Path;

/// The default configuration with experiments accelerated (the simulated card's
/// experiments run as fast as the daemon records them).
pub fn setup(extra: &str) -> motorlab_config::Setup {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text =
        std::fs::read_to_string(&path)
            .unwrap()
            .replacen("[loop]", "[loop]\npace = \"free\"", 1);
    motorlab_config::parse(&format!("{text}\n{extra}"), &path).unwrap()
}

pub struct Daemon {
    pub server: motorlab_server::Server,
    pub base: String,
    pub http: reqwest::Client,
    /// The storage directory, removed with the daemon.
    pub dir: tempfile::TempDir,
}

pub async fn daemon(extra: &str) -> Daemon {
    daemon_with(setup(extra)).await
}

/// A daemon on `setup`, on an ephemeral port, recording in a fresh directory.
pub async fn daemon_with(setup: motorlab_config::Setup) -> Daemon {
    // The daemon's log, shown for a failing test.
    let _ = tracing_subscriber::fmt().with_test_writer().try_init();
    let dir = tempfile::tempdir().unwrap();
    let server = motorlab_server::start(
        setup,
        motorlab_server::RunOptions {
            listen: Some("127.0.0.1:0".parse().unwrap()),
            storage_dir: Some(dir.path().to_path_buf()),
            web_dir: None,
        },
    )
    .await
    .unwrap();
    Daemon {
        base: format!("http://{}", server.addr),
        server,
        http: reqwest::Client::new(),
        dir,
    }
}
