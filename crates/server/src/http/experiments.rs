//! `/api/experiments`: queue, list, read, stop and delete experiments.
//!
//! Key decision: admission holds the daemon's admission lock from a new id to its
//! place in the queue, so the run order is the id order however many requests
//! arrive together; a stop or delete that lost a race answers with the state the
//! experiment has *now*.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use motorlab_fdd::Schedule;
use motorlab_rt::Prepared;
use serde_json::Value;

use super::answers::{Experiment, ExperimentLinks, ExperimentPage, Stopping};
use super::body::{Page, blocking, from_value, parse_body};
use super::error::{ApiError, ApiResult};
use crate::daemon::{Daemon, Queued};
use crate::model::{ExperimentRow, ExperimentState};
use crate::store::{CreateError, NewExperiment};

/// Records a new experiment and queues it: 507 while the store cannot write (or
/// when this write finds it full). Its id and its place in the queue.
pub(crate) async fn admit(
    d: &Daemon,
    new: NewExperiment,
    schedule: Schedule,
    prepared: Prepared,
) -> ApiResult<(i64, usize)> {
    let _order = d.admission.lock().await;
    let id = create(d, new).await?;
    let position = d.enqueue(Queued {
        id,
        schedule,
        prepared,
    });
    Ok((id, position))
}

/// The experiment's start, as the daemon will make it: valid at the period, every
/// instant's command (actuator faults included) within the card's range and
/// `[loop] max_voltage_v`, since the card refuses a write outside it and the loop
/// stops. A refusal is a 422 naming the key to change.
pub(crate) fn prepare(d: &Daemon, schedule: &Schedule) -> ApiResult<Prepared> {
    motorlab_rt::prepare(
        schedule,
        d.setup.config.loop_.voltage_v,
        d.period_s,
        d.setup.config.loop_.output_limits(),
    )
    .map_err(|e| {
        let field = e.field().to_string();
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", e.to_string()).field(field)
    })
}

async fn create(d: &Daemon, new: NewExperiment) -> ApiResult<i64> {
    if let Some(refusal) = storage_refusal(d) {
        return Err(refusal);
    }
    let recorder = d.recorder.clone();
    tokio::task::spawn_blocking(move || recorder.create(new))
        .await
        .map_err(ApiError::internal)?
        .map_err(|e| match e {
            CreateError::Full(message) => {
                ApiError::new(StatusCode::INSUFFICIENT_STORAGE, "storage_full", message)
            }
            other => ApiError::internal(other),
        })
}

/// 507 while the store cannot write: a new experiment could not be recorded.
fn storage_refusal(d: &Daemon) -> Option<ApiError> {
    d.recorder.failing().map(|_| {
        ApiError::new(
            StatusCode::INSUFFICIENT_STORAGE,
            "storage_full",
            d.recorder.full_message(),
        )
    })
}

/// The schedule of a request body and its start ([`prepare`]); the body's `name`,
/// if any.
fn schedule_of(d: &Daemon, body: &[u8]) -> ApiResult<(Option<String>, Schedule, Prepared, Value)> {
    let mut v: Value = parse_body(body)?;
    let Some(obj) = v.as_object_mut() else {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid",
            "the body must be a JSON object: a schedule, with an optional name",
        ));
    };
    let name = match obj.remove("name") {
        None | Some(Value::Null) => None,
        Some(Value::String(s)) if s.chars().count() <= 200 => Some(s),
        Some(_) => {
            return Err(ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid",
                "name must be a string of at most 200 characters",
            )
            .field("name"));
        }
    };
    let schedule: Schedule = from_value(v.clone())?;
    let prepared = prepare(d, &schedule)?;
    Ok((name, schedule, prepared, v))
}

/// An experiment as the API shows it: the stored row, with the live state and queue
/// position of one that is queued or running.
fn experiment_json(d: &Daemon, row: &ExperimentRow) -> Experiment {
    let live = d.live();
    let (state, phase) = match live.current.as_ref() {
        Some(c) if c.id == row.id => (
            ExperimentState::Running,
            Some(if c.started { "running" } else { "resting" }),
        ),
        _ if live.queue.iter().any(|q| q.id == row.id) => (ExperimentState::Queued, None),
        _ => (row.state, None),
    };
    drop(live);
    Experiment {
        id: row.id,
        name: row.name.clone(),
        state,
        phase,
        position: d.position(row.id),
        schedule: row.schedule.clone(),
        created_ms: row.created_ms,
        started_ms: row.started_ms,
        ended_ms: row.ended_ms,
        message: row.message.clone(),
        score: row.score.clone(),
        samples: row.samples,
        links: ExperimentLinks {
            self_: format!("/api/experiments/{}", row.id),
            samples: format!("/api/experiments/{}/samples", row.id),
        },
    }
}

pub(super) async fn post_experiment(
    State(d): State<Arc<Daemon>>,
    body: Bytes,
) -> ApiResult<Response> {
    if d.live().loop_stop.is_some() {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "loop_stopped",
            "the real-time loop has stopped; re-arm it with POST /api/loop/start (it runs the card's self-check again)",
        ));
    }
    let (name, schedule, prepared, schedule_json) = schedule_of(&d, &body)?;
    let provenance = crate::daemon::provenance(&d, &schedule_json);
    let new = NewExperiment {
        name,
        schedule: schedule_json,
        provenance,
    };
    let (id, _) = admit(&d, new, schedule, prepared).await?;
    let row = {
        let d = Arc::clone(&d);
        blocking(move || d.store.get(id)).await?
    }
    .ok_or_else(|| ApiError::internal("a new experiment vanished"))?;
    let body = experiment_json(&d, &row);
    let mut response = (StatusCode::CREATED, axum::Json(body)).into_response();
    if let Ok(loc) = HeaderValue::from_str(&format!("/api/experiments/{id}")) {
        response.headers_mut().insert(header::LOCATION, loc);
    }
    Ok(response)
}

