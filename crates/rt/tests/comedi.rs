//! The real-time loop on the emulated NI PCI-6229, under the unmodified system
//! libcomedi, with the simulated motor behind the card (AO0 → motor → tachogenerator
//! → AI0): the paper's abrupt fault in a real-time 10 s run at 200 Hz, the same alarms
//! as on the simulated card, and 0 V at every way the loop stops.

mod pci6229;
mod util;

use comedi_emu::{EmulatedDevice, Fault};
use motorlab_daq::{Card, Daq};
use motorlab_fdd::{Scenario, Transition};
use motorlab_rt::{
    Command, Control, Engine, EventKind, ExperimentStart, LoopConfig, ManualClock, MonotonicClock,
    Pace, RtLoop, StopReason, run_unpaced,
};
use pci6229::{ZERO_RAW, bench, comedi_card};
use util::{Cue, ScriptedCard, engine, setup, sim};

const SIX_VOLTS_RAW: u32 = 52428;

fn start(id: u64, scenario: Scenario) -> Command {
    Command::StartExperiment(ExperimentStart::new(id, &scenario.schedule(), 0.005, 6.0).unwrap())
}

fn alarm_transitions(control: &mut Control) -> Vec<(u64, Transition)> {
    let mut v = Vec::new();
    while let Ok(e) = control.events.pop() {
        if let EventKind::Alarm {
            tick, transition, ..
        } = e.kind
        {
            v.push((tick, transition));
        }
    }
    v
}

// The acceptance run: the full loop, paced in real time for the paper's 10 s at
// 200 Hz on the emulated card, detects the abrupt fault at its first tick, as the
// simulated card does, and leaves 0 V on the motor.
#[test]
fn ten_real_seconds_at_200_hz_on_the_emulated_card_detect_the_abrupt_fault() {
    let s = setup("paper.toml");
    let mut offline = motorlab_fdd::EpisodeLog::new();
    let mut e = engine(&s, sim(&s));
    run_unpaced(&mut e, &Scenario::Abrupt.schedule(), 6.0, |o| {
        offline.record(o)
    })
    .unwrap();
    let sim_detected = offline.episodes()[0].start_tick;

    let dev = bench();
    let config = LoopConfig {
        pace: Pace::Periodic,
        exit_after_experiment: true,
        // A shared test machine may stall: measure, do not abort.
        deadman_misses: 1_000_000,
        ..LoopConfig::default()
    };
    let card = comedi_card(&dev);
    let outputs = card.output_channels().len() as u64;
    let (lp, mut control) = RtLoop::new(engine(&s, card), config, MonotonicClock).unwrap();
    control.commands.send(start(1, Scenario::Abrupt)).unwrap();
    let writes_before = dev.counters().writes;
    let started = std::time::Instant::now();
    let running = lp.spawn().unwrap();
    let mut samples = Vec::new();
    while !running.is_finished() {
        std::thread::sleep(std::time::Duration::from_millis(20));
        while let Ok(x) = control.samples.pop() {
            samples.push(x);
        }
    }
    let exit = running.join();
    while let Ok(x) = control.samples.pop() {
        samples.push(x);
    }
    let elapsed = started.elapsed().as_secs_f64();
    assert_eq!(exit.reason, StopReason::ExperimentDone);
    assert!(elapsed >= 9.99, "paced in real time: {elapsed} s");
    assert_eq!(dev.ao_raw(0), Some(ZERO_RAW), "0 V after the run");
    assert!(samples.iter().any(|x| x.out.u_applied == 6.0));
    let st = control.status.snapshot();
    // Every one of the run's 2000 instants was either ticked or counted missed (a
    // loaded machine), and the card saw one output write per tick, plus the 0 V of
    // the safe state on each of its outputs.
    assert_eq!(samples.len() as u64 + st.missed_periods, 2000, "{st:?}");
    assert_eq!(
        dev.counters().writes - writes_before,
        samples.len() as u64 + outputs,
        "one write per tick, then 0 V on each of the {outputs} outputs"
    );

    let raised = alarm_transitions(&mut control)
        .into_iter()
        .find_map(|(tick, t)| matches!(t, Transition::Raised(_)).then_some(tick))
        .expect("the abrupt fault raised an alarm");
    assert_eq!(sim_detected, 600);
    if st.missed_periods == 0 {
        assert_eq!(raised, sim_detected, "exactly as on the simulated card");
    } else {
        // A missed sample instant can only be where the fault started.
        assert!(raised <= sim_detected + 1, "within one tick: {raised}");
    }
}

