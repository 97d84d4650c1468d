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
    let setup = motorlab_config::load(config)?;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("MOTORLAB_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let opts = motorlab_server::RunOptions {
            listen,
            storage_dir: storage,
            web_dir,
        };
        let server = motorlab_server::start(setup, opts)
            .await
            .map_err(|e| anyhow!("{e}"))?;
        println!("motorlab: listening on http://{}", server.addr);
        shutdown_signal().await?;
        eprintln!(
            "motorlab: stopping: the experiment in progress is stopped, the output goes to 0 V"
        );
        server.shutdown().await.map_err(|e| anyhow!("{e}"))
    })
}

async fn shutdown_signal() -> Result<()> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    tokio::select! {
        r = tokio::signal::ctrl_c() => r.context("waiting for Ctrl-C")?,
        _ = term.recv() => {}
    }
    Ok(())
}
