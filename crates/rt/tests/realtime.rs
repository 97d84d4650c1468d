//! The real-time loop on the simulated card: the same residuals as the offline run,
//! deadlines and missed periods on a clock the test controls, commands, rings that
//! drop instead of waiting, and the safe state at every way the loop stops.

mod util;

use motorlab_daq::SimCard;
use motorlab_fdd::{
    AlarmSource, Detector, MotorDesign, Pole, PoleSpec, Scenario, Schedule, Side, Transition,
};
use motorlab_rt::{
    Command, Control, Event, EventKind, ExperimentStart, LoopConfig, ManualClock, MonotonicClock,
    Pace, RealtimeOptions, Rejection, RtLoop, Sample, Setting, StopReason, run_unpaced,
};
use util::{Cue, ScriptedCard, engine, quiet_sim_config, setup, sim};

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

const TS_NS: u64 = 5_000_000;

fn drain_samples(control: &mut Control) -> Vec<Sample> {
    let mut v = Vec::new();
    while let Ok(s) = control.samples.pop() {
        v.push(s);
    }
    v
}

fn drain_events(control: &mut Control) -> Vec<Event> {
    let mut v = Vec::new();
    while let Ok(e) = control.events.pop() {
        v.push(e);
    }
    v
}

fn start(id: u64, schedule: &Schedule) -> Command {
    Command::StartExperiment(ExperimentStart::new(id, schedule, 0.005, 6.0).unwrap())
}

fn manual_loop(
    card: ScriptedCard,
    config: LoopConfig,
) -> (
    RtLoop<ScriptedCard, ManualClock>,
    Control,
    motorlab_rt::ManualClockHandle,
) {
    let s = setup("paper.toml");
    let clock = ManualClock::new();
    let handle = clock.handle();
    let (lp, control) = RtLoop::new(engine(&s, card), config, clock).unwrap();
    (lp, control, handle)
}

fn paper_card(cue: Option<(u64, Cue)>) -> ScriptedCard {
    ScriptedCard::new(sim(&setup("paper.toml")), cue)
}

// The loop thread, free-running on the simulated card, computes exactly what the
// offline `simulate` path computes: same residual bits, same alarm ticks.
#[test]
fn the_loop_thread_reproduces_the_offline_run_bit_for_bit() {
    let s = setup("paper.toml");
    for scenario in [Scenario::Abrupt, Scenario::SensorFailure] {
        let schedule = scenario.schedule();
        let mut offline = Vec::new();
        let mut e = engine(&s, sim(&s));
        run_unpaced(&mut e, &schedule, 6.0, |o| offline.push(*o)).unwrap();

        let config = LoopConfig {
            pace: Pace::FreeRunning,
            exit_after_experiment: true,
            sample_capacity: offline.len() + 16,
            ..LoopConfig::default()
        };
        let (lp, mut control) = RtLoop::new(engine(&s, sim(&s)), config, MonotonicClock).unwrap();
        control.commands.send(start(7, &schedule)).unwrap();
        let exit = lp.spawn().unwrap().join();
        assert_eq!(exit.reason, StopReason::ExperimentDone);
        assert_eq!(exit.engine.card().output_v(), 0.0, "ends at 0 V");

        let online = drain_samples(&mut control);
        assert_eq!(online.len(), offline.len(), "{scenario:?}");
        for (a, b) in online.iter().zip(&offline) {
            assert_eq!(a.experiment, Some(7));
            assert_eq!(
                a.out.r.to_bits(),
                b.r.to_bits(),
                "{scenario:?} tick {}",
                b.tick
            );
            assert_eq!(a.out.alarm(), b.alarm(), "{scenario:?} tick {}", b.tick);
        }
        let first_alarm = drain_events(&mut control)
            .into_iter()
            .find_map(|e| match e.kind {
                EventKind::Alarm {
                    transition: Transition::Raised(_),
                    t_s,
                    ..
                } => Some(t_s),
                _ => None,
            });
        // The paper's faults start at 3 s; both are seen at their first tick.
        assert_eq!(first_alarm, Some(3.0), "{scenario:?}");
    }
}

