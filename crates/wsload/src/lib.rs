//! The measuring side of `motorlab-wsload`, a load tool for motorlab's WebSocket
//! stream: pure functions and accumulators, with no I/O and no clock of their own
//! (callers pass the times in), so every figure the tool reports is unit-tested here.
//!
//! - [`LatencyHistogram`]: sample-to-client latency of every `samples` frame, shared
//!   by all reading clients (lock-free), with p50/p99/p99.9/max;
//! - [`percentile`]: exact nearest-rank percentile of a sorted slice;
//! - [`Continuity`]: lost samples of one client, from `first_tick` continuity and
//!   `gap` frames;
//! - [`ClientStats`]: everything one reading client counts, fed one text frame at a
//!   time by [`ClientStats::on_text`];
//! - [`parse_proc_stat`], [`parse_vm_rss_kib`], [`parse_max_open_files`],
//!   [`parse_clk_tck`] and [`ProcSampler`]: the daemon's CPU and RSS from `/proc`;
//! - [`Report`]: the figures of a run, as text ([`Report::to_text`]) or JSON (serde).

#![forbid(unsafe_code)]

use std::collections::BTreeMap;
use std::fmt::{self, Write as _};
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};

use serde::de::{self, Deserializer, IgnoredAny, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};

/// Most clients one run may open.
pub const MAX_CLIENTS: u32 = 10_000;
/// Longest run, in seconds.
pub const MAX_SECONDS: f64 = 3600.0;
/// File descriptors the tool needs besides one per client (stdio, the runtime, /proc
/// reads, the resolver).
pub const SPARE_FDS: u64 = 64;

// ---------------------------------------------------------------------------------
// Percentiles
// ---------------------------------------------------------------------------------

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
const BUCKETS: usize = ((64 - SUB_BITS as usize) + 1) * SUB as usize;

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

// ---------------------------------------------------------------------------------
// Continuity
// ---------------------------------------------------------------------------------

/// Lost samples of one client's stream.
///
/// Two sources: a jump in `first_tick` (a frame starting after the tick the previous
/// one ended at: ticks `next..first_tick` are missing) and the daemon's `gap` frames
/// (ticks `from_tick..from_tick + missed`). The same loss is usually both announced by
/// a gap frame and then seen as a jump (or the other way round), so
/// [`lost`](Continuity::lost) is the size of the **union** of the two sets of ticks:
/// every tick counted once, whichever source saw it first. A gap frame right before
/// the daemon drops the client still counts; so does a silent jump.
/// [`unannounced`](Continuity::unannounced) is the part that no gap frame announced
/// (`lost − gap_missed`).
///
/// Ticks before the client's first frame are not lost (it joined then). A frame that
/// starts before the expected tick (duplicates, a restarted daemon) counts in
/// [`rewinds`](Continuity::rewinds) and the count goes on from there. Ticks arrive in
/// increasing order, so one high-water mark (`covered`: every tick below it is either
/// received or counted lost) is enough to take the union.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Continuity {
    next_tick: Option<u64>,
    covered: u64,
    lost: u64,
    jumped: u64,
    jumps: u64,
    rewinds: u64,
    gap_frames: u64,
    gap_missed: u64,
}

impl Continuity {
    /// A client that has seen nothing yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Counts ticks `from..to` as lost, except those already counted or received.
    fn add_lost(&mut self, from: u64, to: u64) {
        let from = from.max(self.covered);
        if to > from {
            self.lost += to - from;
            self.covered = to;
        }
    }

    /// A `samples` frame of `len` consecutive ticks starting at `first_tick`.
    pub fn on_samples(&mut self, first_tick: u64, len: u64) {
        if let Some(next) = self.next_tick {
            if first_tick > next {
                self.jumped += first_tick - next;
                self.jumps += 1;
                self.add_lost(next, first_tick);
            } else if first_tick < next {
                self.rewinds += 1;
                self.covered = first_tick;
            }
        }
        let end = first_tick.saturating_add(len);
        self.next_tick = Some(end);
        self.covered = self.covered.max(end);
    }

    /// A `gap` frame: this client will not get the `missed` samples from `from_tick`.
    pub fn on_gap(&mut self, from_tick: u64, missed: u64) {
        self.gap_frames += 1;
        self.gap_missed += missed;
        self.add_lost(from_tick, from_tick.saturating_add(missed));
    }

    /// Samples lost (see the type's docs).
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Lost samples that no gap frame announced (seen only as `first_tick` jumps).
    pub fn unannounced(&self) -> u64 {
        self.lost.saturating_sub(self.gap_missed)
    }

    /// Ticks missing between consecutive frames (`first_tick` continuity alone).
    pub fn jumped(&self) -> u64 {
        self.jumped
    }

    /// Discontinuities seen (frames that started after the expected tick).
    pub fn jumps(&self) -> u64 {
        self.jumps
    }

    /// Frames that started before the expected tick.
    pub fn rewinds(&self) -> u64 {
        self.rewinds
    }

    /// `gap` frames received.
    pub fn gap_frames(&self) -> u64 {
        self.gap_frames
    }

    /// Sum of the gap frames' `missed`.
    pub fn gap_missed(&self) -> u64 {
        self.gap_missed
    }

    /// The tick the next frame should start at (`None` before the first frame).
    pub fn next_tick(&self) -> Option<u64> {
        self.next_tick
    }
}

// ---------------------------------------------------------------------------------
// Frames
// ---------------------------------------------------------------------------------

/// Length of a JSON array, read without building it; `None` for any other value (so an
/// event whose field of the same name is a scalar still parses).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ColumnLen(Option<usize>);

impl<'de> Deserialize<'de> for ColumnLen {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(ColumnLenVisitor)
    }
}

struct ColumnLenVisitor;

impl<'de> Visitor<'de> for ColumnLenVisitor {
    type Value = ColumnLen;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("any JSON value")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut a: A) -> Result<ColumnLen, A::Error> {
        let mut n = 0;
        while a.next_element::<IgnoredAny>()?.is_some() {
            n += 1;
        }
        Ok(ColumnLen(Some(n)))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut a: A) -> Result<ColumnLen, A::Error> {
        while a.next_entry::<IgnoredAny, IgnoredAny>()?.is_some() {}
        Ok(ColumnLen(None))
    }
    fn visit_bool<E: de::Error>(self, _: bool) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_i64<E: de::Error>(self, _: i64) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_u64<E: de::Error>(self, _: u64) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_f64<E: de::Error>(self, _: f64) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_str<E: de::Error>(self, _: &str) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_unit<E: de::Error>(self) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_none<E: de::Error>(self) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<ColumnLen, D::Error> {
        ColumnLen::deserialize(d)
    }
}

