//! `motorlab run`: the daemon, until SIGINT or SIGTERM.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};

/// Starts the daemon and serves until a signal; then stops the experiment in
/// progress, drives the output to 0 V and flushes the recording.
pub fn run(
    config: &Path,
    listen: Option<SocketAddr>,
    storage: Option<PathBuf>,
    web_dir: Option<PathBuf>,
) -> Result<()> {
    // The environment's secrets are in the setup already (crate::setup).
    let setup = crate::setup::load(config)?;
    // The NATS client logs every reconnect attempt (one a second while the bus is
    // down); the daemon logs each change of the bus's state once
    // (`motorlab_server::bus`). MOTORLAB_LOG=async_nats=info shows them.
    init_logging("info,async_nats=off");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        // The handlers exist before anything starts: a SIGTERM that arrives while the
        // daemon starts (or right after it says it listens) takes the clean path to
        // 0 V instead of the default action, which kills the process where it stands.
        let mut signals = Signals::install()?;
        let opts = motorlab_server::RunOptions {
            listen,
            storage_dir: storage,
            web_dir,
        };
        let server = motorlab_server::start(setup, opts)
            .await
            .map_err(|e| anyhow!("{e}"))?;
        println!("motorlab: listening on http://{}", server.addr);
        signals.wait().await;
        eprintln!(
            "motorlab: stopping: the experiment in progress is stopped, the output goes to 0 V"
        );
        server.shutdown().await.map_err(|e| anyhow!("{e}"))
    })
}

/// `motorlab lab`: the lab view's page until SIGINT or SIGTERM.
pub fn lab(config: motorlab_server::http::lab::LabConfig, listen: SocketAddr) -> Result<()> {
    config.check()?;
    init_logging("info");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let mut signals = Signals::install()?;
        let listener = motorlab_server::http::lab::bind(listen).await?;
        let addr = listener
            .local_addr()
            .context("reading the listening address")?;
        println!("motorlab lab: listening on http://{addr}");
        eprintln!(
            "motorlab lab: the page reads the lab's NATS server at {}",
            motorlab_config::redact::url(&config.nats_ws)
        );
        motorlab_server::http::lab::serve(listener, config, async move { signals.wait().await })
            .await
            .context("serving the lab view")
    })
}

/// The log on stderr, filtered by `MOTORLAB_LOG` (else `default_filter`), in
/// colour on a terminal.
fn init_logging(default_filter: &str) {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("MOTORLAB_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter)),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

/// SIGINT (Ctrl-C) and SIGTERM, caught from the moment they are installed.
struct Signals {
    int: tokio::signal::unix::Signal,
    term: tokio::signal::unix::Signal,
}

impl Signals {
    fn install() -> Result<Self> {
        use tokio::signal::unix::{SignalKind, signal};
        Ok(Self {
            int: signal(SignalKind::interrupt()).context("installing the SIGINT handler")?,
            term: signal(SignalKind::terminate()).context("installing the SIGTERM handler")?,
        })
    }

    async fn wait(&mut self) {
        tokio::select! {
            _ = self.int.recv() => {}
            _ = self.term.recv() => {}
        }
    }
}
