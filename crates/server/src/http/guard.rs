//! The token guard: a request that changes the bench needs `Authorization: Bearer
//! <token>` when a token is set; an oversized body is answered 413 in the API's own
//! error shape.
//!
//! Key decision: the comparison takes the same time whatever the given token is, so
//! its length or prefix cannot be learned by timing.

use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use super::limits::MAX_BODY;
use crate::daemon::Daemon;

/// Oversized bodies up to this size are read and dropped before the 413.
const DRAIN_LIMIT: usize = 4 * 1024 * 1024;

/// The daemon's bearer token, `[server] token` of its setup (the binary puts
/// `MOTORLAB_TOKEN` there: the library reads no environment, so a daemon in a test
/// is the one its setup describes, whatever the developer's shell exports).
pub fn token(d: &Daemon) -> Option<String> {
    d.setup.config.server.token.clone()
}

/// Mutating requests need the token when one is set; oversized bodies are 413 in
/// this API's own error shape.
pub(super) async fn guard(State(d): State<Arc<Daemon>>, req: Request, next: Next) -> Response {
    let mutating = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if mutating && let Some(expected) = token(&d) {
        let given = req
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(crate::http::strict::bearer);
        if !given.is_some_and(|g| constant_time_eq(g.as_bytes(), expected.as_bytes())) {
            return ApiError::new(
                StatusCode::UNAUTHORIZED,
                "unauthorized",
                "this request changes the bench: send Authorization: Bearer <token>",
            )
            .into_response();
        }
    }
    let declared = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<usize>().ok());
    if let Some(n) = declared
        && n > MAX_BODY
    {
        // Read (and drop) a moderately oversized body before answering, so the
        // client, still sending, gets the 413 instead of a reset connection.
        if n <= DRAIN_LIMIT {
            let _ = tokio::time::timeout(
                std::time::Duration::from_secs(5),
                axum::body::to_bytes(req.into_body(), DRAIN_LIMIT),
            )
            .await;
        }
        return ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "too_large",
            format!("the request body is larger than {MAX_BODY} bytes"),
        )
        .into_response();
    }
    let response = next.run(req).await;
    if response.status() == StatusCode::PAYLOAD_TOO_LARGE {
        return ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "too_large",
            format!("the request body is larger than {MAX_BODY} bytes"),
        )
        .into_response();
    }
    response
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}
