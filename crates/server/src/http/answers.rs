//! The REST API's answers: one serde type per answer body, the only place a
//! successful answer's JSON shape is written down.
//!
//! Key decision: a leaf, like [`super::error`]. Handlers fill these types and hand
//! them to `axum::Json`; no handler writes a `json!` literal, so a field is renamed
//! or dropped only here, where the OpenAPI document (`openapi.rs`) sits beside it.
//! Compatibility is additive: fields may be added, none renamed or removed.
//! (The design, alarm and scoring JSON that `motorlab simulate --json` prints too
//! is `motorlab_run::report`'s.)

use std::path::Path;

use motorlab_rt::RealtimeReport;
use serde::Serialize;

use crate::model::CurrentExperiment;
use crate::model::ExperimentState;
use crate::model::Mode;
use crate::webhook::{Delivery, OutboxStats};

/// `GET /api/health`.
#[derive(Debug, Serialize)]
#[serde(tag = "status", rename_all = "lowercase")]
pub enum Health {
    /// The loop runs and the recording takes writes (200).
    Ok,
    /// The loop has stopped (503).
    Stopped {
        /// Why.
        reason: String,
    },
    /// The loop runs, but nothing can be recorded (503).
    Degraded {
        /// Why the storage cannot be written.
        reason: String,
        /// Sample rows lost so far.
        samples_lost: u64,
    },
}

/// `GET /api/status`.
#[derive(Debug, Serialize)]
pub struct Status<'a> {
    /// The software version.
    pub version: &'static str,
    /// What the daemon is doing.
    pub mode: Mode,
    /// The card.
    pub card: CardStatus<'a>,
    /// The real-time loop.
    #[serde(rename = "loop")]
    pub loop_: LoopView,
    /// The experiment in progress.
    pub experiment: Option<CurrentExperiment>,
    /// The ids of the experiments waiting, in order.
    pub queue: Vec<i64>,
    /// Alarms raised since start-up.
    pub alarms_raised: u64,
    /// The loop tick of the last raise counted in `alarms_raised`.
    pub last_alarm_raised_tick: Option<u64>,
    /// The recorder's backlog.
    pub recorder: RecorderStatus,
    /// The recording.
    pub storage: StorageStatus<'a>,
    /// WebSocket clients connected now.
    pub ws_clients: usize,
    /// The webhook outbox.
    pub webhooks: WebhookStatus,
    /// The alarm log: episodes open and unacknowledged (added).
    pub alarm_log: AlarmLogStatus,
    /// The shelving in force, if any: who, why, until when (added).
    pub shelving: Option<crate::alarms::Shelving>,
    /// The lab bus (`[nats]`): its connection, stream and counts; `null` without
    /// one (added).
    pub bus: Option<crate::bus::health::BusStatus>,
}

/// The alarm log in the status.
#[derive(Debug, Serialize)]
pub struct AlarmLogStatus {
    /// Episodes open now (latched ones waiting for an acknowledgement included).
    pub open: u64,
    /// Episodes no one has acknowledged, open or ended.
    pub unacknowledged: u64,
    /// Episodes (or changes to them) waiting in memory for the storage.
    pub unwritten: usize,
}

/// The card, in [`Status`].
#[derive(Debug, Serialize)]
pub struct CardStatus<'a> {
    /// `sim` or `comedi`.
    pub kind: &'static str,
    /// The board's name.
    pub board: &'a str,
    /// Its calibration.
    pub calibration: &'a str,
    /// Its start-up self-check, one fact per line.
    pub self_check: &'a [String],
}

