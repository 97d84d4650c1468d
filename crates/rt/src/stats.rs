//! What the loop tells the outside world, readable at any time from any thread:
//! counters and histograms in atomics, so the tick records with a few relaxed
//! `fetch_add`s and never allocates or locks. Reading a [`StatusSnapshot`] allocates,
//! on the reader's thread.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use serde::Serialize;

use crate::messages::StopReason;
use crate::settings::RealtimeReport;

/// Histogram bins of 1 µs; times from 2 ms up share the last bin (the exact maximum
/// is kept apart).
pub const HISTOGRAM_BINS: usize = 2001;

/// A histogram of durations in 1 µs bins.
#[derive(Debug)]
pub struct Histogram {
    bins: Box<[AtomicU64]>,
    max_ns: AtomicU64,
    sum_ns: AtomicU64,
    count: AtomicU64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            bins: (0..HISTOGRAM_BINS).map(|_| AtomicU64::new(0)).collect(),
            max_ns: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
            count: AtomicU64::new(0),
        }
    }
}

impl Histogram {
    /// Records one duration.
    #[inline]
    pub fn record(&self, ns: u64) {
        let bin = ((ns / 1000) as usize).min(HISTOGRAM_BINS - 1);
        self.bins[bin].fetch_add(1, Ordering::Relaxed);
        self.max_ns.fetch_max(ns, Ordering::Relaxed);
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
    }

    /// Percentiles and extremes so far.
    pub fn summary(&self) -> HistogramSummary {
        let counts: Vec<u64> = self
            .bins
            .iter()
            .map(|b| b.load(Ordering::Relaxed))
            .collect();
        let count: u64 = counts.iter().sum();
        let max_ns = self.max_ns.load(Ordering::Relaxed);
        // A percentile is the upper edge of the bin it falls in (never optimistic),
        // but never above the exact maximum.
        let pct = |p: f64| -> u64 {
            if count == 0 {
                return 0;
            }
            let rank = ((p * count as f64).ceil() as u64).clamp(1, count);
            let mut seen = 0;
            for (i, c) in counts.iter().enumerate() {
                seen += c;
                if seen >= rank {
                    // The last bin is open-ended: its only honest bound is the maximum.
                    if i == HISTOGRAM_BINS - 1 {
                        return max_ns;
                    }
                    return ((i as u64 + 1) * 1000).min(max_ns);
                }
            }
            max_ns
        };
        let sum = self.sum_ns.load(Ordering::Relaxed);
        HistogramSummary {
            count,
            mean_ns: sum.checked_div(count).unwrap_or(0),
            p50_ns: pct(0.50),
            p99_ns: pct(0.99),
            p999_ns: pct(0.999),
            max_ns,
        }
    }

    /// The count in each 1 µs bin (the last bin holds everything from 2 ms).
    pub fn bins(&self) -> Vec<u64> {
        self.bins
            .iter()
            .map(|b| b.load(Ordering::Relaxed))
            .collect()
    }
}

/// Percentiles of a [`Histogram`] (ns; percentiles to 1 µs resolution).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct HistogramSummary {
    /// Number of durations recorded.
    pub count: u64,
    /// Mean.
    pub mean_ns: u64,
    /// Median.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Largest.
    pub max_ns: u64,
}

/// The loop's live status, shared between the loop thread and everyone else.
#[derive(Debug, Default)]
pub struct LoopStatus {
    /// Wake-up latency: how long after its deadline each tick started.
    pub latency: Histogram,
    /// Compute time: from wake-up to the end of the tick, card I/O included.
    pub compute: Histogram,
    ticks: AtomicU64,
    loop_tick: AtomicU64,
    missed_periods: AtomicU64,
    late_ticks: AtomicU64,
    sample_drops: AtomicU64,
    event_drops: AtomicU64,
    rt_frees: AtomicU64,
    output_v: AtomicU64,
    speed_rad_s: AtomicU64,
    experiment: AtomicU64,
    running: AtomicBool,
    pub(crate) realtime: OnceLock<RealtimeReport>,
    pub(crate) stop: OnceLock<StopReason>,
}

