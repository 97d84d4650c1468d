//! Sample-to-client latency: the nearest-rank percentile and a lock-free log-linear
//! histogram shared by every reading client.
//!
//! Key decision: buckets of 1/1024 of a power of two, so any recorded value is
//! reported within 0.1 % whatever its size, with no allocation per sample.

use std::fmt::{self};
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};

use serde::Serialize;

/// The nearest-rank `q`-quantile (`0 < q ≤ 1`, e.g. 0.99) of an ascending slice: the
/// smallest value with at least `⌈q·n⌉` values at or below it. `None` when empty.
/// `q ≤ 0` gives the minimum, `q ≥ 1` the maximum.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    Some(sorted[nearest_rank(n as u64, q) as usize - 1])
}

/// The 1-based nearest rank `⌈q·n⌉` clamped to `1..=n` (`n ≥ 1`).
fn nearest_rank(n: u64, q: f64) -> u64 {
    let r = (q * n as f64).ceil();
    if r.is_nan() || r < 1.0 {
        1
    } else if r >= n as f64 {
        n
    } else {
        r as u64
    }
}

/// Sub-buckets per power of two in [`LatencyHistogram`]: relative resolution 1/1024.
const SUB_BITS: u32 = 10;
const SUB: u64 = 1 << SUB_BITS;
/// Buckets covering every `u64` value of microseconds.
pub(crate) const BUCKETS: usize = ((64 - SUB_BITS as usize) + 1) * SUB as usize;

/// Bucket of a value (log-linear, as in HDR histograms): values below 2048 µs have a
/// bucket each; above, each power of two is split into 1024 equal buckets, so a
/// bucket's width is under 1/1024 (0.1 %) of its values.
pub fn bucket_index(v: u64) -> usize {
    if v < SUB {
        return v as usize;
    }
    let e = 63 - v.leading_zeros(); // floor(log2 v) >= SUB_BITS
    let shift = e - SUB_BITS;
    let mant = v >> shift; // in [SUB, 2·SUB)
    ((u64::from(shift) + 1) * SUB + (mant - SUB)) as usize
}

/// The largest value that falls in bucket `i` (inverse of [`bucket_index`]).
pub fn bucket_high(i: usize) -> u64 {
    let i = i as u64;
    if i < SUB {
        return i;
    }
    let shift = i / SUB - 1;
    let mant = i % SUB + SUB;
    let low = mant << shift;
    low.saturating_add((1u64 << shift) - 1)
}

/// Latency of `samples` frames (milliseconds in, microsecond buckets inside), shared by
/// all reading clients without a lock: recording is a few relaxed atomic adds.
/// Percentiles are the upper bound of the nearest-rank bucket, capped by the exact
/// maximum: at most 0.1 % above the exact value (exact below 2.048 ms). Negative latencies (a
/// clock step) are counted in [`LatencyHistogram::negative`] and binned as 0.
pub struct LatencyHistogram {
    buckets: Vec<AtomicU64>,
    count: AtomicU64,
    sum_us: AtomicU64,
    max_us: AtomicU64,
    min_us: AtomicI64,
    negative: AtomicU64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Debug for LatencyHistogram {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LatencyHistogram")
            .field("count", &self.count.load(Ordering::Relaxed))
            .finish_non_exhaustive()
    }
}

impl LatencyHistogram {
    /// An empty histogram.
    pub fn new() -> Self {
        Self {
            buckets: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            sum_us: AtomicU64::new(0),
            max_us: AtomicU64::new(0),
            min_us: AtomicI64::new(i64::MAX),
            negative: AtomicU64::new(0),
        }
    }

    /// Records one latency in milliseconds (rounded to the microsecond). Non-finite
    /// values are ignored.
    pub fn record_ms(&self, ms: f64) {
        if !ms.is_finite() {
            return;
        }
        // A float-to-int `as` saturates at the bounds.
        let us = (ms * 1000.0).round() as i64;
        self.min_us.fetch_min(us, Ordering::Relaxed);
        if us < 0 {
            self.negative.fetch_add(1, Ordering::Relaxed);
        }
        let v = us.max(0) as u64;
        self.buckets[bucket_index(v)].fetch_add(1, Ordering::Relaxed);
        self.sum_us.fetch_add(v, Ordering::Relaxed);
        self.max_us.fetch_max(v, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
    }

    /// Latencies recorded.
    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    /// Latencies that were negative (recorded as 0).
    pub fn negative(&self) -> u64 {
        self.negative.load(Ordering::Relaxed)
    }

    /// The `q`-quantile in milliseconds (see the type's docs), `None` when empty.
    pub fn quantile_ms(&self, q: f64) -> Option<f64> {
        let counts: Vec<u64> = self
            .buckets
            .iter()
            .map(|b| b.load(Ordering::Relaxed))
            .collect();
        let n: u64 = counts.iter().sum();
        if n == 0 {
            return None;
        }
        let rank = nearest_rank(n, q);
        let max = self.max_us.load(Ordering::Relaxed);
        let mut cum = 0u64;
        for (i, c) in counts.iter().enumerate() {
            cum += c;
            if cum >= rank {
                return Some(bucket_high(i).min(max) as f64 / 1000.0);
            }
        }
        Some(max as f64 / 1000.0)
    }

    /// The summary reported: `None` when nothing was recorded.
    pub fn summary(&self) -> Option<LatencySummary> {
        let frames = self.count();
        if frames == 0 {
            return None;
        }
        let q = |q| self.quantile_ms(q).unwrap_or(0.0);
        Some(LatencySummary {
            frames,
            p50: q(0.50),
            p99: q(0.99),
            p999: q(0.999),
            max: self.max_us.load(Ordering::Relaxed) as f64 / 1000.0,
            mean: self.sum_us.load(Ordering::Relaxed) as f64 / frames as f64 / 1000.0,
            min: self.min_us.load(Ordering::Relaxed) as f64 / 1000.0,
            negative: self.negative(),
        })
    }
}

/// Sample-to-client latency over all `samples` frames of all reading clients, in
/// milliseconds: `now_unix_ms − unix_ms` taken when the tool got the frame, i.e. the
/// age of the frame's oldest sample.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Frames measured.
    pub frames: u64,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest (exact, to the microsecond).
    pub max: f64,
    /// Mean (negatives counted as 0).
    pub mean: f64,
    /// Smallest (exact, may be negative after a clock step).
    pub min: f64,
    /// Frames whose latency was negative (binned as 0 in the percentiles).
    pub negative: u64,
}
