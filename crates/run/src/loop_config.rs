//! The real-time loop's settings from a configuration.
//!
//! Key decision: the loop starts at the monitoring voltage only when
//! `[monitor] autostart` says so, else idle at 0 V; callers that must start idle
//! whatever the file says (a re-arm) or run a fixed voltage (`loop-bench`) override
//! the field, and take every other setting from here.

use motorlab_config::{PaceSetting, Setup};
use motorlab_rt::{LoopConfig, Pace, RealtimeOptions};

/// The loop settings of `setup`: pace, real-time options, deadman, over-speed trip
/// and start voltage; the ring capacities are the loop's defaults.
pub fn loop_config(setup: &Setup) -> LoopConfig {
    let l = &setup.config.loop_;
    LoopConfig {
        pace: match l.pace {
            PaceSetting::Periodic => Pace::Periodic,
            PaceSetting::Free => Pace::Accelerated,
        },
        realtime: RealtimeOptions {
            priority: l.priority,
            lock_memory: l.lock_memory,
            cpu: l.cpu,
        },
        deadman_misses: l.deadman_misses,
        max_speed_rad_s: l.max_speed_rad_s.unwrap_or(f64::INFINITY),
        voltage_v: if setup.config.monitor.autostart {
            l.voltage_v
        } else {
            0.0
        },
        ..LoopConfig::default()
    }
}
