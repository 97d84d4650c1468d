//! `GET /api/experiments/{id}/samples` (an experiment's samples) and
//! `GET /api/samples` (any time range of recorded ticks, whole or min/max
//! decimated), as JSON, CSV or Parquet.
//!
//! Key decision: streamed in chunks from a blocking task on a connection of its
//! own, so a download of millions of ticks holds neither the store's shared
//! connection nor memory: the client's pace bounds the work, and other requests
//! read beside it (WAL). A decimated range is small (at most `max_points`
//! buckets) and is answered whole.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::json;

use super::error::{ApiError, ApiResult};
use super::experiments::row;
use super::limits::{MAX_POINTS, MAX_UNIX_MS};
use crate::daemon::Daemon;
use crate::export::{
    BUCKET_FIELDS, Batch, Field, ParquetStream, Table, Values, bucket_columns, bucket_csv_header,
    write_bucket_csv,
};
use crate::model::{SampleRow, TickRow};

/// Bytes per chunk of a download.
const CHUNK_BYTES: usize = 64 * 1024;
/// Rows per Parquet row group: a few MB in memory at most.
const ROW_GROUP: usize = 65_536;

/// A download's format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Json,
    Csv,
    Parquet,
}

impl Format {
    fn parse(raw: Option<&str>) -> Result<Self, ApiError> {
        match raw.unwrap_or("json") {
            "json" => Ok(Self::Json),
            "csv" => Ok(Self::Csv),
            "parquet" => Ok(Self::Parquet),
            other => Err(ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid",
                format!("format = {other:?}: must be csv, json or parquet"),
            )
            .field("format")),
        }
    }

    /// Content type and, for files, the attachment's name.
    fn headers(self, name: &str) -> HeaderMap {
        let mut headers = HeaderMap::new();
        let (kind, ext) = match self {
            Self::Json => ("application/json", None),
            Self::Csv => ("text/csv; charset=utf-8", Some("csv")),
            Self::Parquet => ("application/vnd.apache.parquet", Some("parquet")),
        };
        headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(kind));
        if let Some(ext) = ext
            && let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{name}.{ext}\""))
        {
            headers.insert(header::CONTENT_DISPOSITION, v);
        }
        headers
    }
}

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
    let format = Format::parse(q.format.as_deref())?;
    row(&d, id).await?;
    let db = d.store.path().to_path_buf();
    let period_s = d.period_s;
    let metadata = vec![
        ("experiment_id", id.to_string()),
        ("period_s", json!(period_s).to_string()),
        ("software", format!("motorlab {}", d.version)),
    ];
    let head = format!(
        "{{\"experiment_id\":{id},\"period_s\":{},\"samples\":[",
        json!(period_s)
    );
    let body = download::<SampleRow>(format, metadata, head, move |f| {
        crate::store::each_sample(&db, id, f)
    });
    Ok((format.headers(&format!("experiment-{id}")), body).into_response())
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SpanQuery {
    from_unix_ms: Option<f64>,
    to_unix_ms: Option<f64>,
}

