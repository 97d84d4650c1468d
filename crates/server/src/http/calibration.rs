//! Threshold calibration, the paper's method: run N fault-free experiments, take the
//! residual's extremes once each run has settled, and propose a band that holds them
//! with a margin; or, given `far_per_h`, the band or a CUSUM's threshold for that
//! false-alarm rate, measured on the runs. Applying the proposal is a separate,
//! explicit request. The maths is `motorlab_fdd::calibrate`'s and
//! `motorlab_fdd::far`'s; this module runs the experiments and serves the result.
//!
//! Calibrations live in memory (a restart forgets them; their experiments and
//! samples are recorded like any other), in [`Calibrations`]: a substate of the
//! router's state, since only this HTTP resource knows them; the daemon's core runs
//! their experiments like any other and knows nothing of calibrations.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use motorlab_fdd::{AlarmConfig, Band, Calibrator, Schedule};
use serde::Deserialize;

use super::answers::{Applied, CalibrationLinks, CalibrationView, ProposalView};
use super::body::{blocking, parse_body};
use super::error::ApiError;
use crate::daemon::Daemon;
use crate::model::ExperimentState;
use crate::store::NewExperiment;

/// A calibration's proposal ([`motorlab_fdd::calibrate`] computes it).
pub use motorlab_fdd::Proposal;

/// One calibration.
#[derive(Debug, Clone)]
pub struct Calibration {
    id: u64,
    experiments: Vec<i64>,
    settle_s: f64,
    margin: f64,
    far: Option<Far>,
    result: Option<Result<ProposalView, String>>,
    applied: bool,
}

/// A calibration for a false-alarm rate: of the band, or of the CUSUM at
/// `cusum` (its place in `[[detectors]]`, and its drift).
#[derive(Debug, Clone)]
struct Far {
    far_per_h: f64,
    detector: String,
    cusum: Option<f64>,
}

/// The calibrations of this run, and the next id: the router's substate.
#[derive(Debug)]
pub struct Calibrations {
    list: Mutex<Vec<Calibration>>,
    next_id: AtomicU64,
}

impl Default for Calibrations {
    fn default() -> Self {
        Self {
            list: Mutex::new(Vec::new()),
            next_id: AtomicU64::new(1),
        }
    }
}

