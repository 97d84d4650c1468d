//! The real-time loop: a thread that owns the card and the detector and runs one
//! [`Engine`] tick per period on absolute deadlines.
//!
//! Everything that crosses the thread boundary goes through lock-free
//! single-producer single-consumer rings ([`rtrb`]): commands in, samples and events
//! out, and spent fault schedules back (so the thread never frees memory either).
//! When an outgoing ring is full the item is dropped and counted; the tick never
//! waits. Status lives in atomics ([`LoopStatus`]).
//!
//! Every way the loop stops — shutdown, the control side vanishing, a tick limit, the
//! end of an experiment when asked to stop then, the deadman on missed deadlines, a
//! card error, an over-speed trip, a panic inside the tick — goes through one path
//! that drives the output to 0 V before anything else.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::{fmt, io, thread};

use motorlab_daq::{Daq, DaqError, VoltRange};
use motorlab_fdd::{
    AlarmConfig, AlarmKind, CommandRange, FaultInjector, OutputLimits, Schedule, ScheduleError,
    TickOutput, Transition,
};
use rtrb::{Consumer, Producer, RingBuffer};
use serde::Serialize;

use crate::clock::Clock;
use crate::engine::{Engine, TickError};
use crate::start::PrepareError;
use crate::stats::LoopStatus;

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

/// A command to the loop.
#[derive(Debug)]
pub enum Command {
    /// Start an experiment now (rejected while one runs).
    StartExperiment(ExperimentStart),
    /// Stop the running experiment; the output returns to the voltage outside
    /// experiments.
    StopExperiment,
    /// The output voltage outside experiments (0 V: idle). During an experiment it
    /// takes effect when the experiment ends.
    SetVoltage(f64),
    /// New alarm settings, live.
    SetAlarm(AlarmConfig),
    /// Put the observer's estimate back to rest.
    ResetObserver,
    /// Stop the loop in the safe state.
    Shutdown,
}

/// An experiment, compiled on the control side so that the loop only moves it.
#[derive(Debug)]
pub struct ExperimentStart {
    /// The caller's identifier, carried by every sample and event of the experiment.
    pub id: u64,
    /// The faults, compiled at the loop's period.
    pub faults: FaultInjector,
    /// Ticks to run (`t = 0 … duration_s`).
    pub ticks: u64,
    /// The voltage applied during the experiment (V).
    pub voltage_v: f64,
    /// The lowest and highest voltage the experiment will command, actuator faults
    /// included ([`motorlab_fdd::check_output`]): the loop refuses to start one that
    /// would leave the card's range, instead of stopping when the card refuses it.
    pub command: CommandRange,
}

impl ExperimentStart {
    /// Validates `schedule` at `period_s` and compiles it; `voltage_v` is used when
    /// the schedule has none. Its command is only measured here, not bounded: the
    /// loop compares it with the card's range it alone knows (a daemon checks the
    /// configured limits first, with [`crate::prepare`] and
    /// [`ExperimentStart::prepared`]).
    pub fn new(
        id: u64,
        schedule: &Schedule,
        period_s: f64,
        voltage_v: f64,
    ) -> Result<Self, ScheduleError> {
        // Unbounded limits refuse only non-finite arithmetic.
        match crate::prepare(schedule, voltage_v, period_s, OutputLimits::UNBOUNDED) {
            Ok(p) => Ok(Self::prepared(id, p)),
            Err(PrepareError::Schedule(e)) => Err(e),
            Err(PrepareError::Voltage(e) | PrepareError::Output(e)) => Err(ScheduleError {
                key: e.field.clone(),
                value: e.voltage_v.to_string(),
                problem: e.to_string(),
            }),
        }
    }

    /// The experiment `id` from a schedule [`crate::prepare`] accepted.
    pub fn prepared(id: u64, p: crate::Prepared) -> Self {
        Self {
            id,
            faults: p.faults,
            ticks: p.ticks,
            voltage_v: p.voltage_v,
            command: p.command,
        }
    }
}

