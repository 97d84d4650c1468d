//! The hub: the thread that drains the real-time loop's rings.
//!
//! Key decision: a plain thread, not a tokio task, so that no amount of web traffic
//! delays it. Every 2 ms it empties the loop's rings, keeps the last seconds of
//! samples for new WebSocket clients, batches samples into frames, hands every
//! tick to the recorder, and turns the loop's events into alarm
//! frames and experiment transitions. It never waits on a client; it waits on the
//! recorder only for an accelerated (`pace = "free"`) loop, which then waits too.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use motorlab_fdd::{
    Diagnoser, DiagnosisConfig, DiagnosisTick, DiagnosisWindow, DiagnosisWindows, Transition,
};
use motorlab_rt::{EventKind, Sample, StopReason};

use crate::frames;

use super::state::{Daemon, Lifecycle, Mode};
use super::stream::{FRAME_EVERY, FRAME_MAX_SAMPLES, WireSample, samples_frame};

const HUB_NAP: Duration = Duration::from_millis(2);
/// With `pace = "free"`, the hub waits while the recorder has more ticks than this
/// still to take into its chunks (100 s of samples at 200 Hz). A hub pass hands over at
/// most one ring of samples ([`motorlab_rt::LoopConfig::sample_capacity`]) before it checks
/// again, and the recorder writes every chunk it closes at once, so the backlog never
/// exceeds this plus the ring's capacity plus one open chunk
/// ([`crate::store::CHUNK_S`] of ticks).
pub const ACCELERATED_BACKLOG_ROWS: u64 = 20_000;

/// The hub's pending WebSocket batch.
struct Batch {
    samples: Vec<WireSample>,
    first_seen: Instant,
    first_unix_ms: f64,
}

/// A residual episode's raise: its id, when the daemon saw it (Unix ms), and its
/// `t_s` (the experiment's or monitoring's time).
type RaiseKey = (i64, f64, f64);

/// A diagnosis to make: a raise and the ticks around it.
type Job = DiagnosisWindow<RaiseKey>;

/// The diagnoses waiting for their ticks, and the worker that makes them.
struct Diagnoses {
    windows: DiagnosisWindows<RaiseKey>,
    /// The segment of the ticks taken now: the last experiment started (0 before
    /// any). An experiment's start restarts the motor from rest, a discontinuity
    /// no diagnosis should fit; its end does not (the motor runs on, and the end
    /// of an injected fault is a real change).
    segment: u64,
    jobs: Option<std::sync::mpsc::SyncSender<Job>>,
    worker: Option<std::thread::JoinHandle<()>>,
}

/// Diagnoses queued for the worker at most; one more is dropped (its episode
/// keeps `diagnosis: null`) rather than wait.
const DIAGNOSES_QUEUED: usize = 64;

impl Diagnoses {
    /// The diagnosis worker, a thread of its own: a diagnosis takes milliseconds,
    /// and the hub must not wait for it.
    /// `lag_ticks`: how many ticks the hub may have taken past a raise before it
    /// handles the raise's event (one ring of samples: a pass counts the events,
    /// then drains the samples, and a raise published in between comes a pass later).
    fn start(d: &Arc<Daemon>, lag_ticks: u64) -> Diagnoses {
        let diagnoser = Diagnoser::new(&d.setup.design.observer, DiagnosisConfig::default());
        let windows = DiagnosisWindows::with_slack(&diagnoser, lag_ticks);
        let (tx, rx) = std::sync::mpsc::sync_channel::<Job>(DIAGNOSES_QUEUED);
        let dw = Arc::clone(d);
        let worker = std::thread::Builder::new()
            .name("motorlab-diagnosis".to_string())
            .spawn(move || {
                for job in rx {
                    diagnose(&dw, &diagnoser, job);
                }
            })
            .map_err(|e| {
                tracing::error!("the alarm diagnosis cannot start: {e}; alarms keep diagnosis null")
            })
            .ok();
        Diagnoses {
            windows,
            segment: 0,
            jobs: worker.as_ref().map(|_| tx),
            worker,
        }
    }

