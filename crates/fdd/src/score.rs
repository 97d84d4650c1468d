//! Scoring a run against its known fault schedule (PAPER.md, "Thresholds and decisions").
//!
//! - A fault (or each pulse of an intermittent one) is detected at the first tick at
//!   or after its start at which an alarm is raised — an episode that is active at that
//!   tick, whether it began there or was already running. The search ends at the end of
//!   the fault's window plus the settling allowance, so a much later unrelated alarm
//!   never counts as a detection.
//! - An alarm episode that begins outside every fault window (each extended by the
//!   settling allowance, to cover the residual's transient after a fault ends) is a
//!   false alarm.
//!
//! Both alarm kinds (residual and measurement-invalid) count: either one tells the
//! operator that something is wrong. Each detector is scored on its own episodes
//! plus the measurement-invalid ones ([`EpisodeLog::episodes_of`]): the band's
//! score is the paper's, whatever else runs beside it.

use serde::Serialize;

use crate::{Schedule, Side, Target, TickOutput, Transition, first_tick_at_or_after};

/// Which alarm an episode belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AlarmKind {
    /// The residual left the band.
    Residual,
    /// The measurement was NaN or infinite.
    MeasurementInvalid,
}

/// One alarm episode: from the tick that raised it to the tick that cleared it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AlarmEpisode {
    /// Which alarm.
    pub kind: AlarmKind,
    /// For residual alarms, the side of the sample that raised it.
    pub side: Option<Side>,
    /// The sequential detector's place in the list, or `None` for the band's and
    /// the measurement-invalid alarm.
    pub detector: Option<u8>,
    /// The raising tick.
    pub start_tick: u64,
    /// The clearing tick, or `None` while still raised.
    pub end_tick: Option<u64>,
}

impl AlarmEpisode {
    fn active_at(&self, k: u64) -> bool {
        self.start_tick <= k && self.end_tick.is_none_or(|e| k < e)
    }
}

/// Collects alarm episodes from tick outputs (outside the real-time step: it grows).
#[derive(Debug, Clone, Default)]
pub struct EpisodeLog {
    episodes: Vec<AlarmEpisode>,
    open_residual: Option<usize>,
    open_invalid: Option<usize>,
    sequential: Vec<AlarmEpisode>,
    open_sequential: [Option<usize>; 2 * crate::MAX_SEQUENTIAL],
}

impl EpisodeLog {
    /// An empty log.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records the transitions of one tick.
    pub fn record(&mut self, out: &TickOutput) {
        if let Some(t) = out.residual_event {
            Self::apply(
                &mut self.episodes,
                &mut self.open_residual,
                (AlarmKind::Residual, None),
                out.tick,
                t,
            );
        }
        if let Some(t) = out.invalid_event {
            Self::apply(
                &mut self.episodes,
                &mut self.open_invalid,
                (AlarmKind::MeasurementInvalid, None),
                out.tick,
                t,
            );
        }
        for e in out.sequential.events() {
            let slot = 2 * usize::from(e.index) + usize::from(e.side == Side::Lower);
            Self::apply(
                &mut self.sequential,
                &mut self.open_sequential[slot],
                (AlarmKind::Residual, Some(e.index)),
                out.tick,
                e.transition(),
            );
        }
    }

    fn apply(
        episodes: &mut Vec<AlarmEpisode>,
        open: &mut Option<usize>,
        (kind, detector): (AlarmKind, Option<u8>),
        tick: u64,
        t: Transition,
    ) {
        match t {
            Transition::Raised(side) => {
                *open = Some(episodes.len());
                episodes.push(AlarmEpisode {
                    kind,
                    side,
                    detector,
                    start_tick: tick,
                    end_tick: None,
                });
            }
            Transition::Cleared => {
                if let Some(i) = open.take() {
                    episodes[i].end_tick = Some(tick);
                }
            }
        }
    }

    /// The band's and the measurement-invalid alarm's episodes so far, in the
    /// order they were raised: the paper's alarms.
    pub fn episodes(&self) -> &[AlarmEpisode] {
        &self.episodes
    }

    /// The sequential detectors' episodes so far, in the order they were raised.
    pub fn sequential_episodes(&self) -> &[AlarmEpisode] {
        &self.sequential
    }