/// The fields of any frame the tool looks at. Scalars are kept as JSON values so an
/// event frame with a field of the same name and another type still parses.
#[derive(Debug, Deserialize)]
struct RawFrame {
    #[serde(rename = "type")]
    kind: Option<String>,
    first_tick: Option<serde_json::Value>,
    unix_ms: Option<serde_json::Value>,
    from_tick: Option<serde_json::Value>,
    missed: Option<serde_json::Value>,
    t_s: Option<ColumnLen>,
    u_v: Option<ColumnLen>,
    y: Option<ColumnLen>,
    y_hat: Option<ColumnLen>,
    r: Option<ColumnLen>,
    alarm: Option<ColumnLen>,
}

/// One text frame, classified.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// `hello`.
    Hello,
    /// `samples`: `len` samples (the length of `t_s`) from tick `first_tick`, the
    /// first received by the daemon at `unix_ms`.
    Samples {
        /// Loop tick of the first sample.
        first_tick: u64,
        /// Samples in the frame.
        len: u64,
        /// Wall-clock time (ms since the epoch) of the first sample at the daemon.
        unix_ms: f64,
    },
    /// `gap`: this client will not get the `missed` samples from `from_tick` on.
    Gap {
        /// First tick missed.
        from_tick: u64,
        /// Samples missed.
        missed: u64,
    },
    /// `alarm` event.
    Alarm,
    /// `experiment` event.
    Experiment,
    /// Any other `type`.
    Other,
    /// Not JSON, no `type`, or a `samples`/`gap` frame without its fields (or with
    /// columns of different lengths).
    Invalid,
}

/// Classifies one text frame of the stream.
pub fn parse_frame(text: &str) -> Frame {
    let Ok(raw) = serde_json::from_str::<RawFrame>(text) else {
        return Frame::Invalid;
    };
    match raw.kind.as_deref() {
        Some("hello") => Frame::Hello,
        Some("alarm") => Frame::Alarm,
        Some("experiment") => Frame::Experiment,
        Some("gap") => {
            let from_tick = raw.from_tick.as_ref().and_then(serde_json::Value::as_u64);
            let missed = raw.missed.as_ref().and_then(serde_json::Value::as_u64);
            match (from_tick, missed) {
                (Some(from_tick), Some(missed)) => Frame::Gap { from_tick, missed },
                _ => Frame::Invalid,
            }
        }
        Some("samples") => {
            let first_tick = raw.first_tick.as_ref().and_then(serde_json::Value::as_u64);
            let unix_ms = raw.unix_ms.as_ref().and_then(serde_json::Value::as_f64);
            let len = raw.t_s.and_then(|c| c.0);
            let (Some(first_tick), Some(unix_ms), Some(len)) = (first_tick, unix_ms, len) else {
                return Frame::Invalid;
            };
            let others = [raw.u_v, raw.y, raw.y_hat, raw.r, raw.alarm];
            if others.iter().flatten().any(|c| c.0 != Some(len)) {
                return Frame::Invalid;
            }
            Frame::Samples {
                first_tick,
                len: len as u64,
                unix_ms,
            }
        }
        Some(_) => Frame::Other,
        None => Frame::Invalid,
    }
}

/// Frames received, by kind.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct FrameCounts {
    /// All data messages (text and binary).
    pub total: u64,
    /// `hello` frames.
    pub hello: u64,
    /// `samples` frames.
    pub samples: u64,
    /// `gap` frames.
    pub gap: u64,
    /// `alarm` events.
    pub alarm: u64,
    /// `experiment` events.
    pub experiment: u64,
    /// Text frames of any other `type`.
    pub other: u64,
    /// Text frames the tool could not read (see [`Frame::Invalid`]).
    pub invalid: u64,
    /// Binary messages (the protocol has none).
    pub binary: u64,
}

impl FrameCounts {
    /// Adds another client's counts.
    pub fn add(&mut self, o: &FrameCounts) {
        self.total += o.total;
        self.hello += o.hello;
        self.samples += o.samples;
        self.gap += o.gap;
        self.alarm += o.alarm;
        self.experiment += o.experiment;
        self.other += o.other;
        self.invalid += o.invalid;
        self.binary += o.binary;
    }
}

/// What one reading client counts.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ClientStats {
    /// Frames by kind.
    pub frames: FrameCounts,
    /// Samples received (sum of the `samples` frames' lengths).
    pub samples: u64,
    /// Continuity and loss.
    pub continuity: Continuity,
}

impl ClientStats {
    /// Counts one text frame received at `now_unix_ms`; a `samples` frame's latency
    /// goes to `latency`.
    pub fn on_text(&mut self, text: &str, now_unix_ms: f64, latency: &LatencyHistogram) {
        self.frames.total += 1;
        match parse_frame(text) {
            Frame::Hello => self.frames.hello += 1,
            Frame::Samples {
                first_tick,
                len,
                unix_ms,
            } => {
                self.frames.samples += 1;
                self.samples += len;
                self.continuity.on_samples(first_tick, len);
                latency.record_ms(now_unix_ms - unix_ms);
            }
            Frame::Gap { from_tick, missed } => {
                self.frames.gap += 1;
                self.continuity.on_gap(from_tick, missed);
            }
            Frame::Alarm => self.frames.alarm += 1,
            Frame::Experiment => self.frames.experiment += 1,
            Frame::Other => self.frames.other += 1,
            Frame::Invalid => self.frames.invalid += 1,
        }
    }

    /// Counts one binary message.
    pub fn on_binary(&mut self) {
        self.frames.total += 1;
        self.frames.binary += 1;
    }
}

// ---------------------------------------------------------------------------------
// /proc
// ---------------------------------------------------------------------------------

/// CPU time of a process from `/proc/PID/stat`, in clock ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcCpu {
    /// User time (field 14).
    pub utime: u64,
    /// System time (field 15).
    pub stime: u64,
}

impl ProcCpu {
    /// `utime + stime`.
    pub fn total(&self) -> u64 {
        self.utime + self.stime
    }
}

/// Parses `/proc/PID/stat`: `utime` and `stime` (fields 14 and 15, clock ticks). The
/// command name (field 2) is in parentheses and may hold spaces and parentheses, so
/// the fields are counted from the last `)`.
pub fn parse_proc_stat(s: &str) -> Option<ProcCpu> {
    let rest = &s[s.rfind(')')? + 1..];
    // After ")": field 3 (state) is index 0, so field n is index n - 3.
    let mut it = rest.split_ascii_whitespace().skip(14 - 3);
    let utime = it.next()?.parse().ok()?;
    let stime = it.next()?.parse().ok()?;
    Some(ProcCpu { utime, stime })
}

/// Parses `VmRSS` from `/proc/PID/status`, in KiB (`None` if absent, as for kernel
/// threads).
pub fn parse_vm_rss_kib(s: &str) -> Option<u64> {
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    let mut it = line["VmRSS:".len()..].split_ascii_whitespace();
    let v = it.next()?.parse().ok()?;
    match it.next() {
        Some("kB") | None => Some(v),
        Some(_) => None,
    }
}

