//! # motorlab-server: the daemon
//!
//! The real-time loop of `motorlab-rt` on its own thread, and around it, on tokio:
//! a hub that drains the loop's rings and fans samples and events out to WebSocket
//! clients and the recorder (SQLite); an experiment queue; and an axum REST API
//! ([`http::app`]). Nothing here ever makes the loop wait.
//!
//! [`start`] brings it all up and returns a [`Server`] whose
//! [`Server::shutdown`] stops an experiment in progress (marked stopped), drives
//! the output to 0 V, flushes the recorder and closes every connection.
//!
//! # Layout
//! Dependencies point one way, downwards (`tests/layering.rs` checks it):
//! - [`http`]: the edge. The router and its layers, one module per resource, the
//!   one error type ([`http::error::ApiError`], a leaf), and the state only HTTP
//!   needs (calibrations) as a router substate; also the lab view's server
//!   (`http::lab`) and the bus commands' way into the router (`http::bus_commands`).
//! - [`bus`]: the lab bus (`[nats]`), beside the core: it reads the daemon's state
//!   and the outbox's bus rows and publishes them; nothing in the core calls it,
//!   and the daemon holds only its health (`bus::health`, a leaf).
//! - [`daemon`]: the core. Shared state, the hub thread, the experiment manager,
//!   the stream's frames, start-up and re-arm. It knows no HTTP.
//! - [`frames`]: the WebSocket frames' types and their one encoder, below the
//!   core that sends them and the edge that describes them (`http::asyncapi`).
//! - [`store`] (the SQLite recording), [`webhook`] (outbox, deliverer, signing),
//!   [`model`], [`lock`], [`clock`]: below the core. The JSON reports, the loop
//!   settings and the engine's construction are `motorlab-run`'s, shared with the
//!   command line.

#![forbid(unsafe_code)]

pub mod alarms;
pub mod bus;
pub mod clock;
pub mod daemon;
pub mod export;
pub mod frames;
pub mod http;
pub mod lock;
pub mod model;
pub mod store;
pub mod webhook;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use motorlab_config::Setup;
use motorlab_rt::Command;

use crate::daemon::{Daemon, Started};

/// Overrides of the configuration for one run (tests, the command line).
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Listen here instead of `[server] listen` (tests use `127.0.0.1:0`).
    pub listen: Option<SocketAddr>,
    /// Record here instead of `[storage] dir`.
    pub storage_dir: Option<PathBuf>,
    /// Serve the dashboard's built files from this directory (development: the
    /// output of `npm run build` in `web/`).
    pub web_dir: Option<PathBuf>,
}

/// Why the daemon could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The core (store, card, loop).
    #[error(transparent)]
    Start(#[from] daemon::StartError),
    /// The lab bus's client.
    #[error(transparent)]
    Bus(#[from] bus::BusError),
    /// The socket.
    #[error("cannot listen on {addr}: {source}")]
    Listen {
        /// The address.
        addr: String,
        /// Why.
        source: std::io::Error,
    },
    /// A token shorter than the minimum.
    #[error("server.token (or MOTORLAB_TOKEN): must be at least {min_chars} characters")]
    ShortToken {
        /// The minimum ([`motorlab_config::MIN_TOKEN_CHARS`]).
        min_chars: usize,
    },
    /// An address beyond this machine without a token.
    #[error(
        "listening on {listen} (beyond this machine) needs a token: set MOTORLAB_TOKEN or server.token (at least {min_chars} characters), or listen on 127.0.0.1"
    )]
    NeedsToken {
        /// The address asked for.
        listen: SocketAddr,
        /// The token's minimum length.
        min_chars: usize,
    },
    /// Bus commands without a token to check them with.
    #[error(
        "nats.commands = true needs a token: set MOTORLAB_TOKEN or server.token (at least {min_chars} characters); commands carry it as REST requests do"
    )]
    CommandsNeedToken {
        /// The token's minimum length.
        min_chars: usize,
    },
    /// `[server] listen` is not an address.
    #[error("server.listen = {0:?}: not an address")]
    BadListen(String),
    /// `--web-dir` has no built dashboard.
    #[error(
        "--web-dir {}: no index.html there; build the dashboard first: cd web && npm ci && npm run build (needs Node.js)",
        .0.display()
    )]
    NoDashboard(PathBuf),
}

