//! `POST /api/loop/start`: the HTTP side of re-arming a stopped loop
//! ([`crate::daemon::rearm`] does the work).
//!
//! Key decision: the re-arm blocks (the card's self-check, joining the old loop), so
//! it runs off the async workers, and each refusal has a status of its own: 409 for
//! a conflict the user can see, 503 for a card or loop that could not start.

use std::sync::Arc;

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

use super::answers::Rearmed;
use super::error::ApiError;
use crate::daemon::Daemon;
use crate::daemon::rearm::RearmError;
use crate::model::Mode;

/// The HTTP status and error code a re-arm's refusal is answered with.
fn status_of(e: &RearmError) -> (StatusCode, &'static str) {
    match e {
        RearmError::AlreadyRunning => (StatusCode::CONFLICT, "already_running"),
        RearmError::InProgress => (StatusCode::CONFLICT, "rearm_in_progress"),
        RearmError::ShuttingDown => (StatusCode::SERVICE_UNAVAILABLE, "shutting_down"),
        RearmError::Settling => (StatusCode::SERVICE_UNAVAILABLE, "loop_settling"),
        RearmError::Card(_) => (StatusCode::SERVICE_UNAVAILABLE, "card_failed"),
        RearmError::Loop(_) => (StatusCode::SERVICE_UNAVAILABLE, "loop_failed"),
    }
}

/// `POST /api/loop/start`: 200 with the self-check once the new loop runs; 409
/// when it already runs (or another re-arm is under way); 503 naming the problem
/// when the card fails its self-check (the loop stays stopped).
pub async fn start(State(d): State<Arc<Daemon>>) -> Response {
    let d2 = Arc::clone(&d);
    match tokio::task::spawn_blocking(move || crate::daemon::rearm::rearm(&d2)).await {
        Ok(Ok(r)) => axum::Json(Rearmed {
            status: "running",
            mode: Mode::Idle,
            output_v: 0.0,
            was_stopped: r.was_stopped,
            self_check: r.self_check,
            warnings: r.warnings,
        })
        .into_response(),
        Ok(Err(e)) => {
            let (status, code) = status_of(&e);
            ApiError::new(status, code, e.to_string()).into_response()
        }
        Err(e) => ApiError::internal(e).into_response(),
    }
}