/// The real-time loop, in [`Status`].
#[derive(Debug, Serialize)]
pub struct LoopView {
    /// The period (s).
    pub period_s: f64,
    /// Whether it runs.
    pub running: bool,
    /// Whether it runs with every real-time setting it asked for.
    pub realtime: bool,
    /// Which real-time settings took effect.
    pub realtime_settings: Option<RealtimeReport>,
    /// Ticks executed.
    pub ticks: u64,
    /// The last tick's number.
    pub loop_tick: u64,
    /// Wake-up latency, 99th percentile (µs).
    pub latency_p99_us: f64,
    /// Wake-up latency, largest (µs).
    pub latency_max_us: f64,
    /// Tick compute time, 99th percentile (µs).
    pub compute_p99_us: f64,
    /// Tick compute time, largest (µs).
    pub compute_max_us: f64,
    /// Ticks that woke a period or more late.
    pub overruns: u64,
    /// Sample instants skipped.
    pub missed_periods: u64,
    /// Samples dropped for a consumer behind.
    pub sample_drops: u64,
    /// Events dropped for a consumer behind.
    pub event_drops: u64,
    /// The voltage on the output (V).
    pub output_v: f64,
    /// The measured speed (rad/s).
    pub speed_rad_s: f64,
    /// Why it stopped, once it has.
    pub stop: Option<String>,
}

/// The recorder's backlog, in [`Status`].
#[derive(Debug, Serialize)]
pub struct RecorderStatus {
    /// Rows waiting to be committed.
    pub backlog_rows: u64,
    /// The most that ever waited.
    pub backlog_peak_rows: u64,
}

/// The recording, in [`Status`].
#[derive(Debug, Serialize)]
pub struct StorageStatus<'a> {
    /// The database file.
    pub path: &'a Path,
    /// Whether it takes writes.
    pub writable: bool,
    /// Why not, while it does not.
    pub error: Option<String>,
    /// Sample rows that could not be recorded.
    pub samples_lost: u64,
    /// Writes that failed.
    pub write_errors: u64,
    /// State changes waiting to be written.
    pub pending_changes: u64,
    /// The recording's size and span (None when it could not be read).
    #[serde(flatten)]
    pub stats: Option<crate::store::StorageStats>,
    /// `[storage] retain_monitoring_h`.
    pub retain_monitoring_h: f64,
    /// `[storage] alarm_context_s`.
    pub alarm_context_s: f64,
}

/// The webhook outbox, in [`Status`].
#[derive(Debug, Serialize)]
pub struct WebhookStatus {
    /// Deliveries waiting (none when the outbox could not be read).
    pub queue_depth: Option<u64>,
    /// Counters since start-up.
    pub stats: OutboxStats,
}

/// An experiment: `GET`/`POST /api/experiments…`.
#[derive(Debug, Serialize)]
pub struct Experiment {
    /// Its id.
    pub id: i64,
    /// Its name.
    pub name: Option<String>,
    /// Its state now (queued and running are live, not stored).
    pub state: ExperimentState,
    /// While it runs: `running`, or `resting` before its schedule.
    pub phase: Option<&'static str>,
    /// Its place: 0 while it runs, n queued n-th.
    pub position: Option<usize>,
    /// Its schedule, as submitted.
    pub schedule: serde_json::Value,
    /// When it was queued (unix ms).
    pub created_ms: i64,
    /// When its schedule started.
    pub started_ms: Option<i64>,
    /// When it ended.
    pub ended_ms: Option<i64>,
    /// Why it ended as it did.
    pub message: Option<String>,
    /// Its score, once finished.
    pub score: Option<serde_json::Value>,
    /// Samples recorded.
    pub samples: u64,
    /// Where to find it and its samples.
    pub links: ExperimentLinks,
}

/// An [`Experiment`]'s links.
#[derive(Debug, Serialize)]
pub struct ExperimentLinks {
    /// The experiment.
    #[serde(rename = "self")]
    pub self_: String,
    /// Its samples.
    pub samples: String,
}

/// `GET /api/experiments`: a page, newest first.
#[derive(Debug, Serialize)]
pub struct ExperimentPage {
    /// The experiments of the page.
    pub items: Vec<Experiment>,
    /// How many there are in all.
    pub total: u64,
    /// The page's size.
    pub limit: u32,
    /// Its start.
    pub offset: u32,
}