// Free-running, the emulated card and the simulated card give the same alarms for all
// of the paper's runs; the residuals differ only by the card's 16-bit conversions.
#[test]
fn the_emulated_card_raises_the_alarms_of_the_simulated_card() {
    let s = setup("paper.toml");
    for scenario in Scenario::ALL {
        let schedule = scenario.schedule();
        let mut offline = Vec::new();
        let mut e = engine(&s, sim(&s));
        run_unpaced(&mut e, &schedule, 6.0, |o| offline.push(*o)).unwrap();

        let dev = bench();
        let config = LoopConfig {
            pace: Pace::FreeRunning,
            exit_after_experiment: true,
            sample_capacity: offline.len() + 16,
            ..LoopConfig::default()
        };
        let (lp, mut control) =
            RtLoop::new(engine(&s, comedi_card(&dev)), config, MonotonicClock).unwrap();
        control.commands.send(start(1, scenario)).unwrap();
        let exit = lp.spawn().unwrap().join();
        assert_eq!(exit.reason, StopReason::ExperimentDone, "{scenario:?}");
        let mut online = Vec::new();
        while let Ok(x) = control.samples.pop() {
            online.push(x);
        }
        assert_eq!(online.len(), offline.len(), "{scenario:?}");
        let mut worst: f64 = 0.0;
        for (a, b) in online.iter().zip(&offline) {
            assert_eq!(a.out.alarm(), b.alarm(), "{scenario:?} tick {}", b.tick);
            if b.r.is_finite() {
                worst = worst.max((a.out.r - b.r).abs());
            }
        }
        assert!(worst < 2e-3, "{scenario:?}: residuals differ by {worst}");
        assert_eq!(dev.ao_raw(0), Some(ZERO_RAW), "{scenario:?}");
    }
}

fn manual(
    dev: &EmulatedDevice,
    config: LoopConfig,
) -> (
    RtLoop<Card, ManualClock>,
    Control,
    motorlab_rt::ManualClockHandle,
) {
    let s = setup("paper.toml");
    let clock = ManualClock::new();
    let handle = clock.handle();
    let (lp, control) = RtLoop::new(engine(&s, comedi_card(dev)), config, clock).unwrap();
    (lp, control, handle)
}

fn running_at_six_volts() -> LoopConfig {
    LoopConfig {
        voltage_v: 6.0,
        ..LoopConfig::default()
    }
}

fn run_until_stop<D: Daq, C: motorlab_rt::Clock>(
    lp: &mut RtLoop<D, C>,
    limit: usize,
) -> StopReason {
    (0..limit)
        .find_map(|_| lp.run_one_iteration().cloned())
        .expect("the loop did not stop")
}

#[test]
fn shutdown_leaves_zero_volts_on_the_pci6229() {
    let dev = bench();
    let (mut lp, mut control, _) = manual(&dev, running_at_six_volts());
    for _ in 0..20 {
        lp.run_one_iteration();
    }
    assert_eq!(dev.ao_raw(0), Some(SIX_VOLTS_RAW));
    control.commands.send(Command::Shutdown).unwrap();
    assert_eq!(run_until_stop(&mut lp, 2), StopReason::Shutdown);
    assert_eq!(dev.ao_raw(0), Some(ZERO_RAW));
}

#[test]
fn the_deadman_leaves_zero_volts_on_the_pci6229() {
    let dev = bench();
    let config = LoopConfig {
        deadman_misses: 3,
        ..running_at_six_volts()
    };
    let (mut lp, _control, clock) = manual(&dev, config);
    for _ in 0..20 {
        lp.run_one_iteration();
    }
    clock.delay_next_wake(4 * 5_000_000);
    assert!(matches!(
        run_until_stop(&mut lp, 2),
        StopReason::Deadman {
            missed: 4,
            limit: 3
        }
    ));
    assert_eq!(dev.ao_raw(0), Some(ZERO_RAW));
}

