//! `/api/shelve`: shelving alarms (Phoebus's term): still detected, logged and
//! streamed, but no alarm webhook is sent for an alarm raised meanwhile.
//!
//! Key decision: a shelving always ends. It is given for a time (`for_s`) or to an
//! instant (`until_unix_ms`), never more than [`MAX_SHELVE_S`] ahead, with who and
//! why; it survives a restart and expires by itself.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};

use super::alarms::{text, who};
use super::body::parse_body;
use super::error::{ApiError, ApiResult};
use super::limits::MAX_SHELVE_S;
use crate::alarms::Shelving;
use crate::daemon::Daemon;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ShelveBody {
    for_s: Option<f64>,
    until_unix_ms: Option<f64>,
    by: Option<String>,
    reason: Option<String>,
}

fn invalid(field: &'static str, message: String) -> ApiError {
    ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", message).field(field)
}

/// The shelving `body` asks for, starting `now_ms`, checked.
fn shelving(body: &[u8], now_ms: f64) -> ApiResult<Shelving> {
    let b: ShelveBody = parse_body(body)?;
    let max_ms = MAX_SHELVE_S * 1000.0;
    let until = match (b.for_s, b.until_unix_ms) {
        (Some(_), Some(_)) | (None, None) => {
            return Err(invalid(
                "for_s",
                "give exactly one of for_s (seconds) and until_unix_ms".to_string(),
            ));
        }
        (Some(s), None) => {
            if !(s > 0.0 && s <= MAX_SHELVE_S) {
                return Err(invalid(
                    "for_s",
                    format!(
                        "for_s = {s}: must be more than 0 and at most {MAX_SHELVE_S} s (7 days)"
                    ),
                ));
            }
            now_ms + s * 1000.0
        }
        (None, Some(t)) => {
            if !(t > now_ms && t - now_ms <= max_ms) {
                return Err(invalid(
                    "until_unix_ms",
                    format!(
                        "until_unix_ms = {t}: must be after now ({now_ms:.0}) and at most 7 days ahead"
                    ),
                ));
            }
            t
        }
    };
    let by = who("by", b.by.as_deref())?;
    let reason = text("reason", b.reason.as_deref())?.ok_or_else(|| {
        invalid(
            "reason",
            "reason is required: why alarms are shelved".into(),
        )
    })?;
    Ok(Shelving {
        by,
        reason,
        since_unix_ms: now_ms,
        until_unix_ms: until,
    })
}

/// 507: the database did not take the change; nothing changed (the shelving in
/// force is still the one there was).
fn unwritten(e: crate::alarms::AlarmLogError) -> ApiError {
    tracing::error!("a shelving could not be recorded: {e}");
    ApiError::new(
        StatusCode::INSUFFICIENT_STORAGE,
        "storage_unavailable",
        format!("the shelving could not be recorded, nothing changed: {e}"),
    )
}

/// `POST /api/shelve`: shelves alarms, replacing a shelving in force.
pub(super) async fn shelve(
    State(d): State<Arc<Daemon>>,
    body: Bytes,
) -> ApiResult<axum::Json<Shelving>> {
    let s = shelving(&body, crate::clock::now_ms_f64())?;
    let done = tokio::task::spawn_blocking(move || d.shelve(s))
        .await
        .map_err(ApiError::internal)?;
    Ok(axum::Json(done.map_err(unwritten)?))
}

/// The shelving in force.
#[derive(Debug, Serialize)]
pub(super) struct InForce {
    shelving: Option<Shelving>,
}

/// `GET /api/shelve`.
pub(super) async fn get(State(d): State<Arc<Daemon>>) -> axum::Json<InForce> {
    axum::Json(InForce {
        shelving: d.alarm_log.shelving(crate::clock::now_ms_f64()),
    })
}

/// What `DELETE /api/shelve` ended.
#[derive(Debug, Serialize)]
pub(super) struct Ended {
    ended: Shelving,
}

/// `DELETE /api/shelve`: ends the shelving in force; 404 when none is.
pub(super) async fn unshelve(State(d): State<Arc<Daemon>>) -> ApiResult<axum::Json<Ended>> {
    let done = tokio::task::spawn_blocking(move || d.unshelve())
        .await
        .map_err(ApiError::internal)?;
    match done.map_err(unwritten)? {
        Some(ended) => Ok(axum::Json(Ended { ended })),
        None => Err(ApiError::not_found("alarms are not shelved")),
    }
}