/// One tick's record, as it leaves the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// The tick's index since the loop started (skipped periods counted).
    pub loop_tick: u64,
    /// The experiment it belongs to.
    pub experiment: Option<u64>,
    /// The speed the card measured, before injected sensor faults (rad/s).
    pub measured_rad_s: f64,
    /// The detector's output (its `tick` and `t_s` count from the experiment's start).
    pub out: TickOutput,
    /// Periods skipped just before this tick because the loop was late.
    pub missed_before: u64,
    /// How long after its deadline the tick started (ns).
    pub latency_ns: u64,
}

impl Sample {
    /// Whether the loop missed deadlines just before this sample.
    pub fn late(&self) -> bool {
        self.missed_before > 0
    }
}

/// Something that happened in the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// The loop tick at which it happened.
    pub loop_tick: u64,
    /// What happened.
    pub kind: EventKind,
}

/// What happened.
#[derive(Debug, Clone, PartialEq)]
pub enum EventKind {
    /// An alarm was raised or cleared.
    Alarm {
        /// Which alarm.
        alarm: AlarmKind,
        /// Raised (with the side, for the residual alarm) or cleared.
        transition: Transition,
        /// The experiment, if one runs.
        experiment: Option<u64>,
        /// The detector tick (from the experiment's start).
        tick: u64,
        /// Its time (s).
        t_s: f64,
        /// The residual at that tick (rad/s; NaN for an invalid measurement).
        residual: f64,
    },
    /// An experiment started.
    ExperimentStarted {
        /// Its identifier.
        id: u64,
    },
    /// An experiment ran to its end.
    ExperimentFinished {
        /// Its identifier.
        id: u64,
        /// Ticks it ran.
        ticks: u64,
    },
    /// An experiment was stopped by a command.
    ExperimentStopped {
        /// Its identifier.
        id: u64,
        /// Ticks it ran.
        ticks: u64,
    },
    /// A command was refused; nothing changed.
    Rejected(Rejection),
    /// The loop stopped; the output was driven to 0 V (`safe_state` says whether
    /// that write succeeded).
    Stopped {
        /// Why.
        reason: StopReason,
        /// The error of the safe-state write, if it failed.
        safe_state: Option<DaqError>,
    },
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// An experiment already runs.
    #[error("experiment {id}: experiment {running} is still running")]
    Busy {
        /// The refused experiment.
        id: u64,
        /// The running one.
        running: u64,
    },
    /// A voltage outside the card's output range.
    #[error("voltage_v = {voltage_v}: outside the card's output range {range}")]
    Voltage {
        /// The voltage asked for.
        voltage_v: f64,
        /// The card's range.
        range: VoltRange,
    },
    /// The experiment would command a voltage outside the card's output range at
    /// some instant (its voltage plus actuator faults).
    #[error(
        "experiment {id}: it would command {voltage_v} V at t = {t_s} s, outside the card's output range {range}"
    )]
    Output {
        /// The refused experiment.
        id: u64,
        /// The voltage it would command.
        voltage_v: f64,
        /// When (s from its start).
        t_s: f64,
        /// The card's range.
        range: VoltRange,
    },
    /// The faults were compiled at another period.
    #[error(
        "experiment {id}: its faults were compiled at period {faults_s} s but the loop runs at {loop_s} s"
    )]
    Period {
        /// The refused experiment.
        id: u64,
        /// The faults' period.
        faults_s: f64,
        /// The loop's.
        loop_s: f64,
    },
}

/// Why the loop stopped.
#[derive(Debug, Clone, PartialEq)]
pub enum StopReason {
    /// A [`Command::Shutdown`].
    Shutdown,
    /// The command sender was dropped: nobody controls the loop any more.
    ControlGone,
    /// An experiment ended and the loop was configured to stop then.
    ExperimentDone,
    /// [`LoopConfig::stop_after_ticks`] ticks ran.
    TickLimit,
    /// Too many consecutive missed periods.
    Deadman {
        /// Consecutive periods missed.
        missed: u64,
        /// The configured limit.
        limit: u64,
    },
    /// The card failed.
    Card {
        /// The loop tick.
        loop_tick: u64,
        /// The card's error.
        error: DaqError,
    },
    /// The measured speed exceeded the limit.
    OverSpeed {
        /// The loop tick.
        loop_tick: u64,
        /// The measured speed (rad/s).
        speed_rad_s: f64,
        /// The limit (rad/s).
        limit_rad_s: f64,
    },
    /// Code inside the tick panicked.
    Panic {
        /// The loop tick.
        loop_tick: u64,
        /// The panic's message.
        message: String,
    },
}