/// Parses the soft limit of open files from `/proc/self/limits` (`u64::MAX` when
/// unlimited).
pub fn parse_max_open_files(s: &str) -> Option<u64> {
    let line = s.lines().find(|l| l.starts_with("Max open files"))?;
    let soft = line["Max open files".len()..]
        .split_ascii_whitespace()
        .next()?;
    if soft == "unlimited" {
        Some(u64::MAX)
    } else {
        soft.parse().ok()
    }
}

/// Parses the output of `getconf CLK_TCK` (clock ticks per second, > 0).
pub fn parse_clk_tck(s: &str) -> Option<u64> {
    s.trim().parse().ok().filter(|&v| v > 0)
}

/// Accumulates the daemon's samples (every 500 ms in the tool): CPU time and RSS.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcSampler {
    pid: u32,
    clk_tck: u64,
    first: Option<(f64, u64)>,
    last: Option<(f64, u64)>,
    samples: u64,
    peak_cpu_percent: Option<f64>,
    rss_first_kib: Option<u64>,
    rss_peak_kib: Option<u64>,
    rss_last_kib: Option<u64>,
    exited: bool,
}

impl ProcSampler {
    /// A sampler of process `pid` whose CPU times are in `clk_tck` ticks per second.
    pub fn new(pid: u32, clk_tck: u64) -> Self {
        Self {
            pid,
            clk_tck: clk_tck.max(1),
            first: None,
            last: None,
            samples: 0,
            peak_cpu_percent: None,
            rss_first_kib: None,
            rss_peak_kib: None,
            rss_last_kib: None,
            exited: false,
        }
    }

    /// One sample at `t_s` seconds into the run: `utime + stime` in ticks and VmRSS.
    pub fn add(&mut self, t_s: f64, cpu_ticks: u64, rss_kib: Option<u64>) {
        if let Some((t0, c0)) = self.last {
            let dt = t_s - t0;
            if dt > 0.0 {
                let p = self.cpu_percent(cpu_ticks.saturating_sub(c0), dt);
                self.peak_cpu_percent = Some(self.peak_cpu_percent.map_or(p, |q| q.max(p)));
            }
        }
        if self.first.is_none() {
            self.first = Some((t_s, cpu_ticks));
        }
        self.last = Some((t_s, cpu_ticks));
        self.samples += 1;
        if let Some(r) = rss_kib {
            self.rss_first_kib.get_or_insert(r);
            self.rss_peak_kib = Some(self.rss_peak_kib.map_or(r, |p| p.max(r)));
            self.rss_last_kib = Some(r);
        }
    }

    /// The process could no longer be read (it exited): sampling stopped.
    pub fn mark_exited(&mut self) {
        self.exited = true;
    }

    fn cpu_percent(&self, ticks: u64, dt_s: f64) -> f64 {
        ticks as f64 / self.clk_tck as f64 / dt_s * 100.0
    }

    /// The figures reported.
    pub fn summary(&self) -> DaemonSummary {
        let cpu_percent_avg = match (self.first, self.last) {
            (Some((t0, c0)), Some((t1, c1))) if t1 > t0 => {
                Some(self.cpu_percent(c1.saturating_sub(c0), t1 - t0))
            }
            _ => None,
        };
        let mib = |k: Option<u64>| k.map(|k| k as f64 / 1024.0);
        DaemonSummary {
            pid: self.pid,
            clk_tck: self.clk_tck,
            samples: self.samples,
            sampled_s: match (self.first, self.last) {
                (Some((t0, _)), Some((t1, _))) => t1 - t0,
                _ => 0.0,
            },
            cpu_percent_avg,
            cpu_percent_peak: self.peak_cpu_percent,
            rss_start_mib: mib(self.rss_first_kib),
            rss_peak_mib: mib(self.rss_peak_kib),
            rss_final_mib: mib(self.rss_last_kib),
            exited: self.exited,
        }
    }
}

/// The daemon's CPU and memory over the run (`--pid`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DaemonSummary {
    /// The process sampled.
    pub pid: u32,
    /// Clock ticks per second used to convert `/proc/PID/stat` times.
    pub clk_tck: u64,
    /// Samples taken (every 500 ms, plus one at the end).
    pub samples: u64,
    /// Seconds between the first and the last sample.
    pub sampled_s: f64,
    /// CPU time (user + system) over wall time between the first and the last sample,
    /// in percent of one core (200 = two cores busy). Resolution: one tick.
    pub cpu_percent_avg: Option<f64>,
    /// Highest CPU percent over one sampling interval (~500 ms).
    pub cpu_percent_peak: Option<f64>,
    /// VmRSS at the first sample, MiB.
    pub rss_start_mib: Option<f64>,
    /// Highest VmRSS sampled, MiB.
    pub rss_peak_mib: Option<f64>,
    /// VmRSS at the last sample, MiB.
    pub rss_final_mib: Option<f64>,
    /// The process disappeared during the run (figures stop there).
    pub exited: bool,
}

// ---------------------------------------------------------------------------------
// Report
// ---------------------------------------------------------------------------------

/// How one client's connection went.
#[derive(Debug, Clone, PartialEq)]
pub enum ConnectOutcome {
    /// Connected after `ms` milliseconds.
    Connected {
        /// Time from the start of the TCP connect to the end of the handshake.
        ms: f64,
    },
    /// Failed (timeout, refused, handshake error…).
    Failed {
        /// The error, as printed.
        error: String,
    },
}

/// The server ended a client's connection before the run did.
#[derive(Debug, Clone, PartialEq)]
pub struct Disconnect {
    /// Seconds from the start of the run to when the tool noticed.
    pub at_s: f64,
    /// A close frame's code and reason, the end of the stream or the I/O error.
    pub reason: String,
}

/// The result of one client, reading or slow.
#[derive(Debug, Clone, PartialEq)]
pub struct ClientResult {
    /// A slow client (never reads).
    pub slow: bool,
    /// Connection.
    pub connect: ConnectOutcome,
    /// Counts (reading clients; empty for slow ones).
    pub stats: ClientStats,
    /// Seconds the client was connected during the run.
    pub connected_s: f64,
    /// Set when the server ended the connection during the run.
    pub disconnect: Option<Disconnect>,
}

/// An error message and how many clients got it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ErrorCount {
    /// The error.
    pub error: String,
    /// Clients.
    pub count: u64,
}

