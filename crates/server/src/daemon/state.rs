//! The daemon's shared state: what it is doing, the loop in service, the queue, and
//! the stream's fan-out.
//!
//! Key decision: one short-held lock ([`Live`]) over the state that changes
//! together, taken by the hub, the manager and the handlers alike and never held
//! across an await or a blocking call; what the real-time loop must hear goes to it
//! as a [`Command`] through its ring, so no lock here is ever on the loop's path.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use motorlab_config::Setup;
use motorlab_daq::{Card, CardInfo};
use motorlab_fdd::{AlarmConfig, AlarmSource, EpisodeLog, Schedule, Side};
use motorlab_rt::{Command, CommandSender, LoopStatus, SendError, StopReason};
use tokio::sync::{Notify, broadcast, mpsc};

use crate::alarms::{AckError, AlarmLog, AlarmLogError, AlarmRecord, ConditionEnd, Shelving};
use crate::frames;
// In the model (the frames carry it too); here where the daemon keeps it.
use crate::model::ExperimentState;
pub use crate::model::Mode;
use crate::store::{Recorder, Store};

use super::stream::{BACKFILL_S, FRAME_MAX_SAMPLES, Frame, WireSample, samples_frame};

/// A queued experiment.
#[derive(Debug)]
pub struct Queued {
    /// Its identifier.
    pub id: i64,
    /// Its schedule.
    pub schedule: Schedule,
    /// Its start, made once at admission ([`motorlab_rt::prepare`]): the manager
    /// sends it to the loop as it is, so a schedule is checked once.
    pub prepared: motorlab_rt::Prepared,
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
    pub(super) episodes: EpisodeLog,
}

impl Current {
    /// Its id and phase, for the status answers.
    pub fn view(&self) -> crate::model::CurrentExperiment {
        crate::model::CurrentExperiment {
            id: self.id,
            phase: if self.started { "running" } else { "resting" },
        }
    }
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
    /// The raise frame of each alarm in force, by its source (the band, validity,
    /// a sequential detector's side): its clearing names the raise it ends, and
    /// `hello` tells a new client.
    pub(super) raised_at: Vec<(AlarmSource, frames::Alarm)>,
    pub(super) recent: VecDeque<WireSample>,
    pub(super) recent_cap: usize,
    /// Ticks drained from the loop and not yet handed to the recorder.
    pub(super) ticks: Vec<motorlab_rt::Sample>,
    /// Whether an alarm raised now is latched (`[residual] latch`).
    pub latch: bool,
    /// Each residual alarm's runs of raised ticks (the band's, and each side of
    /// each sequential detector's), for the episodes' peaks.
    pub(super) runs: Vec<Run>,
}

/// One residual alarm's runs of raised ticks: the current one's first tick and
/// largest |r| (the episode's peak), and the run before it (an episode whose
/// clearing the hub handles after the samples that followed it).
#[derive(Debug, Clone, Copy)]
pub(super) struct Run {
    pub(super) source: AlarmSource,
    pub(super) current: Option<(u64, f64)>,
    pub(super) last: Option<(u64, f64)>,
    /// The last peak handed to the alarm log: its episode and value.
    pub(super) noted: Option<(i64, f64)>,
}

impl Run {
    /// The runs a loop with `sequential` detectors keeps.
    pub(super) fn all(sequential: usize) -> Vec<Run> {
        let sides = (0..sequential.min(motorlab_fdd::MAX_SEQUENTIAL) as u8).flat_map(|index| {
            [Side::Upper, Side::Lower].map(|side| AlarmSource::Sequential { index, side })
        });
        std::iter::once(AlarmSource::Band)
            .chain(sides)
            .map(|source| Run {
                source,
                current: None,
                last: None,
                noted: None,
            })
            .collect()
    }
}

impl Live {
    /// The largest |r| of the episode of `source` raised at loop tick
    /// `raised_tick`, as far as the samples handed on so far show it.
    pub(super) fn peak(&self, source: AlarmSource, raised_tick: u64) -> Option<f64> {
        self.runs
            .iter()
            .filter(|r| r.source == source)
            .flat_map(|r| [r.current, r.last])
            .flatten()
            .find(|(start, _)| *start == raised_tick)
            .map(|(_, peak)| peak)
    }