impl StopReason {
    /// Whether this is a fault (as opposed to an orderly stop).
    pub fn is_fault(&self) -> bool {
        matches!(
            self,
            Self::Deadman { .. } | Self::Card { .. } | Self::OverSpeed { .. } | Self::Panic { .. }
        )
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Shutdown => write!(f, "shut down"),
            Self::ControlGone => write!(f, "the control side went away"),
            Self::ExperimentDone => write!(f, "the experiment ended"),
            Self::TickLimit => write!(f, "the tick limit was reached"),
            Self::Deadman { missed, limit } => write!(
                f,
                "deadman: {missed} consecutive periods missed (limit {limit}); output set to 0 V"
            ),
            Self::Card { loop_tick, error } => {
                write!(
                    f,
                    "card error at tick {loop_tick}: {error}; output set to 0 V"
                )
            }
            Self::OverSpeed {
                loop_tick,
                speed_rad_s,
                limit_rad_s,
            } => write!(
                f,
                "over-speed trip at tick {loop_tick}: measured {speed_rad_s:.3} rad/s, limit {limit_rad_s} rad/s; output set to 0 V"
            ),
            Self::Panic { loop_tick, message } => {
                write!(
                    f,
                    "panic inside the tick at {loop_tick}: {message}; output set to 0 V"
                )
            }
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

    fn apply(options: &RealtimeOptions, pace: Pace) -> Self {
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

/// Why a command could not be sent.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    /// The command ring is full (the loop is not taking commands fast enough).
    #[error("the loop's command queue is full")]
    Full(Command),
    /// The loop has stopped.
    #[error("the loop has stopped")]
    Stopped(Command),
}

/// The sending side of the command ring.
#[derive(Debug)]
pub struct CommandSender {
    commands: Producer<Command>,
    retired: Consumer<FaultInjector>,
}

impl CommandSender {
    /// Sends a command; it takes effect at the loop's next tick. Frees the fault
    /// schedules the loop handed back, here on the caller's thread.
    pub fn send(&mut self, command: Command) -> Result<(), SendError> {
        self.collect_garbage();
        if self.commands.is_abandoned() {
            return Err(SendError::Stopped(command));
        }
        self.commands.push(command).map_err(|e| match e {
            rtrb::PushError::Full(c) => SendError::Full(c),
        })
    }

    /// Frees the fault schedules the loop handed back.
    pub fn collect_garbage(&mut self) {
        while let Ok(spent) = self.retired.pop() {
            drop(spent);
        }
    }
}

/// The outside world's side of the loop.
#[derive(Debug)]
pub struct Control {
    /// Commands in.
    pub commands: CommandSender,
    /// Samples out (one per tick; dropped and counted when full).
    pub samples: Consumer<Sample>,
    /// Events out (dropped and counted when full).
    pub events: Consumer<Event>,
    /// Live status.
    pub status: Arc<LoopStatus>,
}

/// What [`RtLoop::run`] gives back.
#[derive(Debug)]
pub struct LoopExit<D: Daq> {
    /// Why it stopped.
    pub reason: StopReason,
    /// The error of the final 0 V write, if it failed.
    pub safe_state: Option<DaqError>,
    /// The engine (card and detector), for inspection or reuse.
    pub engine: Engine<D>,
}

/// A running loop thread.
#[derive(Debug)]
pub struct Running<D: Daq> {
    thread: thread::JoinHandle<LoopExit<D>>,
    /// What real-time settings took effect (print [`RealtimeReport::warnings`] once).
    pub realtime: RealtimeReport,
}

impl<D: Daq> Running<D> {
    /// Waits for the loop to stop.
    pub fn join(self) -> LoopExit<D> {
        match self.thread.join() {
            Ok(exit) => exit,
            // The loop catches panics inside ticks and the stop path; reaching here
            // means the thread's runtime itself failed, which nothing can recover.
            Err(payload) => std::panic::resume_unwind(payload),
        }
    }

    /// Whether the thread has ended.
    pub fn is_finished(&self) -> bool {
        self.thread.is_finished()
    }
}

/// The experiment the loop is running: its id, its ticks so far, its voltage.
#[derive(Debug, Clone, Copy)]
struct ActiveExperiment {
    id: u64,
    ticks: u64,
    voltage_v: f64,
}

/// Commands taken per tick at most, so a flood of commands cannot stretch a tick.
const COMMANDS_PER_TICK: usize = 8;
/// How often (in ticks) the loop checks whether its control side still exists.
const ABANDON_CHECK_TICKS: u64 = 64;

/// The loop: an engine, a clock, rings and status. [`RtLoop::run_one_iteration`] is
/// one period (wait, tick, publish), for tests to step; [`RtLoop::spawn`] runs it on
/// its own thread.
pub struct RtLoop<D: Daq, C: Clock> {
    engine: Engine<D>,
    clock: C,
    config: LoopConfig,
    period_ns: u64,
    output_range: VoltRange,
    commands: Consumer<Command>,
    retired: Producer<FaultInjector>,
    samples: Producer<Sample>,
    events: Producer<Event>,
    status: Arc<LoopStatus>,
    next_deadline_ns: Option<u64>,
    loop_tick: u64,
    ticks_run: u64,
    consecutive_missed: u64,
    voltage_v: f64,
    experiment: Option<ActiveExperiment>,
    stopped: Option<(StopReason, Option<DaqError>)>,
}

impl<D: Daq, C: Clock> fmt::Debug for RtLoop<D, C> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RtLoop")
            .field("config", &self.config)
            .field("loop_tick", &self.loop_tick)
            .field("stopped", &self.stopped)
            .finish_non_exhaustive()
    }
}

