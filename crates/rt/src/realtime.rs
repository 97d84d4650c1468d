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
use motorlab_fdd::{AlarmSource, FaultInjector};
use rtrb::{Consumer, Producer, RingBuffer};

use crate::clock::Clock;
use crate::control::{CommandSender, Control, LoopExit, Running};
use crate::engine::{Engine, TickError};
use crate::messages::{Command, Event, EventKind, ExperimentStart, Rejection, Sample, StopReason};
use crate::settings::{LoopConfig, Pace, RealtimeReport};
use crate::stats::LoopStatus;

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
        // Before the step: the checkpoint the recording replays this tick from.
        let state = self.engine.detector().state();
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
            u_command_v: u,
            state,
            out,
            missed_before: missed,
            latency_ns,
        };
        if self.samples.push(sample).is_err() {
            self.status.sample_dropped();
        }
        let band = [
            (AlarmSource::Band, out.residual_event),
            (AlarmSource::Validity, out.invalid_event),
        ];
        let sequential = out
            .sequential
            .events()
            .map(|e| (e.source(), Some(e.transition())));
        for (source, transition) in band.into_iter().chain(sequential) {
            if let Some(transition) = transition {
                self.publish(EventKind::Alarm {
                    source,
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
