//! The loop's settings: its pace, the real-time settings it asks the kernel for, and
//! the report of which of those took effect.
//!
//! Key decision: the real-time settings are asked for, not required. A loop whose
//! `SCHED_FIFO`, `mlockall` or CPU pinning was refused still runs, and says so in a
//! [`RealtimeReport`], so a laptop runs the same code as a tuned bench PC.

use serde::Serialize;

/// How the loop is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// One tick per period on absolute deadlines of the clock.
    Periodic,
    /// As fast as the CPU allows (the simulated card only: its time is the sample
    /// count). Never with `SCHED_FIFO`, which would starve the machine.
    FreeRunning,
    /// Periodic outside experiments, free-running inside them (the simulated card
    /// only): a daemon whose experiments finish in milliseconds. Inside an experiment
    /// the loop waits for room in the sample ring instead of dropping — its time is
    /// the sample count, so waiting changes no result, and every sample is recorded.
    Accelerated,
}

/// Real-time settings of the loop thread; each is tried, and the loop runs anyway
/// (reporting it) when the system does not permit it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RealtimeOptions {
    /// `SCHED_FIFO` priority (1..=99); `None` keeps the normal scheduler.
    pub priority: Option<i32>,
    /// `mlockall` so that no page fault can stall a tick.
    pub lock_memory: bool,
    /// Pin the loop thread to this CPU.
    pub cpu: Option<usize>,
}

/// How the loop runs.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopConfig {
    /// Pacing.
    pub pace: Pace,
    /// Real-time settings.
    pub realtime: RealtimeOptions,
    /// The deadman: this many consecutive missed periods (no punctual tick between
    /// them) stop the loop in the safe state.
    pub deadman_misses: u64,
    /// Over-speed trip on the measured speed (rad/s), independent of the observer.
    pub max_speed_rad_s: f64,
    /// The output voltage outside experiments at start-up (0 V: idle).
    pub voltage_v: f64,
    /// Stop (in the safe state) when an experiment ends.
    pub exit_after_experiment: bool,
    /// Stop (in the safe state) after this many loop ticks.
    pub stop_after_ticks: Option<u64>,
    /// Capacity of the sample ring.
    pub sample_capacity: usize,
    /// Capacity of the event ring.
    pub event_capacity: usize,
    /// Capacity of the command ring (and of the ring that returns spent schedules).
    pub command_capacity: usize,
    /// The loop tick of the first tick: 0 at start-up. A loop that replaces a stopped
    /// one (the daemon's re-arm) goes on from the old one's next tick, so that loop
    /// ticks stay unique and increasing for everyone who numbers samples by them.
    pub first_loop_tick: u64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            pace: Pace::Periodic,
            realtime: RealtimeOptions::default(),
            deadman_misses: 20,
            max_speed_rad_s: f64::INFINITY,
            voltage_v: 0.0,
            exit_after_experiment: false,
            stop_after_ticks: None,
            // 41 s at 200 Hz: a consumer can stall for a long time before a drop.
            sample_capacity: 8192,
            event_capacity: 1024,
            command_capacity: 64,
            first_loop_tick: 0,
        }
    }
}

/// Whether one real-time setting took effect.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "state", content = "detail", rename_all = "snake_case")]
pub enum Setting {
    /// Not asked for.
    NotRequested,
    /// In effect.
    Applied,
    /// Asked for, refused by the system (the loop runs without it).
    Failed(String),
}

/// What real-time settings took effect on the loop thread.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RealtimeReport {
    /// `SCHED_FIFO`.
    pub fifo: Setting,
    /// `mlockall`.
    pub memory_locked: Setting,
    /// CPU pinning.
    pub pinned: Setting,
}

impl RealtimeReport {
    /// Whether the loop runs with `SCHED_FIFO` and locked memory.
    pub fn is_realtime(&self) -> bool {
        self.fifo == Setting::Applied && self.memory_locked == Setting::Applied
    }

    /// One line per setting that was asked for and refused, for the caller to print
    /// once.
    pub fn warnings(&self) -> Vec<String> {
        [
            ("SCHED_FIFO", &self.fifo),
            ("mlockall", &self.memory_locked),
            ("CPU pinning", &self.pinned),
        ]
        .into_iter()
        .filter_map(|(name, s)| match s {
            Setting::Failed(why) => Some(format!(
                "real-time loop: {name} not in effect ({why}); running without it"
            )),
            _ => None,
        })
        .collect()
    }

    pub(crate) fn apply(options: &RealtimeOptions, pace: Pace) -> Self {
        let fifo = match (options.priority, pace) {
            (None, _) => Setting::NotRequested,
            (Some(_), Pace::FreeRunning | Pace::Accelerated) => {
                Setting::Failed("a free-running loop never runs SCHED_FIFO".to_string())
            }
            (Some(p), Pace::Periodic) if !(1..=99).contains(&p) => {
                Setting::Failed(format!("priority {p} is outside 1..=99"))
            }
            (Some(p), Pace::Periodic) => match crate::os::set_fifo(p) {
                Ok(()) => Setting::Applied,
                Err(e) => Setting::Failed(format!("priority {p}: {e}")),
            },
        };
        let memory_locked = if options.lock_memory {
            match crate::os::lock_memory(256 * 1024) {
                Ok(()) => Setting::Applied,
                Err(e) => Setting::Failed(e.to_string()),
            }
        } else {
            Setting::NotRequested
        };
        let pinned = match options.cpu {
            None => Setting::NotRequested,
            Some(cpu) => match crate::os::pin_to_cpu(cpu) {
                Ok(()) => Setting::Applied,
                Err(e) => Setting::Failed(format!("CPU {cpu}: {e}")),
            },
        };
        Self {
            fifo,
            memory_locked,
            pinned,
        }
    }
}
