//! A full tick of the real-time loop — clock, commands, card, detector, rings,
//! statistics — neither allocates nor frees memory. A counting global allocator (this
//! binary only) counts every allocation and free made on the measuring thread while
//! the loop iterates with the simulated card (noise and quantization on).
#![allow(unsafe_code)]

mod util;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use motorlab_fdd::{Fault, Scenario, Target};
use motorlab_rt::{Command, ExperimentStart, LoopConfig, ManualClock, RtLoop};
use util::{engine, setup, sim};

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static CALLS: Cell<usize> = const { Cell::new(0) };
}

/// `System`, counting allocations and frees made on a thread with `COUNTING` set.
struct Counting;

fn note() {
    // try_with: thread-locals may already be torn down during thread exit.
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = CALLS.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: defers every call to `System` unchanged; the bookkeeping uses
// const-initialized thread-locals of `Cell`s, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations plus frees made by `f` on this thread.
fn heap_calls_in(f: impl FnOnce()) -> usize {
    CALLS.with(|c| c.set(0));
    COUNTING.with(|on| on.set(true));
    f();
    COUNTING.with(|on| on.set(false));
    CALLS.with(Cell::get)
}

#[test]
fn a_full_loop_tick_never_touches_the_heap() {
    let s = setup("paper.toml");
    let config = LoopConfig {
        voltage_v: 6.0,
        // Small rings, so the drop-and-count paths run too.
        sample_capacity: 64,
        event_capacity: 4,
        ..LoopConfig::default()
    };
    let clock = ManualClock::new();
    let late = clock.handle();
    let (mut lp, mut control) = RtLoop::new(engine(&s, sim(&s)), config, clock).unwrap();

    // An experiment with every kind of fault, compiled here (the control side).
    let mut schedule = Scenario::Intermittent.schedule();
    schedule.duration_s = 8.0;
    schedule.faults.push(Fault::Abrupt {
        target: Target::Actuator,
        start_s: 1.0,
        end_s: None,
        magnitude: 0.5,
    });
    let exp = ExperimentStart::new(1, &schedule, 0.005, 6.0).unwrap();
    let mut band = s.alarm;
    band.band.upper = 0.5;

    for _ in 0..10 {
        lp.run_one_iteration();
    }
    control
        .commands
        .send(Command::StartExperiment(exp))
        .unwrap();
    control.commands.send(Command::SetAlarm(band)).unwrap();
    control.commands.send(Command::ResetObserver).unwrap();
    control.commands.send(Command::SetVoltage(12.0)).unwrap(); // refused: an event

    let mut calls = 0;
    for k in 0..1800 {
        if k == 300 {
            late.delay_next_wake(12_000_000); // two periods missed
        }
        calls += heap_calls_in(|| {
            lp.run_one_iteration();
        });
    }
    let st = control.status.snapshot();
    assert_eq!(calls, 0, "the loop touched the heap {calls} times");
    // The paths the count covered really ran.
    assert_eq!(st.missed_periods, 2);
    assert!(st.sample_drops > 0 && st.event_drops > 0, "{st:?}");
    assert_eq!(st.experiment, None, "the experiment started and ended");
    assert!(lp.stop_reason().is_none());
    // The spent schedule came back to be freed here.
    control.commands.collect_garbage();
}
