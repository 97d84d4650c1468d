//! A full tick of the real-time loop — clock, commands, card, detector, rings,
//! statistics — neither allocates nor frees memory, and neither does a tick on which
//! the card fails: a saturated input, and every error either card (the simulated one,
//! and the Comedi one on the emulated PCI-6229) can return at a tick, up to the loop's
//! stop and its safe-state write. A counting global allocator (this binary only)
//! counts every allocation and free made on the measuring thread while the loop
//! iterates.

mod pci6229;
mod util;

use comedi_emu::{Board, EmulatedDevice, Plant};
use motorlab_daq::{
    AnalogInput, AnalogOutput, CardInfo, Channels, Daq, DaqError, ErrorKind, SimCard, VoltRange,
};
use motorlab_fdd::{Detector, Fault, Scenario, Target};
use motorlab_rt::{
    Command, Control, Engine, ExperimentStart, LoopConfig, ManualClock, RtLoop, StopReason,
};
use motorlab_testkit::{Count, CountingAllocator, heap_calls_in, is_installed};
use pci6229::{bench, comedi_card};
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

// config/default.toml's CUSUM and ramp GLR beside the band: their raises and
// clearings are published as the band's are, and a tick with them touches the
// heap no more than one without.
#[test]
fn a_loop_tick_with_the_default_detectors_never_touches_the_heap() {
    assert!(is_installed(), "the counting allocator counts");
    let s = setup("default.toml");
    assert_eq!(s.detectors.len(), 2, "config/default.toml's detectors");
    let engine = engine(&s, sim(&s));
    let config = LoopConfig {
        voltage_v: 6.0,
        // Room for every event of the run, to count the detectors' below.
        event_capacity: 256,
        ..LoopConfig::default()
    };
    let (mut lp, mut control) = RtLoop::new(engine, config, ManualClock::new()).unwrap();
    for _ in 0..10 {
        lp.run_one_iteration();
    }
    let exp = ExperimentStart::new(1, &Scenario::Intermittent.schedule(), 0.005, 6.0).unwrap();
    control
        .commands
        .send(Command::StartExperiment(exp))
        .unwrap();
    let calls = heap_calls_over(&mut lp, 2100);
    assert_eq!(calls, 0, "the loop touched the heap {calls} times");
    assert!(lp.stop_reason().is_none(), "{:?}", lp.stop_reason());
    let mut sequential = 0;
    while let Ok(e) = control.events.pop() {
        if let motorlab_rt::EventKind::Alarm {
            source: motorlab_fdd::AlarmSource::Sequential { .. },
            ..
        } = e.kind
        {
            sequential += 1;
        }
    }
    // Three pulses, each raised and cleared by each of the two detectors.
    assert!(sequential >= 12, "{sequential} sequential alarm events");
    control.commands.collect_garbage();
}

/// Heap calls made by `iterations` loop iterations, each measured on its own.
fn heap_calls_over<D: Daq>(lp: &mut RtLoop<D, ManualClock>, iterations: usize) -> usize {
    (0..iterations)
        .map(|_| {
            heap_calls_in(Count::HeapCalls, || {
                lp.run_one_iteration();
            })
        })
        .sum()
}

/// A loop at 6 V on `card`, its observer and band from paper.toml, converting the
/// tachogenerator's volts with `tach_v_per_rad_s`.
fn loop_on<D: Daq>(card: D, tach_v_per_rad_s: f64) -> (RtLoop<D, ManualClock>, Control) {
    let s = setup("paper.toml");
    let engine = Engine::new(
        card,
        Detector::new(&s.design.observer, s.alarm),
        Channels::default(),
        tach_v_per_rad_s,
    );
    let config = LoopConfig {
        voltage_v: 6.0,
        ..LoopConfig::default()
    };
    RtLoop::new(engine, config, ManualClock::new()).unwrap()
}

