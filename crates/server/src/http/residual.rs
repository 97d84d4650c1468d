//! `GET /api/scenarios`, `GET/PUT /api/residual`: the paper's scenarios and the
//! residual's alarm settings.
//!
//! Key decision: new settings reach the loop as one command and are the daemon's
//! only once the loop has taken it.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::State;
use axum::http::StatusCode;
use motorlab_fdd::{AlarmConfig, Band, Scenario};
use serde::Deserialize;
use serde_json::Value;

use super::answers::ScenarioView;
use super::body::parse_body;
use super::error::{ApiError, ApiResult};
use crate::daemon::Daemon;

pub(super) async fn scenarios() -> axum::Json<Vec<ScenarioView>> {
    axum::Json(
        Scenario::ALL
            .iter()
            .map(|s| ScenarioView {
                name: s.name(),
                schedule: s.schedule(),
            })
            .collect(),
    )
}

pub(super) async fn get_residual(State(d): State<Arc<Daemon>>) -> axum::Json<Value> {
    let (alarm, latch) = {
        let live = d.live();
        (live.alarm, live.latch)
    };
    axum::Json(view(&alarm, latch))
}

/// The settings as the API shows them: the band and counts, and the latch.
fn view(alarm: &AlarmConfig, latch: bool) -> Value {
    let mut v = motorlab_run::report::alarm_json(alarm);
    if let Some(o) = v.as_object_mut() {
        o.insert("latch".to_string(), Value::Bool(latch));
    }
    v
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ResidualBody {
    lower: f64,
    upper: f64,
    raise_after: Option<u32>,
    clear_after: Option<u32>,
    arm_after_s: Option<f64>,
    /// Alarms raised from now on stay raised until acknowledged.
    latch: Option<bool>,
}

pub(super) async fn put_residual(
    State(d): State<Arc<Daemon>>,
    body: Bytes,
) -> ApiResult<axum::Json<Value>> {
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
    set(&d, alarm)?;
    let latch = {
        let mut live = d.live();
        if let Some(l) = b.latch {
            live.latch = l;
        }
        live.latch
    };
    Ok(axum::Json(view(&alarm, latch)))
}

/// New alarm settings, checked (422 naming the setting) and made the loop's (503
/// when the loop no longer takes commands): `PUT /api/residual` and a
/// calibration's apply.
pub(super) fn set(d: &Daemon, alarm: AlarmConfig) -> ApiResult<()> {
    alarm.validate().map_err(|e| {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", e.to_string()).field(e.field())
    })?;
    d.set_alarm(alarm).map_err(|e| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "loop_stopped",
            e.to_string(),
        )
    })
}