#[test]
fn a_read_error_leaves_zero_volts_on_the_pci6229() {
    let dev = bench();
    let (mut lp, _control, _) = manual(&dev, running_at_six_volts());
    for _ in 0..20 {
        lp.run_one_iteration();
    }
    dev.inject(Fault::ReadError(5));
    let reason = run_until_stop(&mut lp, 2);
    let StopReason::Card { error, loop_tick } = &reason else {
        panic!("{reason:?}")
    };
    assert_eq!(*loop_tick, 20);
    assert!(
        error.to_string().contains("comedi_data_read") && error.to_string().contains("errno 5"),
        "{error}"
    );
    assert_eq!(dev.ao_raw(0), Some(ZERO_RAW));
}

// A card that vanished cannot be driven to 0 V; the loop says so instead of hiding it.
#[test]
fn a_vanished_card_is_reported_with_the_failed_safe_state() {
    let dev = bench();
    let (mut lp, mut control, _) = manual(&dev, running_at_six_volts());
    for _ in 0..20 {
        lp.run_one_iteration();
    }
    dev.inject(Fault::Gone);
    let reason = run_until_stop(&mut lp, 2);
    assert!(
        matches!(&reason, StopReason::Card { error, .. } if error.kind == motorlab_daq::ErrorKind::NotFound),
        "{reason:?}"
    );
    let stopped = std::iter::from_fn(|| control.events.pop().ok())
        .find_map(|e| match e.kind {
            EventKind::Stopped { safe_state, .. } => Some(safe_state),
            _ => None,
        })
        .unwrap();
    let safe_state = stopped.expect("the 0 V write failed and says so");
    assert!(
        safe_state.to_string().contains("comedi_data_write"),
        "{safe_state}"
    );
    let exit = lp.into_exit();
    assert!(exit.safe_state.is_some());
}

#[test]
fn over_speed_leaves_zero_volts_on_the_pci6229() {
    let dev = bench();
    let config = LoopConfig {
        max_speed_rad_s: 2.0,
        ..running_at_six_volts()
    };
    let (mut lp, _control, _) = manual(&dev, config);
    assert!(matches!(
        run_until_stop(&mut lp, 1000),
        StopReason::OverSpeed { .. }
    ));
    assert_eq!(dev.ao_raw(0), Some(ZERO_RAW));
}

#[test]
fn a_panic_inside_the_tick_leaves_zero_volts_on_the_pci6229() {
    let s = setup("paper.toml");
    let dev = bench();
    let card = ScriptedCard::new(comedi_card(&dev), Some((20, Cue::Panic)));
    let (mut lp, _control) = RtLoop::new(
        Engine::new(
            card,
            motorlab_fdd::Detector::new(&s.design.observer, s.alarm),
            motorlab_daq::Channels::default(),
            1.0,
        ),
        running_at_six_volts(),
        ManualClock::new(),
    )
    .unwrap();
    assert!(matches!(
        run_until_stop(&mut lp, 100),
        StopReason::Panic { loop_tick: 20, .. }
    ));
    assert_eq!(dev.ao_raw(0), Some(ZERO_RAW));
}

#[test]
fn an_experiments_end_leaves_zero_volts_when_the_loop_stops_there() {
    let dev = bench();
    let config = LoopConfig {
        exit_after_experiment: true,
        ..LoopConfig::default()
    };
    let (mut lp, mut control, _) = manual(&dev, config);
    control
        .commands
        .send(start(3, Scenario::FaultFree))
        .unwrap();
    for _ in 0..100 {
        lp.run_one_iteration();
    }
    assert_eq!(
        dev.ao_raw(0),
        Some(SIX_VOLTS_RAW),
        "6 V during the experiment"
    );
    assert_eq!(run_until_stop(&mut lp, 2000), StopReason::ExperimentDone);
    assert_eq!(dev.ao_raw(0), Some(ZERO_RAW));
}