    /// Hands over each diagnosis whose ticks after the raise are in (all of them
    /// once the loop stopped, with what there is).
    fn hand_over(&mut self, loop_stopped: bool) {
        for job in self.windows.ready(loop_stopped) {
            let id = job.key.0;
            if let Some(tx) = &self.jobs
                && tx.try_send(job).is_err()
            {
                tracing::warn!("alarm {id}: the diagnosis worker is behind; no diagnosis");
            }
        }
    }

    /// Stops the worker after what it was given.
    fn finish(&mut self) {
        self.jobs = None;
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

/// Makes `job`'s diagnosis, logs it, and tells the stream and the webhooks (the
/// `alarm.raised` event left at the raise, before the diagnosis could be made).
fn diagnose(d: &Daemon, diagnoser: &Diagnoser, job: Job) {
    let (alarm_id, raised_unix_ms, raised_t_s) = job.key;
    let x = diagnoser.diagnose(job.first_tick, &job.ticks, job.raise_tick, None);
    let before_s = job.raise_tick.saturating_sub(x.onset_tick) as f64 * d.period_s;
    let diagnosis = crate::alarms::AlarmDiagnosis {
        kind: x.kind,
        target: x.target,
        onset_tick: x.onset_tick,
        onset_unix_ms: raised_unix_ms - before_s * 1000.0,
        onset_before_raise_s: before_s,
        onset_s: Some(raised_t_s - before_s).filter(|t| t.is_finite()),
        magnitude: x.magnitude,
        slope_per_s: x.slope_per_s,
        confidence: x.confidence,
    };
    if let Some(alarm) = d.alarm_log.diagnose(alarm_id, diagnosis) {
        let data = frames::record_data(&alarm);
        let shelved = alarm.shelved;
        let frame = frames::Frame::AlarmDiagnosed(frames::AlarmDiagnosed { alarm });
        d.broadcast(frames::encode(&frame), None);
        if !shelved && let Err(e) = d.outbox.enqueue("alarm.diagnosed", data) {
            tracing::error!(
                "alarm {alarm_id}'s diagnosis could not be queued for its webhooks: {e}"
            );
        }
    }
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
    let mut diagnoses = Diagnoses::start(&d, samples.buffer().capacity() as u64);
    loop {
        // A pass takes what the rings hold now and no more: an accelerated loop
        // refills its ring as fast as the hub empties it, and an unbounded drain
        // would hand the recorder any number of rows between two backlog checks.
        // The events are counted first: every sample pushed before one of them is
        // then among the samples counted, so an experiment's last samples are
        // recorded before it is finished.
        let events_now = events.slots();
        let mut samples_left = samples.slots();
        for _ in 0..events_now {
            let Ok(e) = events.pop() else { break };
            // The ticks before the event first, so that the hub sees them in the
            // loop's order: a raise then finds its diagnosis window's ticks before
            // it still kept, however many ticks an accelerated loop ran since, and
            // the first tick after an experiment is timed as monitoring. An alarm
            // is published after its tick's sample, every other event before the
            // tick it names (an experiment's start, its end: the first tick after).
            let before_tick = match e.kind {
                EventKind::Alarm { .. } => e.loop_tick + 1,
                _ => e.loop_tick,
            };
            samples_left -= drain_samples(
                &d,
                &mut samples,
                &mut batch,
                samples_left,
                Some(before_tick),
                &mut diagnoses,
            );
            if handle_event(&d, e, &mut diagnoses) {
                loop_stopped = true;
            }
        }
        drain_samples(
            &d,
            &mut samples,
            &mut batch,
            samples_left,
            None,
            &mut diagnoses,
        );
        note_peaks(&d);
        diagnoses.hand_over(loop_stopped);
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
                    &mut diagnoses,
                );
                loop_stopped = true;
            }
        }
        if loop_stopped && samples.is_empty() && events.is_empty() {
            diagnoses.hand_over(true);
            diagnoses.finish();
            d.hub_done.store(true, Ordering::Release);
            d.work.notify_one();
            return;
        }
        std::thread::sleep(HUB_NAP);
    }
}

