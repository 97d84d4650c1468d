//! Continuity of one client's stream: the samples it lost, from `first_tick`
//! continuity and the daemon's `gap` frames.
//!
//! Key decision: counted from the ticks the frames carry, not from time, so a
//! loss is a number of samples whatever the stream's pace.

/// Lost samples of one client's stream.
///
/// Two sources: a jump in `first_tick` (a frame starting after the tick the previous
/// one ended at: ticks `next..first_tick` are missing) and the daemon's `gap` frames
/// (ticks `from_tick..from_tick + missed`). The same loss is usually both announced by
/// a gap frame and then seen as a jump (or the other way round), so
/// [`lost`](Continuity::lost) is the size of the **union** of the two sets of ticks:
/// every tick counted once, whichever source saw it first. A gap frame right before
/// the daemon drops the client still counts; so does a silent jump.
/// [`unannounced`](Continuity::unannounced) is the part that no gap frame announced
/// (`lost − gap_missed`).
///
/// Ticks before the client's first frame are not lost (it joined then). A frame that
/// starts before the expected tick (duplicates, a restarted daemon) counts in
/// [`rewinds`](Continuity::rewinds) and the count goes on from there. Ticks arrive in
/// increasing order, so one high-water mark (`covered`: every tick below it is either
/// received or counted lost) is enough to take the union.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Continuity {
    next_tick: Option<u64>,
    covered: u64,
    lost: u64,
    jumped: u64,
    jumps: u64,
    rewinds: u64,
    gap_frames: u64,
    gap_missed: u64,
}

impl Continuity {
    /// A client that has seen nothing yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Counts ticks `from..to` as lost, except those already counted or received.
    fn add_lost(&mut self, from: u64, to: u64) {
        let from = from.max(self.covered);
        if to > from {
            self.lost += to - from;
            self.covered = to;
        }
    }

    /// A `samples` frame of `len` consecutive ticks starting at `first_tick`.
    pub fn on_samples(&mut self, first_tick: u64, len: u64) {
        if let Some(next) = self.next_tick {
            if first_tick > next {
                self.jumped += first_tick - next;
                self.jumps += 1;
                self.add_lost(next, first_tick);
            } else if first_tick < next {
                self.rewinds += 1;
                self.covered = first_tick;
            }
        }
        let end = first_tick.saturating_add(len);
        self.next_tick = Some(end);
        self.covered = self.covered.max(end);
    }

    /// A `gap` frame: this client will not get the `missed` samples from `from_tick`.
    pub fn on_gap(&mut self, from_tick: u64, missed: u64) {
        self.gap_frames += 1;
        self.gap_missed += missed;
        self.add_lost(from_tick, from_tick.saturating_add(missed));
    }

    /// Samples lost (see the type's docs).
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Lost samples that no gap frame announced (seen only as `first_tick` jumps).
    pub fn unannounced(&self) -> u64 {
        self.lost.saturating_sub(self.gap_missed)
    }

    /// Ticks missing between consecutive frames (`first_tick` continuity alone).
    pub fn jumped(&self) -> u64 {
        self.jumped
    }

    /// Discontinuities seen (frames that started after the expected tick).
    pub fn jumps(&self) -> u64 {
        self.jumps
    }

    /// Frames that started before the expected tick.
    pub fn rewinds(&self) -> u64 {
        self.rewinds
    }

    /// `gap` frames received.
    pub fn gap_frames(&self) -> u64 {
        self.gap_frames
    }

    /// Sum of the gap frames' `missed`.
    pub fn gap_missed(&self) -> u64 {
        self.gap_missed
    }

    /// The tick the next frame should start at (`None` before the first frame).
    pub fn next_tick(&self) -> Option<u64> {
        self.next_tick
    }
}
