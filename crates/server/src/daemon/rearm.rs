//! Re-arming a stopped real-time loop without restarting the daemon (asked for by
//! `POST /api/loop/start`, [`crate::http::rearm`]).
//!
//! Key decision: a re-armed loop is a new loop, built as at start-up. The stopped
//! loop's thread is joined and its card dropped (a Comedi card's outputs are left at
//! 0 V), the card is opened again — which is its self-check: board, channels, ranges,
//! calibration — and a fresh loop thread and hub start on it. Nothing restarts by
//! itself: a trip that protects the motor (over-speed, deadman, a card failure)
//! stays latched until a user asks, and the re-armed loop starts idle at 0 V
//! whatever `[monitor] autostart` says, since the voltage it was applying may be
//! what tripped it. Until the new loop runs, the output stays at the 0 V the stop
//! left it at, and a failed self-check leaves the loop stopped.

use std::sync::{Arc, TryLockError};
use std::time::{Duration, Instant};

use motorlab_daq::DaqError;
use motorlab_rt::{Control, LoopConfig};

use super::hub::spawn_hub;
use super::start::{LoopStartError, open_card, spawn_loop};
use super::state::{Daemon, Mode, Threads, lock};

/// How long a re-arm waits for the hub to hand on the stopped loop's last samples
/// and events (it takes a few milliseconds).
pub const HUB_SETTLE: Duration = Duration::from_secs(5);

/// Why a re-arm did not happen; the loop stays as it was.
#[derive(Debug, thiserror::Error)]
pub enum RearmError {
    /// The loop runs: there is nothing to re-arm.
    #[error("the real-time loop is already running")]
    AlreadyRunning,
    /// Another re-arm is under way.
    #[error("a re-arm of the real-time loop is already under way")]
    InProgress,
    /// The daemon is shutting down.
    #[error("the daemon is shutting down")]
    ShuttingDown,
    /// The stopped loop's last samples are still being handed on.
    #[error("the stopped loop's last samples are still being recorded; try again in a moment")]
    Settling,
    /// The card failed its self-check (or could not be opened).
    #[error("the card failed its self-check: {0}; the loop stays stopped with the output at 0 V")]
    Card(DaqError),
    /// The loop could not be set up or its threads started.
    #[error("the real-time loop could not start: {0}; it stays stopped")]
    Loop(#[from] LoopStartError),
}

/// What a successful re-arm reports.
#[derive(Debug, Clone)]
pub struct Rearmed {
    /// Why the loop had stopped.
    pub was_stopped: String,
    /// The card's self-check, one fact per line.
    pub self_check: Vec<String>,
    /// What the self-check wants a user to see.
    pub warnings: Vec<String>,
}

/// Re-arms the stopped loop: joins the old one, re-opens (self-checks) the card,
/// starts a new loop idle at 0 V and its hub. Blocking (up to [`HUB_SETTLE`] plus
/// the card's self-check); call it off the async threads.
pub fn rearm(d: &Arc<Daemon>) -> Result<Rearmed, RearmError> {
    let _one_at_a_time = match d.rearming.try_lock() {
        Ok(g) => g,
        Err(TryLockError::WouldBlock) => return Err(RearmError::InProgress),
        Err(TryLockError::Poisoned(p)) => p.into_inner(),
    };
    if d.is_stopping() {
        return Err(RearmError::ShuttingDown);
    }
    let Some(was_stopped) = d.live().loop_stop.clone() else {
        return Err(RearmError::AlreadyRunning);
    };
    // The hub records what the stopped loop produced last, then ends.
    let since = Instant::now();
    while !d.hub_done() {
        if since.elapsed() > HUB_SETTLE {
            return Err(RearmError::Settling);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let (old_loop, old_hub) = d.take_threads();
    if let Some(hub) = old_hub {
        let _ = hub.join();
    }
    // The loop has stopped (in the safe state) before the hub ended, so its thread
    // has returned or is returning. Dropping what it gives back closes the card,
    // which must be free before it is opened again.
    drop(old_loop.map(motorlab_rt::Running::join));
    tracing::warn!("re-arming the real-time loop on request (it had stopped: {was_stopped})");
    let (card, self_check) = open_card(&d.setup).map_err(|e| {
        tracing::error!("re-arm refused: the card's self-check failed: {e}");
        RearmError::Card(e)
    })?;
    let warnings = card.warnings();
    let alarm = d.live().alarm;
    // The band in force, which a calibration may have changed since start-up.
    let engine = motorlab_run::engine(&d.setup, card, Some(alarm));
    // Its ticks go on from the old loop's: samples, frames, the backfill and
    // `?since_tick` number them, and a client must not take new ones for old.
    let first_loop_tick = d.status.snapshot().loop_tick;
    let config = LoopConfig {
        // Idle: the voltage it applied may be what tripped it.
        voltage_v: 0.0,
        first_loop_tick,
        ..motorlab_run::loop_config(&d.setup)
    };
    d.recorder.begin_segment(
        super::start::segment(&d.setup, &d.card, alarm, first_loop_tick),
        d.period_s,
    );
    let (running, control) = spawn_loop(engine, config)?;
    let Control {
        commands,
        samples,
        events,
        status,
    } = control;
    // The new loop's parts replace the old ones before anyone is let in.
    d.status.replace(status);
    *lock(&d.commands) = commands;
    d.hub_done
        .store(false, std::sync::atomic::Ordering::Release);
    {
        let mut live = d.live();
        // Monitoring time counts from the re-arm.
        live.monitor_origin = first_loop_tick;
        live.monitor_voltage_v = 0.0;
        live.mode = Mode::Idle;
        live.loop_stop = None;
    }
    // Clients learn that the loop runs again, idle, before its first samples (the
    // hub, started next, sends those).
    let _ = d.frames.send(crate::daemon::Frame {
        text: d.hello().into(),
        ticks: None,
    });
    let hub = match spawn_hub(d, samples, events) {
        Ok(h) => h,
        Err(e) => {
            // No hub, no loop: stop the new one in the safe state, and stay stopped.
            let why = LoopStartError::Hub(e);
            let _ = d.command(motorlab_rt::Command::Shutdown);
            drop(running.join());
            d.hub_done.store(true, std::sync::atomic::Ordering::Release);
            {
                let mut live = d.live();
                live.mode = Mode::Stopped;
                live.loop_stop = Some(format!("the re-armed loop: {why}; output set to 0 V"));
            }
            return Err(RearmError::Loop(why));
        }
    };
    *lock(&d.threads) = Threads {
        loop_thread: Some(running),
        hub: Some(hub),
    };
    d.work.notify_one();
    tracing::info!("the real-time loop runs again, idle at 0 V");
    Ok(Rearmed {
        was_stopped,
        self_check,
        warnings,
    })
}