    /// What one detector is scored on: its residual episodes (`None`: the band's)
    /// and the measurement-invalid ones, in the order they were raised.
    pub fn episodes_of(&self, detector: Option<u8>) -> Vec<AlarmEpisode> {
        let Some(index) = detector else {
            return self.episodes.clone();
        };
        let mut all: Vec<AlarmEpisode> = self
            .episodes
            .iter()
            .filter(|e| e.kind == AlarmKind::MeasurementInvalid)
            .chain(self.sequential.iter().filter(|e| e.detector == Some(index)))
            .copied()
            .collect();
        all.sort_by_key(|e| e.start_tick);
        all
    }
}

/// Detection of one fault window (the fault, or one pulse).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WindowScore {
    /// Window start (s).
    pub start_s: f64,
    /// First tick time with an alarm raised, or `None` when missed.
    pub detected_at_s: Option<f64>,
    /// `detected_at_s - start_s`, or `None` when missed.
    pub delay_s: Option<f64>,
}

/// Detection of one scheduled fault.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaultScore {
    /// Fault kind.
    pub kind: &'static str,
    /// Sensor or actuator.
    pub target: Target,
    /// Onset (s); for an intermittent fault, its first pulse.
    pub start_s: f64,
    /// Detection of the onset, or `None` when missed.
    pub detected_at_s: Option<f64>,
    /// Delay from onset to detection, or `None` when missed.
    pub delay_s: Option<f64>,
    /// For an intermittent fault, each pulse in order of start.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pulses: Option<Vec<WindowScore>>,
}

/// The score of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Score {
    /// One entry per scheduled fault, in schedule order.
    pub faults: Vec<FaultScore>,
    /// Number of false alarms.
    pub false_alarms: usize,
    /// Start times of the false alarms (s).
    pub false_alarm_starts_s: Vec<f64>,
}

/// Scores `episodes` of a run of `schedule` at `period_s`; `settle_s` extends each
/// fault window for the residual's transient after the fault ends. The schedule should
/// be validated ([`Schedule::validate`]); an invalid one scores without panicking.
pub fn score(
    schedule: &Schedule,
    period_s: f64,
    episodes: &[AlarmEpisode],
    settle_s: f64,
) -> Score {
    let tick = |t: f64| first_tick_at_or_after(t, period_s);
    let settle_ticks = tick(settle_s);
    // [start, end + settle) per window, in ticks.
    let span = |w: &crate::Window| {
        let start = tick(w.start_s);
        let end = w
            .end_s
            .map_or(u64::MAX, |e| tick(e).saturating_add(settle_ticks));
        (start, end)
    };
    let detect = |w: &crate::Window| -> WindowScore {
        let (start, limit) = span(w);
        let first = episodes
            .iter()
            .filter_map(|e| {
                let k = e.start_tick.max(start);
                (k < limit && e.active_at(k)).then_some(k)
            })
            .min();
        let detected_at_s = first.map(|k| k as f64 * period_s);
        // A start on the tick grid (the usual case) gives the delay as a whole number
        // of ticks, free of the rounding noise of `k·Ts - start_s`.
        let on_grid = (start as f64 * period_s - w.start_s).abs() <= 1e-9 * period_s;
        let delay_s = first.map(|k| {
            if on_grid {
                (k - start) as f64 * period_s
            } else {
                k as f64 * period_s - w.start_s
            }
        });
        WindowScore {
            start_s: w.start_s,
            detected_at_s,
            delay_s,
        }
    };
    let faults = schedule
        .faults
        .iter()
        .map(|f| {
            let windows: Vec<WindowScore> = f.windows().iter().map(detect).collect();
            // Only an unvalidated intermittent fault has no window; it is never detected.
            let first = windows.first().copied().unwrap_or(WindowScore {
                start_s: f.start_s(),
                detected_at_s: None,
                delay_s: None,
            });
            FaultScore {
                kind: f.kind(),
                target: f.target(),
                start_s: first.start_s,
                detected_at_s: first.detected_at_s,
                delay_s: first.delay_s,
                pulses: matches!(f, crate::Fault::Intermittent { .. }).then_some(windows),
            }
        })
        .collect();
    let spans: Vec<(u64, u64)> = schedule
        .faults
        .iter()
        .flat_map(|f| f.windows())
        .map(|w| span(&w))
        .collect();
    let false_alarm_starts_s: Vec<f64> = episodes
        .iter()
        .filter(|e| {
            !spans
                .iter()
                .any(|&(s, l)| e.start_tick >= s && e.start_tick < l)
        })
        .map(|e| e.start_tick as f64 * period_s)
        .collect();
    Score {
        faults,
        false_alarms: false_alarm_starts_s.len(),
        false_alarm_starts_s,
    }
}
