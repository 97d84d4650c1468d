//! The API's one error type, [`ApiError`]: status, code, message, the field at
//! fault.
//!
//! Key decision: a leaf. It depends on nothing else in the crate, so every module
//! of the HTTP edge (and the WebSocket upgrade's refusal) answers errors in this one
//! shape `{"error": code, "message": .., "field": ..}` without importing the
//! router, and no cycle runs through it.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// An API error: status, code, message, the field at fault.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    code: &'static str,
    message: String,
    field: Option<String>,
    /// More of the answer beside the error's keys (a 409's record in force).
    extra: serde_json::Map<String, serde_json::Value>,
}

impl ApiError {
    /// An error with its status, code and message.
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
            field: None,
            extra: serde_json::Map::new(),
        }
    }

    /// Adds `key: value` to the error's body (a 409 says what is in force).
    pub fn with(mut self, key: &str, value: serde_json::Value) -> Self {
        self.extra.insert(key.to_string(), value);
        self
    }

    /// Its HTTP status.
    pub fn status(&self) -> StatusCode {
        self.status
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

/// The error body, the one shape of every refusal.
#[derive(Debug, Serialize)]
struct Body<'a> {
    error: &'static str,
    message: &'a str,
    field: Option<&'a str>,
    #[serde(flatten)]
    extra: &'a serde_json::Map<String, serde_json::Value>,
}

impl ApiError {
    fn body(&self) -> Body<'_> {
        Body {
            error: self.code,
            message: &self.message,
            field: self.field.as_deref(),
            extra: &self.extra,
        }
    }

    /// The error's JSON body as text, for an answer written below axum (the
    /// connection limit's 503).
    pub fn to_json(&self) -> String {
        // A struct of strings always serializes.
        serde_json::to_string(&self.body()).unwrap_or_default()
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, axum::Json(self.body())).into_response()
    }
}

/// A handler's result.
pub type ApiResult<T> = Result<T, ApiError>;
