//! The ticks around each alarm's raise, collected as a run goes for its
//! diagnosis ([`crate::diagnosis`]).
//!
//! Key decision: **a ring of the last ticks, not the run.** A diagnosis needs
//! [`Diagnoser::ticks_before`] ticks before a raise and [`Diagnoser::ticks_after`]
//! after it, so the collector keeps that many and hands over each raise's window
//! once its last tick is in (or, at the end, with what there is). The daemon's hub
//! and `motorlab simulate` collect the same way, and a day-long run holds seconds
//! of ticks, not the day. A window is cut at the tick that completes it, inside
//! [`DiagnosisWindows::keep`]: however many ticks come before the caller asks for
//! it (an accelerated loop hands the hub thousands at a time), the ring has not
//! moved past it yet. A caller that may learn of a raise only after more ticks
//! (the hub takes the loop's ticks and its events from two rings) gives that lag
//! as slack ([`DiagnosisWindows::with_slack`]): the ring keeps that many more.
//! A window is the raise's own stretch of consecutive ticks: it ends at a missed
//! period and at a change of segment (the daemon's: an experiment's start, where
//! the motor restarts from rest), since either would put a transient that is no
//! fault into the fit. Not for the real-time thread: a window is a fresh vector.

use std::collections::VecDeque;

use crate::diagnosis::{Diagnoser, DiagnosisTick};

/// One raise's ticks, ready for [`Diagnoser::diagnose`].
#[derive(Debug, Clone, PartialEq)]
pub struct DiagnosisWindow<K> {
    /// What the caller registered the raise as.
    pub key: K,
    /// The raising tick.
    pub raise_tick: u64,
    /// The window's first tick.
    pub first_tick: u64,
    /// Consecutive ticks from `first_tick`.
    pub ticks: Vec<DiagnosisTick>,
}

/// The recent ticks and the raises waiting for theirs.
#[derive(Debug, Clone)]
pub struct DiagnosisWindows<K> {
    before: u64,
    after: u64,
    /// Ticks kept beyond one window, for raises learnt of late.
    slack: u64,
    /// (tick, segment, its values).
    recent: VecDeque<(u64, u64, DiagnosisTick)>,
    waiting: Vec<(K, u64)>,
    /// Windows cut, not yet handed over.
    done: Vec<DiagnosisWindow<K>>,
}

impl<K: Copy> DiagnosisWindows<K> {
    /// A collector for `diagnoser`'s windows, told of each raise before the tick
    /// after it.
    pub fn new(diagnoser: &Diagnoser) -> Self {
        Self::with_slack(diagnoser, 0)
    }

    /// A collector told of a raise at most `slack_ticks` ticks after it.
    pub fn with_slack(diagnoser: &Diagnoser, slack_ticks: u64) -> Self {
        let (before, after) = (
            diagnoser.ticks_before() as u64,
            diagnoser.ticks_after() as u64,
        );
        Self {
            before,
            after,
            slack: slack_ticks,
            recent: VecDeque::with_capacity((before + after + slack_ticks + 2) as usize),
            waiting: Vec::new(),
            done: Vec::new(),
        }
    }

    /// Tick `tick` of segment `segment` (ticks come in increasing order; a gap is a
    /// missed period; a segment is a stretch of one run, e.g. an experiment's id or
    /// 0 for monitoring).
    pub fn keep(&mut self, tick: u64, segment: u64, t: DiagnosisTick) {
        if self.recent.len() as u64 > self.before + self.after + self.slack {
            self.recent.pop_front();
        }
        self.recent.push_back((tick, segment, t));
        let after = self.after;
        if self.waiting.iter().any(|&(_, raise)| tick >= raise + after) {
            self.cut(false);
        }
    }

    /// An alarm raised at `raise_tick`, known to the caller as `key`.
    pub fn raised(&mut self, key: K, raise_tick: u64) {
        self.waiting.push((key, raise_tick));
        // Learnt of late: its ticks may all be in already.
        if self
            .recent
            .back()
            .is_some_and(|&(newest, _, _)| newest >= raise_tick + self.after)
        {
            self.cut(false);
        }
    }

