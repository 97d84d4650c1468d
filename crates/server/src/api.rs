//! The REST API. [`app`] builds the router, so tests can serve it on any socket.
//!
//! Every error is one JSON object `{"error": code, "message": .., "field": ..}` with
//! the status that fits, and changes nothing. Bodies are parsed here (not by axum's
//! extractor) so that malformed JSON (400) and a well-formed body with a wrong field
//! (422) get this same shape, naming the field.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use axum::Router;
use axum::body::Bytes;
use axum::extract::{Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use motorlab_fdd::{AlarmConfig, Band, Scenario, Schedule};
use serde::Deserialize;
use serde_json::{Value, json};

use crate::daemon::{Daemon, Queued};
use crate::model::{ExperimentRow, ExperimentState, SampleRow};
use crate::store::{CreateError, NewExperiment};

/// Largest request body accepted (bytes).
pub const MAX_BODY: usize = 64 * 1024;
/// Longest experiment accepted (s): one day. Without a bound a huge `duration_s`
/// (schemathesis sent 4e306) overflowed the manager's deadline arithmetic, killed it,
/// and left that experiment running and recording forever with the queue stalled.
/// [`Schedule::validate`] enforces it ([`motorlab_fdd::limits`]).
pub const MAX_DURATION_S: f64 = motorlab_fdd::limits::MAX_DURATION_S;
/// Largest `limit` of the webhook delivery log.
pub const MAX_DELIVERIES_LIMIT: u32 = 500;
/// Oversized bodies up to this size are read and dropped before the 413.
const DRAIN_LIMIT: usize = 4 * 1024 * 1024;

/// An API error: status, code, message, the field at fault.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    code: &'static str,
    message: String,
    field: Option<String>,
}

impl ApiError {
    /// An error with its status, code and message.
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
            field: None,
        }
    }

    /// Names the field at fault.
    pub fn field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    /// 404.
    pub fn not_found(what: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not_found", what)
    }

    /// 500, with the detail in the log only.
    pub fn internal(e: impl std::fmt::Display) -> Self {
        // The detail goes to the log; the client learns only that it failed.
        tracing::error!("request failed: {e}");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "the daemon could not complete the request; see its log",
        )
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (
            self.status,
            axum::Json(json!({"error": self.code, "message": self.message, "field": self.field})),
        )
            .into_response()
    }
}

type ApiResult<T> = Result<T, ApiError>;

