//! `motorlab lab`: the lab view's web server. It serves one page (`lab.html`, from
//! the embedded bundle) and `/lab.json`, which tells the page where the lab's NATS
//! server takes WebSocket connections and with which viewer credentials.
//!
//! Key decision: this process only hands out the page. Every browser connects to
//! the NATS server's WebSocket listener itself and reads the benches' status,
//! samples and alarms there, so neither this process nor any bench daemon does
//! more work for a hundred viewers than for one; what scales with the viewers is
//! the NATS server, which is built for it (and becomes a cluster when one is not
//! enough). The page changes nothing, so there is nothing here to guard but the
//! viewer credentials, which every viewer gets: give it a user that may only
//! subscribe.

use std::net::SocketAddr;

use axum::Router;
use axum::http::{HeaderValue, Uri, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use serde::Serialize;

/// What the lab view's page is told (`/lab.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LabConfig {
    /// The NATS server's WebSocket URL, `ws://HOST:PORT` or `wss://…`.
    pub nats_ws: String,
    /// The benches' `[nats] subject_prefix`.
    pub prefix: String,
    /// A viewer's user name, if the server needs one.
    pub user: Option<String>,
    /// Its password.
    pub password: Option<String>,
    /// Or a token.
    pub token: Option<String>,
}

/// A bad `motorlab lab` setting; the message names it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct LabError(String);

impl LabConfig {
    /// Checks the settings: a `ws://` or `wss://` URL, a prefix that is one
    /// subject token, credentials that come whole.
    pub fn check(&self) -> Result<(), LabError> {
        let url = &self.nats_ws;
        let shown = motorlab_config::redact::url(url);
        if !(url.starts_with("ws://") || url.starts_with("wss://")) {
            return Err(LabError(format!(
                "--nats {shown:?}: the NATS server's WebSocket listener, ws://HOST:PORT or wss://HOST:PORT (its websocket {{ port }} setting): browsers connect there"
            )));
        }
        if url.contains('@') {
            return Err(LabError(format!(
                "--nats {shown:?}: give the viewer's credentials with --user and --password, or --token"
            )));
        }
        // A path may follow (a wss:// listener behind a proxy); the host and port
        // are held to [nats] url's rule, so a typo is refused here, not in every
        // browser.
        let rest = url.split_once("://").map_or("", |(_, r)| r);
        let authority = rest.split(['/', '?', '#']).next().unwrap_or("");
        if let Err(why) = motorlab_config::nats::host_and_port(authority) {
            return Err(LabError(format!("--nats {shown:?}: {why}")));
        }
        if !motorlab_config::nats::is_name(&self.prefix) {
            return Err(LabError(format!(
                "--prefix {:?}: letters, digits, '-' and '_' (the benches' [nats] subject_prefix)",
                self.prefix
            )));
        }
        match (&self.user, &self.password, &self.token) {
            (Some(_), None, _) => Err(LabError("--user needs --password".into())),
            (None, Some(_), _) => Err(LabError("--password needs --user".into())),
            (Some(_), Some(_), Some(_)) => Err(LabError(
                "give --user and --password, or --token, not both".into(),
            )),
            _ => Ok(()),
        }
    }
}

/// The lab view's routes.
pub fn app(config: LabConfig) -> Router {
    let body = serde_json::to_string(&config).expect("LabConfig always serializes");
    Router::new()
        .route("/", get(|| page(Uri::from_static("/lab.html"))))
        .route(
            "/lab.json",
            get(move || {
                let body = body.clone();
                async move {
                    (
                        [
                            (
                                header::CONTENT_TYPE,
                                HeaderValue::from_static("application/json"),
                            ),
                            (header::CACHE_CONTROL, HeaderValue::from_static("no-store")),
                        ],
                        body,
                    )
                }
            }),
        )
        .route("/assets/{*file}", get(page))
}

async fn page(uri: Uri) -> Response {
    super::dashboard::serve(uri).await.into_response()
}

/// Serves the lab view on `listener` until `stop` resolves.
pub async fn serve(
    listener: tokio::net::TcpListener,
    config: LabConfig,
    stop: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, app(config))
        .with_graceful_shutdown(stop)
        .await
}

/// Binds `listen` for [`serve`]; the error names the address.
pub async fn bind(listen: SocketAddr) -> Result<tokio::net::TcpListener, LabError> {
    tokio::net::TcpListener::bind(listen)
        .await
        .map_err(|e| LabError(format!("cannot listen on {listen}: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(url: &str) -> LabConfig {
        LabConfig {
            nats_ws: url.into(),
            prefix: "motorlab".into(),
            user: None,
            password: None,
            token: None,
        }
    }

    #[test]
    fn the_settings_are_checked_one_by_one() {
        config("ws://127.0.0.1:8443").check().unwrap();
        config("wss://lab.example:443").check().unwrap();
        config("wss://lab.example/nats").check().unwrap();
        for (url, says) in [
            ("ws://:8443", "names no host"),
            ("ws://h:99999", "the port must be a number from 1 to 65535"),
        ] {
            let e = config(url).check().unwrap_err().to_string();
            assert_eq!(e, format!("--nats {url:?}: {says}"));
        }
        let e = config("nats://127.0.0.1:4222")
            .check()
            .unwrap_err()
            .to_string();
        assert!(e.contains("WebSocket listener"), "{e}");
        let e = config("ws://u:p@h:1").check().unwrap_err().to_string();
        assert!(e.contains("--user") && !e.contains(":p@"), "{e}");
        let mut c = config("ws://h:1");
        c.prefix = "a.b".into();
        assert!(c.check().unwrap_err().to_string().starts_with("--prefix"));
        c.prefix = "motorlab".into();
        c.user = Some("viewer".into());
        assert!(c.check().unwrap_err().to_string().contains("--password"));
    }
}
