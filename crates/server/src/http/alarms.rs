//! `/api/alarms`: the alarm history, one episode, and acknowledgements.
//!
//! Key decision: an acknowledgement is an audit record, so it is refused whole or
//! recorded whole: who (`by`, required), why (`comment`), when; a second one
//! answers 409 with the first one's record instead of overwriting it, and a
//! database that cannot take it answers 507 with nothing changed.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};

use super::body::{blocking, parse_body};
use super::error::{ApiError, ApiResult};
use super::limits::{MAX_ALARMS_LIMIT, MAX_BY_CHARS, MAX_COMMENT_CHARS, MAX_UNIX_MS};
use crate::alarms::{AckError, AlarmRecord, EpisodeState, Filter};
use crate::daemon::Daemon;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct ListQuery {
    from_unix_ms: Option<f64>,
    to_unix_ms: Option<f64>,
    state: Option<String>,
    acknowledged: Option<bool>,
    experiment_id: Option<i64>,
    limit: Option<u32>,
    offset: Option<u32>,
}

/// A page of the history.
#[derive(Debug, Serialize)]
pub(super) struct AlarmPage {
    items: Vec<AlarmRecord>,
    total: u64,
    limit: u32,
    offset: u32,
}

fn invalid(field: &'static str, message: String) -> ApiError {
    ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", message).field(field)
}

fn instant(field: &'static str, v: Option<f64>) -> ApiResult<Option<f64>> {
    match v {
        Some(v) if !(0.0..=MAX_UNIX_MS).contains(&v) => Err(invalid(
            field,
            format!(
                "{field} = {v}: must be a number of ms since 1970-01-01 UTC, from 0 to {MAX_UNIX_MS}"
            ),
        )),
        v => Ok(v),
    }
}

