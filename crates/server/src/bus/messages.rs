//! What the bus carries besides the outbox's events (whose bodies are the
//! webhooks'): the bench's status, its heartbeat, and the decimated samples. The
//! types and their one encoder (which the commands' replies go through too).
//!
//! Key decision: every message is JSON with a `type`, as the WebSocket's frames
//! and the webhooks' bodies are, and these carry the bench's name too, so a
//! lab view that keeps them apart from their subjects can show them on their own;
//! a full-rate `samples` message is the WebSocket's own frame, sent as it is.

use serde::Serialize;

use crate::frames;
use crate::model::{CurrentExperiment, Mode};

/// `<prefix>.<bench>.status`, and the bench's value in `<prefix>_benches`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchStatus {
    /// Always `status`.
    #[serde(rename = "type")]
    pub type_: &'static str,
    /// The bench.
    pub bench: String,
    /// When this was sent (Unix ms). A viewer takes a bench as gone when no status
    /// came for a few `interval_s`.
    pub unix_ms: f64,
    /// Seconds between status messages.
    pub interval_s: f64,
    /// motorlab's version.
    pub version: &'static str,
    /// The bench's own dashboard.
    pub dashboard_url: String,
    /// What the daemon is doing.
    pub mode: Mode,
    /// The loop's health.
    #[serde(rename = "loop")]
    pub loop_: LoopHealth,
    /// The experiment in progress.
    pub experiment: Option<CurrentExperiment>,
    /// The queued experiments' ids, in order.
    pub queue: Vec<i64>,
    /// The band in force (rad/s), for a chart of the residual.
    pub band: frames::BandLimits,
    /// The alarms raised now: their raise frames.
    pub open_alarms: Vec<frames::Alarm>,
    /// Alarms raised since the daemon started.
    pub alarms_raised: u64,
}

/// The loop's health in a status message.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopHealth {
    /// Whether it runs.
    pub running: bool,
    /// Why it stopped, once it has.
    pub stop: Option<String>,
    /// Its period (s).
    pub period_s: f64,
    /// Ticks executed.
    pub ticks: u64,
    /// The 99th percentile of its wake-up latency (µs).
    pub latency_p99_us: f64,
    /// Ticks that woke a period or more late.
    pub overruns: u64,
    /// Sample instants skipped.
    pub missed_periods: u64,
}

/// `<prefix>.<bench>.samples` with `samples = "decimated"`: for each bucket of
/// `ticks_per_bucket` consecutive ticks, its first time, the min and max of the
/// residual and the speed, the last voltage, and whether an alarm was raised in
/// it. Columns, as the WebSocket's `samples` frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SamplesMinMax {
    /// Always `samples_minmax`.
    #[serde(rename = "type")]
    pub type_: &'static str,
    /// The bench.
    pub bench: String,
    /// The loop tick of the first bucket's first sample.
    pub first_tick: u64,
    /// Ticks in a bucket (the buckets follow each other without a gap).
    pub ticks_per_bucket: u64,
    /// When this was sent (Unix ms).
    pub unix_ms: f64,
    /// The experiment of the first bucket, `null` outside experiments.
    pub experiment_id: Option<i64>,
    /// Each bucket's first time (s), as the WebSocket's `t_s`.
    pub t_s: Vec<f64>,
    /// Least residual (rad/s); `null` where a bucket has no number.
    pub r_min: Vec<Option<f64>>,
    /// Largest residual (rad/s).
    pub r_max: Vec<Option<f64>>,
    /// Least measured speed (rad/s).
    pub y_min: Vec<Option<f64>>,
    /// Largest measured speed (rad/s).
    pub y_max: Vec<Option<f64>>,
    /// The bucket's last voltage (V).
    pub u_v: Vec<Option<f64>>,
    /// 1 where an alarm was raised at some tick of the bucket.
    pub alarm: Vec<u8>,
}

/// A bus message as its JSON text.
pub fn encode(message: &impl Serialize) -> String {
    serde_json::to_string(message).expect("the bus's message types always serialize")
}
