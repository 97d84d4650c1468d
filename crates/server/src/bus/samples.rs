//! The bench's samples on `<prefix>.<bench>.samples` (core NATS): the WebSocket's
//! own frames (`samples = "full"`), or [`DECIMATED_HZ`] buckets of min and max
//! (`"decimated"`, the default), enough for a lab view's sparkline.
//!
//! Key decision: this reads the frames the hub already made for the WebSocket, as
//! one more subscriber of their `broadcast` channel, so the bus adds nothing to the
//! hub's pass and a bus that is slow or down only makes this subscriber lag and
//! drop (counted), never the hub wait. Samples are live data: nothing is kept for a
//! bus that is down.

use std::sync::atomic::Ordering;

use motorlab_config::nats::{DECIMATED_HZ, SamplesSetting, Subject};
use serde::Deserialize;
use tokio::sync::{broadcast, watch};

use super::link::Link;
use super::messages::{SamplesMinMax, encode};
use crate::daemon::Frame;

/// Buckets in one decimated message: a quarter second at 20 Hz.
const BUCKETS_PER_MESSAGE: usize = 5;

/// The part of a WebSocket `samples` frame decimation reads.
#[derive(Deserialize)]
struct WsSamples {
    experiment_id: Option<i64>,
    first_tick: u64,
    t_s: Vec<Option<f64>>,
    u_v: Vec<Option<f64>>,
    y: Vec<Option<f64>>,
    r: Vec<Option<f64>>,
    alarm: Vec<u8>,
}

/// Turns consecutive ticks into min/max buckets, and buckets into messages.
pub(super) struct Decimator {
    bench: String,
    ticks_per_bucket: u64,
    /// The tick the next sample must have to continue the message; `None` at the
    /// start or after a flush.
    next_tick: Option<u64>,
    experiment: Option<i64>,
    bucket: Option<Bucket>,
    out: Option<SamplesMinMax>,
}

#[derive(Clone, Copy)]
struct Bucket {
    index: u64,
    t_s: f64,
    r: (f64, f64),
    y: (f64, f64),
    u_v: Option<f64>,
    alarm: bool,
}