/// Why a loop could not be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetupError {
    /// The card does not know its motor output's range.
    #[error("the motor output: {0}")]
    Card(DaqError),
    /// The initial voltage is outside the output range.
    #[error("loop voltage_v = {voltage_v}: outside the card's output range {range}")]
    Voltage {
        /// The voltage.
        voltage_v: f64,
        /// The range.
        range: VoltRange,
    },
    /// A setting that cannot work.
    #[error("{0}")]
    Config(String),
}

impl<D: Daq, C: Clock> RtLoop<D, C> {
    /// A loop on `engine`, paced by `clock`, with its control side.
    pub fn new(
        engine: Engine<D>,
        config: LoopConfig,
        clock: C,
    ) -> Result<(Self, Control), SetupError> {
        let output_range = engine
            .card()
            .output_range(engine.channels().motor)
            .map_err(SetupError::Card)?;
        if !output_range.contains(config.voltage_v) {
            return Err(SetupError::Voltage {
                voltage_v: config.voltage_v,
                range: output_range,
            });
        }
        if config.deadman_misses == 0 {
            return Err(SetupError::Config(
                "deadman_misses must be at least 1".to_string(),
            ));
        }
        if config.max_speed_rad_s.is_nan() || config.max_speed_rad_s <= 0.0 {
            return Err(SetupError::Config(format!(
                "max_speed_rad_s = {}: must be a positive number",
                config.max_speed_rad_s
            )));
        }
        for (name, n) in [
            ("sample_capacity", config.sample_capacity),
            ("event_capacity", config.event_capacity),
            ("command_capacity", config.command_capacity),
        ] {
            if n == 0 {
                return Err(SetupError::Config(format!("{name} must be at least 1")));
            }
        }
        let period_s = engine.detector().period_s();
        let period_ns = (period_s * 1e9).round() as u64;
        if period_ns == 0 {
            return Err(SetupError::Config(format!(
                "period_s = {period_s}: shorter than a nanosecond"
            )));
        }
        let (cmd_tx, cmd_rx) = RingBuffer::new(config.command_capacity);
        // One spent schedule per experiment: room for every experiment that can be in
        // flight (queued commands plus the running one).
        let (ret_tx, ret_rx) = RingBuffer::new(config.command_capacity + 1);
        let (sample_tx, sample_rx) = RingBuffer::new(config.sample_capacity);
        let (event_tx, event_rx) = RingBuffer::new(config.event_capacity);
        let status = Arc::new(LoopStatus::default());
        status.set_output_v(config.voltage_v);
        status.set_loop_tick(config.first_loop_tick);
        let lp = Self {
            engine,
            clock,
            period_ns,
            output_range,
            commands: cmd_rx,
            retired: ret_tx,
            samples: sample_tx,
            events: event_tx,
            status: Arc::clone(&status),
            next_deadline_ns: None,
            loop_tick: config.first_loop_tick,
            ticks_run: 0,
            consecutive_missed: 0,
            voltage_v: config.voltage_v,
            experiment: None,
            stopped: None,
            config,
        };
        let control = Control {
            commands: CommandSender {
                commands: cmd_tx,
                retired: ret_rx,
            },
            samples: sample_rx,
            events: event_rx,
            status,
        };
        Ok((lp, control))
    }