/// Takes at most `count` samples from the loop's ring, and none from loop tick
/// `before_tick` on when given; how many it took.
fn drain_samples(
    d: &Daemon,
    samples: &mut rtrb::Consumer<Sample>,
    batch: &mut Batch,
    count: usize,
    before_tick: Option<u64>,
    diagnoses: &mut Diagnoses,
) -> usize {
    let period_s = d.period_s;
    let mut live = d.live();
    let mut taken = 0;
    for _ in 0..count {
        if let (Some(before), Ok(next)) = (before_tick, samples.peek())
            && next.loop_tick >= before
        {
            break;
        }
        let Ok(s) = samples.pop() else { break };
        taken += 1;
        let experiment = s.experiment.map(|id| id as i64);
        let t_s = match experiment {
            Some(_) => s.out.t_s,
            None => s.loop_tick.saturating_sub(live.monitor_origin) as f64 * period_s,
        };
        if let Some(c) = live.current.as_mut()
            && Some(c.id) == experiment
        {
            c.episodes.record(&s.out);
        }
        live.track_runs(s.loop_tick, &s.out);
        // A segment per experiment, from its start through the monitoring after
        // it: a diagnosis sees only its raise's stretch.
        if let Some(id) = s.experiment {
            diagnoses.segment = id;
        }
        diagnoses.windows.keep(
            s.loop_tick,
            diagnoses.segment,
            DiagnosisTick {
                r: s.out.r,
                y: s.out.y,
                y_hat: s.out.y_hat,
                u_command_v: s.u_command_v,
            },
        );
        live.ticks.push(s);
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
    taken
}

/// Each open residual episode's peak so far, for the API (the log's memory),
/// handed on only when it grew: not a lock of the log every pass. Once a pass,
/// after its samples.
fn note_peaks(d: &Daemon) {
    let mut live = d.live();
    let mut peaks: Vec<(i64, f64)> = Vec::new();
    for i in 0..live.runs.len() {
        let run = live.runs[i];
        let peak = run
            .current
            .and_then(|(start, peak)| {
                live.raised(run.source)
                    .filter(|a| a.tick == Some(start))
                    .and_then(|a| a.alarm_id)
                    .map(|id| (id, peak))
            })
            .filter(|p| run.noted != Some(*p));
        if let Some(p) = peak {
            live.runs[i].noted = Some(p);
            peaks.push(p);
        }
    }
    drop(live);
    for (id, peak) in peaks {
        d.alarm_log.note_peak(id, peak);
    }
    d.alarm_log.retry();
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
    let rows = std::mem::take(&mut d.live().ticks);
    if !rows.is_empty() {
        d.recorder.ticks(rows);
    }
    // An accelerated loop produces samples as fast as it can; without this the
    // recorder's queue would hold gigabytes. Waiting here fills the loop's ring, and
    // an accelerated loop then waits too (it never drops). At the real pace the hub
    // never waits on the disk: the backlog shows in the status instead.
    if d.setup.config.loop_.pace == motorlab_config::PaceSetting::Free {
        let since = Instant::now();
        while d.recorder.queued_rows() > ACCELERATED_BACKLOG_ROWS
            && since.elapsed() < Duration::from_secs(10)
        {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// An experiment ended at loop tick `loop_tick` (the first tick after it): its rows
/// go to the recorder, and monitoring time counts from that tick. Here, not in the
/// manager that learns of the end later: the ticks after it, and an alarm at the
/// first of them, would otherwise be timed from the monitoring before.
fn end_experiment(d: &Daemon, loop_tick: u64) {
    flush_rows(d);
    d.live().monitor_origin = loop_tick;
}

/// Handles one loop event; true when the loop has stopped.
fn handle_event(d: &Daemon, e: motorlab_rt::Event, diagnoses: &mut Diagnoses) -> bool {
    match e.kind {
        EventKind::Alarm {
            source,
            transition,
            experiment,
            tick,
            t_s,
            residual,
        } => {
            let experiment = experiment.map(|id| id as i64);
            let detector = frames::DetectorName::new(d.setup.detector_name(source))
                .unwrap_or(frames::DetectorName::BAND);
            let (state, side) = match transition {
                Transition::Raised(side) => (frames::AlarmState::Raised, side),
                Transition::Cleared => (frames::AlarmState::Cleared, None),
            };
            let mut live = d.live();
            let t_s = match experiment {
                Some(_) => t_s,
                None => e.loop_tick.saturating_sub(live.monitor_origin) as f64 * d.period_s,
            };
            let mut frame = frames::Alarm {
                experiment_tick: experiment.map(|_| tick),
                t_s: Some(t_s),
                side,
                residual: Some(residual),
                experiment_id: experiment,
                detector,
                ..frames::Alarm::transition(
                    state,
                    source.kind().into(),
                    e.loop_tick,
                    crate::clock::now_ms_f64(),
                )
            };
            let peak_of =
                |live: &super::state::Live, raise: &frames::Raise| live.peak(source, raise.tick);
            match transition {
                Transition::Raised(_) => {
                    // A raise never cleared (the detector restarted: an experiment's
                    // start, a re-arm) is closed before the new one.
                    let superseded = live
                        .take_raised(source)
                        .and_then(|a| a.raise())
                        .map(|r| (r, peak_of(&live, &r)));
                    let band = crate::alarms::BandLimits {
                        lower: live.alarm.band.lower,
                        upper: live.alarm.band.upper,
                    };
                    let latch = live.latch;
                    // The log, the outbox and the stream take no lock of ours.
                    drop(live);
                    if let Some((raise, peak)) = superseded {
                        d.close_alarm(raise, frames::ClosedBy::Reset, peak);
                    }
                    // Logged (on disk) before anyone is told.
                    d.alarm_log.raise(&mut frame, band, latch);
                    if source.kind() == motorlab_fdd::AlarmKind::Residual
                        && let Some(id) = frame.alarm_id
                    {
                        let t_s = frame.t_s.unwrap_or(f64::NAN);
                        diagnoses
                            .windows
                            .raised((id, frame.unix_ms, t_s), e.loop_tick);
                    }
                    {
                        let mut live = d.live();
                        live.alarms_raised += 1;
                        live.last_raise_tick = Some(e.loop_tick);
                        live.raised_at.push((source, frame.clone()));
                    }
                    let data = frame.data();
                    let shelved = frame.shelved;
                    d.broadcast(frames::encode(&frames::Frame::Alarm(frame)), None);
                    // Durable before the hub goes on: the outbox commits it (a few ms).
                    if !shelved && let Err(e) = d.outbox.enqueue("alarm.raised", data) {
                        tracing::error!("an alarm could not be queued for its webhooks: {e}");
                    }
                }
                // An alarm raised in an experiment may clear after it ended.
                Transition::Cleared => {
                    let mut peak = None;
                    if let Some(raised) = live.take_raised(source) {
                        frame.raised_tick = raised.tick;
                        frame.raised_experiment_id = raised.experiment_id;
                        frame.raised_side = raised.side;
                        frame.alarm_id = raised.alarm_id;
                        peak = raised.raise().and_then(|r| peak_of(&live, &r));
                    }
                    drop(live);
                    d.condition_ended(frame, peak, true);
                }
            }
            false
        }
        EventKind::ExperimentStarted { id } => {
            let _ = d.lifecycle.send(Lifecycle::Started(id as i64));
            false
        }
        EventKind::ExperimentFinished { id, ticks } => {
            end_experiment(d, e.loop_tick);
            let _ = d.lifecycle.send(Lifecycle::Finished(id as i64, ticks));
            false
        }
        EventKind::ExperimentStopped { id, ticks } => {
            end_experiment(d, e.loop_tick);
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
            if let Some(e) = &safe_state {
                text.push_str(&format!("; DRIVING THE OUTPUT TO 0 V FAILED: {e}"));
            }
            // An output that may still be driven is as bad as a fault.
            let severity = if reason.is_fault()
                || matches!(reason, StopReason::ControlGone)
                || safe_state.is_some()
            {
                tracing::error!("the real-time loop stopped: {text}");
                frames::Severity::Error
            } else {
                tracing::info!("the real-time loop stopped: {text}");
                frames::Severity::Info
            };
            flush_rows(d);
            {
                let mut live = d.live();
                live.mode = Mode::Stopped;
                live.loop_stop = Some(text.clone());
            }
            let stopped = frames::Stopped {
                reason: text.clone(),
                fault: reason.is_fault(),
                severity,
            };
            d.broadcast(frames::encode(&frames::Frame::Stopped(stopped)), None);
            let _ = d.lifecycle.send(Lifecycle::LoopStopped(text));
            true
        }
    }
}
