//! The HTTP edge: the router, its layers, and one module per resource.
//!
//! Every error is one JSON object `{"error": code, "message": .., "field": ..}` with
//! the status that fits ([`error::ApiError`]), and changes nothing. Bodies are parsed
//! by [`body`] (not by axum's extractor) so that malformed JSON (400) and a
//! well-formed body with a wrong field (422) get this same shape, naming the field.
//!
//! Key decision: dependencies point inward only. These modules call the daemon's
//! core ([`crate::daemon`]), the store and the webhooks; nothing below imports this
//! edge. State only HTTP needs (the threshold calibrations) lives in the router's
//! state ([`AppState`], axum's `FromRef` substates), not in the core.

pub mod access;
pub mod alarms;
pub mod answers;
pub mod asyncapi;
pub mod asyncapi_bus;
pub mod body;
pub mod bus_commands;
pub mod calibration;
pub mod dashboard;
pub mod deliveries;
pub mod error;
pub mod experiments;
pub mod guard;
pub mod lab;
pub mod limits;
pub mod metrics;
pub mod openapi;
pub mod rearm;
pub mod residual;
pub mod samples;
pub mod schemas;
pub mod serve;
pub mod shelve;
pub mod status;
pub mod strict;
pub mod ws;

use std::sync::Arc;

use axum::Router;
use axum::extract::{FromRef, Request, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

use crate::daemon::Daemon;
use calibration::Calibrations;
use error::ApiError;

pub use limits::{MAX_BODY, MAX_DELIVERIES_LIMIT, MAX_DURATION_S, REQUEST_TIMEOUT};

/// The router's state: the daemon's core and the substates only HTTP needs.
/// Handlers take the part they use (`State<Arc<Daemon>>`, `State<Arc<Calibrations>>`)
/// through [`FromRef`].
#[derive(Debug, Clone)]
pub struct AppState {
    /// The daemon's core.
    pub daemon: Arc<Daemon>,
    /// The threshold calibrations of this run.
    pub calibrations: Arc<Calibrations>,
}

impl FromRef<AppState> for Arc<Daemon> {
    fn from_ref(s: &AppState) -> Self {
        Arc::clone(&s.daemon)
    }
}

impl FromRef<AppState> for Arc<Calibrations> {
    fn from_ref(s: &AppState) -> Self {
        Arc::clone(&s.calibrations)
    }
}

/// The router: every endpoint, the auth and body-size layers, and the dashboard at
/// `/`: embedded in the binary, or served from `web_dir` (development). The
/// Host, Origin and Content-Type rules ([`crate::http::access`]) need the bound address,
/// so [`crate::start`] adds them around this router.
pub fn app(d: Arc<Daemon>, web_dir: Option<std::path::PathBuf>) -> Router {
    let api =
        Router::new()
            .route("/api/health", get(status::health))
            .route("/api/status", get(status::status))
            .route("/api/scenarios", get(residual::scenarios))
            .route(
                "/api/residual",
                get(residual::get_residual).put(residual::put_residual),
            )
            .route(
                "/api/experiments",
                get(experiments::list_experiments).post(experiments::post_experiment),
            )
            .route(
                "/api/experiments/{id}",
                get(experiments::get_experiment).delete(experiments::delete_experiment),
            )
            .route(
                "/api/experiments/{id}/stop",
                axum::routing::post(experiments::stop_experiment),
            )
            .route("/api/experiments/{id}/samples", get(samples::get_samples))
            .route("/api/samples", get(samples::get_range))
            .route("/api/provenance", get(samples::get_provenance))
            .route(
                "/api/experiments/{id}/provenance",
                get(experiments::get_provenance),
            )
            .route("/api/webhooks/deliveries", get(deliveries::list_deliveries))
            .route("/api/loop/start", axum::routing::post(rearm::start))
            .route("/api/alarms", get(alarms::list))
            .route("/api/alarms/ack", axum::routing::post(alarms::ack_all))
            .route("/api/alarms/{id}", get(alarms::get))
            .route("/api/alarms/{id}/ack", axum::routing::post(alarms::ack))
            .route(
                "/api/shelve",
                get(shelve::get)
                    .post(shelve::shelve)
                    .delete(shelve::unshelve),
            )
            // Unknown API paths are JSON errors, also when the dashboard's files are
            // served for everything else.
            .route(
                "/api/{*rest}",
                axum::routing::any(|| async { ApiError::not_found("no such endpoint") }),
            )
            .route(
                "/api/webhooks/deliveries/{id}/retry",
                axum::routing::post(deliveries::retry_delivery),
            )
            .route("/ws", get(ws::upgrade))
            .route("/metrics", get(metrics::metrics))
            .route(
                "/api/openapi.json",
                get(|State(d): State<Arc<Daemon>>| async move {
                    axum::Json(openapi::document(d.version, limits(&d)))
                }),
            )
            // The WebSocket's counterpart of openapi.json, as public.
            .route(
                "/api/asyncapi.json",
                get(|State(d): State<Arc<Daemon>>| async move {
                    axum::Json(asyncapi::document(d.version))
                }),
            )
            // The lab bus's (`[nats]`), as public.
            .route(
                "/api/asyncapi-bus.json",
                get(|State(d): State<Arc<Daemon>>| async move {
                    axum::Json(asyncapi_bus::document(
                        d.version,
                        d.setup.config.nats.as_ref(),
                        limits(&d),
                    ))
                }),
            )
            .route(
                "/api/calibrations",
                axum::routing::post(calibration::create),
            )
            .route("/api/calibrations/{id}", get(calibration::get))
            .route(
                "/api/calibrations/{id}/apply",
                axum::routing::post(calibration::apply),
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
        .layer(middleware::from_fn_with_state(Arc::clone(&d), guard::guard))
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
    router.with_state(AppState {
        daemon: d,
        calibrations: Arc::new(Calibrations::default()),
    })
}

/// The bounds of a schedule this daemon states in its documents: the REST API's
/// and the lab bus's command both take one.
fn limits(d: &Daemon) -> schemas::Limits {
    schemas::Limits {
        period_s: d.period_s,
        max_voltage_v: d
            .setup
            .config
            .loop_
            .max_voltage_v
            .unwrap_or(motorlab_config::OUTPUT_RANGE.max_v),
    }
}

/// The dashboard's files answer GET and HEAD only: any other method was served the
/// page with 200 (schemathesis: TRACE /).
async fn dashboard(method: Method, uri: axum::http::Uri) -> Response {
    if method == Method::GET || method == Method::HEAD {
        return dashboard::serve(uri).await;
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
