//! A full tick of the real-time loop — clock, commands, card, detector, rings,
//! statistics — neither allocates nor frees memory. A counting global allocator (this
//! binary only) counts every allocation and free made on the measuring thread while
//! the loop iterates with the simulated card (noise and quantization on).

mod util;

use motorlab_fdd::{Fault, Scenario, Target};
use motorlab_rt::{Command, ExperimentStart, LoopConfig, ManualClock, RtLoop};
use motorlab_testkit::{Count, CountingAllocator, heap_calls_in, is_installed};
use util::{engine, setup, sim};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn a_full_loop_tick_never_touches_the_heap() {
    assert!(is_installed(), "the counting allocator counts");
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
    // One that would command 11 V: refused at its start (issue 12), counted too.
    let mut too_much = schedule.clone();
    too_much.faults.push(Fault::Abrupt {
        target: Target::Actuator,
        start_s: 2.0,
        end_s: None,
        magnitude: 4.5,
    });
    let refused = ExperimentStart::new(2, &too_much, 0.005, 6.0).unwrap();
    let mut band = s.alarm;
    band.band.upper = 0.5;

    for _ in 0..10 {
        lp.run_one_iteration();
    }
    control
        .commands
        .send(Command::StartExperiment(refused))
        .unwrap();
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
        calls += heap_calls_in(Count::HeapCalls, || {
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
    let first = control.events.pop().map(|e| e.kind);
    assert!(
        matches!(
            first,
            Ok(motorlab_rt::EventKind::Rejected(
                motorlab_rt::Rejection::Output { id: 2, .. }
            ))
        ),
        "{first:?}"
    );
    // The spent schedule came back to be freed here.
    control.commands.collect_garbage();
}