// On a clock that wakes exactly on time, one tick per period, no lateness.
#[test]
fn a_periodic_loop_ticks_on_its_deadlines() {
    let (mut lp, mut control, clock) = manual_loop(paper_card(None), LoopConfig::default());
    for _ in 0..100 {
        assert!(lp.run_one_iteration().is_none());
    }
    // The first tick runs at once (t = 0), the 100th at 99 periods.
    assert_eq!(clock.now_ns(), 99 * TS_NS);
    let samples = drain_samples(&mut control);
    assert_eq!(samples.len(), 100);
    assert!(
        samples
            .iter()
            .enumerate()
            .all(|(i, s)| s.loop_tick == i as u64 && !s.late())
    );
    let st = control.status.snapshot();
    assert_eq!((st.ticks, st.missed_periods, st.late_ticks), (100, 0, 0));
    assert_eq!(st.latency.max_ns, 0);
}

// A wake-up 2.5 periods late skips the two instants that passed, marks the sample,
// counts it, and stays on the deadline grid; the simulated motor moved on meanwhile.
#[test]
fn missed_periods_are_skipped_counted_and_marked_late() {
    let cfg = quiet_sim_config(&setup("paper.toml"));
    let card = || ScriptedCard::new(SimCard::new(cfg.clone()).unwrap(), None);

    let config = LoopConfig {
        voltage_v: 6.0,
        ..LoopConfig::default()
    };
    let (mut reference, mut ref_control, _) = manual_loop(card(), config.clone());
    for _ in 0..40 {
        reference.run_one_iteration();
    }
    let reference = drain_samples(&mut ref_control);

    let (mut lp, mut control, clock) = manual_loop(card(), config);
    for _ in 0..20 {
        lp.run_one_iteration();
    }
    clock.delay_next_wake(TS_NS * 5 / 2);
    for _ in 0..18 {
        lp.run_one_iteration();
    }
    let samples = drain_samples(&mut control);
    let late = &samples[20];
    assert_eq!(late.loop_tick, 22, "ticks 20 and 21 were skipped");
    assert_eq!(late.missed_before, 2);
    assert!(late.late());
    assert_eq!(late.latency_ns, TS_NS / 2 + 2 * TS_NS);
    assert_eq!(late.out.tick, 22, "the detector's time moved on too");
    // Back on the grid: the next deadline is tick 23's.
    assert_eq!(samples[21].loop_tick, 23);
    assert!(!samples[21].late());
    assert_eq!(clock.now_ns(), 39 * TS_NS);
    // Without noise, the motor is exactly where it is in a run that missed nothing.
    for s in &samples[20..] {
        let r = &reference[s.loop_tick as usize];
        assert_eq!(s.measured_rad_s, r.measured_rad_s, "tick {}", s.loop_tick);
    }
    let st = control.status.snapshot();
    assert_eq!((st.missed_periods, st.late_ticks, st.ticks), (2, 1, 38));
}

// Consecutive misses beyond the deadman's limit stop the loop at 0 V and say why.
#[test]
fn the_deadman_stops_the_loop_at_zero_volts() {
    let config = LoopConfig {
        voltage_v: 6.0,
        deadman_misses: 5,
        ..LoopConfig::default()
    };
    let (mut lp, mut control, clock) = manual_loop(paper_card(None), config);
    for _ in 0..10 {
        assert!(lp.run_one_iteration().is_none());
    }
    assert_eq!(lp.engine().card().inner.output_v(), 6.0);
    // Every wake-up now 1.5 periods late: one period missed per tick, no punctual
    // tick in between.
    clock.delay_every_wake(TS_NS * 3 / 2);
    let mut n = 0;
    let reason = loop {
        n += 1;
        assert!(n < 20, "the deadman never fired");
        if let Some(r) = lp.run_one_iteration() {
            break r.clone();
        }
    };
    assert_eq!(
        reason,
        StopReason::Deadman {
            missed: 5,
            limit: 5
        }
    );
    assert_eq!(lp.engine().card().inner.output_v(), 0.0);
    assert_eq!(lp.engine().card().writes.last(), Some(&0.0));
    let stopped = drain_events(&mut control).into_iter().any(|e| {
        matches!(
            e.kind,
            EventKind::Stopped {
                reason: StopReason::Deadman { .. },
                safe_state: None
            }
        )
    });
    assert!(stopped, "a Stopped event says why");
    assert!(control.status.snapshot().stop.unwrap().contains("deadman"));
    // A stopped loop stays stopped.
    assert!(lp.run_one_iteration().is_some());
}