/// `GET /api/alarms`: newest first, `items` and `total`.
pub(super) async fn list(
    State(d): State<Arc<Daemon>>,
    q: Result<Query<ListQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<axum::Json<AlarmPage>> {
    let Query(q) = q.map_err(|e| crate::http::strict::query_error(&e))?;
    let state = match q.state.as_deref() {
        None => None,
        Some(s) => Some(EpisodeState::parse(s).ok_or_else(|| {
            invalid(
                "state",
                format!("state = {s:?}: must be open, cleared or interrupted"),
            )
        })?),
    };
    let limit = q.limit.unwrap_or(50);
    if !(1..=MAX_ALARMS_LIMIT).contains(&limit) {
        return Err(invalid(
            "limit",
            format!("limit = {limit}: must be 1..={MAX_ALARMS_LIMIT}"),
        ));
    }
    let filter = Filter {
        from_unix_ms: instant("from_unix_ms", q.from_unix_ms)?,
        to_unix_ms: instant("to_unix_ms", q.to_unix_ms)?,
        state,
        acknowledged: q.acknowledged,
        experiment_id: q.experiment_id,
    };
    let offset = q.offset.unwrap_or(0);
    let log = Arc::clone(&d.alarm_log);
    let (items, total) = blocking(move || log.list(&filter, limit, offset)).await?;
    Ok(axum::Json(AlarmPage {
        items,
        total,
        limit,
        offset,
    }))
}

/// Where an episode's samples are: `alarm_context_s` before its raise to
/// `alarm_context_s` after its condition ended (or now, while it is raised).
#[derive(Debug, Serialize)]
pub(super) struct Context {
    from_unix_ms: f64,
    to_unix_ms: f64,
    /// `GET` this for the samples (`/api/samples` takes `format` and `max_points`
    /// too).
    samples: String,
}

/// One episode and where its samples are.
#[derive(Debug, Serialize)]
pub(super) struct AlarmView {
    #[serde(flatten)]
    record: AlarmRecord,
    context: Context,
}

/// `GET /api/alarms/{id}`.
pub(super) async fn get(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<AlarmView>> {
    let id = crate::http::strict::id(&id)?;
    let log = Arc::clone(&d.alarm_log);
    let record = blocking(move || log.get(id))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no alarm {id}")).field("id"))?;
    let around_ms = d.setup.config.storage.alarm_context_s * 1000.0;
    let from = (record.raised_unix_ms - around_ms).max(0.0);
    let end = record
        .cleared_unix_ms
        .unwrap_or_else(crate::clock::now_ms_f64);
    let to = (end + around_ms).min(MAX_UNIX_MS);
    Ok(axum::Json(AlarmView {
        context: Context {
            from_unix_ms: from,
            to_unix_ms: to,
            samples: format!("/api/samples?from_unix_ms={from}&to_unix_ms={to}"),
        },
        record,
    }))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AckBody {
    by: Option<String>,
    comment: Option<String>,
}

/// Who and why, checked: `by` 1..=64 characters without control characters,
/// `comment` at most 1000.
pub(super) fn who(field: &'static str, by: Option<&str>) -> ApiResult<String> {
    let by = by.map(str::trim).unwrap_or("");
    if by.is_empty() {
        return Err(invalid(
            field,
            format!("{field} is required: who does this (a name or initials)"),
        ));
    }
    if by.chars().count() > MAX_BY_CHARS || by.chars().any(char::is_control) {
        return Err(invalid(
            field,
            format!("{field}: at most {MAX_BY_CHARS} characters, on one line"),
        ));
    }
    Ok(by.to_string())
}

/// A free text (a comment, a reason) of at most 1000 characters.
pub(super) fn text(field: &'static str, t: Option<&str>) -> ApiResult<Option<String>> {
    match t.map(str::trim) {
        Some(t) if t.chars().count() > MAX_COMMENT_CHARS => Err(invalid(
            field,
            format!(
                "{field}: {} characters; at most {MAX_COMMENT_CHARS}",
                t.chars().count()
            ),
        )),
        Some("") | None => Ok(None),
        Some(t) => Ok(Some(t.to_string())),
    }
}

fn ack_body(body: &[u8]) -> ApiResult<(String, Option<String>)> {
    let b: AckBody = parse_body(body)?;
    Ok((
        who("by", b.by.as_deref())?,
        text("comment", b.comment.as_deref())?,
    ))
}

fn ack_error(e: AckError) -> ApiError {
    match e {
        AckError::NotFound(id) => ApiError::not_found(format!("no alarm {id}")).field("id"),
        AckError::Already(first) => ApiError::new(
            StatusCode::CONFLICT,
            "already_acknowledged",
            format!(
                "alarm {} was acknowledged already, by {}: its record is in `alarm`",
                first.id,
                first.acknowledged_by.as_deref().unwrap_or("someone")
            ),
        )
        .with("alarm", serde_json::to_value(&*first).unwrap_or_default()),
        AckError::Storage(e) => {
            tracing::error!("an acknowledgement could not be recorded: {e}");
            ApiError::new(
                StatusCode::INSUFFICIENT_STORAGE,
                "storage_unavailable",
                format!("the acknowledgement could not be recorded, nothing changed: {e}"),
            )
        }
    }
}

/// `POST /api/alarms/{id}/ack`.
pub(super) async fn ack(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
    body: Bytes,
) -> ApiResult<axum::Json<AlarmRecord>> {
    let id = crate::http::strict::id(&id)?;
    let (by, comment) = ack_body(&body)?;
    let record = tokio::task::spawn_blocking(move || d.acknowledge(id, &by, comment.as_deref()))
        .await
        .map_err(ApiError::internal)?
        .map_err(ack_error)?;
    Ok(axum::Json(record))
}

/// What a bulk acknowledgement recorded.
#[derive(Debug, Serialize)]
pub(super) struct AckedAll {
    acknowledged: Vec<AlarmRecord>,
}

/// `POST /api/alarms/ack`: every unacknowledged episode at once.
pub(super) async fn ack_all(
    State(d): State<Arc<Daemon>>,
    body: Bytes,
) -> ApiResult<axum::Json<AckedAll>> {
    let (by, comment) = ack_body(&body)?;
    let acknowledged =
        tokio::task::spawn_blocking(move || d.acknowledge_all(&by, comment.as_deref()))
            .await
            .map_err(ApiError::internal)?
            .map_err(ack_error)?;
    Ok(axum::Json(AckedAll { acknowledged }))
}