// The simulated tachogenerator at four times paper.toml's gain: the motor's steady
// 5.3 rad/s at 6 V would be 21 V, so the input saturates within the first second.
// Both of the card's saturation checks run: the quantized one and the unquantized one.
#[test]
fn a_saturated_input_never_touches_the_heap() {
    assert!(is_installed(), "the counting allocator counts");
    for quantize in [true, false] {
        let mut cfg = util::quiet_sim_config(&setup("paper.toml"));
        cfg.tach_v_per_rad_s = 4.0;
        cfg.quantize = quantize;
        let (mut lp, _control) = loop_on(SimCard::new(cfg).unwrap(), 4.0);
        for _ in 0..10 {
            lp.run_one_iteration();
        }
        let mut calls = 0;
        let mut saturated = 0;
        for _ in 0..400 {
            calls += heap_calls_in(Count::HeapCalls, || {
                lp.run_one_iteration();
            });
            saturated += usize::from(lp.engine().measured_rad_s().is_nan());
        }
        assert!(lp.stop_reason().is_none(), "{:?}", lp.stop_reason());
        assert!(
            saturated > 100,
            "quantize {quantize}: {saturated} saturated readings"
        );
        assert_eq!(calls, 0, "quantize {quantize}: {calls} heap calls");
    }
}

// The emulated ADC at the end of its scale: the Comedi card's saturation path.
#[test]
fn a_saturated_comedi_input_never_touches_the_heap() {
    struct Overdriven;
    impl Plant for Overdriven {
        fn write(&mut self, _channel: u32, _volts: f64) {}
        fn read(&mut self, _channel: u32, _aref: u32) -> f64 {
            12.0
        }
    }
    let dev = EmulatedDevice::new(Board::pci6229());
    dev.set_plant(Overdriven);
    let (mut lp, _control) = loop_on(comedi_card(&dev), 1.0);
    for _ in 0..10 {
        lp.run_one_iteration();
    }
    let calls = heap_calls_over(&mut lp, 200);
    assert!(lp.stop_reason().is_none(), "{:?}", lp.stop_reason());
    assert!(lp.engine().measured_rad_s().is_nan(), "the input saturated");
    assert_eq!(calls, 0, "{calls} heap calls");
}

/// How [`Miswired`] goes wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Miswiring {
    /// Reads an input the card does not have.
    Input,
    /// Writes an output the card does not have.
    Output,
    /// Writes 25 V more than commanded: outside every output range.
    Volts,
}

/// A real card driven wrongly from its `at`-th read (0-based) on, so that the card's
/// own error paths run mid-run: what a wrong channel or a runaway command would do.
/// The safe state's 0 V goes through the same wiring, so it fails too.
struct Miswired<D> {
    inner: D,
    reads: u64,
    at: u64,
    how: Miswiring,
}

impl<D> Miswired<D> {
    fn new(inner: D, at: u64, how: Miswiring) -> Self {
        Self {
            inner,
            reads: 0,
            at,
            how,
        }
    }

    fn tripped(&self, how: Miswiring) -> bool {
        self.how == how && self.reads > self.at
    }
}

impl<D: Daq> Daq for Miswired<D> {
    fn info(&self) -> CardInfo {
        self.inner.info()
    }
    fn input_range(&self, c: AnalogInput) -> Result<VoltRange, DaqError> {
        self.inner.input_range(c)
    }
    fn output_range(&self, c: AnalogOutput) -> Result<VoltRange, DaqError> {
        self.inner.output_range(c)
    }
    fn output_channels(&self) -> &[AnalogOutput] {
        self.inner.output_channels()
    }
    fn read_volts(&mut self, c: AnalogInput) -> Result<f64, DaqError> {
        self.reads += 1;
        let c = if self.tripped(Miswiring::Input) {
            AnalogInput(c.0 + 7)
        } else {
            c
        };
        self.inner.read_volts(c)
    }
    fn write_volts(&mut self, c: AnalogOutput, v: f64) -> Result<(), DaqError> {
        if self.tripped(Miswiring::Output) {
            self.inner.write_volts(AnalogOutput(c.0 + 7), v)
        } else if self.tripped(Miswiring::Volts) {
            self.inner.write_volts(c, v + 25.0)
        } else {
            self.inner.write_volts(c, v)
        }
    }
    fn missed_periods(&mut self, periods: u64) {
        self.inner.missed_periods(periods);
    }
}

