//! The alarm log's one error: which database, what it was doing, why.

/// The alarm log could not do what it was asked.
#[derive(Debug, thiserror::Error)]
#[error("alarm log {path}: {what}: {source}")]
pub struct AlarmLogError {
    /// The database file.
    pub path: String,
    /// What the log was doing.
    pub what: &'static str,
    /// Why it failed.
    pub source: rusqlite::Error,
}

/// A closure that wraps a SQLite error with the file and the step.
pub(super) fn err(
    path: &std::path::Path,
    what: &'static str,
) -> impl Fn(rusqlite::Error) -> AlarmLogError {
    let path = path.display().to_string();
    move |source| AlarmLogError {
        path: path.clone(),
        what,
        source,
    }
}