impl Calibrations {
    /// The lock on the list (held briefly; never across an await).
    fn list(&self) -> MutexGuard<'_, Vec<Calibration>> {
        self.list.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// A fresh calibration id.
    fn next_id(&self) -> u64 {
        self.next_id.fetch_add(1, Ordering::Relaxed)
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Request {
    /// Fault-free runs (1..=20, default 5).
    runs: Option<u32>,
    /// Length of each run (s, default 10).
    duration_s: Option<f64>,
    /// Seconds at the start of each run left out (default: the band's arm_after_s,
    /// at least 1 s): the residual's start from rest is not its fault-free range.
    settle_s: Option<f64>,
    /// The margin on each side, as a fraction of the residual's range (default 0.25).
    margin: Option<f64>,
    /// A false-alarm rate to calibrate for instead (per hour).
    far_per_h: Option<f64>,
    /// With `far_per_h`: `band` (default) or a CUSUM's name.
    detector: Option<String>,
}

fn invalid(field: &str, message: String) -> ApiError {
    ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", message).field(field)
}

/// `POST /api/calibrations`.
pub async fn create(
    State(d): State<Arc<Daemon>>,
    State(cals): State<Arc<Calibrations>>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let r: Request = if body.is_empty() {
        Request {
            runs: None,
            duration_s: None,
            settle_s: None,
            margin: None,
            far_per_h: None,
            detector: None,
        }
    } else {
        parse_body(&body)?
    };
    let runs = r.runs.unwrap_or(5);
    if !(1..=20).contains(&runs) {
        return Err(invalid("runs", format!("runs = {runs}: must be 1..=20")));
    }
    let duration_s = r.duration_s.unwrap_or(10.0);
    if !(duration_s.is_finite() && (1.0..=600.0).contains(&duration_s)) {
        return Err(invalid(
            "duration_s",
            format!("duration_s = {duration_s}: must be 1..=600 s"),
        ));
    }
    let settle_s = r
        .settle_s
        .unwrap_or_else(|| d.live().alarm.arm_after_s.max(1.0));
    if !(settle_s.is_finite() && settle_s >= 0.0 && settle_s < duration_s) {
        return Err(invalid(
            "settle_s",
            format!(
                "settle_s = {settle_s}: must be at least 0 and below duration_s = {duration_s}"
            ),
        ));
    }
    let margin = r.margin.unwrap_or(0.25);
    if !(margin.is_finite() && (0.0..=10.0).contains(&margin)) {
        return Err(invalid(
            "margin",
            format!("margin = {margin}: must be 0..=10"),
        ));
    }
    let far = match (r.far_per_h, r.detector) {
        (None, None) => None,
        (None, Some(_)) => {
            return Err(invalid(
                "detector",
                "detector is for a far_per_h calibration; give far_per_h too".to_string(),
            ));
        }
        (Some(_), _) if r.margin.is_some() => {
            return Err(invalid(
                "far_per_h",
                "far_per_h and margin are two methods; give one".to_string(),
            ));
        }
        (Some(far_per_h), detector) => {
            if !(far_per_h.is_finite() && (1e-6..=3600.0).contains(&far_per_h)) {
                return Err(invalid(
                    "far_per_h",
                    format!("far_per_h = {far_per_h}: must be 1e-6 to 3600 false alarms per hour"),
                ));
            }
            let detector = detector.unwrap_or_else(|| motorlab_config::BAND.to_string());
            let cusum = if detector == motorlab_config::BAND {
                None
            } else {
                let found = d.setup.detectors.iter().find(|x| x.name == detector);
                match found.map(|x| x.config) {
                    Some(motorlab_fdd::SequentialConfig::Cusum(c)) => Some(c.drift_k),
                    _ => {
                        return Err(invalid(
                            "detector",
                            format!(
                                "detector = {detector:?}: far_per_h calibrates the band or a [[detectors]] CUSUM"
                            ),
                        ));
                    }
                }
            };
            Some(Far {
                far_per_h,
                detector,
                cusum,
            })
        }
    };
    if d.live().loop_stop.is_some() {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "loop_stopped",
            "the real-time loop has stopped",
        ));
    }
    let cal_id = cals.next_id();
    let schedule = Schedule {
        duration_s,
        voltage_v: None,
        faults: Vec::new(),
    };
    let schedule_json = serde_json::to_value(&schedule).map_err(ApiError::internal)?;
    let mut experiments = Vec::new();
    for i in 0..runs {
        let new = NewExperiment {
            name: Some(format!("calibration {cal_id}, run {} of {runs}", i + 1)),
            schedule: schedule_json.clone(),
            provenance: crate::daemon::provenance(&d, &schedule_json),
        };
        let prepared = super::experiments::prepare(&d, &schedule)?;
        let (id, _) = super::experiments::admit(&d, new, schedule.clone(), prepared).await?;
        experiments.push(id);
    }
    cals.list().push(Calibration {
        id: cal_id,
        experiments,
        settle_s,
        margin,
        far,
        result: None,
        applied: false,
    });
    let v = view(&d, &cals, cal_id).await?;
    let mut response = (StatusCode::CREATED, axum::Json(v)).into_response();
    if let Ok(loc) = HeaderValue::from_str(&format!("/api/calibrations/{cal_id}")) {
        response.headers_mut().insert(header::LOCATION, loc);
    }
    Ok(response)
}

/// The calibration's JSON, computing its proposal once every run has ended.
async fn view(d: &Arc<Daemon>, cals: &Calibrations, id: u64) -> Result<CalibrationView, ApiError> {
    let cal = cals
        .list()
        .iter()
        .find(|c| c.id == id)
        .cloned()
        .ok_or_else(|| ApiError::not_found(format!("no calibration {id}")).field("id"))?;
    let mut cal = cal;
    if cal.result.is_none() {
        let d2 = Arc::clone(d);
        let (ids, settle_s, margin) = (cal.experiments.clone(), cal.settle_s, cal.margin);
        let far = cal.far.clone();
        let outcome = blocking(move || {
            Ok::<_, std::convert::Infallible>(evaluate(&d2, &ids, settle_s, margin, far.as_ref()))
        })
        .await?;
        if let Some(result) = outcome {
            cal.result = Some(result.clone());
            if let Some(c) = cals.list().iter_mut().find(|c| c.id == id) {
                c.result = Some(result);
            }
        }
    }
    let (state, proposal, error) = match &cal.result {
        None => ("running", None, None),
        Some(Ok(p)) => ("finished", Some(p.clone()), None),
        Some(Err(e)) => ("failed", None, Some(e.clone())),
    };
    Ok(CalibrationView {
        id: cal.id,
        state,
        experiments: cal.experiments,
        settle_s: cal.settle_s,
        margin: cal.margin,
        method: if cal.far.is_some() {
            "far_per_h"
        } else {
            "extremes"
        },
        far_per_h: cal.far.as_ref().map(|f| f.far_per_h),
        detector: cal
            .far
            .map_or_else(|| motorlab_config::BAND.to_string(), |f| f.detector),
        proposal,
        error,
        applied: cal.applied,
        links: CalibrationLinks {
            apply: format!("/api/calibrations/{}/apply", cal.id),
        },
    })
}