/// Connections of the run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConnectSummary {
    /// Clients asked for.
    pub requested: u64,
    /// Clients connected (handshake done).
    pub connected: u64,
    /// Clients that could not connect (or were not connected when the run ended).
    pub failed: u64,
    /// Connected reading clients.
    pub reading: u64,
    /// Connected slow clients.
    pub slow: u64,
    /// Median connect time (TCP connect + WebSocket handshake), ms.
    pub ms_p50: Option<f64>,
    /// Longest connect time, ms.
    pub ms_max: Option<f64>,
    /// Up to 5 distinct errors, most frequent first.
    pub errors: Vec<ErrorCount>,
    /// Client tasks that had not finished at the end of the grace period and were
    /// aborted (counted with what they had when they were stopped: nothing).
    pub aborted: u64,
}

/// Samples received by the connected reading clients.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampleSummary {
    /// All samples.
    pub total: u64,
    /// Fewest received by one client.
    pub per_client_min: Option<u64>,
    /// Mean per client.
    pub per_client_mean: Option<f64>,
    /// Most received by one client.
    pub per_client_max: Option<u64>,
    /// Mean over clients of samples / seconds connected (≈ 200 for a 200 Hz loop).
    pub rate_hz_mean: Option<f64>,
}

/// Lost samples of the connected reading clients (see [`Continuity`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LossSummary {
    /// Lost samples, all clients.
    pub total: u64,
    /// Most lost by one client.
    pub per_client_max: u64,
    /// Clients that lost at least one.
    pub clients_with_loss: u64,
    /// Lost samples seen as `first_tick` jumps that no gap frame announced.
    pub unannounced: u64,
    /// Frames that started before the expected tick (duplicates or a restart).
    pub rewinds: u64,
}

/// Gap frames of the connected reading clients.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct GapSummary {
    /// Gap frames.
    pub frames: u64,
    /// Sum of their `missed`.
    pub missed: u64,
}

/// Server disconnects of one kind of client.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DisconnectSummary {
    /// Connected clients of this kind.
    pub clients: u64,
    /// Of which the server disconnected during the run.
    pub disconnected: u64,
    /// Earliest disconnect, seconds into the run.
    pub first_s: Option<f64>,
    /// Median disconnect time, seconds into the run.
    pub median_s: Option<f64>,
    /// Latest disconnect, seconds into the run.
    pub last_s: Option<f64>,
    /// The reason of the earliest disconnect.
    pub first_reason: Option<String>,
}

/// Server disconnects.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Disconnects {
    /// Of reading clients.
    pub reading: DisconnectSummary,
    /// Of slow clients (noticed by their ping probe: up to ~1 s late).
    pub slow: DisconnectSummary,
}

/// The figures of a run (the `--json` object).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The stream's URL.
    pub url: String,
    /// Clients asked for (reading + slow).
    pub clients: u64,
    /// Slow clients asked for.
    pub slow_clients: u64,
    /// Run length asked for, seconds.
    pub seconds: f64,
    /// Wall time of the run, seconds: from the start of the connections to the last
    /// client's report (S, plus the clients' closing, at most S + 2).
    pub duration_s: f64,
    /// Connections.
    pub connect: ConnectSummary,
    /// Frames received by the reading clients.
    pub frames: FrameCounts,
    /// Samples received by the reading clients.
    pub samples: SampleSummary,
    /// Latency of the reading clients' `samples` frames (`null` when none).
    pub latency_ms: Option<LatencySummary>,
    /// Lost samples.
    pub lost: LossSummary,
    /// Gap frames.
    pub gaps: GapSummary,
    /// Server disconnects.
    pub disconnects: Disconnects,
    /// The daemon's CPU and RSS (`--pid`; `null` without it).
    pub daemon: Option<DaemonSummary>,
}

/// What the run was asked to do, for [`Report::build`].
#[derive(Debug, Clone, PartialEq)]
pub struct RunParams {
    /// URL.
    pub url: String,
    /// Clients (reading + slow).
    pub clients: u64,
    /// Slow clients.
    pub slow: u64,
    /// Seconds.
    pub seconds: f64,
}

fn disconnect_summary<'a>(clients: impl Iterator<Item = &'a ClientResult>) -> DisconnectSummary {
    let mut n = 0;
    let mut d: Vec<&Disconnect> = Vec::new();
    for c in clients {
        n += 1;
        if let Some(x) = &c.disconnect {
            d.push(x);
        }
    }
    d.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let times: Vec<f64> = d.iter().map(|x| x.at_s).collect();
    DisconnectSummary {
        clients: n,
        disconnected: d.len() as u64,
        first_s: times.first().copied(),
        median_s: percentile(&times, 0.5),
        last_s: times.last().copied(),
        first_reason: d.first().map(|x| x.reason.clone()),
    }
}

impl Report {
    /// Aggregates the clients' results, the shared latency histogram and the daemon's
    /// samples. `aborted` clients had no result.
    pub fn build(
        params: &RunParams,
        duration_s: f64,
        results: &[ClientResult],
        aborted: u64,
        latency: &LatencyHistogram,
        daemon: Option<DaemonSummary>,
    ) -> Report {
        let connected = |c: &&ClientResult| matches!(c.connect, ConnectOutcome::Connected { .. });
        let mut connect_ms: Vec<f64> = results
            .iter()
            .filter_map(|c| match c.connect {
                ConnectOutcome::Connected { ms } => Some(ms),
                ConnectOutcome::Failed { .. } => None,
            })
            .collect();
        connect_ms.sort_by(f64::total_cmp);
        let mut errors: BTreeMap<&str, u64> = BTreeMap::new();
        for c in results {
            if let ConnectOutcome::Failed { error } = &c.connect {
                *errors.entry(error.as_str()).or_default() += 1;
            }
        }
        let mut errors: Vec<ErrorCount> = errors
            .into_iter()
            .map(|(e, n)| ErrorCount {
                error: e.to_owned(),
                count: n,
            })
            .collect();
        errors.sort_by(|a, b| b.count.cmp(&a.count).then_with(|| a.error.cmp(&b.error)));
        errors.truncate(5);

        let reading: Vec<&ClientResult> = results
            .iter()
            .filter(connected)
            .filter(|c| !c.slow)
            .collect();
        let slow: Vec<&ClientResult> = results
            .iter()
            .filter(connected)
            .filter(|c| c.slow)
            .collect();
        let n_connected = (reading.len() + slow.len()) as u64;

        let mut frames = FrameCounts::default();
        let mut lost = LossSummary {
            total: 0,
            per_client_max: 0,
            clients_with_loss: 0,
            unannounced: 0,
            rewinds: 0,
        };
        let mut gaps = GapSummary {
            frames: 0,
            missed: 0,
        };
        let mut rates = Vec::new();
        for c in &reading {
            frames.add(&c.stats.frames);
            let k = &c.stats.continuity;
            let l = k.lost();
            lost.total += l;
            lost.per_client_max = lost.per_client_max.max(l);
            lost.clients_with_loss += u64::from(l > 0);
            lost.unannounced += k.unannounced();
            lost.rewinds += k.rewinds();
            gaps.frames += k.gap_frames();
            gaps.missed += k.gap_missed();
            if c.connected_s > 0.0 {
                rates.push(c.stats.samples as f64 / c.connected_s);
            }
        }
        let per: Vec<u64> = reading.iter().map(|c| c.stats.samples).collect();
        let total: u64 = per.iter().sum();
        let samples = SampleSummary {
            total,
            per_client_min: per.iter().copied().min(),
            per_client_mean: (!per.is_empty()).then(|| total as f64 / per.len() as f64),
            per_client_max: per.iter().copied().max(),
            rate_hz_mean: (!rates.is_empty())
                .then(|| rates.iter().sum::<f64>() / rates.len() as f64),
        };

        Report {
            url: params.url.clone(),
            clients: params.clients,
            slow_clients: params.slow,
            seconds: params.seconds,
            duration_s,
            connect: ConnectSummary {
                requested: params.clients,
                connected: n_connected,
                failed: params.clients.saturating_sub(n_connected),
                reading: reading.len() as u64,
                slow: slow.len() as u64,
                ms_p50: percentile(&connect_ms, 0.5),
                ms_max: connect_ms.last().copied(),
                errors,
                aborted,
            },
            frames,
            samples,
            latency_ms: latency.summary(),
            lost,
            gaps,
            disconnects: Disconnects {
                reading: disconnect_summary(reading.iter().copied()),
                slow: disconnect_summary(slow.iter().copied()),
            },
            daemon,
        }
    }