/// The router: every endpoint, the auth and body-size layers, and the dashboard at
/// `/`: embedded in the binary, or served from `web_dir` (development). The
/// Host, Origin and Content-Type rules ([`crate::access`]) need the bound address,
/// so [`crate::start`] adds them around this router.
pub fn app(d: Arc<Daemon>, web_dir: Option<std::path::PathBuf>) -> Router {
    let api = Router::new()
        .route("/api/health", get(health))
        .route("/api/status", get(status))
        .route("/api/scenarios", get(scenarios))
        .route("/api/residual", get(get_residual).put(put_residual))
        .route(
            "/api/experiments",
            get(list_experiments).post(post_experiment),
        )
        .route(
            "/api/experiments/{id}",
            get(get_experiment).delete(delete_experiment),
        )
        .route(
            "/api/experiments/{id}/stop",
            axum::routing::post(stop_experiment),
        )
        .route("/api/experiments/{id}/samples", get(get_samples))
        .route("/api/experiments/{id}/provenance", get(get_provenance))
        .route("/api/webhooks/deliveries", get(list_deliveries))
        .route("/api/loop/start", axum::routing::post(crate::rearm::start))
        // Unknown API paths are JSON errors, also when the dashboard's files are
        // served for everything else.
        .route(
            "/api/{*rest}",
            axum::routing::any(|| async { ApiError::not_found("no such endpoint") }),
        )
        .route(
            "/api/webhooks/deliveries/{id}/retry",
            axum::routing::post(retry_delivery),
        )
        .route("/ws", get(crate::ws::upgrade))
        .route("/metrics", get(metrics))
        .route(
            "/api/openapi.json",
            get(|State(d): State<Arc<Daemon>>| async move {
                let limits = crate::openapi::Limits {
                    period_s: d.period_s,
                    max_voltage_v: d
                        .setup
                        .config
                        .loop_
                        .max_voltage_v
                        .unwrap_or(motorlab_config::OUTPUT_RANGE.max_v),
                };
                axum::Json(crate::openapi::document(d.version, limits))
            }),
        )
        .route(
            "/api/calibrations",
            axum::routing::post(crate::calibration::create),
        )
        .route("/api/calibrations/{id}", get(crate::calibration::get))
        .route(
            "/api/calibrations/{id}/apply",
            axum::routing::post(crate::calibration::apply),
        );
    // A known path asked with a method it does not have: 405 in the API's shape
    // (axum still adds the `Allow` header).
    let api = api.method_not_allowed_fallback(|| async {
        ApiError::new(
            StatusCode::METHOD_NOT_ALLOWED,
            "method_not_allowed",
            "this path does not take that method; see the Allow header",
        )
    });
    let api = match web_dir {
        Some(dir) => api.fallback_service(
            tower_http::services::ServeDir::new(&dir)
                .append_index_html_on_directories(true)
                .not_found_service(axum::handler::HandlerWithoutStateExt::into_service(
                    || async { ApiError::not_found("no such page") },
                )),
        ),
        None => api.fallback(dashboard),
    };
    let mut router = api
        // The limit sits inside the guard: a declared oversized body reaches the
        // guard first, which reads it before answering 413 (the limit layer would
        // answer at once, and a client still sending would see a reset instead).
        .layer(tower_http::limit::RequestBodyLimitLayer::new(MAX_BODY))
        .layer(middleware::from_fn_with_state(Arc::clone(&d), guard))
        // A request that takes longer is answered 408 (a WebSocket's upgrade
        // answers at once, so streams are not cut).
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            REQUEST_TIMEOUT,
        ))
        // Outermost, so that it also sees the timeout's 408.
        .layer(middleware::from_fn(json_errors));
    // CORS stays closed (no headers: browsers refuse cross-origin calls) unless
    // origins are configured.
    let origins: Vec<HeaderValue> = d
        .setup
        .config
        .server
        .allowed_origins
        .iter()
        .filter_map(|o| HeaderValue::from_str(o).ok())
        .collect();
    if !origins.is_empty() {
        router = router.layer(
            tower_http::cors::CorsLayer::new()
                .allow_origin(origins)
                .allow_methods([Method::GET, Method::POST, Method::PUT, Method::DELETE])
                .allow_headers([header::CONTENT_TYPE, header::AUTHORIZATION]),
        );
    }
    router.with_state(d)
}

/// The dashboard's files answer GET and HEAD only: any other method was served the
/// page with 200 (schemathesis: TRACE /).
async fn dashboard(method: Method, uri: axum::http::Uri) -> Response {
    if method == Method::GET || method == Method::HEAD {
        return crate::dashboard::serve(uri).await;
    }
    let mut r = ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!(
            "{method} {}: the dashboard's pages take GET and HEAD only",
            uri.path()
        ),
    )
    .into_response();
    r.headers_mut()
        .insert(header::ALLOW, HeaderValue::from_static("GET,HEAD"));
    r
}

