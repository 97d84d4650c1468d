//! Request bodies and queries: strict JSON parsing with errors that name the field.
//!
//! Key decision: bodies are parsed here, not by axum's extractor, so that malformed
//! JSON (400) and a well-formed body with a wrong field (422) get the API's one
//! error shape, naming the field (`faults[0].start_s`); a key given twice is refused.

use axum::http::StatusCode;
use serde::Deserialize;
use serde_json::Value;

use super::error::{ApiError, ApiResult};

/// Parses a JSON body: syntax errors are 400, wrong fields and types 422 naming
/// the field.
pub(crate) fn parse_body<T: serde::de::DeserializeOwned>(body: &[u8]) -> ApiResult<T> {
    let mut de = serde_json::Deserializer::from_slice(body);
    let value = serde_path_to_error::deserialize(&mut de).map_err(json_error)?;
    // Well-formed, but with a key twice in one object: which one counts is up to
    // the parser, so neither does.
    if let Some(key) = crate::http::strict::duplicate_key(body) {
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
pub(crate) fn from_value<T: serde::de::DeserializeOwned>(v: Value) -> ApiResult<T> {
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

/// Runs blocking work (the store, the outbox) off the async workers; its error is a
/// 500 with the detail in the log.
pub(crate) async fn blocking<T: Send + 'static, E: std::fmt::Display + Send + 'static>(
    f: impl FnOnce() -> Result<T, E> + Send + 'static,
) -> ApiResult<T> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
        .map_err(ApiError::internal)
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Page {
    pub(crate) limit: Option<u32>,
    pub(crate) offset: Option<u32>,
}