    /// The engine.
    pub fn engine(&self) -> &Engine<D> {
        &self.engine
    }

    /// The engine, mutably (tests unplug the simulated sensor through it).
    pub fn engine_mut(&mut self) -> &mut Engine<D> {
        &mut self.engine
    }

    /// Live status.
    pub fn status(&self) -> &Arc<LoopStatus> {
        &self.status
    }

    /// Why the loop stopped, once it has.
    pub fn stop_reason(&self) -> Option<&StopReason> {
        self.stopped.as_ref().map(|(r, _)| r)
    }

    /// One period: wait for the deadline (when periodic), skip missed periods, take
    /// commands, tick, publish. Returns the reason once the loop has stopped (the
    /// output is then at 0 V); later calls do nothing and return it again.
    pub fn run_one_iteration(&mut self) -> Option<&StopReason> {
        if self.stopped.is_none() {
            let outcome = catch_unwind(AssertUnwindSafe(|| self.iterate()));
            let reason = match outcome {
                Ok(None) => None,
                Ok(Some(reason)) => Some(reason),
                Err(payload) => Some(StopReason::Panic {
                    loop_tick: self.loop_tick,
                    message: panic_message(payload.as_ref()),
                }),
            };
            if let Some(reason) = reason {
                self.stop(reason);
            }
        }
        self.stop_reason()
    }

    /// Runs until the loop stops, on the calling thread.
    pub fn run(mut self) -> LoopExit<D> {
        self.status.set_running(true);
        while self.run_one_iteration().is_none() {}
        self.into_exit()
    }

    /// Stops now (as [`Command::Shutdown`] would) and gives the engine back.
    pub fn into_exit(mut self) -> LoopExit<D> {
        if self.stopped.is_none() {
            self.stop(StopReason::Shutdown);
        }
        let (reason, safe_state) = self.stopped.take().expect("stopped above");
        LoopExit {
            reason,
            safe_state,
            engine: self.engine,
        }
    }

    /// Runs the loop on a new thread named `motorlab-rt`, after applying the
    /// real-time settings there.
    pub fn spawn(self) -> io::Result<Running<D>>
    where
        D: Send + 'static,
        C: 'static,
    {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let options = self.config.realtime;
        let pace = self.config.pace;
        let thread = thread::Builder::new()
            .name("motorlab-rt".to_string())
            .spawn(move || {
                if pace != Pace::FreeRunning {
                    // Best effort: without it wake-ups are only later, never wrong.
                    let _ = crate::os::minimal_timer_slack();
                }
                let report = RealtimeReport::apply(&options, pace);
                let _ = self.status.realtime.set(report.clone());
                let _ = tx.send(report);
                self.run()
            })?;
        let realtime = rx
            .recv()
            .map_err(|_| io::Error::other("the loop thread ended before it started"))?;
        Ok(Running { thread, realtime })
    }

    /// Goes to the safe state and records why. The only way the loop stops.
    fn stop(&mut self, reason: StopReason) {
        let safe = catch_unwind(AssertUnwindSafe(|| self.engine.safe_state()));
        let safe_state = match safe {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(e),
            Err(payload) => Some(DaqError::new(
                motorlab_daq::ErrorKind::Other,
                format!(
                    "the card panicked while going to 0 V: {}",
                    panic_message(payload.as_ref())
                ),
            )),
        };
        self.status.set_output_v(0.0);
        self.status.set_experiment(None);
        self.status.set_running(false);
        let _ = self.status.stop.set(reason.clone());
        self.publish(EventKind::Stopped {
            reason: reason.clone(),
            safe_state: safe_state.clone(),
        });
        self.stopped = Some((reason, safe_state));
    }