/// A copy of [`LoopStatus`] at one moment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatusSnapshot {
    /// Whether the loop is running.
    pub running: bool,
    /// Ticks executed.
    pub ticks: u64,
    /// The next tick's index since the loop started, skipped periods included.
    pub loop_tick: u64,
    /// Sample instants skipped because the loop was late.
    pub missed_periods: u64,
    /// Ticks that started one or more periods late (overruns).
    pub late_ticks: u64,
    /// Samples dropped because their consumer was behind.
    pub sample_drops: u64,
    /// Events dropped because their consumer was behind.
    pub event_drops: u64,
    /// Fault schedules the loop had to free itself (the return ring was full).
    pub rt_frees: u64,
    /// The commanded output voltage after the last tick (V).
    pub output_v: f64,
    /// The measured speed at the last tick (rad/s).
    pub speed_rad_s: f64,
    /// The experiment running, if any.
    pub experiment: Option<u64>,
    /// Wake-up latency.
    pub latency: HistogramSummary,
    /// Compute time per tick.
    pub compute: HistogramSummary,
    /// What real-time settings took effect (once the thread started).
    pub realtime: Option<RealtimeReport>,
    /// Why the loop stopped, once it has, in words.
    pub stop: Option<String>,
}

impl LoopStatus {
    /// A copy of everything now.
    pub fn snapshot(&self) -> StatusSnapshot {
        let experiment = self.experiment.load(Ordering::Relaxed);
        StatusSnapshot {
            running: self.running.load(Ordering::Relaxed),
            ticks: self.ticks.load(Ordering::Relaxed),
            loop_tick: self.loop_tick.load(Ordering::Relaxed),
            missed_periods: self.missed_periods.load(Ordering::Relaxed),
            late_ticks: self.late_ticks.load(Ordering::Relaxed),
            sample_drops: self.sample_drops.load(Ordering::Relaxed),
            event_drops: self.event_drops.load(Ordering::Relaxed),
            rt_frees: self.rt_frees.load(Ordering::Relaxed),
            output_v: f64::from_bits(self.output_v.load(Ordering::Relaxed)),
            speed_rad_s: f64::from_bits(self.speed_rad_s.load(Ordering::Relaxed)),
            experiment: experiment.checked_sub(1),
            latency: self.latency.summary(),
            compute: self.compute.summary(),
            realtime: self.realtime.get().cloned(),
            stop: self.stop.get().map(|r| r.to_string()),
        }
    }

    /// Why the loop stopped, once it has.
    pub fn stop_reason(&self) -> Option<&StopReason> {
        self.stop.get()
    }

    /// What real-time settings took effect.
    pub fn realtime(&self) -> Option<&RealtimeReport> {
        self.realtime.get()
    }

    pub(crate) fn set_running(&self, running: bool) {
        self.running.store(running, Ordering::Relaxed);
    }

    #[inline]
    pub(crate) fn tick_done(&self, next_loop_tick: u64, output_v: f64, speed_rad_s: f64) {
        self.ticks.fetch_add(1, Ordering::Relaxed);
        self.loop_tick.store(next_loop_tick, Ordering::Relaxed);
        self.output_v.store(output_v.to_bits(), Ordering::Relaxed);
        self.speed_rad_s
            .store(speed_rad_s.to_bits(), Ordering::Relaxed);
    }

    pub(crate) fn set_loop_tick(&self, loop_tick: u64) {
        self.loop_tick.store(loop_tick, Ordering::Relaxed);
    }

    #[inline]
    pub(crate) fn missed(&self, periods: u64) {
        self.missed_periods.fetch_add(periods, Ordering::Relaxed);
        self.late_ticks.fetch_add(1, Ordering::Relaxed);
    }

    #[inline]
    pub(crate) fn sample_dropped(&self) {
        self.sample_drops.fetch_add(1, Ordering::Relaxed);
    }

    #[inline]
    pub(crate) fn event_dropped(&self) {
        self.event_drops.fetch_add(1, Ordering::Relaxed);
    }

    #[inline]
    pub(crate) fn freed_on_rt(&self) {
        self.rt_frees.fetch_add(1, Ordering::Relaxed);
    }

    #[inline]
    pub(crate) fn set_output_v(&self, v: f64) {
        self.output_v.store(v.to_bits(), Ordering::Relaxed);
    }

    #[inline]
    pub(crate) fn set_experiment(&self, id: Option<u64>) {
        self.experiment
            .store(id.map_or(0, |i| i + 1), Ordering::Relaxed);
    }
}
