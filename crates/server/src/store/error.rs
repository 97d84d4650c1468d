//! The recording's one error type: the file and what was being done.
//!
//! Key decision: a leaf; every failure names the database file and the step, so a
//! log line or a 500's detail says where to look.

use std::path::Path;

/// A storage failure, naming the file and what was being done.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {what}{}", source.as_ref().map(|e| format!(": {e}")).unwrap_or_default())]
pub struct StoreError {
    pub(super) path: String,
    pub(super) what: std::borrow::Cow<'static, str>,
    #[source]
    pub(super) source: Option<rusqlite::Error>,
}

impl StoreError {
    /// Whether the failure is a full disk (or the `[storage] max_bytes` limit).
    pub fn is_full(&self) -> bool {
        self.source
            .as_ref()
            .and_then(rusqlite::Error::sqlite_error_code)
            .is_some_and(|c| c == rusqlite::ErrorCode::DiskFull)
    }
}

pub(super) fn err<'a>(
    path: &'a Path,
    what: &'static str,
) -> impl FnOnce(rusqlite::Error) -> StoreError + 'a {
    move |source| StoreError {
        path: path.display().to_string(),
        what: what.into(),
        source: Some(source),
    }
}
