//! Bringing the daemon up: the store and its locks, the card and its self-check,
//! the loop thread, the hub and the manager.
//!
//! Key decision: nothing touches the database before the storage lock is held, and
//! what a dead daemon left open (experiments, alarms) gets its end events before any
//! new one, so a restart never leaves an episode half-recorded.

use std::collections::VecDeque;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use motorlab_config::Setup;
use motorlab_daq::{Card, Daq};
use motorlab_rt::{Control, LoopConfig, MonotonicClock, RtLoop};
use tokio::sync::{Notify, broadcast, mpsc, watch};

use crate::store::{NewSegment, Retention, Store};

use super::hub::spawn_hub;
use super::manager::manager;
use super::state::{Daemon, Live, Mode, StatusCell, Threads, lock};
use super::stream::{BACKFILL_S, FRAME_BUFFER};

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
    /// The alarm log.
    #[error(transparent)]
    AlarmLog(#[from] crate::alarms::AlarmLogError),
    /// The card.
    #[error(transparent)]
    Card(#[from] motorlab_daq::DaqError),
    /// The loop.
    #[error("the real-time loop: {0}")]
    Loop(#[from] LoopStartError),
}

/// Why a loop (at start-up or at a re-arm) could not be started.
#[derive(Debug, thiserror::Error)]
pub enum LoopStartError {
    /// The loop refused its settings.
    #[error(transparent)]
    Setup(#[from] motorlab_rt::SetupError),
    /// Its thread did not start.
    #[error("starting its thread: {0}")]
    Thread(std::io::Error),
    /// The hub's thread did not start.
    #[error("starting the hub thread: {0}")]
    Hub(std::io::Error),
}

/// Opens the card, which runs its self-check, and logs what the check found: the
/// card and its self-check lines (start-up and re-arm alike).
pub(super) fn open_card(setup: &Setup) -> Result<(Card, Vec<String>), motorlab_daq::DaqError> {
    let card = Card::open(&setup.card)?;
    let self_check = card.self_check();
    for line in &self_check {
        tracing::info!("self-check: {line}");
    }
    for w in card.warnings() {
        tracing::warn!("{w}");
    }
    Ok((card, self_check))
}

/// The real-time loop on `engine`, on its own thread, with its control side; the
/// real-time settings it could not apply are logged (start-up and re-arm alike).
pub(crate) fn spawn_loop(
    engine: motorlab_rt::Engine<Card>,
    config: LoopConfig,
) -> Result<(motorlab_rt::Running<Card>, motorlab_rt::Control), LoopStartError> {
    let (lp, control) = RtLoop::new(engine, config, MonotonicClock)?;
    let running = lp.spawn().map_err(LoopStartError::Thread)?;
    for w in running.realtime.warnings() {
        tracing::warn!("{w}");
    }
    Ok((running, control))
}

/// The recording's segment of a loop about to start at `first_tick` (0 at
/// start-up; a re-armed loop goes on from the last one's ticks): when its tick 0
/// was, and what it runs (configuration, card, design, band, version), which
/// explains any recorded range afterwards.
pub(super) fn segment(
    setup: &Setup,
    card: &motorlab_daq::CardInfo,
    alarm: motorlab_fdd::AlarmConfig,
    first_tick: u64,
) -> NewSegment {
    let period_ms = setup.design.period_s() * 1000.0;
    NewSegment {
        origin_unix_ms: crate::clock::now_ms_f64() - first_tick as f64 * period_ms,
        first_tick,
        design: setup.design.observer.clone(),
        provenance: serde_json::json!({
            "software": {"name": "motorlab", "version": env!("CARGO_PKG_VERSION")},
            "config": setup.config,
            "config_file": setup.source,
            "card": {"kind": card.kind, "board": card.board, "calibration": card.calibration},
            "design": motorlab_run::report::design_json(&setup.design),
            "thresholds": motorlab_run::report::alarm_json(&alarm),
        }),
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
        let storage = &setup.config.storage;
        let opened = Store::open_with(
            storage_dir,
            storage.max_bytes,
            Retention::new(storage.retain_monitoring_h, storage.alarm_context_s),
        )?;
        let mut outbox = crate::webhook::Outbox::open(opened.store.path(), &setup.config.webhooks)?;
        if setup.config.nats.is_some() {
            outbox.enable_bus()?;
        }
        let outbox = Arc::new(outbox);
        let bus = setup.config.nats.as_ref().map(|n| {
            Arc::new(crate::bus::health::BusHealth::new(
                motorlab_config::redact::url(&n.url),
                n.bench.clone(),
                n.stream(),
            ))
        });
        if let Some(max) = setup.config.storage.max_bytes {
            outbox.limit_bytes(max)?;
        }
        // What a dead daemon left open gets its end events now (before any new one):
        // the episodes the alarm log had open (now `interrupted`), and the raises a
        // daemon before the log told its receivers of.
        let crate::alarms::OpenedLog {
            log: alarm_log,
            interrupted,
        } = crate::alarms::AlarmLog::open(opened.store.path())?;
        if let Some(max) = setup.config.storage.max_bytes {
            alarm_log.limit_bytes(max)?;
        }
        let now_ms = crate::clock::now_ms_f64();
        crate::daemon::closing::close_interrupted(&outbox, &interrupted, now_ms);
        crate::daemon::closing::close_alarms(&outbox, opened.store.path(), now_ms);
        crate::daemon::closing::close_experiments(&outbox, &opened.closed);
        let (card, self_check) = open_card(&setup)?;
        let card_info = card.info();
        let engine = motorlab_run::engine(&setup, card, None);
        let config = motorlab_run::loop_config(&setup);
        let autostart_v = config.voltage_v;
        // Before the loop's first tick: the ticks that follow belong to it.
        opened.recorder.begin_segment(
            segment(&setup, &card_info, setup.alarm, 0),
            setup.design.period_s(),
        );
        let (loop_thread, control) = spawn_loop(engine, config)?;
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
                raised_at: Vec::new(),
                recent: VecDeque::new(),
                recent_cap: (BACKFILL_S / period_s).ceil() as usize,
                ticks: Vec::new(),
                latch: setup.config.residual.latch,
                runs: super::state::Run::all(setup.detectors.len()),
            }),
            frames,
            version: env!("CARGO_PKG_VERSION"),
            ws_clients: std::sync::atomic::AtomicUsize::new(0),
            outbox: Arc::clone(&outbox),
            bus,
            alarm_log: Arc::new(alarm_log),
            commands: Mutex::new(commands),
            work: Notify::new(),
            lifecycle: lifecycle_tx,
            hub_done: AtomicBool::new(false),
            threads: Mutex::new(Threads::default()),
            rearming: Mutex::new(()),
            stopping: AtomicBool::new(false),
            last_broadcast_tick: std::sync::atomic::AtomicU64::new(u64::MAX),
            setup,
        });
        // A shelving recorded before the restart still expires by itself.
        if let Some(s) = daemon.alarm_log.shelving_recorded() {
            daemon.expire_at(s.until_unix_ms);
        }
        let hub = spawn_hub(&daemon, samples, events).map_err(LoopStartError::Hub)?;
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
}