    fn iterate(&mut self) -> Option<StopReason> {
        let free = match self.config.pace {
            Pace::Periodic => false,
            Pace::FreeRunning => true,
            Pace::Accelerated => self.experiment.is_some(),
        };
        if free && self.config.pace == Pace::Accelerated && self.samples.slots() == 0 {
            if self.samples.is_abandoned() {
                return Some(StopReason::ControlGone);
            }
            // Not real time: wait for the consumer rather than drop a sample.
            std::thread::sleep(std::time::Duration::from_micros(50));
            return None;
        }
        let (wake_ns, latency_ns, missed) = if free {
            // Periodic pacing (if any) resumes from the moment it is next needed.
            self.next_deadline_ns = None;
            (self.clock.now_ns(), 0, 0)
        } else {
            let deadline = *self
                .next_deadline_ns
                .get_or_insert_with(|| self.clock.now_ns());
            self.clock.sleep_until_ns(deadline);
            let wake = self.clock.now_ns();
            let late = wake.saturating_sub(deadline);
            (wake, late, late / self.period_ns)
        };
        self.status.latency.record(latency_ns);
        if missed > 0 {
            // Skip the instants that already passed: sampling them now would put the
            // wrong time on them. The deadline grid stays where it was.
            self.consecutive_missed += missed;
            self.status.missed(missed);
            if self.consecutive_missed >= self.config.deadman_misses {
                return Some(StopReason::Deadman {
                    missed: self.consecutive_missed,
                    limit: self.config.deadman_misses,
                });
            }
            self.engine.skip(missed);
            self.loop_tick += missed;
            if let Some(d) = self.next_deadline_ns.as_mut() {
                *d += missed * self.period_ns;
            }
        } else {
            self.consecutive_missed = 0;
        }

        for _ in 0..COMMANDS_PER_TICK {
            match self.commands.pop() {
                Ok(command) => {
                    if let Some(stop) = self.apply(command) {
                        return Some(stop);
                    }
                }
                Err(_) => break,
            }
        }
        // Counted in ticks run, not loop ticks: skipped periods must not step over
        // every multiple of the interval.
        self.ticks_run += 1;
        if self.ticks_run % ABANDON_CHECK_TICKS == 1 && self.commands.is_abandoned() {
            return Some(StopReason::ControlGone);
        }

        let u = self.experiment.map_or(self.voltage_v, |e| e.voltage_v);
        let out = match self.engine.run_guarded(u, self.config.max_speed_rad_s) {
            Ok(out) => out,
            Err(TickError::Card(error)) => {
                return Some(StopReason::Card {
                    loop_tick: self.loop_tick,
                    error,
                });
            }
            Err(TickError::OverSpeed {
                speed_rad_s,
                limit_rad_s,
            }) => {
                return Some(StopReason::OverSpeed {
                    loop_tick: self.loop_tick,
                    speed_rad_s,
                    limit_rad_s,
                });
            }
        };
        let experiment = self.experiment.map(|e| e.id);
        let sample = Sample {
            loop_tick: self.loop_tick,
            experiment,
            measured_rad_s: self.engine.measured_rad_s(),
            out,
            missed_before: missed,
            latency_ns,
        };
        if self.samples.push(sample).is_err() {
            self.status.sample_dropped();
        }
        for (alarm, transition) in [
            (AlarmKind::Residual, out.residual_event),
            (AlarmKind::MeasurementInvalid, out.invalid_event),
        ] {
            if let Some(transition) = transition {
                self.publish(EventKind::Alarm {
                    alarm,
                    transition,
                    experiment,
                    tick: out.tick,
                    t_s: out.t_s,
                    residual: out.r,
                });
            }
        }

        self.loop_tick += 1;
        if let Some(d) = self.next_deadline_ns.as_mut() {
            *d += self.period_ns;
        }
        let mut stop = None;
        if let Some(e) = self.experiment
            && self.engine.detector().tick() >= e.ticks
        {
            self.end_experiment(EventKind::ExperimentFinished {
                id: e.id,
                ticks: self.engine.detector().tick(),
            });
            if self.config.exit_after_experiment {
                stop = Some(StopReason::ExperimentDone);
            }
        }
        if self
            .config
            .stop_after_ticks
            .is_some_and(|n| self.loop_tick - self.config.first_loop_tick >= n)
        {
            stop = stop.or(Some(StopReason::TickLimit));
        }
        self.status
            .tick_done(self.loop_tick, out.u_applied, self.engine.measured_rad_s());
        self.status
            .compute
            .record(self.clock.now_ns().saturating_sub(wake_ns));
        stop
    }