/// None while runs are pending; the proposal (or why there is none) once all ended.
fn evaluate(
    d: &Daemon,
    ids: &[i64],
    settle_s: f64,
    margin: f64,
    far: Option<&Far>,
) -> Option<Result<ProposalView, String>> {
    let mut rows = Vec::new();
    for &id in ids {
        let row = match d.store.get(id) {
            Ok(Some(r)) => r,
            Ok(None) => return Some(Err(format!("experiment {id} is gone"))),
            Err(e) => return Some(Err(e.to_string())),
        };
        let live_state = d.position(id).map(|_| ExperimentState::Queued);
        if live_state.is_some() || !row.state.is_final() {
            return None;
        }
        if row.state != ExperimentState::Finished {
            return Some(Err(format!(
                "run {id} ended {}: {}",
                row.state.as_str(),
                row.message.unwrap_or_default()
            )));
        }
        rows.push(id);
    }
    if let Some(far) = far {
        // Every run's settled residual (20 runs of 600 s at most: 19 MB).
        let mut runs = Vec::with_capacity(rows.len());
        for id in rows {
            match d.store.samples(id) {
                Ok(s) => runs.push(
                    s.iter()
                        .filter(|s| s.t_s >= settle_s && s.r.is_finite())
                        .map(|s| s.r)
                        .collect::<Vec<f64>>(),
                ),
                Err(e) => return Some(Err(e.to_string())),
            }
        }
        let a = d.live().alarm;
        let proposal = match far.cusum {
            None => motorlab_fdd::band_for_far(
                &runs,
                d.period_s,
                a.raise_after,
                a.clear_after,
                far.far_per_h,
            ),
            Some(drift_k) => motorlab_fdd::cusum_for_far(&runs, d.period_s, drift_k, far.far_per_h),
        };
        return Some(proposal.map(ProposalView::Far).map_err(|e| e.to_string()));
    }
    // One run's samples in memory at a time.
    let mut calibrator = Calibrator::new(settle_s, margin);
    for id in rows {
        let samples = match d.store.samples(id) {
            Ok(s) => s,
            Err(e) => return Some(Err(e.to_string())),
        };
        for s in &samples {
            calibrator.add(s.t_s, s.r);
        }
    }
    Some(
        calibrator
            .proposal()
            .map(ProposalView::Extremes)
            .map_err(|e| e.to_string()),
    )
}

/// `GET /api/calibrations/{id}`.
pub async fn get(
    State(d): State<Arc<Daemon>>,
    State(cals): State<Arc<Calibrations>>,
    Path(id): Path<String>,
) -> Result<axum::Json<CalibrationView>, ApiError> {
    let id = crate::http::strict::id(&id)? as u64;
    Ok(axum::Json(view(&d, &cals, id).await?))
}

/// `POST /api/calibrations/{id}/apply`: the proposal becomes the band, live.
pub async fn apply(
    State(d): State<Arc<Daemon>>,
    State(cals): State<Arc<Calibrations>>,
    Path(id): Path<String>,
) -> Result<axum::Json<Applied>, ApiError> {
    let id = crate::http::strict::id(&id)? as u64;
    let v = view(&d, &cals, id).await?;
    let Some(p) = v.proposal else {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "not_finished",
            format!(
                "calibration {id} is {}: there is no proposal to apply",
                v.state
            ),
        ));
    };
    let Some((lower, upper)) = p.band() else {
        let h = match &p {
            ProposalView::Far(f) => f.threshold_h.unwrap_or(f64::NAN),
            ProposalView::Extremes(_) => f64::NAN,
        };
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "not_live",
            format!(
                "calibration {id} proposes threshold_h = {h:.3} for detector {:?}: a detector's settings are the configuration's; write it in its [[detectors]] entry and restart",
                v.detector
            ),
        ));
    };
    let old = d.live().alarm;
    let alarm = AlarmConfig {
        band: Band { lower, upper },
        ..old
    };
    super::residual::set(&d, alarm)?;
    if let Some(c) = cals.list().iter_mut().find(|c| c.id == id) {
        c.applied = true;
    }
    Ok(axum::Json(Applied {
        applied: true,
        lower,
        upper,
    }))
}