    /// Follows every residual alarm's runs of raised ticks, sample by sample.
    pub(super) fn track_runs(&mut self, loop_tick: u64, out: &motorlab_fdd::TickOutput) {
        let abs_r = if out.r.is_finite() { out.r.abs() } else { 0.0 };
        for run in &mut self.runs {
            let raised = match run.source {
                AlarmSource::Band => out.residual_alarm.is_some(),
                AlarmSource::Sequential { index, side } => {
                    out.sequential.is_raised(usize::from(index), side)
                }
                AlarmSource::Validity => false,
            };
            match (raised, run.current.as_mut()) {
                (true, Some((_, peak))) => *peak = peak.max(abs_r),
                (true, None) => run.current = Some((loop_tick, abs_r)),
                (false, Some(_)) => run.last = run.current.take(),
                (false, None) => {}
            }
        }
    }

    /// The raise in force of `source`, taken out.
    pub(super) fn take_raised(&mut self, source: AlarmSource) -> Option<frames::Alarm> {
        let i = self.raised_at.iter().position(|(s, _)| *s == source)?;
        Some(self.raised_at.swap_remove(i).1)
    }

    /// The raise in force of `source`.
    pub(super) fn raised(&self, source: AlarmSource) -> Option<&frames::Alarm> {
        self.raised_at
            .iter()
            .find(|(s, _)| *s == source)
            .map(|(_, a)| a)
    }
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
    /// The lab bus's health (`[nats]`; `None`: no bus).
    pub bus: Option<Arc<crate::bus::health::BusHealth>>,
    /// The alarm log (in the same database).
    pub alarm_log: Arc<AlarmLog>,
    pub(crate) commands: Mutex<CommandSender>,
    pub(crate) work: Notify,
    pub(crate) lifecycle: mpsc::UnboundedSender<Lifecycle>,
    pub(crate) hub_done: AtomicBool,
    /// The loop thread and the hub thread in service: joined at shutdown, or when a
    /// stopped loop is re-armed ([`crate::daemon::rearm`]).
    pub(crate) threads: Mutex<Threads>,
    /// Held while a re-arm runs, and by shutdown: one at a time.
    pub(crate) rearming: Mutex<()>,
    pub(super) stopping: AtomicBool,
    /// The last loop tick sent in a samples frame: a new client's backfill ends
    /// there, and the live frames it receives begin after it.
    pub(super) last_broadcast_tick: std::sync::atomic::AtomicU64,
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

pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Daemon {
    /// Sends a command to the loop.
    pub fn command(&self, c: Command) -> Result<(), SendError> {
        // What explains a recorded range afterwards: the band and the voltage
        // outside experiments, with the tick they were sent at.
        let event = match &c {
            Command::SetVoltage(v) => Some(("voltage", serde_json::json!({ "voltage_v": v }))),
            Command::SetAlarm(a) => Some(("band", motorlab_run::report::alarm_json(a))),
            _ => None,
        };
        lock(&self.commands).send(c)?;
        if let Some((kind, data)) = event {
            self.recorder
                .event(self.status.snapshot().loop_tick, kind, data);
        }
        Ok(())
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
    pub fn set_alarm(&self, alarm: AlarmConfig) -> Result<(), SendError> {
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
    pub(super) fn end_unrun(
        &self,
        id: i64,
        state: ExperimentState,
        message: &str,
        closed_by: Option<&str>,
    ) {
        self.recorder.ended(id, state, Some(message.to_string()));
        self.experiment_frame(id, state);
        let data =
            crate::daemon::closing::experiment_end(id, state, Some(message), None, closed_by);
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
        let raised: Vec<(frames::Raise, Option<f64>)> = {
            let mut live = self.live();
            let raises: Vec<(AlarmSource, frames::Raise)> = std::mem::take(&mut live.raised_at)
                .into_iter()
                .filter_map(|(source, a)| a.raise().map(|r| (source, r)))
                .collect();
            raises
                .into_iter()
                .map(|(source, r)| (r, live.peak(source, r.tick)))
                .collect()
        };
        for (raise, peak) in raised {
            self.close_alarm(raise, frames::ClosedBy::Shutdown, peak);
        }
        // Latched episodes whose condition ended end too: their receivers get the
        // closing their latch held back.
        for closing in self.alarm_log.end_held(crate::clock::now_ms_f64()) {
            self.announce_end(closing);
        }
        // The end of the stream: an empty frame, the last one (see ws.rs).
        self.broadcast(String::new(), None);
    }

    /// Closes the alarm raised as `raise` that no clearing will end (`peak`: its
    /// largest |r| seen): logged, then its frame and its `alarm.cleared`, saying
    /// who closed it; a latched one is held open (a shutdown ends it all the same).
    pub(super) fn close_alarm(
        &self,
        raise: frames::Raise,
        closed_by: frames::ClosedBy,
        peak: Option<f64>,
    ) {
        let closing = frames::Alarm::closing(raise, closed_by, crate::clock::now_ms_f64());
        let hold = closed_by != frames::ClosedBy::Shutdown;
        self.condition_ended(closing, peak, hold);
    }

    /// The condition of an alarm ended (`clearing`: its clearing or closing):
    /// logged first, then told.
    pub(super) fn condition_ended(&self, clearing: frames::Alarm, peak: Option<f64>, hold: bool) {
        match self.alarm_log.condition_ended(clearing, peak, hold) {
            ConditionEnd::Ended(c) => self.announce_end(c),
            // The stream hears that the condition ended; the receivers hear of the
            // clearing when someone acknowledges it.
            ConditionEnd::Latched(l) => {
                self.broadcast(frames::encode(&frames::Frame::Alarm(l)), None);
            }
        }
    }

    /// Sends the end of an alarm episode: its frame, and its `alarm.cleared` unless
    /// it was raised while alarms were shelved.
    pub(super) fn announce_end(&self, clearing: frames::Alarm) {
        let data = clearing.data();
        let shelved = clearing.shelved;
        self.broadcast(frames::encode(&frames::Frame::Alarm(clearing)), None);
        if !shelved && let Err(e) = self.outbox.enqueue("alarm.cleared", data) {
            tracing::error!("an alarm's clearing could not be queued for its webhooks: {e}");
        }
    }

    /// Acknowledges alarm episode `id` (who, why): logged, then its frame and its
    /// `alarm.acknowledged`; a latched episode whose condition ended ends now.
    /// Blocking (a commit).
    pub fn acknowledge(
        &self,
        id: i64,
        by: &str,
        comment: Option<&str>,
    ) -> Result<AlarmRecord, AckError> {
        let acked = self
            .alarm_log
            .acknowledge(id, by, comment, crate::clock::now_ms_f64())?;
        self.announce_ack(acked.clone());
        Ok(acked.record)
    }

    /// Acknowledges every unacknowledged episode at once; see [`Daemon::acknowledge`].
    pub fn acknowledge_all(
        &self,
        by: &str,
        comment: Option<&str>,
    ) -> Result<Vec<AlarmRecord>, AckError> {
        let acked = self
            .alarm_log
            .acknowledge_all(by, comment, crate::clock::now_ms_f64())?;
        Ok(acked
            .into_iter()
            .map(|a| {
                let record = a.record.clone();
                self.announce_ack(a);
                record
            })
            .collect())
    }

    fn announce_ack(&self, acked: crate::alarms::Acked) {
        let data = frames::record_data(&acked.record);
        let shelved = acked.record.shelved;
        let frame = frames::Frame::AlarmAcknowledged(frames::AlarmAcknowledged {
            alarm: acked.record,
        });
        self.broadcast(frames::encode(&frame), None);
        if !shelved && let Err(e) = self.outbox.enqueue("alarm.acknowledged", data) {
            tracing::error!("an acknowledgement could not be queued for its webhooks: {e}");
        }
        if let Some(clearing) = acked.released {
            self.announce_end(clearing);
        }
    }

    /// Shelves alarms as `s` says (replacing a shelving in force), tells the
    /// stream, and sees that it expires by itself. Blocking (a commit).
    pub fn shelve(self: &Arc<Self>, s: Shelving) -> Result<Shelving, AlarmLogError> {
        self.alarm_log.shelve(s.clone())?;
        self.shelving_frame(Some(s.clone()));
        self.expire_at(s.until_unix_ms);
        Ok(s)
    }

    /// Ends the shelving in force now; `None` when there was none.
    pub fn unshelve(&self) -> Result<Option<Shelving>, AlarmLogError> {
        let ended = self.alarm_log.unshelve(crate::clock::now_ms_f64())?;
        if ended.is_some() {
            self.shelving_frame(None);
        }
        Ok(ended)
    }

    fn shelving_frame(&self, shelving: Option<Shelving>) {
        let frame = frames::Frame::Shelving(frames::ShelvingFrame { shelving });
        self.broadcast(frames::encode(&frame), None);
    }

    /// Ends the shelving due at `until_unix_ms` then, if it is still the one in
    /// force (a task that holds no reference to the daemon: it may outlive it).
    pub(crate) fn expire_at(self: &Arc<Self>, until_unix_ms: f64) {
        let Ok(rt) = tokio::runtime::Handle::try_current() else {
            return;
        };
        let weak = Arc::downgrade(self);
        rt.spawn(async move {
            loop {
                let left_ms = until_unix_ms - crate::clock::now_ms_f64();
                if left_ms <= 0.0 {
                    break;
                }
                // Never more than a minute at once: a clock stepped forward is
                // caught up within it.
                let nap = std::time::Duration::from_secs_f64((left_ms / 1000.0).min(60.0));
                tokio::time::sleep(nap + std::time::Duration::from_millis(1)).await;
            }
            let Some(d) = weak.upgrade() else { return };
            let expired = tokio::task::spawn_blocking(move || {
                let ended = d.alarm_log.expire(crate::clock::now_ms_f64());
                match ended {
                    Ok(Some(_)) => {
                        tracing::info!("alarm shelving expired");
                        d.shelving_frame(None);
                    }
                    Ok(None) => {}
                    Err(e) => tracing::error!("an expired shelving could not be ended: {e}"),
                }
            });
            let _ = expired.await;
        });
    }

    /// Whether the hub has finished (the loop stopped and everything was handed on).
    pub fn hub_done(&self) -> bool {
        self.hub_done.load(Ordering::Acquire)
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

    pub(super) fn broadcast(&self, text: String, ticks: Option<(u64, u64)>) {
        // No receivers is not an error: nobody is watching.
        let _ = self.frames.send(Frame {
            text: text.into(),
            ticks,
        });
    }

    pub(super) fn experiment_frame(&self, id: i64, state: ExperimentState) {
        let frame = frames::Frame::Experiment(frames::Experiment { id, state });
        self.broadcast(frames::encode(&frame), None);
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
                frames.push(frames::encode(&frames::Frame::Gap(frames::Gap {
                    from_tick: since,
                    to_tick: oldest - 1,
                    missed: oldest - since,
                    missed_frames: None,
                    reason: frames::GapReason::OlderThanBackfill,
                })));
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

    /// The raise frames of every alarm in force: those the detector holds raised,
    /// then the latched episodes awaiting their acknowledgement (the alarm log's).
    /// The live state's lock is released before the log's is taken, the order the
    /// hub takes them in.
    pub fn raises_in_force(&self) -> Vec<frames::Alarm> {
        let mut alarms: Vec<frames::Alarm> = self
            .live()
            .raised_at
            .iter()
            .map(|(_, a)| a.clone())
            .collect();
        alarms.extend(self.alarm_log.held_raises());
        alarms
    }

    /// The `hello` frame.
    pub fn hello(&self) -> String {
        let live = self.live();
        let hello = frames::Hello {
            version: self.version,
            period_s: self.period_s,
            band: frames::BandLimits {
                lower: live.alarm.band.lower,
                upper: live.alarm.band.upper,
            },
            mode: live.mode,
            experiment_id: live.current.as_ref().map(|c| c.id),
            backfill_s: BACKFILL_S,
            alarms: Vec::new(),
            shelving: None,
        };
        drop(live);
        let mut hello = hello;
        hello.alarms = self.raises_in_force();
        hello.shelving = self.alarm_log.shelving(crate::clock::now_ms_f64());
        frames::encode(&frames::Frame::Hello(hello))
    }
}