/// Every 4xx leaves in the API's error shape, also those answered below the handlers
/// (axum's rejections, the timeout's 408, a served directory's 405): their plain or
/// empty bodies are replaced, their other headers (`Allow`) kept.
async fn json_errors(req: Request, next: Next) -> Response {
    let path = req.uri().path().to_string();
    let response = next.run(req).await;
    let status = response.status();
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !status.is_client_error() || is_json {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    // The rejection's own text says what was wrong; it is short (axum's, tower's).
    let text = axum::body::to_bytes(body, 4096)
        .await
        .ok()
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .filter(|t| !t.is_empty());
    let code = match status {
        StatusCode::BAD_REQUEST => "bad_request",
        StatusCode::NOT_FOUND => "not_found",
        StatusCode::METHOD_NOT_ALLOWED => "method_not_allowed",
        StatusCode::REQUEST_TIMEOUT => "timeout",
        StatusCode::PAYLOAD_TOO_LARGE => "too_large",
        StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported_media_type",
        _ => "client_error",
    };
    let message = text.unwrap_or_else(|| {
        format!(
            "{path}: {}",
            status.canonical_reason().unwrap_or("client error")
        )
    });
    let fresh = ApiError::new(status, code, message).into_response();
    parts.headers.remove(header::CONTENT_LENGTH);
    parts.headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    let (_, body) = fresh.into_parts();
    Response::from_parts(parts, body)
}

/// How long a request may take before it is answered 408.
pub const REQUEST_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(30);

/// `GET /metrics`: Prometheus text format.
async fn metrics(State(d): State<Arc<Daemon>>) -> Response {
    use std::fmt::Write as _;
    let st = d.status.snapshot();
    let (alarms, queued, mode_running) = {
        let live = d.live();
        (
            live.alarms_raised,
            live.queue.len(),
            live.loop_stop.is_none(),
        )
    };
    let stats = d.outbox.stats();
    let pending = {
        let outbox = Arc::clone(&d.outbox);
        tokio::task::spawn_blocking(move || outbox.pending().ok())
            .await
            .ok()
            .flatten()
    };
    let mut out = String::new();
    let mut metric = |name: &str, kind: &str, help: &str, samples: &[(&str, f64)]| {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
        for (labels, v) in samples {
            let _ = writeln!(out, "{name}{labels} {v}");
        }
    };
    let s = |ns: u64| ns as f64 / 1e9;
    metric(
        "motorlab_loop_running",
        "gauge",
        "1 while the real-time loop runs.",
        &[("", f64::from(u8::from(st.running && mode_running)))],
    );
    metric(
        "motorlab_storage_samples_lost_total",
        "counter",
        "Sample rows that could not be recorded (disk full, write errors).",
        &[("", d.recorder.samples_lost() as f64)],
    );
    metric(
        "motorlab_storage_write_errors_total",
        "counter",
        "Writes to the database that failed.",
        &[("", d.recorder.write_errors() as f64)],
    );
    metric(
        "motorlab_storage_writable",
        "gauge",
        "1 while the database takes writes, 0 while they fail.",
        &[("", f64::from(u8::from(d.recorder.failing().is_none())))],
    );
    metric(
        "motorlab_loop_period_seconds",
        "gauge",
        "The loop period.",
        &[("", d.period_s)],
    );
    metric(
        "motorlab_loop_ticks_total",
        "counter",
        "Loop ticks executed.",
        &[("", st.ticks as f64)],
    );
    metric(
        "motorlab_loop_overruns_total",
        "counter",
        "Ticks that woke a period or more late.",
        &[("", st.late_ticks as f64)],
    );
    metric(
        "motorlab_loop_missed_periods_total",
        "counter",
        "Sample instants skipped because the loop was late.",
        &[("", st.missed_periods as f64)],
    );
    metric(
        "motorlab_loop_sample_drops_total",
        "counter",
        "Samples dropped because their consumer was behind.",
        &[("", st.sample_drops as f64)],
    );
    metric(
        "motorlab_loop_event_drops_total",
        "counter",
        "Events dropped because their consumer was behind.",
        &[("", st.event_drops as f64)],
    );
    metric(
        "motorlab_loop_wakeup_latency_seconds",
        "summary",
        "How late after its deadline each tick started.",
        &[
            ("{quantile=\"0.5\"}", s(st.latency.p50_ns)),
            ("{quantile=\"0.99\"}", s(st.latency.p99_ns)),
            ("{quantile=\"0.999\"}", s(st.latency.p999_ns)),
            ("{quantile=\"1\"}", s(st.latency.max_ns)),
            ("_count", st.latency.count as f64),
        ],
    );
    metric(
        "motorlab_loop_compute_seconds",
        "summary",
        "Time from wake-up to the end of a tick, card I/O included.",
        &[
            ("{quantile=\"0.5\"}", s(st.compute.p50_ns)),
            ("{quantile=\"0.99\"}", s(st.compute.p99_ns)),
            ("{quantile=\"1\"}", s(st.compute.max_ns)),
            ("_count", st.compute.count as f64),
        ],
    );
    metric(
        "motorlab_output_volts",
        "gauge",
        "The voltage on the motor output.",
        &[("", st.output_v)],
    );
    metric(
        "motorlab_speed_rad_per_second",
        "gauge",
        "The measured speed.",
        &[("", st.speed_rad_s)],
    );
    metric(
        "motorlab_alarms_raised_total",
        "counter",
        "Alarms raised since start-up.",
        &[("", alarms as f64)],
    );
    metric(
        "motorlab_experiments_queued",
        "gauge",
        "Experiments waiting.",
        &[("", queued as f64)],
    );
    metric(
        "motorlab_ws_clients",
        "gauge",
        "WebSocket clients connected.",
        &[("", d.ws_clients.load(Ordering::Relaxed) as f64)],
    );
    metric(
        "motorlab_webhook_deliveries_total",
        "counter",
        "Webhook deliveries by outcome since start-up.",
        &[
            ("{outcome=\"delivered\"}", stats.delivered as f64),
            ("{outcome=\"failed\"}", stats.failed as f64),
        ],
    );
    metric(
        "motorlab_webhook_retries_total",
        "counter",
        "Webhook attempts that will be retried.",
        &[("", stats.retried as f64)],
    );
    metric(
        "motorlab_webhook_events_unwritten",
        "gauge",
        "Webhook events waiting in memory for the storage to take writes again.",
        &[("", stats.unwritten as f64)],
    );
    metric(
        "motorlab_webhook_events_lost_total",
        "counter",
        "Webhook events lost: too many waiting for the storage, or still waiting at a stop.",
        &[("", stats.lost as f64)],
    );
    if let Some(p) = pending {
        metric(
            "motorlab_webhook_pending",
            "gauge",
            "Webhook deliveries waiting.",
            &[("", p as f64)],
        );
    }
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        out,
    )
        .into_response()
}

