//! The bus's commands, run through the daemon's own routes: a command of the bus
//! ([`crate::bus::commands`]) becomes `POST /api/experiments` with the command's
//! body and `Authorization`, sent in-process through the same router, access
//! checks and token guard as a request on the socket.
//!
//! Key decision: REST is the one implementation of a command; this module only
//! translates, so the bus can never accept what REST refuses.

use std::net::SocketAddr;
use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::http::{HeaderValue, Request, header};
use tower::ServiceExt;

use crate::bus::commands::{Handler, Reply};

/// The handler that runs each command through `app` (the daemon's full router,
/// its access layer included), as a request to the daemon at `addr`.
pub fn handler(app: Router, addr: SocketAddr) -> Handler {
    let host = HeaderValue::from_str(&addr.to_string()).ok();
    Arc::new(move |cmd: crate::bus::commands::Request| {
        let app = app.clone();
        let host = host.clone();
        Box::pin(async move {
            let mut req = Request::post("/api/experiments")
                .header(header::CONTENT_TYPE, "application/json")
                .body(Body::from(cmd.body))
                .expect("a fixed method, path and header make a request");
            if let Some(h) = host {
                req.headers_mut().insert(header::HOST, h);
            }
            if let Some(auth) = cmd
                .authorization
                .and_then(|a| HeaderValue::from_str(&a).ok())
            {
                req.headers_mut().insert(header::AUTHORIZATION, auth);
            }
            let answer = match app.oneshot(req).await {
                Ok(a) => a,
                Err(never) => match never {},
            };
            let status = answer.status().as_u16();
            let bytes = axum::body::to_bytes(answer.into_body(), super::limits::MAX_BODY)
                .await
                .unwrap_or_default();
            Reply {
                status,
                body: serde_json::from_slice(&bytes).unwrap_or(serde_json::Value::Null),
            }
        })
    })
}