fn widen(range: (f64, f64), v: Option<f64>) -> (f64, f64) {
    match v {
        Some(v) if v.is_finite() => (range.0.min(v), range.1.max(v)),
        _ => range,
    }
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl Decimator {
    /// Buckets of `1 / DECIMATED_HZ` s at loop period `period_s`.
    pub(super) fn new(bench: &str, period_s: f64) -> Decimator {
        let ticks = (1.0 / (DECIMATED_HZ * period_s)).round().max(1.0) as u64;
        Decimator {
            bench: bench.to_string(),
            ticks_per_bucket: ticks,
            next_tick: None,
            experiment: None,
            bucket: None,
            out: None,
        }
    }

    /// Takes one WebSocket samples frame; returns the messages it completed.
    pub(super) fn push_frame(&mut self, text: &str, unix_ms: f64) -> Vec<SamplesMinMax> {
        let Ok(f) = serde_json::from_str::<WsSamples>(text) else {
            return Vec::new();
        };
        let mut done = Vec::new();
        for i in 0..f.t_s.len() {
            let tick = f.first_tick + i as u64;
            let at = |c: &Vec<Option<f64>>| c.get(i).copied().flatten();
            // A gap, or another experiment: what came before is sent on its own,
            // so the buckets of one message follow each other.
            if self.next_tick.is_some_and(|n| n != tick) || self.experiment != f.experiment_id {
                self.close_bucket();
                done.extend(self.out.take());
            }
            self.experiment = f.experiment_id;
            self.next_tick = Some(tick + 1);
            let index = tick / self.ticks_per_bucket;
            if self.bucket.is_some_and(|b| b.index != index) {
                self.close_bucket();
                if self
                    .out
                    .as_ref()
                    .is_some_and(|o| o.t_s.len() >= BUCKETS_PER_MESSAGE)
                {
                    done.extend(self.out.take());
                }
            }
            let b = self.bucket.get_or_insert(Bucket {
                index,
                t_s: at(&f.t_s).unwrap_or(f64::NAN),
                r: (f64::INFINITY, f64::NEG_INFINITY),
                y: (f64::INFINITY, f64::NEG_INFINITY),
                u_v: None,
                alarm: false,
            });
            b.r = widen(b.r, at(&f.r));
            b.y = widen(b.y, at(&f.y));
            b.u_v = at(&f.u_v).or(b.u_v);
            b.alarm |= f.alarm.get(i).is_some_and(|a| *a != 0);
        }
        for m in &mut done {
            m.unix_ms = unix_ms;
        }
        done
    }

    fn close_bucket(&mut self) {
        let Some(b) = self.bucket.take() else { return };
        let out = self.out.get_or_insert_with(|| SamplesMinMax {
            type_: "samples_minmax",
            bench: self.bench.clone(),
            first_tick: b.index * self.ticks_per_bucket,
            ticks_per_bucket: self.ticks_per_bucket,
            unix_ms: 0.0,
            experiment_id: self.experiment,
            t_s: Vec::new(),
            r_min: Vec::new(),
            r_max: Vec::new(),
            y_min: Vec::new(),
            y_max: Vec::new(),
            u_v: Vec::new(),
            alarm: Vec::new(),
        });
        out.t_s.push(b.t_s);
        out.r_min.push(finite(b.r.0));
        out.r_max.push(finite(b.r.1));
        out.y_min.push(finite(b.y.0));
        out.y_max.push(finite(b.y.1));
        out.u_v.push(b.u_v);
        out.alarm.push(u8::from(b.alarm));
    }
}

/// Sends the samples until `shutdown` or the end of the stream.
pub(super) async fn run(
    link: Link,
    period_s: f64,
    mut frames: broadcast::Receiver<Frame>,
    mut shutdown: watch::Receiver<bool>,
) {
    let Link {
        n,
        client,
        up,
        health,
        ..
    } = link;
    let subject = n.subject(Subject::Samples);
    let mut decimator = Decimator::new(&n.bench, period_s);
    loop {
        let frame = tokio::select! {
            f = frames.recv() => f,
            _ = shutdown.changed() => return,
        };
        let frame = match frame {
            Ok(f) => f,
            Err(broadcast::error::RecvError::Lagged(k)) => {
                health.samples_dropped.fetch_add(k, Ordering::Relaxed);
                continue;
            }
            Err(broadcast::error::RecvError::Closed) => return,
        };
        if frame.ticks.is_none() {
            continue;
        }
        let messages: Vec<String> = match n.samples {
            SamplesSetting::Off => return,
            SamplesSetting::Full => vec![frame.text.to_string()],
            SamplesSetting::Decimated => decimator
                .push_frame(&frame.text, crate::clock::now_ms_f64())
                .iter()
                .map(encode)
                .collect(),
        };
        for m in messages {
            // Down: dropped here, not buffered in the client for later.
            if *up.borrow() && client.publish(subject.clone(), m.into()).await.is_ok() {
                health.samples_sent.fetch_add(1, Ordering::Relaxed);
            } else {
                health.samples_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(first_tick: u64, r: &[f64], experiment: Option<i64>) -> String {
        serde_json::json!({
            "type": "samples", "experiment_id": experiment, "first_tick": first_tick,
            "unix_ms": 0.0,
            "t_s": (0..r.len()).map(|i| (first_tick + i as u64) as f64 * 0.005).collect::<Vec<_>>(),
            "u_v": vec![6.0; r.len()], "y": r, "y_hat": r, "r": r,
            "alarm": r.iter().map(|v| u8::from(v.abs() > 0.5)).collect::<Vec<_>>(),
        })
        .to_string()
    }

    #[test]
    fn buckets_hold_the_min_and_max_of_their_ticks() {
        let mut d = Decimator::new("b1", 0.005);
        assert_eq!(d.ticks_per_bucket, 10);
        // 60 ticks: buckets 0..5 complete once tick 50 arrives.
        let r: Vec<f64> = (0..60)
            .map(|i| if i == 23 { 0.9 } else { (i % 10) as f64 * 0.01 })
            .collect();
        let out = d.push_frame(&frame(0, &r, None), 1.0);
        assert_eq!(out.len(), 1);
        let m = &out[0];
        assert_eq!(m.first_tick, 0);
        assert_eq!(m.t_s.len(), BUCKETS_PER_MESSAGE);
        assert_eq!(m.r_min[0], Some(0.0));
        assert_eq!(m.r_max[0], Some(0.09));
        assert_eq!(m.r_max[2], Some(0.9));
        assert_eq!(m.alarm, [0, 0, 1, 0, 0]);
        assert_eq!(m.t_s[1], 0.05);
    }

    #[test]
    fn a_gap_or_another_experiment_starts_a_new_message() {
        let mut d = Decimator::new("b1", 0.005);
        assert!(d.push_frame(&frame(0, &[0.0; 25], None), 1.0).is_empty());
        // Ticks 25..30 missing.
        let out = d.push_frame(&frame(30, &[0.1; 5], None), 2.0);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].t_s.len(), 3, "buckets 0, 1 and the partial 2");
        let out = d.push_frame(&frame(35, &[0.2; 1], Some(7)), 3.0);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].first_tick, 30);
        assert_eq!(out[0].experiment_id, None);
    }
}