/// `POST /api/experiments/{id}/stop`.
#[derive(Debug, Serialize)]
pub struct Stopping {
    /// The experiment.
    pub id: i64,
    /// Always true: the stop was asked for.
    pub stopping: bool,
}

/// `GET /api/webhooks/deliveries`: a page, newest first.
#[derive(Debug, Serialize)]
pub struct DeliveryPage {
    /// The deliveries of the page.
    pub items: Vec<Delivery>,
    /// The page's size.
    pub limit: u32,
    /// Its start.
    pub offset: u32,
}

/// `POST /api/webhooks/deliveries/{id}/retry`.
#[derive(Debug, Serialize)]
pub struct Retrying {
    /// The delivery.
    pub id: i64,
    /// Always true: it is pending again.
    pub retrying: bool,
}

/// One of `GET /api/scenarios`.
#[derive(Debug, Serialize)]
pub struct ScenarioView {
    /// Its name.
    pub name: &'static str,
    /// Its schedule.
    pub schedule: motorlab_fdd::Schedule,
}

/// A calibration: `POST /api/calibrations`, `GET /api/calibrations/{id}`.
#[derive(Debug, Serialize)]
pub struct CalibrationView {
    /// Its id.
    pub id: u64,
    /// `running`, `finished` or `failed`.
    pub state: &'static str,
    /// Its fault-free runs.
    pub experiments: Vec<i64>,
    /// Seconds left out at the start of each run.
    pub settle_s: f64,
    /// The margin, as a fraction of the residual's range (the paper's method).
    pub margin: f64,
    /// `extremes` (the paper's: extremes plus a margin) or `far_per_h`.
    pub method: &'static str,
    /// For `far_per_h`: the rate aimed at (per hour).
    pub far_per_h: Option<f64>,
    /// What is calibrated: `band`, or a CUSUM's name.
    pub detector: String,
    /// The proposal, once finished: the band (`lower`, `upper`), or a CUSUM's
    /// `threshold_h` with the residual's `mean_rad_s` and `sigma_rad_s`.
    pub proposal: Option<ProposalView>,
    /// Why there is none, once failed.
    pub error: Option<String>,
    /// Whether it was applied.
    pub applied: bool,
    /// Where to apply it.
    pub links: CalibrationLinks,
}

/// A calibration's proposal, by its method.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum ProposalView {
    /// The paper's: the extremes plus a margin.
    Extremes(motorlab_fdd::Proposal),
    /// For a false-alarm rate.
    Far(motorlab_fdd::FarProposal),
}

impl ProposalView {
    /// The proposed band, if it is one.
    pub fn band(&self) -> Option<(f64, f64)> {
        match self {
            ProposalView::Extremes(p) => Some((p.lower, p.upper)),
            ProposalView::Far(p) => p.lower.zip(p.upper),
        }
    }
}

/// A [`CalibrationView`]'s links.
#[derive(Debug, Serialize)]
pub struct CalibrationLinks {
    /// `POST` here to apply the proposal.
    pub apply: String,
}

/// `POST /api/calibrations/{id}/apply`.
#[derive(Debug, Serialize)]
pub struct Applied {
    /// Always true.
    pub applied: bool,
    /// The band's lower threshold now (rad/s).
    pub lower: f64,
    /// Its upper threshold (rad/s).
    pub upper: f64,
}

/// `POST /api/loop/start`.
#[derive(Debug, Serialize)]
pub struct Rearmed {
    /// `running`.
    pub status: &'static str,
    /// `idle`: a re-armed loop starts at 0 V.
    pub mode: Mode,
    /// The output (V): 0.
    pub output_v: f64,
    /// Why the loop had stopped.
    pub was_stopped: String,
    /// The card's self-check, one fact per line.
    pub self_check: Vec<String>,
    /// What the self-check wants a user to see.
    pub warnings: Vec<String>,
}
