//! The lab bus (`[nats]`): the bench's events, status and samples on a NATS server
//! with JetStream, where a lab's benches, its lab view and its other tools meet.
//!
//! - **Events** (`<prefix>.<bench>.alarm`, `.experiment`): the outbox's events,
//!   with the webhooks' bodies, to the JetStream stream `<prefix>_events`, each
//!   with its id as `Nats-Msg-Id`, in order, kept in the database until the stream
//!   acknowledges them ([`events`]; the rows are the outbox's, written with the
//!   webhooks' in one transaction).
//! - **Status** (`<prefix>.<bench>.status`, and the bench's key in the bucket
//!   `<prefix>_benches`): every `status_interval_s`, the lab view's heartbeat
//!   ([`heartbeat`]).
//! - **Samples** (`<prefix>.<bench>.samples`): the WebSocket's frames, or their
//!   20 Hz min/max ([`samples`]).
//! - **Commands** (`<prefix>.<bench>.cmd.experiment`, with `commands = true`):
//!   requests to queue an experiment, run through the daemon's REST routes
//!   ([`commands`]).
//!
//! Key decision: the bus is beside the daemon, never in its way. The client
//! connects in the background and reconnects for ever ([`link`]); the real-time
//! loop, the hub, the recorder and the HTTP side never call into it; events wait on
//! disk, and status and samples are dropped while it is down. Its health is a leaf
//! ([`health`]) the daemon holds for `/api/status` and `/metrics`. A wrong name is
//! refused at load (`motorlab_config::nats`); a server that is down or refuses the
//! credentials is reported there, and the daemon runs on.

pub mod commands;
mod events;
pub mod health;
mod heartbeat;
mod link;
pub mod messages;
mod samples;

use std::net::SocketAddr;
use std::sync::Arc;

use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::daemon::Daemon;

/// The bus's tasks, running.
#[derive(Debug)]
pub struct Bus {
    tasks: Vec<JoinHandle<()>>,
    client: async_nats::Client,
}

/// Why the bus could not start. Only a client that cannot be built at all: a
/// server that is not there is not an error.
#[derive(Debug, thiserror::Error)]
#[error("the NATS client for nats.url = {url:?}: {source}")]
pub struct BusError {
    url: String,
    source: async_nats::ConnectError,
}

/// Starts the bus of `d` (when it has `[nats]`): connects in the background and
/// runs its tasks until `shutdown`. `listen` is where the daemon serves its
/// dashboard, named in the status; `commands` runs a command (used with
/// `[nats] commands = true` only).
pub async fn start(
    d: &Arc<Daemon>,
    listen: SocketAddr,
    commands: commands::Handler,
    shutdown: watch::Receiver<bool>,
) -> Result<Option<Bus>, BusError> {
    let (Some(n), Some(health)) = (d.setup.config.nats.clone(), d.bus.clone()) else {
        return Ok(None);
    };
    let link = link::connect(Arc::new(n), Arc::clone(&health))
        .await
        .map_err(|source| BusError {
            url: health.url.clone(),
            source,
        })?;
    let n = Arc::clone(&link.n);
    tracing::info!(
        url = %health.url,
        bench = %n.bench,
        "lab bus: connecting in the background; events to stream {}",
        n.stream()
    );
    let mut tasks = vec![
        tokio::spawn(events::run(
            link.clone(),
            Arc::clone(&d.outbox),
            shutdown.clone(),
        )),
        tokio::spawn(heartbeat::run(
            Arc::clone(d),
            link.clone(),
            format!("http://{listen}/"),
            shutdown.clone(),
        )),
    ];
    // A token is there (crate::start refuses commands without one).
    if n.commands {
        tasks.push(tokio::spawn(commands::run(
            link.clone(),
            commands,
            shutdown.clone(),
        )));
    }
    if n.samples != motorlab_config::nats::SamplesSetting::Off {
        tasks.push(tokio::spawn(samples::run(
            link.clone(),
            d.period_s,
            d.frames.subscribe(),
            shutdown,
        )));
    }
    Ok(Some(Bus {
        tasks,
        client: link.client,
    }))
}

impl Bus {
    /// Waits for the tasks (after `shutdown`), then sends what the client still
    /// holds, for at most `bound`.
    pub async fn stop(self, bound: std::time::Duration) {
        for t in self.tasks {
            let _ = tokio::time::timeout(bound, t).await;
        }
        let _ = tokio::time::timeout(bound, self.client.flush()).await;
    }
}
