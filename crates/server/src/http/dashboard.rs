//! The dashboard's files, embedded in the binary, so a bench PC needs nothing else.
//!
//! Key decision: what is embedded is the committed bundle `web/dist/` (`npm run
//! build` in `web/`), not a build made during `cargo build`: building the daemon
//! needs neither Node.js nor the network, and is a no-op when nothing changed.
//! `tests/dashboard.rs` checks that the bundle is what the sources build and that
//! it is what the binary serves. `motorlab run --web-dir DIR` serves a directory
//! instead (development).

use axum::http::{HeaderValue, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};
use include_dir::{Dir, include_dir};

static DASHBOARD: Dir<'static> = include_dir!("$CARGO_MANIFEST_DIR/../../web/dist");

fn content_type(path: &str) -> &'static str {
    match path.rsplit('.').next().unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "svg" => "image/svg+xml",
        "png" => "image/png",
        "ico" => "image/x-icon",
        "json" | "map" => "application/json",
        "woff2" => "font/woff2",
        "txt" => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

/// Serves one embedded file; `/` is `index.html`.
pub async fn serve(uri: Uri) -> Response {
    let path = uri.path().trim_start_matches('/');
    let path = if path.is_empty() { "index.html" } else { path };
    let Some(file) = DASHBOARD.get_file(path) else {
        return crate::http::error::ApiError::not_found(format!("no such page: /{path}"))
            .into_response();
    };
    // Vite names assets by their content hash: they never change under one name.
    let cache = if path.starts_with("assets/") {
        "public, max-age=31536000, immutable"
    } else {
        "no-cache"
    };
    (
        StatusCode::OK,
        [
            (
                header::CONTENT_TYPE,
                HeaderValue::from_static(content_type(path)),
            ),
            (header::CACHE_CONTROL, HeaderValue::from_static(cache)),
        ],
        file.contents(),
    )
        .into_response()
}

/// Whether a dashboard is embedded (build.rs refuses to build without one).
pub fn embedded() -> bool {
    DASHBOARD.get_file("index.html").is_some()
}
