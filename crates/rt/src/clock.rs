//! Time for the loop: one monotonic clock, in nanoseconds, behind a trait so that
//! tests drive the loop with a clock they control.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// A monotonic clock the loop reads and sleeps on.
pub trait Clock: Send {
    /// Nanoseconds since an arbitrary fixed origin; never goes back.
    fn now_ns(&self) -> u64;

    /// Sleeps until `now_ns() >= deadline_ns` (an absolute deadline, so a late wake-up
    /// never pushes the following deadlines back).
    fn sleep_until_ns(&mut self, deadline_ns: u64);
}

/// `CLOCK_MONOTONIC`, slept on with `clock_nanosleep(TIMER_ABSTIME)`.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        crate::os::monotonic_now_ns()
    }

    #[inline]
    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        crate::os::sleep_until_monotonic_ns(deadline_ns);
    }
}

/// A clock that only moves when slept on or told to, for deterministic tests.
///
/// `sleep_until_ns` jumps to the deadline, plus a one-off extra delay if one was set
/// with [`ManualClockHandle::delay_next_wake`] (a late wake-up, as a preempted thread
/// would see). Lock- and allocation-free, so it can stand in for the real clock in the
/// allocation test.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    shared: Arc<Shared>,
}

#[derive(Debug, Default)]
struct Shared {
    now_ns: AtomicU64,
    extra_ns: AtomicU64,
    per_tick_ns: AtomicU64,
}

/// Controls a [`ManualClock`] from outside the loop.
#[derive(Debug, Clone)]
pub struct ManualClockHandle {
    shared: Arc<Shared>,
}

impl ManualClock {
    /// A clock at 0 ns.
    pub fn new() -> Self {
        Self::default()
    }

    /// A handle to move it from a test.
    pub fn handle(&self) -> ManualClockHandle {
        ManualClockHandle {
            shared: Arc::clone(&self.shared),
        }
    }
}

impl ManualClockHandle {
    /// The next wake-up comes `ns` after its deadline.
    pub fn delay_next_wake(&self, ns: u64) {
        self.shared.extra_ns.store(ns, Ordering::Relaxed);
    }

    /// Every wake-up from now on comes `ns` after its deadline (0 to stop).
    pub fn delay_every_wake(&self, ns: u64) {
        self.shared.per_tick_ns.store(ns, Ordering::Relaxed);
    }

    /// Moves the clock forward by `ns`.
    pub fn advance(&self, ns: u64) {
        self.shared.now_ns.fetch_add(ns, Ordering::Relaxed);
    }

    /// The clock's time.
    pub fn now_ns(&self) -> u64 {
        self.shared.now_ns.load(Ordering::Relaxed)
    }
}

impl Clock for ManualClock {
    fn now_ns(&self) -> u64 {
        self.shared.now_ns.load(Ordering::Relaxed)
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        let late = self.shared.extra_ns.swap(0, Ordering::Relaxed)
            + self.shared.per_tick_ns.load(Ordering::Relaxed);
        let now = self.shared.now_ns.load(Ordering::Relaxed);
        self.shared
            .now_ns
            .store(now.max(deadline_ns) + late, Ordering::Relaxed);
    }
}
