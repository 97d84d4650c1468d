//! The daemon's core: the loop thread, the hub that drains it, and the experiment
//! queue.
//!
//! - The **hub** is a plain thread, not a tokio task, so that no amount of web
//!   traffic delays it: every 2 ms it empties the loop's rings, keeps the last seconds
//!   of samples for new WebSocket clients, batches samples into WebSocket frames
//!   (~25 per second, sent through a `broadcast` channel that drops for laggards
//!   instead of waiting), hands an experiment's samples to the recorder, and turns
//!   the loop's events into alarm frames and experiment transitions.
//! - The **manager** is a tokio task that runs the queued experiments one at a time:
//!   motor to rest, schedule, scoring, back to monitoring.
//! - A loop that stopped stays stopped (output at 0 V) until it is re-armed on
//!   request ([`crate::rearm`]): a new loop thread and hub replace the old ones, so
//!   the loop's status, command sender and threads are those of the loop in service.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use motorlab_config::Setup;
use motorlab_daq::{Card, CardInfo, Daq};
use motorlab_fdd::{AlarmConfig, AlarmKind, EpisodeLog, Schedule, Side, Transition};
use motorlab_rt::{
    Command, CommandSender, Control, Engine, EventKind, ExperimentStart, LoopConfig, LoopStatus,
    MonotonicClock, Pace, RealtimeOptions, RtLoop, Sample, StopReason,
};
use serde_json::{Value, json};
use tokio::sync::{Notify, broadcast, mpsc, watch};

use crate::model::{ExperimentState, SampleRow};
use crate::store::{Recorder, Store};

/// Seconds of samples kept for a new WebSocket client's backfill.
pub const BACKFILL_S: f64 = 10.0;
/// WebSocket frames kept for a lagging client before it misses some.
pub const FRAME_BUFFER: usize = 256;
// ~30 frames per second: smooth for a chart, and the batching delay (the largest
// part of a sample's latency to a browser) stays near 33 ms.
const FRAME_EVERY: Duration = Duration::from_millis(33);
const FRAME_MAX_SAMPLES: usize = 512;
const HUB_NAP: Duration = Duration::from_millis(2);
/// With `pace = "free"`, the hub waits while the recorder has more rows than this
/// to commit (about 5 MB, 100 s of samples at 200 Hz). A hub pass hands over at
/// most one ring of samples ([`LoopConfig::sample_capacity`]) before it checks
/// again, so the backlog never exceeds this plus the ring's capacity.
pub const ACCELERATED_BACKLOG_ROWS: u64 = 20_000;
/// How long the end of an experiment waits for the recorder's count of its
/// samples.
const TALLY_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a real motor may take to come to rest before an experiment fails.
pub const REST_TIMEOUT: Duration = Duration::from_secs(30);

/// One WebSocket frame, serialized once for every client.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The JSON text.
    pub text: Arc<str>,
    /// For a `samples` frame, the loop ticks of its first and last sample.
    pub ticks: Option<(u64, u64)>,
}

/// What the daemon is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The loop runs at 0 V, watching.
    Idle,
    /// The loop applies the monitoring voltage and watches the residual.
    Monitoring,
    /// An experiment runs (or its motor is coming to rest).
    Experiment,
    /// The loop has stopped (a fault, or shutdown); the output is at 0 V until the
    /// loop is re-armed (`POST /api/loop/start`).
    Stopped,
}

/// A queued experiment.
#[derive(Debug, Clone)]
pub struct Queued {
    /// Its identifier.
    pub id: i64,
    /// Its schedule.
    pub schedule: Schedule,
}

/// The experiment in progress.
#[derive(Debug)]
pub struct Current {
    /// Its identifier.
    pub id: i64,
    /// `true` once its schedule started (before: the motor is coming to rest).
    pub started: bool,
    /// A stop was asked for.
    pub stop_requested: bool,
    episodes: EpisodeLog,
    rows: Vec<SampleRow>,
}

/// One sample as the WebSocket and the backfill carry it.
#[derive(Debug, Clone, Copy)]
struct WireSample {
    loop_tick: u64,
    experiment: Option<i64>,
    t_s: f64,
    u_v: f64,
    y: f64,
    y_hat: f64,
    r: f64,
    alarm: bool,
}

/// The daemon's mutable state, behind one short-held lock.
#[derive(Debug)]
pub struct Live {
    /// What it is doing.
    pub mode: Mode,
    /// The alarm settings in force.
    pub alarm: AlarmConfig,
    /// The voltage outside experiments.
    pub monitor_voltage_v: f64,
    /// The experiment in progress.
    pub current: Option<Current>,
    /// Experiments waiting, in order.
    pub queue: VecDeque<Queued>,
    /// Alarms raised since start-up.
    pub alarms_raised: u64,
    /// The loop tick of the last raise counted in `alarms_raised`: a client adding
    /// the raises it saw live knows which ones the count already holds.
    pub last_raise_tick: Option<u64>,
    /// Why the loop stopped, once it has.
    pub loop_stop: Option<String>,
    pub(crate) monitor_origin: u64,
    /// Where each alarm (residual, invalid) was last raised: loop tick and
    /// experiment, so that its clearing names the raise it ends.
    raised_at: [Option<(u64, Option<i64>)>; 2],
    recent: VecDeque<WireSample>,
    recent_cap: usize,
}