pub(super) async fn list_experiments(
    State(d): State<Arc<Daemon>>,
    page: Result<Query<Page>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<axum::Json<ExperimentPage>> {
    let Query(page) = page.map_err(|e| crate::http::strict::query_error(&e))?;
    let limit = page.limit.unwrap_or(20);
    if !(1..=200).contains(&limit) {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid",
            format!("limit = {limit}: must be 1..=200"),
        )
        .field("limit"));
    }
    let offset = page.offset.unwrap_or(0);
    let rows = {
        let d = Arc::clone(&d);
        blocking(move || {
            let rows = d.store.list(limit, offset)?;
            let total = d.store.count()?;
            Ok::<_, crate::store::StoreError>((rows, total))
        })
        .await?
    };
    let (rows, total) = rows;
    Ok(axum::Json(ExperimentPage {
        items: rows.iter().map(|r| experiment_json(&d, r)).collect(),
        total,
        limit,
        offset,
    }))
}

pub(super) async fn row(d: &Arc<Daemon>, id: i64) -> ApiResult<ExperimentRow> {
    let d2 = Arc::clone(d);
    blocking(move || d2.store.get(id))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no experiment {id}")).field("id"))
}

/// The answer to a stop or delete that found the experiment neither queued (nor
/// running): its state *now*, read after the recorder has written what the request
/// that won a race did (it may have been stopped, or deleted, meanwhile).
async fn lost_race(d: &Arc<Daemon>, id: i64, code: &'static str, what: &str) -> ApiError {
    let recorder = d.recorder.clone();
    let _ = tokio::task::spawn_blocking(move || recorder.flush(std::time::Duration::from_secs(5)))
        .await;
    match row(d, id).await {
        Err(e) if e.status() == StatusCode::NOT_FOUND => {
            ApiError::not_found(format!("no experiment {id}: it was deleted meanwhile")).field("id")
        }
        Err(e) => e,
        Ok(r) => {
            let state = experiment_json(d, &r).state.as_str();
            ApiError::new(
                StatusCode::CONFLICT,
                code,
                format!("experiment {id} is already {state}: it {what}"),
            )
        }
    }
}

pub(super) async fn get_experiment(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<Experiment>> {
    let id = crate::http::strict::id(&id)?;
    let r = row(&d, id).await?;
    Ok(axum::Json(experiment_json(&d, &r)))
}

/// The record kept with an experiment when it was queued: configuration, design,
/// thresholds, schedule, version (the dashboard's replay draws its band).
pub(super) async fn get_provenance(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<Value>> {
    let id = crate::http::strict::id(&id)?;
    let d2 = Arc::clone(&d);
    blocking(move || d2.store.provenance(id))
        .await?
        .map(|mut p| {
            // A record written before webhook URLs were serialized redacted.
            if let Some(hooks) = p["config"]["webhooks"].as_array_mut() {
                for h in hooks {
                    if let Some(u) = h["url"].as_str() {
                        h["url"] = Value::String(motorlab_config::redact::url(u));
                    }
                }
            }
            axum::Json(p)
        })
        .ok_or_else(|| ApiError::not_found(format!("no experiment {id}")).field("id"))
}

pub(super) async fn stop_experiment(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<Stopping>> {
    let id = crate::http::strict::id(&id)?;
    row(&d, id).await?;
    if !d.stop_experiment(id) {
        return Err(lost_race(&d, id, "not_running", "cannot be stopped").await);
    }
    Ok(axum::Json(Stopping { id, stopping: true }))
}

pub(super) async fn delete_experiment(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let id = crate::http::strict::id(&id)?;
    row(&d, id).await?;
    // A queued one leaves the queue; an ended one goes with its recorded ticks; a
    // running one must be stopped first.
    if !d.dequeue(id) {
        // Its row as it is once the recorder has written what happened to it (it
        // may have just started, or just ended).
        let recorder = d.recorder.clone();
        let _ =
            tokio::task::spawn_blocking(move || recorder.flush(std::time::Duration::from_secs(5)))
                .await;
        let r = row(&d, id).await?;
        let running = d.live().current.as_ref().is_some_and(|c| c.id == id);
        if running || !r.state.is_final() {
            return Err(lost_race(
                &d,
                id,
                "running",
                "cannot be deleted while it runs: stop it first",
            )
            .await);
        }
        d.recorder.delete(id);
    }
    // The 204 only once the row is gone: the recorder deletes it on its own thread,
    // and a GET right after the 204 still found it (schemathesis: use after free).
    let recorder = d.recorder.clone();
    let gone = blocking(move || {
        Ok::<_, std::convert::Infallible>(recorder.flush(std::time::Duration::from_secs(10)))
    })
    .await?;
    if !gone {
        return Err(ApiError::internal(format!(
            "experiment {id}: the recorder did not confirm its deletion"
        )));
    }
    Ok(StatusCode::NO_CONTENT.into_response())
}