    /// The readable report.
    pub fn to_text(&self) -> String {
        fn o(v: Option<f64>, prec: usize) -> String {
            v.map_or_else(|| "-".to_owned(), |v| format!("{v:.prec$}"))
        }
        fn d(s: &DisconnectSummary) -> String {
            let mut t = format!("{} of {}", s.disconnected, s.clients);
            if s.disconnected > 0 {
                let _ = write!(
                    t,
                    " (first {} s, median {} s, last {} s; first reason: {})",
                    o(s.first_s, 2),
                    o(s.median_s, 2),
                    o(s.last_s, 2),
                    s.first_reason.as_deref().unwrap_or("-")
                );
            }
            t
        }
        let c = &self.connect;
        let mut t = String::new();
        let _ = writeln!(
            t,
            "motorlab-wsload: {} for {} s ({:.2} s wall time)",
            self.url, self.seconds, self.duration_s
        );
        let _ = writeln!(
            t,
            "clients     {} requested ({} slow): {} connected ({} reading, {} slow), {} failed",
            c.requested, self.slow_clients, c.connected, c.reading, c.slow, c.failed
        );
        let _ = writeln!(
            t,
            "connect     p50 {} ms, max {} ms",
            o(c.ms_p50, 1),
            o(c.ms_max, 1)
        );
        for e in &c.errors {
            let _ = writeln!(t, "  error     {} x {}", e.count, e.error);
        }
        if c.aborted > 0 {
            let _ = writeln!(
                t,
                "  aborted   {} client tasks did not stop in time",
                c.aborted
            );
        }
        let f = &self.frames;
        let _ = writeln!(
            t,
            "frames      {} ({} samples, {} hello, {} gap, {} alarm, {} experiment, {} other, {} invalid, {} binary)",
            f.total, f.samples, f.hello, f.gap, f.alarm, f.experiment, f.other, f.invalid, f.binary
        );
        let s = &self.samples;
        let _ = writeln!(
            t,
            "samples     {} total; per client min {} / mean {} / max {}; mean rate {} Hz",
            s.total,
            s.per_client_min
                .map_or_else(|| "-".to_owned(), |v| v.to_string()),
            o(s.per_client_mean, 1),
            s.per_client_max
                .map_or_else(|| "-".to_owned(), |v| v.to_string()),
            o(s.rate_hz_mean, 1)
        );
        match &self.latency_ms {
            Some(l) => {
                let _ = writeln!(
                    t,
                    "latency     p50 {:.2} ms, p99 {:.2} ms, p99.9 {:.2} ms, max {:.2} ms (mean {:.2}, min {:.2}; {} frames{})",
                    l.p50,
                    l.p99,
                    l.p999,
                    l.max,
                    l.mean,
                    l.min,
                    l.frames,
                    if l.negative > 0 {
                        format!(", {} negative", l.negative)
                    } else {
                        String::new()
                    }
                );
            }
            None => {
                let _ = writeln!(t, "latency     - (no samples frames)");
            }
        }
        let l = &self.lost;
        let _ = writeln!(
            t,
            "lost        {} samples (per client max {}, {} clients with loss, {} unannounced, {} rewinds)",
            l.total, l.per_client_max, l.clients_with_loss, l.unannounced, l.rewinds
        );
        let _ = writeln!(
            t,
            "gaps        {} frames, {} samples missed",
            self.gaps.frames, self.gaps.missed
        );
        let _ = writeln!(t, "disconnects reading: {}", d(&self.disconnects.reading));
        let _ = writeln!(t, "            slow:    {}", d(&self.disconnects.slow));
        match &self.daemon {
            Some(dm) => {
                let _ = writeln!(
                    t,
                    "daemon      pid {}: CPU avg {} % (peak {} %) of one core; RSS start {} / peak {} / final {} MiB; {} samples over {:.1} s{}",
                    dm.pid,
                    o(dm.cpu_percent_avg, 1),
                    o(dm.cpu_percent_peak, 1),
                    o(dm.rss_start_mib, 1),
                    o(dm.rss_peak_mib, 1),
                    o(dm.rss_final_mib, 1),
                    dm.samples,
                    dm.sampled_s,
                    if dm.exited {
                        "; exited during the run"
                    } else {
                        ""
                    }
                );
            }
            None => {
                let _ = writeln!(t, "daemon      - (no --pid)");
            }
        }
        t
    }
}

// ---------------------------------------------------------------------------------
// Arguments
// ---------------------------------------------------------------------------------