/// The running daemon's shared state.
#[derive(Debug)]
pub struct Daemon {
    /// The configuration.
    pub setup: Setup,
    /// Loop period (s).
    pub period_s: f64,
    /// What the card says about itself.
    pub card: CardInfo,
    /// The card's start-up self-check.
    pub self_check: Vec<String>,
    /// The live status of the loop in service (a re-armed loop has its own).
    pub status: StatusCell,
    /// Read access to the recording.
    pub store: Store,
    /// Held from a new experiment's id to its place in the queue, so that the run
    /// order is the id order (FIFO) however many requests arrive together.
    pub admission: tokio::sync::Mutex<()>,
    /// The recorder.
    pub recorder: Recorder,
    /// Mutable state.
    pub live: Mutex<Live>,
    /// WebSocket fan-out.
    pub frames: broadcast::Sender<Frame>,
    /// The software version.
    pub version: &'static str,
    /// WebSocket clients connected now.
    pub ws_clients: std::sync::atomic::AtomicUsize,
    /// The webhook outbox (in the same database).
    pub outbox: Arc<crate::webhook::Outbox>,
    pub(crate) commands: Mutex<CommandSender>,
    pub(crate) work: Notify,
    pub(crate) lifecycle: mpsc::UnboundedSender<Lifecycle>,
    pub(crate) hub_done: AtomicBool,
    /// The loop thread and the hub thread in service: joined at shutdown, or when a
    /// stopped loop is re-armed ([`crate::rearm`]).
    pub(crate) threads: Mutex<Threads>,
    /// Held while a re-arm runs, and by shutdown: one at a time.
    pub(crate) rearming: Mutex<()>,
    stopping: AtomicBool,
    /// The last loop tick sent in a samples frame: a new client's backfill ends
    /// there, and the live frames it receives begin after it.
    last_broadcast_tick: std::sync::atomic::AtomicU64,
    calibrations: Mutex<Vec<crate::calibration::Calibration>>,
    next_calibration: std::sync::atomic::AtomicU64,
}

/// The live status of the loop in service. A re-armed loop is a new loop with a
/// status of its own (its stop reason is set once), so the daemon's reference to it
/// is replaced then; readers take the current one for each read.
#[derive(Debug)]
pub struct StatusCell(Mutex<Arc<LoopStatus>>);

impl StatusCell {
    pub(crate) fn new(status: Arc<LoopStatus>) -> Self {
        Self(Mutex::new(status))
    }

    /// The status of the loop in service.
    pub fn current(&self) -> Arc<LoopStatus> {
        Arc::clone(&lock(&self.0))
    }

    /// A copy of it now.
    pub fn snapshot(&self) -> motorlab_rt::StatusSnapshot {
        self.current().snapshot()
    }

    /// Why the loop in service stopped, once it has.
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.current().stop_reason().cloned()
    }

    pub(crate) fn replace(&self, status: Arc<LoopStatus>) {
        *lock(&self.0) = status;
    }
}

/// The threads of the loop in service.
#[derive(Debug, Default)]
pub(crate) struct Threads {
    pub(crate) loop_thread: Option<motorlab_rt::Running<Card>>,
    pub(crate) hub: Option<std::thread::JoinHandle<()>>,
}

/// A loop event that concerns the manager.
#[derive(Debug)]
pub(crate) enum Lifecycle {
    Started(i64),
    Finished(i64, u64),
    Stopped(i64, u64),
    Rejected(i64, String),
    LoopStopped(String),
}

