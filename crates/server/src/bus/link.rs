//! The connection to the lab's NATS server: made in the background, kept up for
//! ever, its ups and downs told to [`BusHealth`].
//!
//! Key decision: `connect` returns at once (`retry_on_initial_connect`) and the
//! client reconnects without limit, so a bus that is down at start-up, restarts, or
//! refuses the credentials never stops or delays the daemon; each new state and
//! error is logged once, the retries are not.

use std::sync::Arc;
use std::time::Duration;

use async_nats::{ClientError, ConnectOptions, Event, ServerError};
use motorlab_config::nats::NatsSection;
use tokio::sync::watch;

use super::health::{BusHealth, LinkState};

/// What each of the bus's tasks holds: the settings, the client (connecting or
/// connected), its JetStream context, a signal that is `true` while connected, and
/// the health they report to.
#[derive(Clone)]
pub(super) struct Link {
    pub(super) n: Arc<NatsSection>,
    pub(super) client: async_nats::Client,
    pub(super) js: async_nats::jetstream::Context,
    pub(super) up: watch::Receiver<bool>,
    pub(super) health: Arc<BusHealth>,
}

/// How long a JetStream request (a publish's acknowledgement, a stream lookup)
/// waits.
pub(super) const JS_TIMEOUT: Duration = Duration::from_secs(5);

/// Which credentials the bench gives, to name them in an error.
fn credentials(n: &NatsSection) -> &'static str {
    match (&n.user, &n.token) {
        (Some(_), _) => "nats.user and nats.password",
        (None, Some(_)) => "nats.token (or MOTORLAB_NATS_TOKEN)",
        (None, None) => {
            "none: the server needs credentials, set nats.user and nats.password or nats.token"
        }
    }
}

/// Starts connecting to `[nats] url`; never waits for the server.
pub(super) async fn connect(
    n: Arc<NatsSection>,
    health: Arc<BusHealth>,
) -> Result<Link, async_nats::ConnectError> {
    let options = match (&n.user, n.password.clone(), n.token.clone()) {
        (Some(user), Some(password), _) => {
            ConnectOptions::with_user_and_password(user.clone(), password)
        }
        (_, _, Some(token)) => ConnectOptions::with_token(token),
        _ => ConnectOptions::new(),
    };
    let (up_tx, up) = watch::channel(false);
    let up_tx = Arc::new(up_tx);
    let which = credentials(&n);
    let cb_health = Arc::clone(&health);
    let options = options
        .name(format!("motorlab {}", n.bench))
        .retry_on_initial_connect()
        .max_reconnects(None)
        // At most a second between attempts (the client's default grows to 4 s):
        // a bus back from a restart is used within a second.
        .reconnect_delay_callback(|attempt| {
            Duration::from_millis((attempt as u64).saturating_mul(100).min(1000))
        })
        .connection_timeout(Duration::from_secs(2))
        .event_callback(move |event| {
            let health = Arc::clone(&cb_health);
            let up_tx = Arc::clone(&up_tx);
            async move { on_event(&health, &up_tx, event, which) }
        });
    let client = options.connect(n.url.as_str()).await?;
    let mut js = async_nats::jetstream::new(client.clone());
    js.set_timeout(JS_TIMEOUT);
    Ok(Link {
        n,
        client,
        js,
        up,
        health,
    })
}

/// The server refused the credentials: said once, kept until a connection works.
fn refused(health: &BusHealth, up: &watch::Sender<bool>, which: &str) {
    up.send_replace(false);
    health.set_state(LinkState::Refused);
    let e = format!(
        "{} refused the bench's credentials (authorization violation); check {which}",
        health.url
    );
    if health.set_error(Some(e.clone())) {
        tracing::error!("{e}");
    }
}

fn on_event(health: &BusHealth, up: &watch::Sender<bool>, event: Event, which: &str) {
    match event {
        Event::Connected => {
            health.set_state(LinkState::Connected);
            health.set_error(None);
            tracing::info!(url = %health.url, "connected to the lab bus");
            up.send_replace(true);
        }
        Event::Disconnected => {
            up.send_replace(false);
            if health.state() != LinkState::Refused {
                health.set_state(LinkState::Disconnected);
            }
            tracing::warn!(url = %health.url, "lost the lab bus; reconnecting in the background");
        }
        Event::ServerError(ServerError::AuthorizationViolation) => refused(health, up, which),
        // At a (re)connect the refusal comes as the connector's error.
        Event::ClientError(ClientError::Other(e)) if e.contains("authorization violation") => {
            refused(health, up, which)
        }
        Event::ServerError(e) => {
            let e = format!("the server: {e}");
            if health.set_error(Some(e.clone())) {
                tracing::warn!("{e}");
            }
        }
        Event::ClientError(e) => {
            // One attempt that failed (the server is down, or the address wrong);
            // the client tries again.
            health.set_state(match health.state() {
                LinkState::Connected | LinkState::Disconnected => LinkState::Disconnected,
                _ => LinkState::Connecting,
            });
            let e = format!("cannot reach {}: {e}", health.url);
            if health.set_error(Some(e.clone())) {
                tracing::warn!("{e}; retrying in the background");
            }
        }
        Event::LameDuckMode => {
            tracing::info!(url = %health.url, "the lab bus's server is going down (lame duck mode)");
        }
        Event::SlowConsumer(_) | Event::Draining | Event::Closed => {}
    }
}
