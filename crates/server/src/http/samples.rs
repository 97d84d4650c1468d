//! `GET /api/experiments/{id}/samples`: an experiment's samples, JSON or CSV.
//!
//! Key decision: streamed in chunks on a connection of its own, so a download of
//! millions of samples holds neither the store's shared connection nor memory.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::json;

use super::error::{ApiError, ApiResult};
use super::experiments::row;
use crate::daemon::Daemon;
use crate::model::SampleRow;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SamplesQuery {
    format: Option<String>,
}

pub(super) async fn get_samples(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
    q: Result<Query<SamplesQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Response> {
    let id = crate::http::strict::id(&id)?;
    let Query(q) = q.map_err(|e| crate::http::strict::query_error(&e))?;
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