/// Why the daemon could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// Another daemon holds the storage directory or the card.
    #[error(transparent)]
    Lock(#[from] crate::lock::LockError),
    /// The storage.
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    /// The webhook outbox.
    #[error(transparent)]
    Webhook(#[from] crate::webhook::WebhookError),
    /// The card.
    #[error(transparent)]
    Card(#[from] motorlab_daq::DaqError),
    /// The loop.
    #[error("the real-time loop: {0}")]
    Loop(String),
}

pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The real-time loop on `engine`, on its own thread, with its control side; the
/// real-time settings it could not apply are logged (start-up and re-arm alike).
pub(crate) fn spawn_loop(
    engine: motorlab_rt::Engine<Card>,
    config: LoopConfig,
) -> Result<(motorlab_rt::Running<Card>, motorlab_rt::Control), String> {
    let (lp, control) = RtLoop::new(engine, config, MonotonicClock).map_err(|e| e.to_string())?;
    let running = lp
        .spawn()
        .map_err(|e| format!("starting its thread: {e}"))?;
    for w in running.realtime.warnings() {
        tracing::warn!("{w}");
    }
    Ok((running, control))
}

/// The loop settings of a configuration for the daemon.
pub fn loop_config(setup: &Setup) -> LoopConfig {
    let l = &setup.config.loop_;
    LoopConfig {
        pace: match l.pace {
            motorlab_config::PaceSetting::Periodic => Pace::Periodic,
            motorlab_config::PaceSetting::Free => Pace::Accelerated,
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

/// The parts [`Daemon::start`] hands back: the shared state and its tasks (the
/// loop and hub threads are the daemon's: [`Daemon::take_threads`]).
#[derive(Debug)]
pub struct Started {
    /// Shared state.
    pub daemon: Arc<Daemon>,
    /// Set to true to stop the manager.
    pub shutdown: watch::Sender<bool>,
    /// The manager task.
    pub manager: tokio::task::JoinHandle<()>,
    /// The webhook deliverer task.
    pub deliverer: tokio::task::JoinHandle<()>,
    /// The storage and card locks, held until the daemon has stopped.
    pub locks: crate::lock::Locks,
}

impl Daemon {
    /// Opens the store and the card, starts the loop thread, the hub and the manager.
    /// Must be called inside a tokio runtime.
    pub fn start(setup: Setup, storage_dir: &std::path::Path) -> Result<Started, StartError> {
        // First of all: nothing may touch the database (not even marking a running
        // experiment interrupted) while another daemon owns it.
        let locks = crate::lock::Locks::acquire(storage_dir, &setup.card)?;
        let opened = Store::open_limited(storage_dir, setup.config.storage.max_bytes)?;
        let outbox = Arc::new(crate::webhook::Outbox::open(
            opened.store.path(),
            &setup.config.webhooks,
        )?);
        if let Some(max) = setup.config.storage.max_bytes {
            outbox.limit_bytes(max)?;
        }
        // What a dead daemon left open gets its end events now (before any new one).
        crate::closing::close_alarms(&outbox, opened.store.path(), crate::clock::now_ms_f64());
        crate::closing::close_experiments(&outbox, &opened.closed);
        let card = Card::open(&setup.card)?;
        for line in card.self_check() {
            tracing::info!("self-check: {line}");
        }
        for w in card.warnings() {
            tracing::warn!("{w}");
        }
        let card_info = card.info();
        let self_check = card.self_check();
        let engine = Engine::new(
            card,
            motorlab_fdd::Detector::new(&setup.design.observer, setup.alarm),
            setup.card.channels(),
            setup.card.tach_v_per_rad_s(),
        );
        let config = loop_config(&setup);
        let autostart_v = config.voltage_v;
        let (loop_thread, control) = spawn_loop(engine, config).map_err(StartError::Loop)?;
        let Control {
            commands,
            samples,
            events,
            status,
        } = control;
        let period_s = setup.design.period_s();
        let (frames, _) = broadcast::channel(FRAME_BUFFER);
        let (lifecycle_tx, lifecycle_rx) = mpsc::unbounded_channel();
        let daemon = Arc::new(Daemon {
            period_s,
            card: card_info,
            self_check,
            status: StatusCell::new(status),
            store: opened.store,
            admission: tokio::sync::Mutex::new(()),
            recorder: opened.recorder,
            live: Mutex::new(Live {
                mode: if autostart_v != 0.0 {
                    Mode::Monitoring
                } else {
                    Mode::Idle
                },
                alarm: setup.alarm,
                monitor_voltage_v: autostart_v,
                current: None,
                queue: VecDeque::new(),
                alarms_raised: 0,
                last_raise_tick: None,
                loop_stop: None,
                monitor_origin: 0,
                raised_at: [None, None],
                recent: VecDeque::new(),
                recent_cap: (BACKFILL_S / period_s).ceil() as usize,
            }),
            frames,
            version: env!("CARGO_PKG_VERSION"),
            ws_clients: std::sync::atomic::AtomicUsize::new(0),
            outbox: Arc::clone(&outbox),
            commands: Mutex::new(commands),
            work: Notify::new(),
            lifecycle: lifecycle_tx,
            hub_done: AtomicBool::new(false),
            threads: Mutex::new(Threads::default()),
            rearming: Mutex::new(()),
            stopping: AtomicBool::new(false),
            last_broadcast_tick: std::sync::atomic::AtomicU64::new(u64::MAX),
            calibrations: Mutex::new(Vec::new()),
            next_calibration: std::sync::atomic::AtomicU64::new(1),
            setup,
        });
        let hub = spawn_hub(&daemon, samples, events)
            .map_err(|e| StartError::Loop(format!("starting the hub thread: {e}")))?;
        *lock(&daemon.threads) = Threads {
            loop_thread: Some(loop_thread),
            hub: Some(hub),
        };
        let (shutdown, shutdown_rx) = watch::channel(false);
        let deliverer = tokio::spawn(crate::webhook::run_deliverer(outbox, shutdown_rx.clone()));
        let manager = tokio::spawn(manager(Arc::clone(&daemon), lifecycle_rx, shutdown_rx));
        Ok(Started {
            daemon,
            shutdown,
            manager,
            deliverer,
            locks,
        })
    }

    /// Sends a command to the loop.
    pub fn command(&self, c: Command) -> Result<(), String> {
        lock(&self.commands).send(c).map_err(|e| e.to_string())
    }

    /// The lock on the mutable state.
    pub fn live(&self) -> MutexGuard<'_, Live> {
        lock(&self.live)
    }

    /// Queues an experiment the store has recorded; its position (0: next to run).
    pub fn enqueue(&self, q: Queued) -> usize {
        let position = {
            let mut live = self.live();
            live.queue.push_back(q);
            live.queue.len() - 1 + usize::from(live.current.is_some())
        };
        self.work.notify_one();
        position
    }

    /// The experiment's place: `Some(0)` while it runs, `Some(n)` queued n-th, None
    /// when it is neither.
    pub fn position(&self, id: i64) -> Option<usize> {
        let live = self.live();
        if live.current.as_ref().is_some_and(|c| c.id == id) {
            return Some(0);
        }
        live.queue
            .iter()
            .position(|q| q.id == id)
            .map(|p| p + usize::from(live.current.is_some()))
    }

    /// Asks the experiment to stop. Ok(true) if it was queued or running.
    pub fn stop_experiment(&self, id: i64) -> bool {
        let mut live = self.live();
        if let Some(p) = live.queue.iter().position(|q| q.id == id) {
            live.queue.remove(p);
            drop(live);
            self.end_unrun(id, ExperimentState::Stopped, "stopped before it ran", None);
            return true;
        }
        match live.current.as_mut() {
            Some(c) if c.id == id => {
                c.stop_requested = true;
                let started = c.started;
                drop(live);
                if started {
                    let _ = self.command(Command::StopExperiment);
                }
                self.work.notify_one();
                true
            }
            _ => false,
        }
    }

    /// Removes a queued experiment. Ok(true) if it was queued.
    pub fn dequeue(&self, id: i64) -> bool {
        let mut live = self.live();
        match live.queue.iter().position(|q| q.id == id) {
            Some(p) => {
                live.queue.remove(p);
                drop(live);
                self.recorder.delete(id);
                true
            }
            None => false,
        }
    }

    /// New alarm settings, live.
    pub fn set_alarm(&self, alarm: AlarmConfig) -> Result<(), String> {
        self.command(Command::SetAlarm(alarm))?;
        self.live().alarm = alarm;
        Ok(())
    }

    /// The loop and hub threads in service, for shutdown to join (none after a
    /// re-arm that failed).
    pub fn take_threads(
        &self,
    ) -> (
        Option<motorlab_rt::Running<Card>>,
        Option<std::thread::JoinHandle<()>>,
    ) {
        let mut t = lock(&self.threads);
        (t.loop_thread.take(), t.hub.take())
    }

    /// Ends an experiment that never ran: recorded, its frame, its one end event.
    fn end_unrun(&self, id: i64, state: ExperimentState, message: &str, closed_by: Option<&str>) {
        self.recorder.ended(id, state, Some(message.to_string()));
        self.experiment_frame(id, state);
        let data = crate::closing::experiment_end(id, state, Some(message), None, closed_by);
        let outbox = Arc::clone(&self.outbox);
        let enqueue = move || {
            if let Err(e) = outbox.enqueue("experiment.finished", data) {
                tracing::error!("experiment {id}'s end could not be queued for its webhooks: {e}");
            }
        };
        // Off the async workers when there are some (a commit takes milliseconds).
        match tokio::runtime::Handle::try_current() {
            Ok(rt) => drop(rt.spawn_blocking(enqueue)),
            Err(_) => enqueue(),
        }
    }

    /// Shutdown: the queued experiments will never run (`not_run`, each with its
    /// frame and end event). Call after [`Daemon::begin_stopping`].
    pub fn close_queue(&self) {
        let queued: Vec<i64> = self.live().queue.drain(..).map(|q| q.id).collect();
        for id in queued {
            self.end_unrun(
                id,
                ExperimentState::NotRun,
                crate::store::NOT_RUN_MESSAGE,
                Some("shutdown"),
            );
        }
    }

    /// Shutdown, once the loop and the hub have stopped: each alarm still raised
    /// is closed (frame and `alarm.cleared`, `"closed_by": "shutdown"`), then the
    /// streams end: every WebSocket client gets what was sent before this, then a
    /// close (1001).
    pub fn close_alarms_and_streams(&self) {
        let raised: Vec<(usize, (u64, Option<i64>))> = {
            let mut live = self.live();
            (0..2)
                .filter_map(|slot| live.raised_at[slot].take().map(|r| (slot, r)))
                .collect()
        };
        for (slot, (tick, experiment)) in raised {
            let kind = if slot == 0 {
                "residual"
            } else {
                "measurement_invalid"
            };
            self.close_alarm(kind, tick, experiment, "shutdown");
        }
        // The end of the stream: an empty frame, the last one (see ws.rs).
        self.broadcast(String::new(), None);
    }

    /// Closes the alarm of `kind` raised at loop tick `tick` that no clearing will
    /// end: its frame and its `alarm.cleared`, saying who closed it.
    fn close_alarm(&self, kind: &str, tick: u64, experiment: Option<i64>, closed_by: &str) {
        let raised = json!({"kind": kind, "tick": tick, "experiment_id": experiment});
        let data = crate::closing::alarm_closing(&raised, closed_by, crate::clock::now_ms_f64());
        let mut frame = data.clone();
        if let Some(o) = frame.as_object_mut() {
            o.insert("type".to_string(), Value::from("alarm"));
        }
        self.broadcast(frame.to_string(), None);
        if let Err(e) = self.outbox.enqueue("alarm.cleared", data) {
            tracing::error!("an alarm's closing could not be queued for its webhooks: {e}");
        }
    }

    /// Whether the hub has finished (the loop stopped and everything was handed on).
    pub fn hub_done(&self) -> bool {
        self.hub_done.load(Ordering::Acquire)
    }

    /// The calibrations of this run.
    pub fn calibrations(&self) -> MutexGuard<'_, Vec<crate::calibration::Calibration>> {
        lock(&self.calibrations)
    }

    /// A fresh calibration id.
    pub fn next_calibration_id(&self) -> u64 {
        self.next_calibration.fetch_add(1, Ordering::Relaxed)
    }

    /// Whether the daemon is shutting down.
    pub fn is_stopping(&self) -> bool {
        self.stopping.load(Ordering::Acquire)
    }

    /// Marks the daemon as stopping: no new experiment starts.
    pub fn begin_stopping(&self) {
        self.stopping.store(true, Ordering::Release);
        self.work.notify_one();
    }

    fn broadcast(&self, text: String, ticks: Option<(u64, u64)>) {
        // No receivers is not an error: nobody is watching.
        let _ = self.frames.send(Frame {
            text: text.into(),
            ticks,
        });
    }

    fn experiment_frame(&self, id: i64, state: ExperimentState) {
        self.broadcast(
            json!({"type": "experiment", "id": id, "state": state.as_str()}).to_string(),
            None,
        );
    }

    /// The backfill a new client gets: samples frames from `since_tick` (or the last
    /// [`BACKFILL_S`] seconds), and a gap frame when `since_tick` is older than what
    /// is kept. Returns the frames and the last loop tick they cover.
    pub fn backfill(&self, since_tick: Option<u64>) -> (Vec<String>, Option<u64>) {
        let live = self.live();
        // Samples after the last frame sent are still in the hub's batch: they reach
        // this client in that frame, so the backfill stops before them.
        let sent = self.last_broadcast_tick.load(Ordering::Acquire);
        if sent == u64::MAX {
            return (Vec::new(), None);
        }
        let oldest = live.recent.front().map(|s| s.loop_tick);
        let mut frames = Vec::new();
        let from = match (since_tick, oldest) {
            (Some(since), Some(oldest)) if since < oldest => {
                frames.push(
                    json!({"type": "gap", "from_tick": since, "to_tick": oldest - 1,
                           "missed": oldest - since, "reason": "older than the backfill kept"})
                    .to_string(),
                );
                oldest
            }
            (Some(since), _) => since,
            (None, _) => 0,
        };
        // Copy under the lock, serialize after it: the hub waits on this lock.
        let kept: Vec<WireSample> = live
            .recent
            .iter()
            .filter(|s| s.loop_tick >= from && s.loop_tick <= sent)
            .copied()
            .collect();
        drop(live);
        let mut batch: Vec<WireSample> = Vec::new();
        let mut last = None;
        for s in kept {
            if batch.last().is_some_and(|b| {
                b.experiment != s.experiment
                    || b.loop_tick + 1 != s.loop_tick
                    || batch.len() >= FRAME_MAX_SAMPLES
            }) {
                frames.push(samples_frame(&batch, crate::clock::now_ms_f64()));
                batch.clear();
            }
            batch.push(s);
            last = Some(s.loop_tick);
        }
        if !batch.is_empty() {
            frames.push(samples_frame(&batch, crate::clock::now_ms_f64()));
        }
        (frames, last)
    }

    /// The `hello` frame.
    pub fn hello(&self) -> String {
        let live = self.live();
        json!({
            "type": "hello",
            "version": self.version,
            "period_s": self.period_s,
            "band": {"lower": live.alarm.band.lower, "upper": live.alarm.band.upper},
            "mode": live.mode,
            "experiment_id": live.current.as_ref().map(|c| c.id),
            "backfill_s": BACKFILL_S,
        })
        .to_string()
    }
}

fn samples_frame(batch: &[WireSample], unix_ms: f64) -> String {
    json!({
        "type": "samples",
        "experiment_id": batch.first().and_then(|s| s.experiment),
        "first_tick": batch.first().map_or(0, |s| s.loop_tick),
        "unix_ms": unix_ms,
        "t_s": batch.iter().map(|s| s.t_s).collect::<Vec<_>>(),
        "u_v": batch.iter().map(|s| s.u_v).collect::<Vec<_>>(),
        "y": batch.iter().map(|s| s.y).collect::<Vec<_>>(),
        "y_hat": batch.iter().map(|s| s.y_hat).collect::<Vec<_>>(),
        "r": batch.iter().map(|s| s.r).collect::<Vec<_>>(),
        "alarm": batch.iter().map(|s| u8::from(s.alarm)).collect::<Vec<_>>(),
    })
    .to_string()
}

/// The hub's pending WebSocket batch.
struct Batch {
    samples: Vec<WireSample>,
    first_seen: Instant,
    first_unix_ms: f64,
}

/// Starts the hub thread on a loop's rings.
pub(crate) fn spawn_hub(
    d: &Arc<Daemon>,
    samples: rtrb::Consumer<Sample>,
    events: rtrb::Consumer<motorlab_rt::Event>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    let d = Arc::clone(d);
    std::thread::Builder::new()
        .name("motorlab-hub".to_string())
        .spawn(move || hub(d, samples, events))
}

fn hub(
    d: Arc<Daemon>,
    mut samples: rtrb::Consumer<Sample>,
    mut events: rtrb::Consumer<motorlab_rt::Event>,
) {
    let mut batch = Batch {
        samples: Vec::with_capacity(FRAME_MAX_SAMPLES),
        first_seen: Instant::now(),
        first_unix_ms: 0.0,
    };
    let mut loop_stopped = false;
    loop {
        // A pass takes what the rings hold now and no more: an accelerated loop
        // refills its ring as fast as the hub empties it, and an unbounded drain
        // would hand the recorder any number of rows between two backlog checks.
        // The events are counted first: every sample pushed before one of them is
        // then among the samples counted, so an experiment's last samples are
        // recorded before it is finished.
        let events_now = events.slots();
        let samples_now = samples.slots();
        drain_samples(&d, &mut samples, &mut batch, samples_now);
        for _ in 0..events_now {
            let Ok(e) = events.pop() else { break };
            if handle_event(&d, e) {
                loop_stopped = true;
            }
        }
        if !batch.samples.is_empty() && (batch.first_seen.elapsed() >= FRAME_EVERY || loop_stopped)
        {
            flush_batch(&d, &mut batch);
        }
        flush_rows(&d);
        // The loop records why it stopped before it publishes the event; should the
        // event have been dropped (a full ring), the status still says so, and the
        // hub must not wait for it forever.
        if !loop_stopped
            && events.is_empty()
            && samples.is_empty()
            && let Some(reason) = d.status.stop_reason()
            && !d.status.snapshot().running
        {
            std::thread::sleep(HUB_NAP);
            if events.is_empty() {
                handle_event(
                    &d,
                    motorlab_rt::Event {
                        loop_tick: d.status.snapshot().loop_tick,
                        kind: EventKind::Stopped {
                            reason,
                            safe_state: None,
                        },
                    },
                );
                loop_stopped = true;
            }
        }
        if loop_stopped && samples.is_empty() && events.is_empty() {
            d.hub_done.store(true, Ordering::Release);
            d.work.notify_one();
            return;
        }
        std::thread::sleep(HUB_NAP);
    }
}

/// Takes at most `count` samples from the loop's ring.
fn drain_samples(
    d: &Daemon,
    samples: &mut rtrb::Consumer<Sample>,
    batch: &mut Batch,
    count: usize,
) {
    let period_s = d.period_s;
    let mut live = d.live();
    for _ in 0..count {
        let Ok(s) = samples.pop() else { break };
        let experiment = s.experiment.map(|id| id as i64);
        let t_s = match experiment {
            Some(_) => s.out.t_s,
            None => s.loop_tick.saturating_sub(live.monitor_origin) as f64 * period_s,
        };
        if let Some(c) = live.current.as_mut()
            && Some(c.id) == experiment
        {
            c.episodes.record(&s.out);
            c.rows.push(SampleRow::from_sample(&s));
        }
        let w = WireSample {
            loop_tick: s.loop_tick,
            experiment,
            t_s,
            u_v: s.out.u_applied,
            y: s.out.y,
            y_hat: s.out.y_hat,
            r: s.out.r,
            alarm: s.out.alarm(),
        };
        if live.recent.len() >= live.recent_cap {
            live.recent.pop_front();
        }
        live.recent.push_back(w);
        // A frame's ticks are consecutive (a client numbers them from first_tick): a
        // missed period, another experiment, or a full frame starts a new one.
        if batch.samples.last().is_some_and(|b| {
            b.experiment != experiment
                || b.loop_tick + 1 != w.loop_tick
                || batch.samples.len() >= FRAME_MAX_SAMPLES
        }) {
            drop(live);
            flush_batch(d, batch);
            live = d.live();
        }
        if batch.samples.is_empty() {
            batch.first_seen = Instant::now();
            batch.first_unix_ms = crate::clock::now_ms_f64();
        }
        batch.samples.push(w);
    }
}

fn flush_batch(d: &Daemon, batch: &mut Batch) {
    if let (Some(first), Some(last)) = (batch.samples.first(), batch.samples.last()) {
        let ticks = (first.loop_tick, last.loop_tick);
        d.last_broadcast_tick
            .store(last.loop_tick, Ordering::Release);
        d.broadcast(
            samples_frame(&batch.samples, batch.first_unix_ms),
            Some(ticks),
        );
    }
    batch.samples.clear();
}

fn flush_rows(d: &Daemon) {
    let rows = {
        let mut live = d.live();
        match live.current.as_mut() {
            Some(c) if !c.rows.is_empty() => Some((c.id, std::mem::take(&mut c.rows))),
            _ => None,
        }
    };
    if let Some((id, rows)) = rows {
        d.recorder.samples(id, rows);
    }
    // An accelerated loop produces samples as fast as it can; without this the
    // recorder's queue would hold gigabytes. Waiting here fills the loop's ring, and
    // an accelerated loop then waits too (it never drops). At the real pace the hub
    // never waits on the disk: the backlog shows in the status instead.
    if d.setup.config.loop_.pace == motorlab_config::PaceSetting::Free {
        let since = Instant::now();
        while d.recorder.backlog_rows() > ACCELERATED_BACKLOG_ROWS
            && since.elapsed() < Duration::from_secs(10)
        {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// Handles one loop event; true when the loop has stopped.
fn handle_event(d: &Daemon, e: motorlab_rt::Event) -> bool {
    match e.kind {
        EventKind::Alarm {
            alarm,
            transition,
            experiment,
            tick,
            t_s,
            residual,
        } => {
            let experiment = experiment.map(|id| id as i64);
            let slot = usize::from(alarm == AlarmKind::MeasurementInvalid);
            let (t_s, raised, superseded) = {
                let mut live = d.live();
                let mut superseded = None;
                let raised = match transition {
                    Transition::Raised(_) => {
                        live.alarms_raised += 1;
                        live.last_raise_tick = Some(e.loop_tick);
                        // A raise never cleared (the detector restarted: a new band,
                        // an experiment's start) is closed before the new one.
                        superseded = live.raised_at[slot].replace((e.loop_tick, experiment));
                        None
                    }
                    // An alarm raised in an experiment may clear after it ended.
                    Transition::Cleared => live.raised_at[slot].take(),
                };
                let t_s = match experiment {
                    Some(_) => t_s,
                    None => e.loop_tick.saturating_sub(live.monitor_origin) as f64 * d.period_s,
                };
                (t_s, raised, superseded)
            };
            let (state, side) = match transition {
                Transition::Raised(side) => ("raised", side),
                Transition::Cleared => ("cleared", None),
            };
            let kind = match alarm {
                AlarmKind::Residual => "residual",
                AlarmKind::MeasurementInvalid => "measurement_invalid",
            };
            if let Some((tick, experiment)) = superseded {
                d.close_alarm(kind, tick, experiment, "reset");
            }
            let frame = json!({
                "type": "alarm",
                "state": state,
                "kind": kind,
                "tick": e.loop_tick,
                "experiment_tick": experiment.map(|_| tick),
                "t_s": t_s,
                "side": side.map(Side::as_str),
                "residual": residual,
                "experiment_id": experiment,
                "unix_ms": crate::clock::now_ms_f64(),
                "raised_tick": raised.map(|r| r.0),
                "raised_experiment_id": raised.and_then(|r| r.1),
            });
            d.broadcast(frame.to_string(), None);
            let event = if state == "raised" {
                "alarm.raised"
            } else {
                "alarm.cleared"
            };
            let mut data = frame;
            if let Some(o) = data.as_object_mut() {
                o.remove("type");
            }
            // Durable before the hub goes on: the outbox commits it (a few ms).
            if let Err(e) = d.outbox.enqueue(event, data) {
                tracing::error!("an alarm could not be queued for its webhooks: {e}");
            }
            false
        }
        EventKind::ExperimentStarted { id } => {
            let _ = d.lifecycle.send(Lifecycle::Started(id as i64));
            false
        }
        EventKind::ExperimentFinished { id, ticks } => {
            flush_rows(d);
            let _ = d.lifecycle.send(Lifecycle::Finished(id as i64, ticks));
            false
        }
        EventKind::ExperimentStopped { id, ticks } => {
            flush_rows(d);
            let _ = d.lifecycle.send(Lifecycle::Stopped(id as i64, ticks));
            false
        }
        EventKind::Rejected(r) => {
            let id = match &r {
                motorlab_rt::Rejection::Busy { id, .. }
                | motorlab_rt::Rejection::Period { id, .. }
                | motorlab_rt::Rejection::Output { id, .. } => Some(*id as i64),
                motorlab_rt::Rejection::Voltage { .. } => None,
            };
            tracing::warn!("the loop refused a command: {r}");
            if let Some(id) = id {
                let _ = d.lifecycle.send(Lifecycle::Rejected(id, r.to_string()));
            }
            false
        }
        EventKind::Stopped { reason, safe_state } => {
            let mut text = reason.to_string();
            if let Some(e) = safe_state {
                text.push_str(&format!("; DRIVING THE OUTPUT TO 0 V FAILED: {e}"));
            }
            if reason.is_fault() || matches!(reason, StopReason::ControlGone) {
                tracing::error!("the real-time loop stopped: {text}");
            } else {
                tracing::info!("the real-time loop stopped: {text}");
            }
            flush_rows(d);
            {
                let mut live = d.live();
                live.mode = Mode::Stopped;
                live.loop_stop = Some(text.clone());
            }
            d.broadcast(json!({"type": "stopped", "reason": text}).to_string(), None);
            let _ = d.lifecycle.send(Lifecycle::LoopStopped(text));
            true
        }
    }
}

async fn manager(
    d: Arc<Daemon>,
    mut lifecycle: mpsc::UnboundedReceiver<Lifecycle>,
    mut shutdown: watch::Receiver<bool>,
) {
    loop {
        let next = {
            let mut live = d.live();
            let loop_dead = live.loop_stop.clone();
            if let Some(reason) = loop_dead {
                // Nothing can run any more: fail what waits.
                let never: Vec<i64> = live.queue.drain(..).map(|q| q.id).collect();
                drop(live);
                for id in never {
                    d.end_unrun(
                        id,
                        ExperimentState::NotRun,
                        &format!("never ran: the loop stopped ({reason})"),
                        None,
                    );
                }
                None
            } else if d.stopping.load(Ordering::Acquire) {
                None
            } else {
                live.queue.pop_front()
            }
        };
        match next {
            Some(q) => run_experiment(&d, q, &mut lifecycle).await,
            None => {
                tokio::select! {
                    _ = d.work.notified() => {}
                    _ = shutdown.changed() => return,
                    // Lifecycle events with nothing running are stale; drop them.
                    ev = lifecycle.recv() => if ev.is_none() { return },
                }
                if *shutdown.borrow() {
                    return;
                }
            }
        }
    }
}

async fn run_experiment(d: &Daemon, q: Queued, lifecycle: &mut mpsc::UnboundedReceiver<Lifecycle>) {
    let id = q.id;
    let monitor_v = {
        let mut live = d.live();
        live.mode = Mode::Experiment;
        live.current = Some(Current {
            id,
            started: false,
            stop_requested: false,
            episodes: EpisodeLog::new(),
            rows: Vec::new(),
        });
        live.monitor_voltage_v
    };
    d.experiment_frame(id, ExperimentState::Running);
    let outcome = drive(d, &q, lifecycle).await;
    // Every row the hub handed over has been tried once the writer answers: an
    // experiment with a hole is never finished, nor scored as if whole.
    let missing = {
        let recorder = d.recorder.clone();
        tokio::task::spawn_blocking(move || recorder.tally(id, TALLY_TIMEOUT))
            .await
            .ok()
            .flatten()
    };
    let hole = match missing {
        Some((handed, lost)) if lost > 0 => Some(format!(
            "{lost} of {handed} samples could not be recorded ({})",
            d.recorder
                .failing()
                .unwrap_or_else(|| "a write to the database failed".to_string())
        )),
        Some(_) => None,
        None => {
            tracing::warn!(
                "experiment {id}: the recorder did not confirm its samples within {} s",
                TALLY_TIMEOUT.as_secs()
            );
            None
        }
    };
    let mut pending_score: Option<Value> = None;
    let (state, message) = match outcome {
        _ if hole.is_some() => {
            let why = match outcome {
                Outcome::Finished(_) => None,
                Outcome::Stopped(m) | Outcome::Failed(m) => Some(m),
            };
            let hole = hole.unwrap_or_default();
            (
                ExperimentState::Failed,
                Some(why.map_or(hole.clone(), |w| format!("{hole}; {w}"))),
            )
        }
        Outcome::Finished(ticks) => {
            let scoring = {
                let live = d.live();
                let episodes = live
                    .current
                    .as_ref()
                    .map(|c| c.episodes.episodes().to_vec())
                    .unwrap_or_default();
                let score = motorlab_fdd::score(
                    &q.schedule,
                    d.period_s,
                    &episodes,
                    d.setup.config.scoring.settle_s,
                );
                crate::report::scoring_json(
                    d.period_s,
                    ticks,
                    q.schedule
                        .voltage_v
                        .unwrap_or(d.setup.config.loop_.voltage_v),
                    &q.schedule,
                    &episodes,
                    &score,
                )
            };
            d.recorder.score(id, scoring.clone());
            pending_score = Some(scoring);
            (ExperimentState::Finished, None)
        }
        Outcome::Stopped(msg) => (ExperimentState::Stopped, Some(msg)),
        Outcome::Failed(msg) => (ExperimentState::Failed, Some(msg)),
    };
    d.recorder.ended(id, state, message.clone());
    // Every outcome is an end for the webhooks; only a finished run has a score.
    let data =
        crate::closing::experiment_end(id, state, message.as_deref(), pending_score.as_ref(), None);
    let outbox = Arc::clone(&d.outbox);
    match tokio::task::spawn_blocking(move || outbox.enqueue("experiment.finished", data)).await {
        Ok(Ok(_)) => {}
        Ok(Err(e)) => {
            tracing::error!("experiment {id}'s end could not be queued for its webhooks: {e}")
        }
        Err(e) => {
            tracing::error!("experiment {id}'s end could not be queued for its webhooks: {e}")
        }
    }
    // Back to the previous mode: the monitoring voltage, monitoring time from now.
    let _ = d.command(Command::SetVoltage(monitor_v));
    {
        let mut live = d.live();
        live.current = None;
        live.monitor_origin = d.status.snapshot().loop_tick;
        if live.mode != Mode::Stopped {
            live.mode = if monitor_v != 0.0 {
                Mode::Monitoring
            } else {
                Mode::Idle
            };
        }
    }
    d.experiment_frame(id, state);
}

enum Outcome {
    Finished(u64),
    Stopped(String),
    Failed(String),
}

fn stop_requested(d: &Daemon) -> bool {
    d.live().current.as_ref().is_some_and(|c| c.stop_requested)
}

async fn drive(
    d: &Daemon,
    q: &Queued,
    lifecycle: &mut mpsc::UnboundedReceiver<Lifecycle>,
) -> Outcome {
    let id = q.id;
    let start = match ExperimentStart::new(
        id as u64,
        &q.schedule,
        d.period_s,
        d.setup.config.loop_.voltage_v,
    ) {
        Ok(s) => s,
        Err(e) => return Outcome::Failed(e.to_string()),
    };
    // From rest: 0 V first. The simulated card restarts its motor at rest when the
    // experiment starts, so only a real motor has to be waited for.
    if let Err(e) = d.command(Command::SetVoltage(0.0)) {
        return Outcome::Failed(e);
    }
    if d.card.kind != "sim" {
        let rest = rest_speed_rad_s(d);
        let since = Instant::now();
        let mut still = 0;
        while still < 20 {
            if stop_requested(d) {
                return Outcome::Stopped("stopped while the motor came to rest".to_string());
            }
            if d.live().loop_stop.is_some() {
                return Outcome::Failed("the loop stopped".to_string());
            }
            let speed = d.status.snapshot().speed_rad_s;
            still = if speed.abs() < rest { still + 1 } else { 0 };
            if since.elapsed() > REST_TIMEOUT {
                return Outcome::Failed(format!(
                    "the motor did not come to rest within {} s (still {speed:.3} rad/s)",
                    REST_TIMEOUT.as_secs()
                ));
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
    if stop_requested(d) {
        return Outcome::Stopped("stopped before its schedule started".to_string());
    }
    if let Err(e) = d.command(Command::StartExperiment(start)) {
        return Outcome::Failed(e);
    }
    // Generous: the schedule's own time, plus slack for a loaded machine. Clamped
    // (the API admits at most a day) so that no duration can overflow the deadline.
    let limit =
        Duration::from_secs_f64((q.schedule.duration_s * 2.0 + 30.0).clamp(30.0, 3.0 * 86_400.0));
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        let ev = tokio::select! {
            ev = lifecycle.recv() => ev,
            _ = tokio::time::sleep_until(deadline) => {
                let _ = d.command(Command::StopExperiment);
                return Outcome::Failed(format!("no end of the experiment after {} s", limit.as_secs()));
            }
        };
        match ev {
            Some(Lifecycle::Started(x)) if x == id => {
                d.recorder.started(id);
                if let Some(c) = d.live().current.as_mut() {
                    c.started = true;
                }
                // A stop asked while it was starting.
                if stop_requested(d) {
                    let _ = d.command(Command::StopExperiment);
                }
            }
            Some(Lifecycle::Finished(x, ticks)) if x == id => return Outcome::Finished(ticks),
            Some(Lifecycle::Stopped(x, ticks)) if x == id => {
                let why = if d.stopping.load(Ordering::Acquire) {
                    "the daemon shut down"
                } else {
                    "stopped on request"
                };
                return Outcome::Stopped(format!("{why} after {ticks} ticks"));
            }
            Some(Lifecycle::Rejected(x, why)) if x == id => return Outcome::Failed(why),
            // Unless a re-arm has replaced the loop since: then the stop is an old
            // loop's, left in the channel (the rest wait does not read it).
            Some(Lifecycle::LoopStopped(why)) if d.live().loop_stop.is_some() => {
                return Outcome::Failed(format!("the loop stopped: {why}"));
            }
            Some(_) => {}
            None => return Outcome::Failed("the daemon is shutting down".to_string()),
        }
    }
}

/// "At rest": 2 % of the model's steady speed at the loop voltage (at least
/// 0.02 rad/s), so tachogenerator noise does not keep a stopped motor "turning".
fn rest_speed_rad_s(d: &Daemon) -> f64 {
    let v = d.setup.config.loop_.voltage_v;
    let steady = d
        .setup
        .design
        .continuous
        .steady_state(v)
        .map_or(1.0, |x| x[1].abs());
    (0.02 * steady).max(0.02)
}

/// The provenance record of an experiment: everything needed to reproduce it.
pub fn provenance(d: &Daemon, schedule: &Value) -> Value {
    json!({
        "software": {"name": "motorlab", "version": d.version},
        "config": d.setup.config,
        "config_file": d.setup.source,
        "card": {"kind": d.card.kind, "board": d.card.board, "calibration": d.card.calibration},
        // A, B, C, Ad, Bd, L, poles and g, as `motorlab model --json` prints them.
        "design": crate::report::design_json(&d.setup.design),
        "thresholds": crate::report::alarm_json(&d.live().alarm),
        "schedule": schedule,
    })
}
