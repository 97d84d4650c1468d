//! The control side of a running loop: the command sender, the rings it reads, and
//! the handle that joins the thread.
//!
//! Key decision: the sender also collects the fault schedules the loop hands back,
//! so memory the loop was given is freed on this side, never on the real-time thread.

use std::sync::Arc;
use std::thread;

use motorlab_daq::{Daq, DaqError};
use motorlab_fdd::FaultInjector;
use rtrb::{Consumer, Producer};

use crate::engine::Engine;
use crate::messages::{Command, Event, Sample, StopReason};
use crate::settings::RealtimeReport;
use crate::stats::LoopStatus;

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
    pub(crate) commands: Producer<Command>,
    pub(crate) retired: Consumer<FaultInjector>,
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

/// What [`crate::RtLoop::run`] gives back.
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
    pub(crate) thread: thread::JoinHandle<LoopExit<D>>,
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
