//! `GET /api/webhooks/deliveries` and `POST /api/webhooks/deliveries/{id}/retry`:
//! the webhook delivery log.
//!
//! Key decision: paging is refused, not clamped, outside the documented bounds.

use std::sync::Arc;

use axum::extract::{Path, Query, State};
use axum::http::StatusCode;

use super::answers::{DeliveryPage, Retrying};
use super::body::{Page, blocking};
use super::error::{ApiError, ApiResult};
use super::limits::MAX_DELIVERIES_LIMIT;
use crate::daemon::Daemon;

pub(super) async fn list_deliveries(
    State(d): State<Arc<Daemon>>,
    page: Result<Query<Page>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<axum::Json<DeliveryPage>> {
    let Query(page) = page.map_err(|e| crate::http::strict::query_error(&e))?;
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
    let items = blocking(move || outbox.deliveries(limit, offset)).await?;
    Ok(axum::Json(DeliveryPage {
        items,
        limit,
        offset,
    }))
}

pub(super) async fn retry_delivery(
    State(d): State<Arc<Daemon>>,
    Path(id): Path<String>,
) -> ApiResult<axum::Json<Retrying>> {
    let id = crate::http::strict::id(&id)?;
    let outbox = Arc::clone(&d.outbox);
    let result = tokio::task::spawn_blocking(move || outbox.retry(id))
        .await
        .map_err(ApiError::internal)?;
    match result {
        Ok(true) => Ok(axum::Json(Retrying { id, retrying: true })),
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