/// What went wrong while the daemon stopped (it has stopped all the same).
#[derive(Debug, thiserror::Error)]
pub enum ShutdownError {
    /// A blocking step of the shutdown panicked or was cancelled.
    #[error("{what}: {source}")]
    Task {
        /// The step.
        what: &'static str,
        /// Why.
        source: tokio::task::JoinError,
    },
    /// The card did not take 0 V.
    #[error("driving the output to 0 V failed: {0}")]
    SafeState(motorlab_daq::DaqError),
    /// The recorder's last write is not confirmed.
    #[error("the recorder did not confirm its last write")]
    Unflushed,
}

/// A running daemon.
#[derive(Debug)]
pub struct Server {
    /// Where it listens.
    pub addr: SocketAddr,
    /// Its state.
    pub daemon: Arc<Daemon>,
    started: Started,
    bus: Option<bus::Bus>,
    http: tokio::task::JoinHandle<std::io::Result<()>>,
    stop_http: tokio::sync::oneshot::Sender<()>,
}

pub use http::serve::SEND_BUFFER_BYTES;

/// The token guard on the address the daemon will really listen on (the file's
/// `listen` or `--listen`) with the token it has (the file's or
/// `MOTORLAB_TOKEN`, put in its place before the configuration's check). That
/// check sees only the file's address: `--listen 0.0.0.0:P` on a loopback file
/// started unauthenticated.
fn guard_listen(listen: SocketAddr, token: Option<&str>) -> Result<(), ServeError> {
    match token {
        Some(t) if t.chars().count() < motorlab_config::MIN_TOKEN_CHARS => {
            Err(ServeError::ShortToken {
                min_chars: motorlab_config::MIN_TOKEN_CHARS,
            })
        }
        None if !listen.ip().is_loopback() => Err(ServeError::NeedsToken {
            listen,
            min_chars: motorlab_config::MIN_TOKEN_CHARS,
        }),
        _ => Ok(()),
    }
}