/// Checks the run's bounds; the error is the message printed after
/// `motorlab-wsload: error: `.
pub fn validate(
    url: &str,
    clients: u32,
    slow: u32,
    seconds: f64,
    connect_timeout_s: f64,
) -> Result<(), String> {
    if !(url.starts_with("ws://")) {
        if url.starts_with("wss://") {
            return Err(format!(
                "{url}: wss:// is not supported (this tool speaks plain ws://)"
            ));
        }
        return Err(format!("{url}: the URL must start with ws://"));
    }
    if clients == 0 || clients > MAX_CLIENTS {
        return Err(format!("--clients {clients}: must be 1 to {MAX_CLIENTS}"));
    }
    if slow > clients {
        return Err(format!(
            "--slow {slow}: must be at most --clients ({clients})"
        ));
    }
    if !(seconds > 0.0 && seconds <= MAX_SECONDS) {
        return Err(format!(
            "--seconds {seconds}: must be more than 0 and at most {MAX_SECONDS}"
        ));
    }
    if !(connect_timeout_s > 0.0 && connect_timeout_s <= 60.0) {
        return Err(format!(
            "--connect-timeout {connect_timeout_s}: must be more than 0 and at most 60"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    // --- percentiles ---

    #[test]
    fn percentile_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), Some(50.0));
        assert_eq!(percentile(&v, 0.99), Some(99.0));
        assert_eq!(percentile(&v, 0.999), Some(100.0));
        assert_eq!(percentile(&v, 1.0), Some(100.0));
        assert_eq!(percentile(&v, 0.0), Some(1.0));
        assert_eq!(percentile(&v, 0.001), Some(1.0));
        assert_eq!(percentile(&[], 0.5), None);
        assert_eq!(percentile(&[7.0], 0.999), Some(7.0));
        let w = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&w, 0.5), Some(2.0));
        assert_eq!(percentile(&w, 0.51), Some(3.0));
    }

    #[test]
    fn buckets_are_contiguous_and_tight() {
        let mut prev = 0usize;
        for v in 0..300_000u64 {
            let i = bucket_index(v);
            assert!(i == prev || i == prev + 1, "v {v}: {i} after {prev}");
            assert!(bucket_high(i) >= v);
            assert!(
                bucket_high(i) - v <= v / 1024,
                "v {v} high {}",
                bucket_high(i)
            );
            if i > 0 {
                assert!(bucket_high(i - 1) < v);
            }
            prev = i;
        }
        assert!(bucket_index(u64::MAX) < BUCKETS);
        assert_eq!(bucket_high(bucket_index(u64::MAX)), u64::MAX);
        for v in [255, 256, 257, 1 << 20, (1 << 20) + 12345, 3_600_000_000] {
            let h = bucket_high(bucket_index(v));
            assert!(h >= v && h - v <= v / 1024);
        }
    }

    #[test]
    fn histogram_matches_exact_percentiles_within_resolution() {
        let h = LatencyHistogram::new();
        // A deterministic spread from 0.1 ms to ~200 ms.
        let mut vals: Vec<f64> = (0..10_000u64)
            .map(|i| ((i * 7919) % 10_000) as f64 * 0.02 + 0.1)
            .collect();
        for v in &vals {
            h.record_ms(*v);
        }
        vals.sort_by(f64::total_cmp);
        for q in [0.5, 0.9, 0.99, 0.999, 1.0] {
            let exact = percentile(&vals, q).unwrap();
            let got = h.quantile_ms(q).unwrap();
            assert!(
                got >= exact - 0.0005 && got <= exact * (1.0 + 1.0 / 1024.0) + 0.001,
                "q {q}: {got} vs {exact}"
            );
        }
        let s = h.summary().unwrap();
        assert_eq!(s.frames, 10_000);
        assert!((s.max - 200.08).abs() < 1e-9, "{}", s.max);
        assert!((s.min - 0.1).abs() < 1e-9);
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        assert!((s.mean - mean).abs() < 0.001);
        assert_eq!(s.negative, 0);
        assert!(s.p50 <= s.p99 && s.p99 <= s.p999 && s.p999 <= s.max);
    }

    #[test]
    fn histogram_small_exact_and_negative() {
        let h = LatencyHistogram::new();
        assert!(h.summary().is_none());
        assert_eq!(h.quantile_ms(0.5), None);
        for v in [0.003, 0.005, 0.010, -2.0, f64::NAN] {
            h.record_ms(v);
        }
        let s = h.summary().unwrap();
        assert_eq!(s.frames, 4);
        assert_eq!(s.negative, 1);
        assert_eq!(s.min, -2.0);
        assert_eq!(s.max, 0.010);
        assert_eq!(s.p50, 0.003);
        assert_eq!(s.p99, 0.010);
    }

    // --- continuity ---

    #[test]
    fn continuous_stream_loses_nothing() {
        let mut c = Continuity::new();
        c.on_samples(1000, 8); // joined late: earlier ticks are not lost
        c.on_samples(1008, 8);
        c.on_samples(1016, 5);
        c.on_samples(1021, 0);
        c.on_samples(1021, 8);
        assert_eq!(
            (c.lost(), c.jumps(), c.rewinds(), c.unannounced()),
            (0, 0, 0, 0)
        );
        assert_eq!(c.next_tick(), Some(1029));
    }

    #[test]
    fn jumps_count_missing_ticks() {
        let mut c = Continuity::new();
        c.on_samples(0, 8);
        c.on_samples(16, 8); // 8..16 missing
        c.on_samples(24, 8);
        c.on_samples(35, 8); // 32..35 missing
        assert_eq!(c.lost(), 11);
        assert_eq!(c.jumped(), 11);
        assert_eq!(c.jumps(), 2);
        assert_eq!(c.unannounced(), 11);
        assert_eq!(c.gap_frames(), 0);
    }

    #[test]
    fn gap_before_jump_is_not_counted_twice() {
        let mut c = Continuity::new();
        c.on_samples(0, 8);
        c.on_gap(8, 16); // announces 8..24
        c.on_samples(24, 8);
        assert_eq!(c.lost(), 16);
        assert_eq!(c.jumped(), 16);
        assert_eq!(c.unannounced(), 0);
        assert_eq!((c.gap_frames(), c.gap_missed()), (1, 16));
    }

    #[test]
    fn gap_after_jump_is_not_counted_twice() {
        let mut c = Continuity::new();
        c.on_samples(0, 8);
        c.on_samples(24, 8);
        c.on_gap(8, 16);
        assert_eq!(c.lost(), 16);
        assert_eq!(c.unannounced(), 0);
    }

    #[test]
    fn gap_without_a_following_frame_still_counts() {
        // Dropped by the daemon right after its gap frame: no jump shows the loss,
        // and it adds to a silent loss before it.
        let mut c = Continuity::new();
        c.on_samples(0, 8);
        c.on_samples(16, 8); // 8..16 silent
        c.on_gap(24, 40);
        assert_eq!(c.lost(), 48);
        assert_eq!(c.jumped(), 8);
        assert_eq!(c.unannounced(), 8);
    }

    #[test]
    fn mixed_announced_and_silent_losses() {
        let mut c = Continuity::new();
        c.on_samples(0, 8);
        c.on_samples(16, 8); // 8..16 silent
        c.on_gap(24, 16); // 24..40 announced
        c.on_samples(40, 8);
        c.on_samples(48, 8);
        c.on_samples(59, 8); // 56..59 silent
        c.on_samples(80, 8); // 67..80 seen first...
        c.on_gap(67, 13); // ...announced after
        assert_eq!(c.jumped(), 8 + 16 + 3 + 13);
        assert_eq!(c.lost(), 40);
        assert_eq!(c.gap_missed(), 29);
        assert_eq!(c.unannounced(), 11);
        assert_eq!(c.jumps(), 4);
    }

    #[test]
    fn rewind_restarts_the_count() {
        let mut c = Continuity::new();
        c.on_samples(100, 8);
        c.on_samples(0, 8); // daemon restarted
        c.on_samples(8, 8);
        c.on_samples(4, 8); // overlap
        c.on_samples(12, 8);
        assert_eq!(c.lost(), 0);
        assert_eq!(c.rewinds(), 2);
        c.on_samples(28, 8); // a loss after the restart still counts
        assert_eq!(c.lost(), 8);
    }

    // --- frames ---

    fn samples_json(first_tick: u64, unix_ms: f64, n: usize) -> String {
        let col = |v: &str| format!("[{}]", vec![v; n].join(","));
        format!(
            r#"{{"type":"samples","experiment_id":null,"first_tick":{first_tick},"unix_ms":{unix_ms},"t_s":{},"u_v":{},"y":{},"y_hat":{},"r":{},"alarm":{}}}"#,
            col("0.005"),
            col("6.0"),
            col("1.5"),
            col("1.49"),
            col("0.01"),
            col("false")
        )
    }

    #[test]
    fn frames_are_classified() {
        assert_eq!(
            parse_frame(r#"{"type":"hello","version":"0.1","period_s":0.005}"#),
            Frame::Hello
        );
        assert_eq!(
            parse_frame(&samples_json(42, 1.7e12, 8)),
            Frame::Samples {
                first_tick: 42,
                len: 8,
                unix_ms: 1.7e12
            }
        );
        assert_eq!(
            parse_frame(r#"{"type":"gap","from_tick":8,"to_tick":23,"missed":16}"#),
            Frame::Gap {
                from_tick: 8,
                missed: 16
            }
        );
        // Event frames with fields that share a column's name but not its type.
        assert_eq!(
            parse_frame(r#"{"type":"alarm","alarm":true,"r":0.4,"tick":5,"y":{"a":1}}"#),
            Frame::Alarm
        );
        assert_eq!(
            parse_frame(r#"{"type":"experiment","id":3,"state":"running","first_tick":"x"}"#),
            Frame::Experiment
        );
        assert_eq!(parse_frame(r#"{"type":"pong"}"#), Frame::Other);
        assert_eq!(parse_frame("not json"), Frame::Invalid);
        assert_eq!(parse_frame(r#"{"no":"type"}"#), Frame::Invalid);
        assert_eq!(parse_frame(r#"{"type":"gap"}"#), Frame::Invalid);
        assert_eq!(
            parse_frame(r#"{"type":"samples","first_tick":1,"t_s":[1]}"#),
            Frame::Invalid
        );
        assert_eq!(
            parse_frame(r#"{"type":"samples","first_tick":1,"unix_ms":5,"t_s":[1,2],"y":[1]}"#),
            Frame::Invalid
        );
        assert_eq!(
            parse_frame(r#"{"type":"samples","first_tick":1,"unix_ms":5,"t_s":[]}"#),
            Frame::Samples {
                first_tick: 1,
                len: 0,
                unix_ms: 5.0
            }
        );
    }

    #[test]
    fn client_stats_count_everything() {
        let h = LatencyHistogram::new();
        let mut s = ClientStats::default();
        let t0 = 1.7e12;
        s.on_text(
            r#"{"type":"hello","version":"0.1","period_s":0.005}"#,
            t0,
            &h,
        );
        s.on_text(&samples_json(0, t0, 8), t0 + 40.0, &h);
        s.on_text(&samples_json(8, t0 + 40.0, 8), t0 + 82.5, &h);
        s.on_text(
            r#"{"type":"gap","from_tick":16,"to_tick":31,"missed":16}"#,
            t0 + 120.0,
            &h,
        );
        s.on_text(&samples_json(32, t0 + 160.0, 8), t0 + 200.0, &h);
        s.on_text(r#"{"type":"alarm","tick":3}"#, t0, &h);
        s.on_text(r#"{"type":"experiment","id":1}"#, t0, &h);
        s.on_text(r#"{"type":"whatever"}"#, t0, &h);
        s.on_text("garbage", t0, &h);
        s.on_binary();
        assert_eq!(
            s.frames,
            FrameCounts {
                total: 10,
                hello: 1,
                samples: 3,
                gap: 1,
                alarm: 1,
                experiment: 1,
                other: 1,
                invalid: 1,
                binary: 1
            }
        );
        assert_eq!(s.samples, 24);
        assert_eq!(s.continuity.lost(), 16);
        assert_eq!(s.continuity.unannounced(), 0);
        let l = h.summary().unwrap();
        assert_eq!(l.frames, 3);
        assert!(
            l.p50 >= 40.0 && l.p50 < 40.0 * (1.0 + 1.0 / 1024.0),
            "{}",
            l.p50
        );
        assert_eq!(l.max, 42.5);
    }

    // --- /proc ---

    #[test]
    fn stat_parsing() {
        let s = "1234 (my (odd) cmd) S 1 1234 1234 0 -1 4194304 100 0 0 0 157 42 0 0 20 0 4 0 1000 123456 789 18446744073709551615\n";
        assert_eq!(
            parse_proc_stat(s),
            Some(ProcCpu {
                utime: 157,
                stime: 42
            })
        );
        assert_eq!(parse_proc_stat(s).unwrap().total(), 199);
        assert_eq!(parse_proc_stat("1234 (x) S 1 2 3"), None);
        assert_eq!(parse_proc_stat("no parenthesis"), None);
        assert_eq!(parse_proc_stat("1 (x) S 1 1 1 0 -1 0 0 0 0 0 abc 4"), None);
    }

    #[test]
    fn stat_parsing_of_this_process() {
        // Burn some CPU so utime is likely > 0, then parse our own stat.
        let mut x = 0u64;
        for i in 0..20_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        std::hint::black_box(x);
        let s = std::fs::read_to_string("/proc/self/stat").unwrap();
        let cpu = parse_proc_stat(&s).expect("parse /proc/self/stat");
        let clk = std::process::Command::new("getconf")
            .arg("CLK_TCK")
            .output()
            .ok()
            .and_then(|o| parse_clk_tck(&String::from_utf8_lossy(&o.stdout)));
        if let Some(clk) = clk {
            assert!(clk >= 1);
            // Not more CPU than a generous bound of wall time since boot of this test.
            assert!(cpu.total() / clk < 3600 * 64);
        }
    }

    #[test]
    fn status_parsing() {
        let s = "Name:\tmotorlab\nVmPeak:\t  20000 kB\nVmRSS:\t   12345 kB\nThreads:\t4\n";
        assert_eq!(parse_vm_rss_kib(s), Some(12345));
        assert_eq!(parse_vm_rss_kib("Name:\tkthreadd\nThreads:\t1\n"), None);
        assert_eq!(parse_vm_rss_kib("VmRSS:\t12 MB\n"), None);
        let own = std::fs::read_to_string("/proc/self/status").unwrap();
        let rss = parse_vm_rss_kib(&own).expect("VmRSS of this process");
        assert!(rss > 0 && rss < 64 * 1024 * 1024, "{rss}");
    }

    #[test]
    fn limits_and_clk_tck_parsing() {
        let s = "Limit                     Soft Limit           Hard Limit           Units     \n\
                 Max cpu time              unlimited            unlimited            seconds   \n\
                 Max open files            1024                 524288               files     \n";
        assert_eq!(parse_max_open_files(s), Some(1024));
        assert_eq!(
            parse_max_open_files(
                "Max open files            unlimited            unlimited            files\n"
            ),
            Some(u64::MAX)
        );
        assert_eq!(parse_max_open_files("nothing"), None);
        let own = std::fs::read_to_string("/proc/self/limits").unwrap();
        assert!(parse_max_open_files(&own).unwrap() >= 3);
        assert_eq!(parse_clk_tck("100\n"), Some(100));
        assert_eq!(parse_clk_tck("0\n"), None);
        assert_eq!(parse_clk_tck("undefined\n"), None);
    }

    #[test]
    fn proc_sampler_figures() {
        let mut p = ProcSampler::new(7, 100);
        p.add(0.0, 1000, Some(10 * 1024));
        p.add(0.5, 1025, Some(30 * 1024)); // 25 ticks in 0.5 s = 50 %
        p.add(1.0, 1100, Some(20 * 1024)); // 75 ticks in 0.5 s = 150 %
        let s = p.summary();
        assert_eq!(s.samples, 3);
        assert!((s.cpu_percent_avg.unwrap() - 100.0).abs() < 1e-9);
        assert!((s.cpu_percent_peak.unwrap() - 150.0).abs() < 1e-9);
        assert_eq!(s.rss_start_mib, Some(10.0));
        assert_eq!(s.rss_peak_mib, Some(30.0));
        assert_eq!(s.rss_final_mib, Some(20.0));
        assert!(!s.exited);
        let mut q = ProcSampler::new(7, 100);
        q.add(0.0, 5, None);
        q.mark_exited();
        let s = q.summary();
        assert_eq!(
            (s.cpu_percent_avg, s.rss_peak_mib, s.exited),
            (None, None, true)
        );
    }

    // --- arguments and report ---

    #[test]
    fn validation_bounds() {
        assert!(validate("ws://127.0.0.1:8080/ws", 1, 0, 1.0, 5.0).is_ok());
        assert!(validate("ws://h/ws", 10_000, 10_000, 3600.0, 60.0).is_ok());
        assert!(validate("http://h/ws", 1, 0, 1.0, 5.0).is_err());
        assert!(
            validate("wss://h/ws", 1, 0, 1.0, 5.0)
                .unwrap_err()
                .contains("wss")
        );
        assert!(validate("ws://h/ws", 0, 0, 1.0, 5.0).is_err());
        assert!(validate("ws://h/ws", 10_001, 0, 1.0, 5.0).is_err());
        assert!(validate("ws://h/ws", 2, 3, 1.0, 5.0).is_err());
        assert!(validate("ws://h/ws", 2, 0, 0.0, 5.0).is_err());
        assert!(validate("ws://h/ws", 2, 0, 3600.5, 5.0).is_err());
        assert!(validate("ws://h/ws", 2, 0, f64::NAN, 5.0).is_err());
        assert!(validate("ws://h/ws", 2, 0, 1.0, 0.0).is_err());
    }

    #[test]
    fn report_aggregates_clients() {
        let h = LatencyHistogram::new();
        let mut a = ClientStats::default();
        a.on_text(&samples_json(0, 0.0, 8), 10.0, &h);
        a.on_text(&samples_json(16, 80.0, 8), 100.0, &h);
        let mut b = ClientStats::default();
        b.on_text(&samples_json(0, 0.0, 8), 30.0, &h);
        let ok = |stats: ClientStats, slow: bool, disconnect: Option<Disconnect>| ClientResult {
            slow,
            connect: ConnectOutcome::Connected { ms: 2.0 },
            stats,
            connected_s: 0.08,
            disconnect,
        };
        let results = vec![
            ok(a, false, None),
            ok(
                b,
                false,
                Some(Disconnect {
                    at_s: 1.5,
                    reason: "close 1008".into(),
                }),
            ),
            ok(
                ClientStats::default(),
                true,
                Some(Disconnect {
                    at_s: 0.7,
                    reason: "reset".into(),
                }),
            ),
            ClientResult {
                slow: false,
                connect: ConnectOutcome::Failed {
                    error: "refused".into(),
                },
                stats: ClientStats::default(),
                connected_s: 0.0,
                disconnect: None,
            },
        ];
        let params = RunParams {
            url: "ws://x/ws".into(),
            clients: 5,
            slow: 1,
            seconds: 2.0,
        };
        let r = Report::build(&params, 2.01, &results, 1, &h, None);
        assert_eq!(r.connect.connected, 3);
        assert_eq!(r.connect.failed, 2);
        assert_eq!(
            (r.connect.reading, r.connect.slow, r.connect.aborted),
            (2, 1, 1)
        );
        assert_eq!(
            r.connect.errors,
            vec![ErrorCount {
                error: "refused".into(),
                count: 1
            }]
        );
        assert_eq!(r.samples.total, 24);
        assert_eq!(
            (r.samples.per_client_min, r.samples.per_client_max),
            (Some(8), Some(16))
        );
        assert_eq!(r.lost.total, 8);
        assert_eq!(r.lost.per_client_max, 8);
        assert_eq!(r.lost.clients_with_loss, 1);
        assert_eq!(r.frames.samples, 3);
        let l = r.latency_ms.as_ref().unwrap();
        assert_eq!((l.frames, l.max, l.min), (3, 30.0, 10.0));
        assert_eq!(r.disconnects.reading.disconnected, 1);
        assert_eq!(r.disconnects.reading.first_s, Some(1.5));
        assert_eq!(r.disconnects.slow.clients, 1);
        assert_eq!(r.disconnects.slow.first_reason.as_deref(), Some("reset"));
        let text = r.to_text();
        assert!(
            text.contains("3 connected (2 reading, 1 slow), 2 failed"),
            "{text}"
        );
        assert!(text.contains("lost        8 samples"), "{text}");
        let v = serde_json::to_value(&r).unwrap();
        assert_eq!(v["lost"]["total"], 8);
        assert_eq!(v["daemon"], serde_json::Value::Null);
    }
}