/// The daemon's bearer token, `[server] token` of its setup (the binary puts
/// `MOTORLAB_TOKEN` there: the library reads no environment, so a daemon in a test
/// is the one its setup describes, whatever the developer's shell exports).
pub fn token(d: &Daemon) -> Option<String> {
    d.setup.config.server.token.clone()
}

/// Mutating requests need the token when one is set; oversized bodies are 413 in
/// this API's own error shape.
async fn guard(State(d): State<Arc<Daemon>>, req: Request, next: Next) -> Response {
    let mutating = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if mutating && let Some(expected) = token(&d) {
        let given = req
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(crate::strict::bearer);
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

/// Records a new experiment and queues it: 507 while the store cannot write (or
/// when this write finds it full). Its id and its place in the queue.
pub(crate) async fn admit(
    d: &Daemon,
    new: NewExperiment,
    schedule: Schedule,
) -> ApiResult<(i64, usize)> {
    let _order = d.admission.lock().await;
    let id = create(d, new).await?;
    let position = d.enqueue(Queued { id, schedule });
    Ok((id, position))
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

/// `GET /api/health`: 200 `ok`; 503 `stopped` (the loop) or `degraded` (the loop
/// runs, but nothing can be recorded: a monitor must notice, so not a 200).
async fn health(State(d): State<Arc<Daemon>>) -> Response {
    let stop = d.live().loop_stop.clone();
    match (stop, d.recorder.failing()) {
        (None, None) => axum::Json(json!({"status": "ok"})).into_response(),
        (Some(reason), _) => (
            StatusCode::SERVICE_UNAVAILABLE,
            axum::Json(json!({"status": "stopped", "reason": reason})),
        )
            .into_response(),
        (None, Some(why)) => (
            StatusCode::SERVICE_UNAVAILABLE,
            axum::Json(json!({
                "status": "degraded",
                "reason": format!("storage {} cannot be written: {why}", d.store.path().display()),
                "samples_lost": d.recorder.samples_lost(),
            })),
        )
            .into_response(),
    }
}

async fn status(State(d): State<Arc<Daemon>>) -> axum::Json<Value> {
    let st = d.status.snapshot();
    // The outbox query first, outside the state lock (the hub waits on that lock).
    let queue_depth = {
        let outbox = Arc::clone(&d.outbox);
        tokio::task::spawn_blocking(move || outbox.pending().ok())
            .await
            .ok()
            .flatten()
    };
    let failing = d.recorder.failing();
    let live = d.live();
    let current = live
        .current
        .as_ref()
        .map(|c| json!({"id": c.id, "phase": if c.started { "running" } else { "resting" }}));
    let us = |ns: u64| ns as f64 / 1000.0;
    axum::Json(json!({
        "version": d.version,
        "mode": live.mode,
        "card": {
            "kind": d.card.kind,
            "board": d.card.board,
            "calibration": d.card.calibration,
            "self_check": d.self_check,
        },
        "loop": {
            "period_s": d.period_s,
            "running": st.running,
            "realtime": st.realtime.as_ref().is_some_and(|r| r.is_realtime()),
            "realtime_settings": st.realtime,
            "ticks": st.ticks,
            "loop_tick": st.loop_tick,
            "latency_p99_us": us(st.latency.p99_ns),
            "latency_max_us": us(st.latency.max_ns),
            "compute_p99_us": us(st.compute.p99_ns),
            "compute_max_us": us(st.compute.max_ns),
            "overruns": st.late_ticks,
            "missed_periods": st.missed_periods,
            "sample_drops": st.sample_drops,
            "event_drops": st.event_drops,
            "output_v": st.output_v,
            "speed_rad_s": st.speed_rad_s,
            "stop": live.loop_stop,
        },
        "experiment": current,
        "queue": live.queue.iter().map(|q| q.id).collect::<Vec<_>>(),
        "alarms_raised": live.alarms_raised,
        "last_alarm_raised_tick": live.last_raise_tick,
        "recorder": {"backlog_rows": d.recorder.backlog_rows(),
            "backlog_peak_rows": d.recorder.backlog_peak_rows()},
        "storage": {
            "path": d.store.path(),
            "writable": failing.is_none(),
            "error": failing,
            "samples_lost": d.recorder.samples_lost(),
            "write_errors": d.recorder.write_errors(),
            "pending_changes": d.recorder.pending_changes(),
        },
        "ws_clients": d.ws_clients.load(Ordering::Relaxed),
        "webhooks": {
            "queue_depth": queue_depth,
            "stats": d.outbox.stats(),
        },
    }))
}

async fn list_deliveries(
    State(d): State<Arc<Daemon>>,
    page: Result<Query<Page>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<axum::Json<Value>> {
    let Query(page) = page.map_err(|e| crate::strict::query_error(&e))?;
    // Refused like the experiments' limit, not clamped: the document promised
    // 1..=500 and limit=0 was answered as if it were 1.
    let limit = page.limit.unwrap_or(50);
    if !(1..=MAX_DELIVERIES_LIMIT).contains(&limit) {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid",
            format!("limit = {limit}: must be 1..={MAX_DELIVERIES_LIMIT}"),
        )
        .field("limit"));
    }
    let offset = page.offset.unwrap_or(0);
    let outbox = Arc::clone(&d.outbox);
    let items =
        blocking(move || outbox.deliveries(limit, offset).map_err(|e| e.to_string())).await?;
    Ok(axum::Json(
        json!({"items": items, "limit": limit, "offset": offset}),
    ))
}

async fn retry_delivery(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<Value>> {
    let id = crate::strict::id(&id)?;
    let outbox = Arc::clone(&d.outbox);
    let result = tokio::task::spawn_blocking(move || outbox.retry(id))
        .await
        .map_err(ApiError::internal)?;
    match result {
        Ok(true) => Ok(axum::Json(json!({"id": id, "retrying": true}))),
        Ok(false) => Err(ApiError::not_found(format!("no delivery {id}")).field("id")),
        Err(
            e @ (crate::webhook::WebhookError::EndpointDisabled(_)
            | crate::webhook::WebhookError::EndpointNotConfigured(_)),
        ) => Err(ApiError::new(
            StatusCode::CONFLICT,
            "endpoint_unavailable",
            e.to_string(),
        )),
        Err(e) => Err(ApiError::internal(e)),
    }
}

async fn scenarios() -> axum::Json<Value> {
    axum::Json(json!(
        Scenario::ALL
            .iter()
            .map(|s| json!({"name": s.name(), "schedule": s.schedule()}))
            .collect::<Vec<_>>()
    ))
}

async fn get_residual(State(d): State<Arc<Daemon>>) -> axum::Json<Value> {
    axum::Json(crate::report::alarm_json(&d.live().alarm))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ResidualBody {
    lower: f64,
    upper: f64,
    raise_after: Option<u32>,
    clear_after: Option<u32>,
    arm_after_s: Option<f64>,
}

async fn put_residual(State(d): State<Arc<Daemon>>, body: Bytes) -> ApiResult<axum::Json<Value>> {
    let b: ResidualBody = parse_body(&body)?;
    let old = d.live().alarm;
    let alarm = AlarmConfig {
        band: Band {
            lower: b.lower,
            upper: b.upper,
        },
        raise_after: b.raise_after.unwrap_or(old.raise_after),
        clear_after: b.clear_after.unwrap_or(old.clear_after),
        arm_after_s: b.arm_after_s.unwrap_or(old.arm_after_s),
    };
    alarm.validate().map_err(|e| {
        let field = e.to_string().split(' ').next().unwrap_or("").to_string();
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", e.to_string()).field(field)
    })?;
    d.set_alarm(alarm)
        .map_err(|e| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "loop_stopped", e))?;
    Ok(axum::Json(crate::report::alarm_json(&alarm)))
}

/// Parses a JSON body: syntax errors are 400, wrong fields and types 422 naming
/// the field.
pub(crate) fn parse_body<T: serde::de::DeserializeOwned>(body: &[u8]) -> ApiResult<T> {
    let mut de = serde_json::Deserializer::from_slice(body);
    let value = serde_path_to_error::deserialize(&mut de).map_err(json_error)?;
    // Well-formed, but with a key twice in one object: which one counts is up to
    // the parser, so neither does.
    if let Some(key) = crate::strict::duplicate_key(body) {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid",
            format!("{key}: this key appears twice in its object; give it once"),
        )
        .field(key));
    }
    // Trailing characters after the value are malformed JSON too.
    de.end().map_err(|e| {
        json_error(serde_path_to_error::Error::new(
            serde_path_to_error::Track::new().path(),
            e,
        ))
    })?;
    Ok(value)
}

/// A JSON value (already parsed) as `T`, with the same errors as [`parse_body`].
fn from_value<T: serde::de::DeserializeOwned>(v: Value) -> ApiResult<T> {
    serde_path_to_error::deserialize(v).map_err(json_error)
}

/// serde's error with the path to where it happened: a wrong type deep in a body
/// ("invalid type: string, expected f64") names no key by itself, so without the
/// path a 422 had `field: null`.
fn json_error(e: serde_path_to_error::Error<serde_json::Error>) -> ApiError {
    use serde_json::error::Category;
    let path = e.path().to_string();
    let e = e.into_inner();
    let message = e.to_string();
    match e.classify() {
        Category::Syntax | Category::Eof | Category::Io => {
            ApiError::new(StatusCode::BAD_REQUEST, "malformed_json", message)
        }
        Category::Data => {
            let field = field_of(&path, &message);
            let err = ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", message);
            match field {
                Some(f) => err.field(f),
                None => err,
            }
        }
    }
}

/// The field at fault: for a missing key, the key serde names inside the object at
/// `path`; otherwise the value at `path` itself (an unknown key ends the path). `path` is
/// serde_path_to_error's (`.` at the top, else `faults[0].start_s`).
fn field_of(path: &str, message: &str) -> Option<String> {
    let path = (path != ".").then_some(path);
    // An unknown key is already the last part of the path; a missing one is not
    // (the path ends at the object that lacks it).
    let named = if message.starts_with("missing field") || path.is_none() {
        field_in(message)
    } else {
        None
    };
    let field = match (path, named) {
        (Some(p), Some(n)) => Some(format!("{p}.{n}")),
        (Some(p), None) => Some(p.to_string()),
        (None, n) => n,
    };
    // The key `""` (REST fuzzing: `{"": null}`) is named as JSON spells it, not as
    // an empty field.
    field.map(|f| if f.is_empty() { "\"\"".to_string() } else { f })
}

/// The field serde names in a data error ("unknown field `x`", "missing field `x`").
fn field_in(message: &str) -> Option<String> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(message[start..start + len].to_string())
}

