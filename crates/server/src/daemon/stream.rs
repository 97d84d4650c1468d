//! The WebSocket stream's frames: what every client is sent, serialised once for
//! all of them, and the backfill a new client starts with.
//!
//! Key decision: a frame is text built once and shared (`Arc<str>`) through a
//! `broadcast` channel that drops the oldest frames for a client that lags, so a
//! slow browser never holds the hub back; ticks are numbered so a client knows what
//! it missed.

use std::sync::Arc;
use std::time::Duration;

use crate::frames;

/// Seconds of samples kept for a new WebSocket client's backfill.
pub const BACKFILL_S: f64 = 10.0;
/// WebSocket frames kept for a lagging client before it misses some.
pub const FRAME_BUFFER: usize = 256;
// ~30 frames per second: smooth for a chart, and the batching delay (the largest
// part of a sample's latency to a browser) stays near 33 ms.
pub(super) const FRAME_EVERY: Duration = Duration::from_millis(33);
pub(super) const FRAME_MAX_SAMPLES: usize = 512;

/// One WebSocket frame, serialized once for every client.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The JSON text.
    pub text: Arc<str>,
    /// For a `samples` frame, the loop ticks of its first and last sample.
    pub ticks: Option<(u64, u64)>,
}

/// One sample as the WebSocket and the backfill carry it.
#[derive(Debug, Clone, Copy)]
pub(super) struct WireSample {
    pub(super) loop_tick: u64,
    pub(super) experiment: Option<i64>,
    pub(super) t_s: f64,
    pub(super) u_v: f64,
    pub(super) y: f64,
    pub(super) y_hat: f64,
    pub(super) r: f64,
    pub(super) alarm: bool,
}

pub(super) fn samples_frame(batch: &[WireSample], unix_ms: f64) -> String {
    frames::encode(&frames::Frame::Samples(frames::Samples {
        experiment_id: batch.first().and_then(|s| s.experiment),
        first_tick: batch.first().map_or(0, |s| s.loop_tick),
        unix_ms,
        t_s: batch.iter().map(|s| s.t_s).collect(),
        u_v: batch.iter().map(|s| s.u_v).collect(),
        y: batch.iter().map(|s| s.y).collect(),
        y_hat: batch.iter().map(|s| s.y_hat).collect(),
        r: batch.iter().map(|s| s.r).collect(),
        alarm: batch.iter().map(|s| u8::from(s.alarm)).collect(),
    }))
}