/// Starts the daemon: store, card (with its self-check), loop thread, hub, manager,
/// HTTP server. Must run inside a multi-threaded tokio runtime.
pub async fn start(setup: Setup, opts: RunOptions) -> Result<Server, ServeError> {
    let listen: SocketAddr = match opts.listen {
        Some(a) => a,
        None => setup
            .config
            .server
            .listen
            .parse()
            .map_err(|_| ServeError::BadListen(setup.config.server.listen.clone()))?,
    };
    guard_listen(listen, setup.config.server.token.as_deref())?;
    // The configuration's check refused this already; a setup changed after it
    // (its fields are public: a program may clear the token) must not start taking
    // commands no one checks, which would let anyone on the bus drive the motor.
    if setup.config.nats.as_ref().is_some_and(|n| n.commands) && setup.config.server.token.is_none()
    {
        return Err(ServeError::CommandsNeedToken {
            min_chars: motorlab_config::MIN_TOKEN_CHARS,
        });
    }
    let storage = opts
        .storage_dir
        .unwrap_or_else(|| setup.config.storage.dir.clone());
    if let Some(dir) = &opts.web_dir
        && !dir.join("index.html").is_file()
    {
        return Err(ServeError::NoDashboard(dir.clone()));
    }
    let listener = tokio::net::TcpListener::bind(listen)
        .await
        .map_err(|source| ServeError::Listen {
            addr: listen.to_string(),
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| ServeError::Listen {
        addr: listen.to_string(),
        source,
    })?;
    let started = Daemon::start(setup, &storage)?;
    let daemon = Arc::clone(&started.daemon);
    // Outermost: a request from the wrong Host or origin, or a change that is not
    // JSON, is refused before any other layer or handler sees it.
    let access = Arc::new(http::access::Access::new(addr, &daemon.setup.config.server));
    let app = http::app(Arc::clone(&daemon), opts.web_dir).layer(
        axum::middleware::from_fn_with_state(access, http::access::check),
    );
    let commands = http::bus_commands::handler(app.clone(), addr);
    let bus = bus::start(&daemon, addr, commands, started.shutdown.subscribe()).await?;
    let (stop_http, stopped) = tokio::sync::oneshot::channel::<()>();
    let max_connections = daemon.setup.config.server.max_connections;
    let http = tokio::spawn(http::serve::serve(listener, app, max_connections, stopped));
    tracing::info!("listening on http://{addr}");
    Ok(Server {
        addr,
        daemon,
        started,
        bus,
        http,
        stop_http,
    })
}

/// Waits, at most 2 s, until `pending` counts nothing left in the outbox (the
/// webhooks' deliveries, or the bus's events) at a shutdown.
async fn drained(
    outbox: &Arc<crate::webhook::Outbox>,
    pending: fn(&crate::webhook::Outbox) -> Result<u64, crate::webhook::WebhookError>,
) {
    let since = Instant::now();
    while since.elapsed() < Duration::from_secs(2) {
        let outbox = Arc::clone(outbox);
        let left = tokio::task::spawn_blocking(move || pending(&outbox).unwrap_or(0))
            .await
            .unwrap_or(0);
        if left == 0 {
            return;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

impl Server {
    /// Stops everything in order: no new experiment; the queued ones `not_run`; the
    /// running one stopped (and marked so); the loop to 0 V; the alarms still
    /// raised closed; the WebSocket streams ended after those frames; the recorder
    /// flushed; connections closed; the storage and card locks released.
    pub async fn shutdown(self) -> Result<(), ShutdownError> {
        let d = &self.daemon;
        d.begin_stopping();
        d.close_queue();
        let running = d.live().current.as_ref().map(|c| c.id);
        if let Some(id) = running {
            d.stop_experiment(id);
            let since = Instant::now();
            while d.live().current.is_some() && since.elapsed() < Duration::from_secs(5) {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
        // A re-arm in progress finishes first (it sees the daemon stopping and
        // leaves the loop stopped): the threads taken below are then the last ones.
        let threads = {
            let d = Arc::clone(d);
            tokio::task::spawn_blocking(move || {
                let _one_at_a_time = crate::daemon::state::lock(&d.rearming);
                let _ = d.command(Command::Shutdown);
                d.take_threads()
            })
            .await
            .map_err(|source| ShutdownError::Task {
                what: "stopping the loop",
                source,
            })?
        };
        let Started {
            shutdown,
            manager,
            deliverer,
            locks,
            ..
        } = self.started;
        let exit = tokio::task::spawn_blocking(move || {
            let (loop_thread, hub) = threads;
            let exit = loop_thread.map(motorlab_rt::Running::join);
            if let Some(hub) = hub {
                let _ = hub.join();
            }
            exit
        })
        .await
        .map_err(|source| ShutdownError::Task {
            what: "joining the loop thread",
            source,
        })?;
        d.close_alarms_and_streams();
        // Bounded waits: the clients get their last frames and the close, the
        // receivers the end events (what is left is delivered at the next start).
        let since = Instant::now();
        while d.ws_clients.load(std::sync::atomic::Ordering::Relaxed) > 0
            && since.elapsed() < Duration::from_secs(3)
        {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        drained(&d.outbox, crate::webhook::Outbox::pending).await;
        // The bus likewise: the end events reach the stream now, or at the next
        // start (they wait in the database).
        if d.bus.as_ref().is_some_and(|b| b.is_connected()) {
            drained(&d.outbox, crate::webhook::Outbox::bus_pending).await;
        }
        let _ = shutdown.send(true);
        let _ = manager.await;
        let _ = deliverer.await;
        if let Some(bus) = self.bus {
            bus.stop(Duration::from_secs(1)).await;
        }
        let flushed = {
            let recorder = d.recorder.clone();
            tokio::task::spawn_blocking(move || recorder.flush(Duration::from_secs(5)))
                .await
                .unwrap_or(false)
        };
        let _ = self.stop_http.send(());
        let _ = tokio::time::timeout(Duration::from_secs(5), self.http).await;
        // Last: another daemon may take the storage and the card from here on.
        drop(locks);
        if let Some(e) = exit.and_then(|x| x.safe_state) {
            return Err(ShutdownError::SafeState(e));
        }
        if !flushed {
            return Err(ShutdownError::Unflushed);
        }
        tracing::info!("stopped; output at 0 V");
        Ok(())
    }
}