/// The schedule of a request body, validated at the loop's period and against the
/// card's output range; the body's `name`, if any.
fn schedule_of(d: &Daemon, body: &[u8]) -> ApiResult<(Option<String>, Schedule, Value)> {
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
    schedule.validate(d.period_s).map_err(|e| {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", e.to_string()).field(e.key)
    })?;
    // Every instant's command, actuator faults included, within the card's range and
    // `[loop] max_voltage_v`: the card refuses a write outside it and the loop stops.
    motorlab_fdd::check_output(
        &schedule,
        d.setup.config.loop_.voltage_v,
        d.period_s,
        d.setup.config.loop_.output_limits(),
    )
    .map_err(|e| {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", e.to_string()).field(e.field)
    })?;
    Ok((name, schedule, v))
}

/// An experiment as the API shows it: the stored row, with the live state and queue
/// position of one that is queued or running.
fn experiment_json(d: &Daemon, row: &ExperimentRow) -> Value {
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
    json!({
        "id": row.id,
        "name": row.name,
        "state": state,
        "phase": phase,
        "position": d.position(row.id),
        "schedule": row.schedule,
        "created_ms": row.created_ms,
        "started_ms": row.started_ms,
        "ended_ms": row.ended_ms,
        "message": row.message,
        "score": row.score,
        "samples": row.samples,
        "links": {
            "self": format!("/api/experiments/{}", row.id),
            "samples": format!("/api/experiments/{}/samples", row.id),
        },
    })
}