// A card that fails mid-run: the loop stops, reports the card's error, and the last
// thing written is 0 V.
#[test]
fn a_card_error_stops_the_loop_at_zero_volts() {
    let config = LoopConfig {
        voltage_v: 6.0,
        ..LoopConfig::default()
    };
    let (mut lp, _control, _) = manual_loop(paper_card(Some((50, Cue::Fail))), config);
    let reason = (0..100)
        .find_map(|_| lp.run_one_iteration().cloned())
        .unwrap();
    match &reason {
        StopReason::Card { loop_tick, error } => {
            assert_eq!(*loop_tick, 50);
            assert!(error.to_string().contains("comedi_data_read"));
        }
        other => panic!("{other:?}"),
    }
    assert!(reason.to_string().contains("output set to 0 V"));
    let card = lp.engine().card();
    assert_eq!(card.writes.len(), 51, "50 ticks, then the safe state");
    assert_eq!(card.writes.last(), Some(&0.0));
    assert_eq!(card.inner.output_v(), 0.0);
}

// A panic inside the tick does not take the loop thread down with the motor running.
#[test]
fn a_panic_inside_the_tick_stops_the_loop_at_zero_volts() {
    let s = setup("paper.toml");
    let config = LoopConfig {
        voltage_v: 6.0,
        pace: Pace::FreeRunning,
        ..LoopConfig::default()
    };
    let card = ScriptedCard::new(sim(&s), Some((30, Cue::Panic)));
    let (lp, _control) = RtLoop::new(engine(&s, card), config, MonotonicClock).unwrap();
    let exit = lp.spawn().unwrap().join();
    match &exit.reason {
        StopReason::Panic { loop_tick, message } => {
            assert_eq!(*loop_tick, 30);
            assert!(message.contains("driver bug at read 30"));
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(exit.safe_state, None);
    assert_eq!(exit.engine.card().writes.last(), Some(&0.0));
    assert_eq!(exit.engine.card().inner.output_v(), 0.0);
}

// The over-speed trip looks at the measured speed, not the observer: once the motor
// exceeds the limit nothing more than 0 V is written.
#[test]
fn over_speed_trips_to_zero_volts_before_writing() {
    let config = LoopConfig {
        voltage_v: 6.0,
        max_speed_rad_s: 2.0,
        ..LoopConfig::default()
    };
    let (mut lp, _control, _) = manual_loop(paper_card(None), config);
    let reason = (0..1000)
        .find_map(|_| lp.run_one_iteration().cloned())
        .unwrap();
    let StopReason::OverSpeed {
        speed_rad_s,
        limit_rad_s,
        loop_tick,
    } = reason
    else {
        panic!("{reason:?}")
    };
    assert!(speed_rad_s > 2.0 && limit_rad_s == 2.0);
    let card = lp.engine().card();
    // Every tick before the trip wrote 6 V; the trip tick wrote only the 0 V.
    assert_eq!(card.writes.len() as u64, loop_tick + 1);
    assert!(card.writes[..loop_tick as usize].iter().all(|&v| v == 6.0));
    assert_eq!(card.writes.last(), Some(&0.0));
}

// Shutdown, and a control side that went away, both end at 0 V.
#[test]
fn shutdown_and_a_vanished_controller_end_at_zero_volts() {
    let config = LoopConfig {
        voltage_v: 6.0,
        ..LoopConfig::default()
    };
    let (mut lp, mut control, _) = manual_loop(paper_card(None), config.clone());
    for _ in 0..10 {
        lp.run_one_iteration();
    }
    control.commands.send(Command::Shutdown).unwrap();
    assert_eq!(lp.run_one_iteration(), Some(&StopReason::Shutdown));
    assert_eq!(lp.engine().card().inner.output_v(), 0.0);
    // The command side sees the loop is gone.
    drop(lp);
    assert!(control.commands.send(Command::ResetObserver).is_err());

    let (mut lp, control, _) = manual_loop(paper_card(None), config.clone());
    drop(control);
    let reason = (0..200).find_map(|_| lp.run_one_iteration().cloned());
    assert_eq!(reason, Some(StopReason::ControlGone));
    assert_eq!(lp.engine().card().inner.output_v(), 0.0);

    // Also while every tick is late: the loop tick then advances by two each time,
    // and here runs over odd numbers only.
    let config = LoopConfig {
        deadman_misses: u64::MAX,
        ..config
    };
    let (mut lp, control, clock) = manual_loop(paper_card(None), config);
    lp.run_one_iteration();
    lp.run_one_iteration();
    clock.delay_every_wake(TS_NS * 3 / 2);
    drop(control);
    let reason = (0..200).find_map(|_| lp.run_one_iteration().cloned());
    assert_eq!(reason, Some(StopReason::ControlGone));
    assert_eq!(lp.engine().card().inner.output_v(), 0.0);
}

// An experiment runs its schedule from t = 0 at its voltage, then the loop returns to
// the voltage outside experiments; events mark both ends.
#[test]
fn an_experiment_runs_then_the_loop_returns_to_monitoring() {
    let config = LoopConfig {
        voltage_v: 3.0,
        sample_capacity: 4096,
        ..LoopConfig::default()
    };
    let (mut lp, mut control, _) = manual_loop(paper_card(None), config);
    for _ in 0..5 {
        lp.run_one_iteration();
    }
    let mut schedule = Scenario::Abrupt.schedule();
    schedule.duration_s = 4.0;
    control.commands.send(start(1, &schedule)).unwrap();
    for _ in 0..900 {
        assert!(lp.run_one_iteration().is_none());
    }
    let samples = drain_samples(&mut control);
    let in_exp: Vec<&Sample> = samples.iter().filter(|s| s.experiment == Some(1)).collect();
    assert_eq!(in_exp.len(), 800);
    assert_eq!(in_exp[0].out.tick, 0);
    assert_eq!(in_exp[0].loop_tick, 5);
    assert!(in_exp.iter().all(|s| s.out.u_applied == 6.0));
    let after = samples.iter().rev().take(95);
    assert!(
        after
            .clone()
            .all(|s| s.experiment.is_none() && s.out.u_applied == 3.0)
    );
    assert_eq!(lp.engine().card().inner.output_v(), 3.0);

    let events = drain_events(&mut control);
    let kinds: Vec<&EventKind> = events.iter().map(|e| &e.kind).collect();
    assert!(matches!(kinds[0], EventKind::ExperimentStarted { id: 1 }));
    assert!(kinds.iter().any(|k| matches!(
        k,
        EventKind::Alarm { source: AlarmSource::Band, transition: Transition::Raised(Some(Side::Upper)), experiment: Some(1), t_s, .. } if *t_s == 3.0
    )));
    assert!(
        kinds
            .iter()
            .any(|k| matches!(k, EventKind::ExperimentFinished { id: 1, ticks: 800 }))
    );
    assert_eq!(control.status.snapshot().experiment, None);
}

// Stop ends an experiment early; a second start while one runs, and a voltage the
// card cannot output, are refused with a reason and change nothing.
#[test]
fn commands_stop_refuse_and_retune() {
    let config = LoopConfig {
        voltage_v: 0.0,
        ..LoopConfig::default()
    };
    let (mut lp, mut control, _) = manual_loop(paper_card(None), config);
    let schedule = Scenario::Abrupt.schedule();
    control.commands.send(start(1, &schedule)).unwrap();
    control.commands.send(start(2, &schedule)).unwrap();
    control.commands.send(Command::SetVoltage(12.0)).unwrap();
    for _ in 0..10 {
        lp.run_one_iteration();
    }
    assert_eq!(control.status.snapshot().experiment, Some(1));
    let mut band = setup("paper.toml").alarm;
    band.band.upper = 5.0;
    control.commands.send(Command::SetAlarm(band)).unwrap();
    control.commands.send(Command::StopExperiment).unwrap();
    lp.run_one_iteration();
    assert_eq!(lp.engine().detector().alarm_config().band.upper, 5.0);
    assert_eq!(lp.engine().card().inner.output_v(), 0.0, "back to idle");
    let events: Vec<EventKind> = drain_events(&mut control)
        .into_iter()
        .map(|e| e.kind)
        .collect();
    assert!(events.contains(&EventKind::Rejected(Rejection::Busy { id: 2, running: 1 })));
    assert!(events.iter().any(|e| matches!(e, EventKind::Rejected(Rejection::Voltage { voltage_v, .. }) if *voltage_v == 12.0)));
    assert!(events.contains(&EventKind::ExperimentStopped { id: 1, ticks: 10 }));
    assert_eq!(control.status.snapshot().experiment, None);
}

// Defence in depth (issue 12): an experiment whose voltage plus actuator fault would
// leave the card's range is refused when it is started, before anything is written,
// and the loop keeps running; on main the card refused 11 V mid-run and the loop
// stopped.
#[test]
fn an_experiment_commanding_outside_the_range_is_refused_and_the_loop_runs_on() {
    let (mut lp, mut control, _) = manual_loop(paper_card(None), LoopConfig::default());
    let schedule = Schedule {
        duration_s: 2.0,
        voltage_v: None,
        faults: vec![motorlab_fdd::Fault::Abrupt {
            target: motorlab_fdd::Target::Actuator,
            start_s: 0.5,
            end_s: None,
            magnitude: 5.0,
        }],
    };
    let start = ExperimentStart::new(1, &schedule, 0.005, 6.0).unwrap();
    assert_eq!((start.command.max_v, start.command.max_t_s), (11.0, 0.5));
    control
        .commands
        .send(Command::StartExperiment(start))
        .unwrap();
    for _ in 0..200 {
        assert!(lp.run_one_iteration().is_none(), "the loop stopped");
    }
    let events: Vec<EventKind> = drain_events(&mut control)
        .into_iter()
        .map(|e| e.kind)
        .collect();
    assert!(
        events.iter().any(|e| matches!(e, EventKind::Rejected(Rejection::Output { id: 1, voltage_v, t_s, .. }) if *voltage_v == 11.0 && *t_s == 0.5)),
        "{events:?}"
    );
    assert_eq!(control.status.snapshot().experiment, None);
    assert!(lp.stop_reason().is_none());
}

// A consumer that never reads: samples beyond the ring's capacity are dropped and
// counted, and the loop keeps ticking at full pace.
#[test]
fn a_slow_consumer_loses_samples_not_ticks() {
    let config = LoopConfig {
        sample_capacity: 16,
        ..LoopConfig::default()
    };
    let (mut lp, mut control, clock) = manual_loop(paper_card(None), config);
    for _ in 0..100 {
        assert!(lp.run_one_iteration().is_none());
    }
    assert_eq!(clock.now_ns(), 99 * TS_NS, "no tick waited");
    let st = control.status.snapshot();
    assert_eq!((st.ticks, st.sample_drops), (100, 84));
    let kept = drain_samples(&mut control);
    assert_eq!(kept.len(), 16);
    assert_eq!(
        kept[0].loop_tick, 0,
        "the oldest are kept, the newest dropped"
    );
}

// On the real clock, with the real-time settings asked for: the loop runs whether or
// not the system grants them, reports which it got (exactly what this process's
// capabilities and limits allow: as root, SCHED_FIFO must be applied), and stops
// on its tick limit.
#[test]
fn real_time_settings_are_tried_and_reported() {
    let s = setup("paper.toml");
    let config = LoopConfig {
        realtime: RealtimeOptions {
            priority: Some(10),
            lock_memory: false,
            cpu: Some(0),
        },
        stop_after_ticks: Some(20),
        deadman_misses: 1000,
        ..LoopConfig::default()
    };
    let mut e = engine(&s, sim(&s));
    // 1 ms keeps this test short; the loop's period is the detector's.
    let poles = PoleSpec::S(vec![Pole::Real(-15.0), Pole::Real(-115.0)]);
    let design = MotorDesign::new(s.config.motor, 0.001, &poles).unwrap();
    *e.detector_mut() = Detector::new(&design.observer, s.alarm);
    let (lp, control) = RtLoop::new(e, config, MonotonicClock).unwrap();
    let running = lp.spawn().unwrap();
    let report = running.realtime.clone();
    use motorlab_testkit::privileges::{may_run_fifo, may_run_on_cpu};
    for (name, setting, granted) in [
        ("SCHED_FIFO", &report.fifo, may_run_fifo(10)),
        ("CPU 0", &report.pinned, may_run_on_cpu(0)),
    ] {
        if granted {
            assert_eq!(*setting, Setting::Applied, "{name} is allowed here");
        } else {
            assert!(matches!(setting, Setting::Failed(_)), "{name}: {setting:?}");
        }
    }
    assert_eq!(report.memory_locked, Setting::NotRequested);
    if let Setting::Failed(why) = &report.fifo {
        assert!(
            report
                .warnings()
                .iter()
                .any(|w| w.contains("SCHED_FIFO") && w.contains(why))
        );
    }
    let exit = running.join();
    assert_eq!(exit.reason, StopReason::TickLimit);
    let st = control.status.snapshot();
    assert_eq!(st.ticks + st.missed_periods, 20);
    assert_eq!(st.latency.count, st.ticks);
    assert_eq!(st.realtime, Some(report));
}

// An experiment starts from rest: started while the simulated motor runs and its
// noise has moved on, it still computes exactly what the offline run computes.
#[test]
fn an_experiment_started_mid_run_is_the_offline_run() {
    let s = setup("paper.toml");
    let schedule = Scenario::Abrupt.schedule();
    let mut offline = Vec::new();
    let mut e = engine(&s, sim(&s));
    run_unpaced(&mut e, &schedule, 6.0, |o| offline.push(*o)).unwrap();

    let config = LoopConfig {
        voltage_v: 6.0,
        sample_capacity: 4096,
        ..LoopConfig::default()
    };
    let (mut lp, mut control, _) = manual_loop(paper_card(None), config);
    for _ in 0..300 {
        lp.run_one_iteration();
    }
    assert!(
        lp.engine().card().inner.speed_rad_s() > 4.0,
        "the motor runs"
    );
    drain_samples(&mut control);
    control.commands.send(start(1, &schedule)).unwrap();
    for _ in 0..offline.len() {
        lp.run_one_iteration();
    }
    let online: Vec<Sample> = drain_samples(&mut control)
        .into_iter()
        .filter(|x| x.experiment == Some(1))
        .collect();
    assert_eq!(online.len(), offline.len());
    for (a, b) in online.iter().zip(&offline) {
        assert_eq!(a.out.r.to_bits(), b.r.to_bits(), "tick {}", b.tick);
    }
}

// Accelerated: experiments run as fast as their consumer takes the samples, and not
// one is dropped however small the ring; outside them the loop keeps its period.
#[test]
fn an_accelerated_experiment_loses_no_sample_to_a_slow_consumer() {
    let s = setup("paper.toml");
    let schedule = Scenario::Abrupt.schedule();
    let mut offline = Vec::new();
    let mut e = engine(&s, sim(&s));
    run_unpaced(&mut e, &schedule, 6.0, |o| offline.push(*o)).unwrap();

    let config = LoopConfig {
        pace: Pace::Accelerated,
        exit_after_experiment: true,
        sample_capacity: 32,
        ..LoopConfig::default()
    };
    let waits = Arc::new(AtomicU64::new(0));
    let clock = CountingClock(Arc::clone(&waits));
    let (lp, mut control) = RtLoop::new(engine(&s, sim(&s)), config, clock).unwrap();
    control.commands.send(start(5, &schedule)).unwrap();
    let started = std::time::Instant::now();
    let running = lp.spawn().unwrap();
    let mut got = Vec::new();
    while !running.is_finished() || control.samples.slots() > 0 {
        match control.samples.pop() {
            Ok(x) => got.push(x),
            // A slow consumer: it naps whenever the ring is empty.
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(1)),
        }
        assert!(started.elapsed().as_secs() < 20, "bounded");
    }
    let exit = running.join();
    assert_eq!(exit.reason, StopReason::ExperimentDone);
    let exp: Vec<&Sample> = got.iter().filter(|x| x.experiment == Some(5)).collect();
    assert_eq!(exp.len(), offline.len(), "every experiment sample arrived");
    for (a, b) in exp.iter().zip(&offline) {
        assert_eq!(a.out.r.to_bits(), b.r.to_bits(), "tick {}", b.tick);
    }
    assert_eq!(control.status.snapshot().sample_drops, 0);
    // Unpaced: the 2,000 ticks waited for no deadline. (The one wait is the first
    // tick's, taken before the loop read the command that starts the experiment.)
    assert_eq!(waits.load(Ordering::Relaxed), 1);
}

/// The monotonic clock, counting the deadlines slept for.
struct CountingClock(Arc<AtomicU64>);

impl motorlab_rt::Clock for CountingClock {
    fn now_ns(&self) -> u64 {
        MonotonicClock.now_ns()
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        self.0.fetch_add(1, Ordering::Relaxed);
        MonotonicClock.sleep_until_ns(deadline_ns);
    }
}