    /// The windows whose ticks after the raise are all in; every waiting one with
    /// what there is when `end` (the run or the loop stopped). A window is cut to
    /// the consecutive ticks of the raise's segment around it (a gap would shift
    /// every signature); one whose raising tick is missing is dropped.
    pub fn ready(&mut self, end: bool) -> Vec<DiagnosisWindow<K>> {
        self.cut(end);
        std::mem::take(&mut self.done)
    }

    /// Moves the windows whose ticks are in (every one when `end`) to `done`.
    fn cut(&mut self, end: bool) {
        let newest = self.recent.back().map(|(k, _, _)| *k);
        let (before, after) = (self.before, self.after);
        let recent = &self.recent;
        let out = &mut self.done;
        self.waiting.retain(|&(key, raise_tick)| {
            if !end && newest.is_none_or(|n| n < raise_tick + after) {
                return true;
            }
            let span = raise_tick.saturating_sub(before)..=raise_tick + after;
            let window: Vec<&(u64, u64, DiagnosisTick)> =
                recent.iter().filter(|(k, _, _)| span.contains(k)).collect();
            let Some(at) = window.iter().position(|(k, _, _)| *k == raise_tick) else {
                return false;
            };
            // The next tick of the same segment: the stretch goes on.
            let joined = |a: &(u64, u64, DiagnosisTick), b: &(u64, u64, DiagnosisTick)| {
                b.0 == a.0 + 1 && b.1 == a.1
            };
            let (mut lo, mut hi) = (at, at);
            while lo > 0 && joined(window[lo - 1], window[lo]) {
                lo -= 1;
            }
            while hi + 1 < window.len() && joined(window[hi], window[hi + 1]) {
                hi += 1;
            }
            out.push(DiagnosisWindow {
                key,
                raise_tick,
                first_tick: window[lo].0,
                ticks: window[lo..=hi].iter().map(|(_, _, t)| *t).collect(),
            });
            false
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DiagnosisConfig;

    fn tick(r: f64) -> DiagnosisTick {
        DiagnosisTick {
            r,
            y: 0.0,
            y_hat: 0.0,
            u_command_v: 6.0,
        }
    }

    /// The paper's design's diagnoser, with the default settings.
    fn diagnoser() -> Diagnoser {
        Diagnoser::new(
            &crate::MotorDesign::new(
                crate::MotorParams::PAPER,
                0.005,
                &crate::PoleSpec::S(vec![crate::Pole::Real(-15.0), crate::Pole::Real(-115.0)]),
            )
            .unwrap()
            .observer,
            DiagnosisConfig::default(),
        )
    }

    fn collector() -> (DiagnosisWindows<&'static str>, u64, u64) {
        let d = diagnoser();
        let (b, a) = (d.ticks_before() as u64, d.ticks_after() as u64);
        (DiagnosisWindows::new(&d), b, a)
    }

    // A raise's window is handed over once its last tick is in, holding exactly the
    // ticks around it; the ring never holds more than one window's worth.
    #[test]
    fn a_window_is_handed_over_when_its_ticks_after_the_raise_are_in() {
        let (mut w, before, after) = collector();
        let raise = before + 100;
        for k in 0..raise + after {
            w.keep(k, 0, tick(k as f64));
            if k == raise {
                w.raised("a", raise);
            }
            assert!(
                w.ready(false).is_empty(),
                "not before tick {}",
                raise + after
            );
        }
        w.keep(raise + after, 0, tick((raise + after) as f64));
        let got = w.ready(false);
        assert_eq!(got.len(), 1);
        let g = &got[0];
        assert_eq!(
            (g.key, g.raise_tick, g.first_tick),
            ("a", raise, raise - before)
        );
        assert_eq!(g.ticks.len() as u64, before + after + 1);
        assert!(
            g.ticks
                .iter()
                .enumerate()
                .all(|(i, t)| t.r == (g.first_tick + i as u64) as f64)
        );
        assert!(w.recent.len() as u64 <= before + after + 1);
        assert!(w.ready(true).is_empty(), "handed over once");
    }

    // At the end a waiting raise gets what there is. A missed period or a change of
    // segment cuts a window to the raise's own stretch; a raise whose own tick is
    // missing gets none.
    #[test]
    fn the_end_hands_over_what_there_is_and_a_gap_or_a_segment_cuts_a_window() {
        let (mut w, before, after) = collector();
        for k in 0..10 {
            w.keep(k, 0, tick(0.0));
        }
        w.raised("short", 5);
        assert!(w.ready(false).is_empty());
        let got = w.ready(true);
        assert_eq!((got.len(), got[0].ticks.len()), (1, 10));

        // Ticks 50..60 missed: a raise at 55 has no window; one at 100 starts at 60,
        // after the gap, and one at 30 ends at 49, before it.
        let (mut w, _, _) = collector();
        for k in (0..50).chain(60..100 + after + 10) {
            w.keep(k, 0, tick(k as f64));
        }
        w.raised("in the gap", 55);
        w.raised("after", 100);
        w.raised("before", 30);
        let got = w.ready(true);
        let span = |key| {
            got.iter()
                .find(|g| g.key == key)
                .map(|g| (g.first_tick, g.first_tick + g.ticks.len() as u64 - 1))
        };
        assert_eq!(span("in the gap"), None);
        assert_eq!(span("after"), Some((60, 100 + after)));
        assert_eq!(span("before"), Some((0, 49)));
        assert!(got.iter().all(|g| {
            g.ticks
                .iter()
                .enumerate()
                .all(|(i, t)| t.r == (g.first_tick + i as u64) as f64)
        }));

        // An experiment (segment 7) starts at tick 600: a raise at 700 sees none of
        // the monitoring before it, however long the history asked for.
        let (mut w, _, _) = collector();
        for k in 0..700 + after + 1 {
            w.keep(k, if k < 600 { 0 } else { 7 }, tick(k as f64));
        }
        w.raised("in the experiment", 700);
        let got = w.ready(false);
        assert_eq!(got.len(), 1);
        assert!(
            700 - before < 600,
            "the history would reach into monitoring"
        );
        assert_eq!(got[0].first_tick, 600);
        assert_eq!(got[0].ticks.len() as u64, 100 + after + 1);
    }

    // The daemon's hub asks for windows once a pass, and an accelerated loop hands it
    // thousands of ticks a pass: a window is cut at the tick that completes it, so
    // it is whole however many ticks were kept before it was asked for.
    #[test]
    fn a_window_is_whole_however_late_it_is_asked_for() {
        let (mut w, before, after) = collector();
        let raise = before + 10;
        for k in 0..=raise {
            w.keep(k, 0, tick(k as f64));
        }
        w.raised("late", raise);
        for k in raise + 1..raise + 10 * (before + after) {
            w.keep(k, 0, tick(k as f64));
        }
        let got = w.ready(false);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].first_tick, raise - before);
        assert_eq!(got[0].ticks.len() as u64, before + after + 1);
        assert_eq!(got[0].ticks.last().unwrap().r, (raise + after) as f64);
        assert!(w.recent.len() as u64 <= before + after + 1);
    }

    // The hub may learn of a raise up to one ring of ticks after it: with that
    // slack its window is still whole; without, its first ticks are gone.
    #[test]
    fn a_raise_learnt_of_late_keeps_its_window_within_the_slack() {
        let (_, before, after) = collector();
        let slack = 3 * (before + after);
        let diagnoser = diagnoser();
        let raise = before + 10;
        let run = |mut w: DiagnosisWindows<&'static str>| {
            for k in 0..=raise + slack {
                w.keep(k, 0, tick(k as f64));
            }
            w.raised("late", raise);
            w.ready(false)
        };
        let got = run(DiagnosisWindows::with_slack(&diagnoser, slack));
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].first_tick, raise - before);
        assert_eq!(got[0].ticks.len() as u64, before + after + 1);
        let without = run(DiagnosisWindows::new(&diagnoser));
        assert!(
            without.iter().all(|w| w.first_tick > raise - before),
            "without slack the window's first ticks are gone"
        );
    }
}