pub(crate) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, String> + Send + 'static,
) -> ApiResult<T> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
        .map_err(ApiError::internal)
}

async fn post_experiment(State(d): State<Arc<Daemon>>, body: Bytes) -> ApiResult<Response> {
    if d.live().loop_stop.is_some() {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "loop_stopped",
            "the real-time loop has stopped; re-arm it with POST /api/loop/start (it runs the card's self-check again)",
        ));
    }
    let (name, schedule, schedule_json) = schedule_of(&d, &body)?;
    let provenance = crate::daemon::provenance(&d, &schedule_json);
    let new = NewExperiment {
        name,
        schedule: schedule_json,
        provenance,
    };
    let (id, _) = admit(&d, new, schedule).await?;
    let row = {
        let d = Arc::clone(&d);
        blocking(move || d.store.get(id).map_err(|e| e.to_string())).await?
    }
    .ok_or_else(|| ApiError::internal("a new experiment vanished"))?;
    let body = experiment_json(&d, &row);
    let mut response = (StatusCode::CREATED, axum::Json(body)).into_response();
    if let Ok(loc) = HeaderValue::from_str(&format!("/api/experiments/{id}")) {
        response.headers_mut().insert(header::LOCATION, loc);
    }
    Ok(response)
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Page {
    limit: Option<u32>,
    offset: Option<u32>,
}

