//! Commands over the bus (`[nats] commands = true`, off by default): a request on
//! `<prefix>.<bench>.cmd.experiment` with the REST body of `POST /api/experiments`
//! and the daemon's token in an `Authorization: Bearer <token>` header queues an
//! experiment, and the reply says what the REST answer would have said, so a lab
//! controller can queue runs on several benches at once.
//!
//! Key decision: a command is not a second way in. The bus hands each request, as
//! it came, to the handler the daemon gives it ([`Handler`]: the daemon's own HTTP
//! routes, called in-process), so the token, the checks of the body, the
//! admission and every answer are those of REST, and nothing here parses a
//! schedule or compares a token. One request at a time, in arrival order.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;

use futures_util::StreamExt;
use motorlab_config::nats::Subject;
use tokio::sync::watch;

use super::link::Link;

/// A command as it came over the bus.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// The request's `Authorization` header, if it had one.
    pub authorization: Option<String>,
    /// Its payload: the REST body.
    pub body: bytes::Bytes,
}

/// The answer to a command: the REST answer's status and JSON, sent as
/// `{"status": …, "body": …}`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Reply {
    /// The HTTP status REST would have answered.
    pub status: u16,
    /// The JSON REST would have answered.
    pub body: serde_json::Value,
}

/// What runs a command: the daemon gives the bus its own HTTP routes.
pub type Handler =
    Arc<dyn Fn(Request) -> Pin<Box<dyn Future<Output = Reply> + Send>> + Send + Sync>;

/// Answers the commands until `shutdown`. A subscription that cannot be made or
/// ends (the client is gone) is logged and not made again: the client's own
/// reconnects keep a subscription alive across a bus outage.
pub(super) async fn run(link: Link, handler: Handler, mut shutdown: watch::Receiver<bool>) {
    let subject = link.n.subject(Subject::CmdExperiment);
    let mut sub = match link.client.subscribe(subject.clone()).await {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("lab bus: cannot take commands on {subject}: {e}");
            return;
        }
    };
    tracing::info!("lab bus: taking experiment commands on {subject} (token-checked)");
    loop {
        let msg = tokio::select! {
            m = sub.next() => m,
            _ = shutdown.changed() => return,
        };
        let Some(msg) = msg else {
            tracing::error!(
                "lab bus: the subscription to {subject} ended; no more commands until a restart"
            );
            return;
        };
        let Some(reply_to) = msg.reply.clone() else {
            // A publish, not a request: there is no one to tell.
            continue;
        };
        let authorization = msg
            .headers
            .as_ref()
            .and_then(|h| h.get("Authorization"))
            .map(|v| v.as_str().to_string());
        let reply = handler(Request {
            authorization,
            body: msg.payload.clone(),
        })
        .await;
        if let Err(e) = link
            .client
            .publish(reply_to, super::messages::encode(&reply).into())
            .await
        {
            tracing::warn!("lab bus: a command's reply was not sent: {e}");
        }
    }
}