    fn apply(&mut self, command: Command) -> Option<StopReason> {
        match command {
            Command::StartExperiment(start) => self.start_experiment(start),
            Command::StopExperiment => {
                if let Some(e) = self.experiment {
                    self.end_experiment(EventKind::ExperimentStopped {
                        id: e.id,
                        ticks: self.engine.detector().tick(),
                    });
                }
            }
            Command::SetVoltage(v) => {
                if self.output_range.contains(v) {
                    self.voltage_v = v;
                } else {
                    self.publish(EventKind::Rejected(Rejection::Voltage {
                        voltage_v: v,
                        range: self.output_range,
                    }));
                }
            }
            Command::SetAlarm(alarm) => self.engine.detector_mut().set_alarm_config(alarm),
            Command::ResetObserver => self.engine.detector_mut().reset_observer(),
            Command::Shutdown => return Some(StopReason::Shutdown),
        }
        None
    }

    fn start_experiment(&mut self, start: ExperimentStart) {
        let rejection = if let Some(running) = self.experiment {
            Some(Rejection::Busy {
                id: start.id,
                running: running.id,
            })
        } else if !self.output_range.contains(start.voltage_v) {
            Some(Rejection::Voltage {
                voltage_v: start.voltage_v,
                range: self.output_range,
            })
        } else if !self.output_range.contains(start.command.min_v) {
            Some(Rejection::Output {
                id: start.id,
                voltage_v: start.command.min_v,
                t_s: start.command.min_t_s,
                range: self.output_range,
            })
        } else if !self.output_range.contains(start.command.max_v) {
            Some(Rejection::Output {
                id: start.id,
                voltage_v: start.command.max_v,
                t_s: start.command.max_t_s,
                range: self.output_range,
            })
        } else {
            None
        };
        if let Some(r) = rejection {
            self.retire(start.faults);
            self.publish(EventKind::Rejected(r));
            return;
        }
        if let Some(p) = start.faults.period_s()
            && p != self.engine.detector().period_s()
        {
            let loop_s = self.engine.detector().period_s();
            self.retire(start.faults);
            self.publish(EventKind::Rejected(Rejection::Period {
                id: start.id,
                faults_s: p,
                loop_s,
            }));
            return;
        }
        let ExperimentStart {
            id,
            faults,
            ticks,
            voltage_v,
            ..
        } = start;
        // An experiment starts from rest: a simulated card restarts its motor and its
        // noise (so the run is exactly `simulate`'s); a real motor must already be at
        // rest, which the daemon waits for before it sends the command.
        self.engine.card_mut().restart_at_rest();
        // The period matches (checked above), so `start` takes the faults; the
        // detector holds none outside experiments, so it frees nothing either.
        if self.engine.detector_mut().start(faults).is_err() {
            self.status.freed_on_rt();
            return;
        }
        self.experiment = Some(ActiveExperiment {
            id,
            ticks,
            voltage_v,
        });
        self.status.set_experiment(Some(id));
        self.publish(EventKind::ExperimentStarted { id });
    }

    fn end_experiment(&mut self, event: EventKind) {
        let spent = self.engine.detector_mut().take_faults();
        self.retire(spent);
        self.experiment = None;
        self.status.set_experiment(None);
        self.publish(event);
    }

    /// Hands a spent schedule back to the control side to free. If that ring is full
    /// (the control side never sends or collects), it is freed here and counted.
    fn retire(&mut self, faults: FaultInjector) {
        if let Err(rtrb::PushError::Full(faults)) = self.retired.push(faults) {
            self.status.freed_on_rt();
            drop(faults);
        }
    }

    fn publish(&mut self, kind: EventKind) {
        let event = Event {
            loop_tick: self.loop_tick,
            kind,
        };
        if self.events.push(event).is_err() {
            self.status.event_dropped();
        }
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(no message)".to_string()
    }
}