async fn list_experiments(
    State(d): State<Arc<Daemon>>,
    page: Result<Query<Page>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<axum::Json<Value>> {
    let Query(page) = page.map_err(|e| crate::strict::query_error(&e))?;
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
            let rows = d.store.list(limit, offset).map_err(|e| e.to_string())?;
            let total = d.store.count().map_err(|e| e.to_string())?;
            Ok((rows, total))
        })
        .await?
    };
    let (rows, total) = rows;
    Ok(axum::Json(json!({
        "items": rows.iter().map(|r| experiment_json(&d, r)).collect::<Vec<_>>(),
        "total": total,
        "limit": limit,
        "offset": offset,
    })))
}

async fn row(d: &Arc<Daemon>, id: i64) -> ApiResult<ExperimentRow> {
    let d2 = Arc::clone(d);
    blocking(move || d2.store.get(id).map_err(|e| e.to_string()))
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
        Err(e) if e.status == StatusCode::NOT_FOUND => {
            ApiError::not_found(format!("no experiment {id}: it was deleted meanwhile")).field("id")
        }
        Err(e) => e,
        Ok(r) => {
            let state = experiment_json(d, &r)["state"]
                .as_str()
                .unwrap_or(r.state.as_str())
                .to_string();
            ApiError::new(
                StatusCode::CONFLICT,
                code,
                format!("experiment {id} is already {state}: it {what}"),
            )
        }
    }
}