/// Runs `lp` until it stops, at most 100 iterations, measuring each: the heap calls,
/// the card error it stopped on, and the safe-state write's error, if any.
fn heap_calls_until_card_stop<D: Daq>(
    mut lp: RtLoop<D, ManualClock>,
) -> (usize, ErrorKind, Option<ErrorKind>) {
    let mut calls = 0;
    for _ in 0..100 {
        calls += heap_calls_in(Count::HeapCalls, || {
            lp.run_one_iteration();
        });
        if lp.stop_reason().is_some() {
            break;
        }
    }
    let exit = lp.into_exit();
    let StopReason::Card { error, .. } = &exit.reason else {
        panic!("stopped on {:?}", exit.reason)
    };
    (calls, error.kind, exit.safe_state.map(|e| e.kind))
}

// The simulated card's errors at a tick: a wrong input channel, a wrong output channel,
// a command outside the output range; each stops the loop, and the safe state's 0 V
// fails the same way.
#[test]
fn a_failing_simulated_card_stops_the_loop_without_touching_the_heap() {
    let s = setup("paper.toml");
    for (how, kind) in [
        (Miswiring::Input, ErrorKind::InvalidChannel),
        (Miswiring::Output, ErrorKind::InvalidChannel),
        (Miswiring::Volts, ErrorKind::OutOfRange),
    ] {
        let (lp, _control) = loop_on(Miswired::new(sim(&s), 20, how), 1.0);
        let (calls, error, safe_state) = heap_calls_until_card_stop(lp);
        assert_eq!(error, kind, "{how:?}");
        let safe_kind = (how != Miswiring::Input).then_some(kind);
        assert_eq!(safe_state, safe_kind, "{how:?}");
        assert_eq!(calls, 0, "{how:?}: {calls} heap calls");
    }
}

// The Comedi card's errors at a tick, through the unmodified libcomedi on the emulated
// PCI-6229: a failed read, a failed write, a device busy or gone (the safe state then
// fails too), and the wrong channels and the out-of-range command of the simulated
// card's test.
#[test]
fn a_failing_comedi_card_stops_the_loop_without_touching_the_heap() {
    use comedi_emu::Fault;
    let injected = [
        (Fault::ReadError(libc::EIO), ErrorKind::Io, None),
        (Fault::WriteError(libc::EIO), ErrorKind::Io, None),
        (Fault::Busy, ErrorKind::Busy, Some(ErrorKind::Busy)),
        (Fault::Gone, ErrorKind::NotFound, Some(ErrorKind::NotFound)),
    ];
    for (fault, kind, safe_kind) in injected {
        let dev = bench();
        let (mut lp, _control) = loop_on(comedi_card(&dev), 1.0);
        for _ in 0..20 {
            lp.run_one_iteration();
        }
        dev.inject(fault);
        let (calls, error, safe_state) = heap_calls_until_card_stop(lp);
        assert_eq!((error, safe_state), (kind, safe_kind), "{fault:?}");
        assert_eq!(calls, 0, "{fault:?}: {calls} heap calls");
        dev.clear_faults();
    }
    for (how, kind) in [
        (Miswiring::Input, ErrorKind::InvalidChannel),
        (Miswiring::Output, ErrorKind::InvalidChannel),
        (Miswiring::Volts, ErrorKind::OutOfRange),
    ] {
        let dev = bench();
        let (lp, _control) = loop_on(Miswired::new(comedi_card(&dev), 20, how), 1.0);
        let (calls, error, safe_state) = heap_calls_until_card_stop(lp);
        assert_eq!(error, kind, "{how:?}");
        let safe_kind = (how != Miswiring::Input).then_some(kind);
        assert_eq!(safe_state, safe_kind, "{how:?}");
        assert_eq!(calls, 0, "{how:?}: {calls} heap calls");
    }
}