/// `GET /api/provenance?from_unix_ms=A&to_unix_ms=B`: what explains a recorded
/// range: the segments (runs of the loop) with ticks in it, each with what it ran,
/// and the band and voltage changes within it.
pub(super) async fn get_provenance(
    State(d): State<Arc<Daemon>>,
    q: Result<Query<SpanQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<axum::Json<serde_json::Value>> {
    let Query(q) = q.map_err(|e| crate::http::strict::query_error(&e))?;
    let from = instant("from_unix_ms", q.from_unix_ms)?;
    let to = instant("to_unix_ms", q.to_unix_ms)?.max(from);
    let (segments, events) = super::body::blocking(move || {
        Ok::<_, crate::store::StoreError>((d.store.segments(from, to)?, d.store.events(from, to)?))
    })
    .await?;
    Ok(axum::Json(json!({
        "from_unix_ms": from,
        "to_unix_ms": to,
        "segments": segments,
        "events": events,
    })))
}

/// A range's end: ms since 1970, from 0 to [`MAX_UNIX_MS`].
fn instant(field: &'static str, v: Option<f64>) -> Result<f64, ApiError> {
    let invalid = |message: String| {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", message).field(field)
    };
    match v {
        Some(v) if (0.0..=MAX_UNIX_MS).contains(&v) => Ok(v),
        Some(v) => Err(invalid(format!(
            "{field} = {v}: must be a number of ms since 1970-01-01 UTC, from 0 to {MAX_UNIX_MS}"
        ))),
        None => Err(invalid(format!(
            "{field} is required (ms since 1970-01-01 UTC)"
        ))),
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RangeQuery {
    from_unix_ms: Option<f64>,
    to_unix_ms: Option<f64>,
    format: Option<String>,
    max_points: Option<u32>,
}

pub(super) async fn get_range(
    State(d): State<Arc<Daemon>>,
    q: Result<Query<RangeQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(|e| crate::http::strict::query_error(&e))?;
    let format = Format::parse(q.format.as_deref())?;
    let invalid = |field: &'static str, message: String| {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", message).field(field)
    };
    let from = instant("from_unix_ms", q.from_unix_ms)?;
    let to = instant("to_unix_ms", q.to_unix_ms)?;
    // An empty or inverted range is valid and holds no tick (the OpenAPI document
    // cannot say that one parameter must exceed another, and a client that asks
    // for nothing gets nothing, not an error).
    let to = to.max(from);
    if let Some(n) = q.max_points
        && !(1..=MAX_POINTS).contains(&n)
    {
        return Err(invalid(
            "max_points",
            format!("max_points = {n}: must be from 1 to {MAX_POINTS}"),
        ));
    }
    let db = d.store.path().to_path_buf();
    let period_s = d.period_s;
    let name = format!("motorlab-{}-{}", from as i64, to as i64);
    let mut metadata = vec![
        ("from_unix_ms", json!(from).to_string()),
        ("to_unix_ms", json!(to).to_string()),
        ("period_s", json!(period_s).to_string()),
        ("software", format!("motorlab {}", d.version)),
    ];
    if let Some(n) = q.max_points {
        let decimated = super::body::blocking(move || {
            crate::store::decimate(&db, from, to, n, period_s * 1000.0)
        })
        .await?;
        metadata.push(("bucket_ms", json!(decimated.bucket_ms).to_string()));
        let headers = format.headers(&name);
        return Ok(match format {
            Format::Json => {
                /// The decimated range with the loop's period, serialized once.
                #[derive(serde::Serialize)]
                struct Answer<'a> {
                    #[serde(flatten)]
                    range: &'a crate::store::Decimated,
                    period_s: f64,
                }
                let answer = Answer {
                    range: &decimated,
                    period_s,
                };
                (headers, axum::Json(answer)).into_response()
            }
            Format::Csv => {
                let b = &decimated.buckets;
                let mut out = bucket_csv_header();
                out.push('\n');
                for i in 0..b.unix_ms.len() {
                    write_bucket_csv(b, i, &mut out);
                }
                (headers, out).into_response()
            }
            Format::Parquet => {
                let bytes = super::body::blocking(move || {
                    let mut p = ParquetStream::new(&BUCKET_FIELDS, &metadata)?;
                    let mut out = p.write(&bucket_columns(&decimated.buckets))?;
                    out.extend(p.finish()?);
                    Ok::<_, crate::export::ExportError>(out)
                })
                .await?;
                (headers, bytes).into_response()
            }
        });
    }
    let head = format!(
        "{{\"from_unix_ms\":{},\"to_unix_ms\":{},\"period_s\":{},\"samples\":[",
        json!(from),
        json!(to),
        json!(period_s)
    );
    let body = download::<TickRow>(format, metadata, head, move |f| {
        crate::store::each_tick(&db, from, to, f)
    });
    Ok((format.headers(&name), body).into_response())
}

/// The rows `read` passes to its callback (until that returns false), as a
/// streamed body in `format`; `json_head` opens the JSON object whose `samples`
/// array the rows fill.
fn download<R: Table + serde::Serialize>(
    format: Format,
    metadata: Vec<(&'static str, String)>,
    json_head: String,
    read: impl FnOnce(&mut dyn FnMut(&R) -> bool) -> Result<(), crate::store::StoreError>
    + Send
    + 'static,
) -> axum::body::Body {
    stream(move |out| {
        let mut w = Writer::new(format, R::FIELDS, &metadata, out)?;
        w.begin(R::CSV_HEADER, &json_head)?;
        let mut batch = Batch::<R>::default();
        let mut failed = None;
        let read = read(&mut |r: &R| {
            let sent = match format {
                Format::Csv => w.csv(|s| r.write_csv(s)),
                Format::Json => w.json(r),
                Format::Parquet => {
                    batch.push(r);
                    if batch.len() >= ROW_GROUP {
                        w.parquet(&batch.take())
                    } else {
                        Ok(())
                    }
                }
            };
            sent.map_err(|e| failed = Some(e)).is_ok()
        });
        if let Some(e) = failed {
            return Err(e);
        }
        read.map_err(|e| Stop::Failed(e.to_string()))?;
        if !batch.is_empty() {
            w.parquet(&batch.take())?;
        }
        w.end("]}")
    })
}

/// Why a streamed download ended early.
#[derive(Debug)]
enum Stop {
    /// The client went away: nothing to tell anyone.
    Gone,
    /// Reading or encoding failed: the body is aborted, so the client sees a failed
    /// transfer and not a short but well-formed file.
    Failed(String),
}

type Out = tokio::sync::mpsc::Sender<Result<Bytes, std::io::Error>>;

/// One download's encoder: JSON and CSV text in [`CHUNK_BYTES`] pieces, Parquet a
/// row group at a time.
struct Writer {
    format: Format,
    text: String,
    first: bool,
    parquet: Option<ParquetStream>,
    out: Out,
}

impl Writer {
    fn new(
        format: Format,
        fields: &'static [Field],
        metadata: &[(&'static str, String)],
        out: Out,
    ) -> Result<Self, Stop> {
        let parquet = match format {
            Format::Parquet => Some(
                ParquetStream::new(fields, metadata).map_err(|e| Stop::Failed(e.to_string()))?,
            ),
            _ => None,
        };
        Ok(Self {
            format,
            text: String::with_capacity(CHUNK_BYTES + 512),
            first: true,
            parquet,
            out,
        })
    }

    fn send(&self, bytes: Vec<u8>) -> Result<(), Stop> {
        self.out
            .blocking_send(Ok(Bytes::from(bytes)))
            .map_err(|_| Stop::Gone)
    }

    fn begin(&mut self, csv_header: &str, json_head: &str) -> Result<(), Stop> {
        match self.format {
            Format::Csv => {
                self.text.push_str(csv_header);
                self.text.push('\n');
            }
            Format::Json => self.text.push_str(json_head),
            Format::Parquet => {}
        }
        Ok(())
    }

    fn flush_text(&mut self, at_least: usize) -> Result<(), Stop> {
        if self.text.len() >= at_least {
            let chunk = std::mem::take(&mut self.text).into_bytes();
            self.text.reserve(CHUNK_BYTES + 512);
            self.send(chunk)?;
        }
        Ok(())
    }

    fn csv(&mut self, line: impl FnOnce(&mut String)) -> Result<(), Stop> {
        line(&mut self.text);
        self.flush_text(CHUNK_BYTES)
    }

    fn json(&mut self, row: &impl serde::Serialize) -> Result<(), Stop> {
        if !self.first {
            self.text.push(',');
        }
        self.first = false;
        let text = serde_json::to_string(row).map_err(|e| Stop::Failed(e.to_string()))?;
        self.text.push_str(&text);
        self.flush_text(CHUNK_BYTES)
    }

    fn parquet(&mut self, batch: &[Values]) -> Result<(), Stop> {
        let Some(p) = self.parquet.as_mut() else {
            return Ok(());
        };
        let bytes = p.write(batch).map_err(|e| Stop::Failed(e.to_string()))?;
        self.send(bytes)
    }

    fn end(mut self, json_tail: &str) -> Result<(), Stop> {
        match self.format {
            Format::Json => self.text.push_str(json_tail),
            Format::Csv => {}
            Format::Parquet => {
                if let Some(p) = self.parquet.take() {
                    let bytes = p.finish().map_err(|e| Stop::Failed(e.to_string()))?;
                    return self.send(bytes);
                }
            }
        }
        self.flush_text(0)
    }
}

/// A body produced by `produce` on a blocking thread, a chunk at a time.
///
/// A long experiment has millions of samples. Read into memory through the store's
/// shared connection, one download of 680,000 samples held that connection for
/// over 25 s, so every other request that reads waited (a POST took 8.5 s), and
/// the daemon grew to 2 GB. Streamed in chunks, memory stays at a few chunks.
fn stream(produce: impl FnOnce(Out) -> Result<(), Stop> + Send + 'static) -> axum::body::Body {
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Bytes, std::io::Error>>(4);
    tokio::task::spawn_blocking(move || {
        let abort = tx.clone();
        if let Err(Stop::Failed(e)) = produce(tx) {
            tracing::error!("a download of recorded samples failed: {e}");
            let _ = abort.blocking_send(Err(std::io::Error::other(e)));
        }
    });
    let stream = futures_util::stream::unfold(rx, |mut rx| async move {
        rx.recv().await.map(|chunk| (chunk, rx))
    });
    axum::body::Body::from_stream(stream)
}