async fn get_experiment(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<Value>> {
    let id = crate::strict::id(&id)?;
    let r = row(&d, id).await?;
    Ok(axum::Json(experiment_json(&d, &r)))
}

/// The record kept with an experiment when it was queued: configuration, design,
/// thresholds, schedule, version (the dashboard's replay draws its band).
async fn get_provenance(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<Value>> {
    let id = crate::strict::id(&id)?;
    let d2 = Arc::clone(&d);
    blocking(move || d2.store.provenance(id).map_err(|e| e.to_string()))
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

async fn stop_experiment(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<Value>> {
    let id = crate::strict::id(&id)?;
    row(&d, id).await?;
    if !d.stop_experiment(id) {
        return Err(lost_race(&d, id, "not_running", "cannot be stopped").await);
    }
    Ok(axum::Json(json!({"id": id, "stopping": true})))
}

async fn delete_experiment(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let id = crate::strict::id(&id)?;
    row(&d, id).await?;
    if !d.dequeue(id) {
        return Err(lost_race(
            &d,
            id,
            "not_queued",
            "cannot be deleted: only a queued experiment can be (stop a running one)",
        )
        .await);
    }
    // The 204 only once the row is gone: the recorder deletes it on its own thread,
    // and a GET right after the 204 still found it (schemathesis: use after free).
    let recorder = d.recorder.clone();
    let gone = blocking(move || Ok(recorder.flush(std::time::Duration::from_secs(10)))).await?;
    if !gone {
        return Err(ApiError::internal(format!(
            "experiment {id}: the recorder did not confirm its deletion"
        )));
    }
    Ok(StatusCode::NO_CONTENT.into_response())
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SamplesQuery {
    format: Option<String>,
}

async fn get_samples(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
    q: Result<Query<SamplesQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Response> {
    let id = crate::strict::id(&id)?;
    let Query(q) = q.map_err(|e| crate::strict::query_error(&e))?;
    let format = q.format.as_deref().unwrap_or("json");
    if format != "json" && format != "csv" {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid",
            format!("format = {format:?}: must be csv or json"),
        )
        .field("format"));
    }
    row(&d, id).await?;
    let csv = format == "csv";
    let mut headers = HeaderMap::new();
    if csv {
        headers.insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/csv; charset=utf-8"),
        );
        if let Ok(v) =
            HeaderValue::from_str(&format!("attachment; filename=\"experiment-{id}.csv\""))
        {
            headers.insert(header::CONTENT_DISPOSITION, v);
        }
    } else {
        headers.insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        );
    }
    let body = stream_samples(d.store.path().to_path_buf(), id, d.period_s, csv);
    Ok((headers, body).into_response())
}

/// Bytes per chunk of a samples download.
const SAMPLES_CHUNK: usize = 64 * 1024;

/// An experiment's samples as a streamed body, read on a connection of its own.
///
/// A long experiment has millions of samples. Read into memory through the store's
/// shared connection, one download of 680,000 samples held that connection for
/// over 25 s, so every other request that reads waited (a POST took 8.5 s), and
/// the daemon grew to 2 GB. Streamed in chunks, memory stays at a few chunks, the
/// client's pace bounds the work, and other requests read beside it (WAL).
fn stream_samples(db: std::path::PathBuf, id: i64, period_s: f64, csv: bool) -> axum::body::Body {
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Bytes, std::io::Error>>(4);
    tokio::task::spawn_blocking(move || {
        let send = |chunk: String| tx.blocking_send(Ok(Bytes::from(chunk))).is_ok();
        let mut out = String::with_capacity(SAMPLES_CHUNK + 512);
        if csv {
            out.push_str(SampleRow::CSV_HEADER);
            out.push('\n');
        } else {
            out.push_str(&format!(
                "{{\"experiment_id\":{id},\"period_s\":{},\"samples\":[",
                json!(period_s)
            ));
        }
        let mut first = true;
        let result = crate::store::each_sample(&db, id, |r| {
            if csv {
                r.write_csv(&mut out);
            } else {
                if !first {
                    out.push(',');
                }
                first = false;
                // A SampleRow always serializes (NaN becomes null).
                out.push_str(&serde_json::to_string(r).unwrap_or_else(|_| "null".into()));
            }
            if out.len() >= SAMPLES_CHUNK {
                // A client that went away ends the read.
                return send(std::mem::take(&mut out));
            }
            true
        });
        match result {
            Ok(()) => {
                if !csv {
                    out.push_str("]}");
                }
                let _ = send(out);
            }
            Err(e) => {
                // The status is already sent: abort the body, so that the client
                // sees a failed transfer and not a short but well-formed file.
                tracing::error!("{}: reading experiment {id}'s samples: {e}", db.display());
                let _ = tx.blocking_send(Err(std::io::Error::other(e)));
            }
        }
    });
    let stream = futures_util::stream::unfold(rx, |mut rx| async move {
        rx.recv().await.map(|chunk| (chunk, rx))
    });
    axum::body::Body::from_stream(stream)
}
