//! The frames as the tool reads them, and what one reading client counts.
//!
//! Key decision: an independent parser (it reads only the fields it measures, and
//! the lengths of the sample columns without decoding them), so the tool checks
//! the daemon's stream instead of sharing the daemon's own types.

use std::fmt;

use serde::de::{self, Deserializer, IgnoredAny, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};

use crate::continuity::*;
use crate::latency::*;

/// Length of a JSON array, read without building it; `None` for any other value (so an
/// event whose field of the same name is a scalar still parses).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ColumnLen(Option<usize>);

impl<'de> Deserialize<'de> for ColumnLen {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(ColumnLenVisitor)
    }
}

struct ColumnLenVisitor;

impl<'de> Visitor<'de> for ColumnLenVisitor {
    type Value = ColumnLen;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("any JSON value")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut a: A) -> Result<ColumnLen, A::Error> {
        let mut n = 0;
        while a.next_element::<IgnoredAny>()?.is_some() {
            n += 1;
        }
        Ok(ColumnLen(Some(n)))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut a: A) -> Result<ColumnLen, A::Error> {
        while a.next_entry::<IgnoredAny, IgnoredAny>()?.is_some() {}
        Ok(ColumnLen(None))
    }
    fn visit_bool<E: de::Error>(self, _: bool) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_i64<E: de::Error>(self, _: i64) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_u64<E: de::Error>(self, _: u64) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_f64<E: de::Error>(self, _: f64) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_str<E: de::Error>(self, _: &str) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_unit<E: de::Error>(self) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_none<E: de::Error>(self) -> Result<ColumnLen, E> {
        Ok(ColumnLen(None))
    }
    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<ColumnLen, D::Error> {
        ColumnLen::deserialize(d)
    }
}

/// The fields of any frame the tool looks at. Scalars are kept as JSON values so an
/// event frame with a field of the same name and another type still parses.
#[derive(Debug, Deserialize)]
struct RawFrame {
    #[serde(rename = "type")]
    kind: Option<String>,
    first_tick: Option<serde_json::Value>,
    unix_ms: Option<serde_json::Value>,
    from_tick: Option<serde_json::Value>,
    missed: Option<serde_json::Value>,
    t_s: Option<ColumnLen>,
    u_v: Option<ColumnLen>,
    y: Option<ColumnLen>,
    y_hat: Option<ColumnLen>,
    r: Option<ColumnLen>,
    alarm: Option<ColumnLen>,
}

/// One text frame, classified.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// `hello`.
    Hello,
    /// `samples`: `len` samples (the length of `t_s`) from tick `first_tick`, the
    /// first received by the daemon at `unix_ms`.
    Samples {
        /// Loop tick of the first sample.
        first_tick: u64,
        /// Samples in the frame.
        len: u64,
        /// Wall-clock time (ms since the epoch) of the first sample at the daemon.
        unix_ms: f64,
    },
    /// `gap`: this client will not get the `missed` samples from `from_tick` on.
    Gap {
        /// First tick missed.
        from_tick: u64,
        /// Samples missed.
        missed: u64,
    },
    /// `alarm` event.
    Alarm,
    /// `experiment` event.
    Experiment,
    /// Any other `type`.
    Other,
    /// Not JSON, no `type`, or a `samples`/`gap` frame without its fields (or with
    /// columns of different lengths).
    Invalid,
}

/// Classifies one text frame of the stream.
pub fn parse_frame(text: &str) -> Frame {
    let Ok(raw) = serde_json::from_str::<RawFrame>(text) else {
        return Frame::Invalid;
    };
    match raw.kind.as_deref() {
        Some("hello") => Frame::Hello,
        Some("alarm") => Frame::Alarm,
        Some("experiment") => Frame::Experiment,
        Some("gap") => {
            let from_tick = raw.from_tick.as_ref().and_then(serde_json::Value::as_u64);
            let missed = raw.missed.as_ref().and_then(serde_json::Value::as_u64);
            match (from_tick, missed) {
                (Some(from_tick), Some(missed)) => Frame::Gap { from_tick, missed },
                _ => Frame::Invalid,
            }
        }
        Some("samples") => {
            let first_tick = raw.first_tick.as_ref().and_then(serde_json::Value::as_u64);
            let unix_ms = raw.unix_ms.as_ref().and_then(serde_json::Value::as_f64);
            let len = raw.t_s.and_then(|c| c.0);
            let (Some(first_tick), Some(unix_ms), Some(len)) = (first_tick, unix_ms, len) else {
                return Frame::Invalid;
            };
            let others = [raw.u_v, raw.y, raw.y_hat, raw.r, raw.alarm];
            if others.iter().flatten().any(|c| c.0 != Some(len)) {
                return Frame::Invalid;
            }
            Frame::Samples {
                first_tick,
                len: len as u64,
                unix_ms,
            }
        }
        Some(_) => Frame::Other,
        None => Frame::Invalid,
    }
}

/// Frames received, by kind.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct FrameCounts {
    /// All data messages (text and binary).
    pub total: u64,
    /// `hello` frames.
    pub hello: u64,
    /// `samples` frames.
    pub samples: u64,
    /// `gap` frames.
    pub gap: u64,
    /// `alarm` events.
    pub alarm: u64,
    /// `experiment` events.
    pub experiment: u64,
    /// Text frames of any other `type`.
    pub other: u64,
    /// Text frames the tool could not read (see [`Frame::Invalid`]).
    pub invalid: u64,
    /// Binary messages (the protocol has none).
    pub binary: u64,
}

impl FrameCounts {
    /// Adds another client's counts.
    pub fn add(&mut self, o: &FrameCounts) {
        self.total += o.total;
        self.hello += o.hello;
        self.samples += o.samples;
        self.gap += o.gap;
        self.alarm += o.alarm;
        self.experiment += o.experiment;
        self.other += o.other;
        self.invalid += o.invalid;
        self.binary += o.binary;
    }
}

/// What one reading client counts.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ClientStats {
    /// Frames by kind.
    pub frames: FrameCounts,
    /// Samples received (sum of the `samples` frames' lengths).
    pub samples: u64,
    /// Continuity and loss.
    pub continuity: Continuity,
}

impl ClientStats {
    /// Counts one text frame received at `now_unix_ms`; a `samples` frame's latency
    /// goes to `latency`.
    pub fn on_text(&mut self, text: &str, now_unix_ms: f64, latency: &LatencyHistogram) {
        self.frames.total += 1;
        match parse_frame(text) {
            Frame::Hello => self.frames.hello += 1,
            Frame::Samples {
                first_tick,
                len,
                unix_ms,
            } => {
                self.frames.samples += 1;
                self.samples += len;
                self.continuity.on_samples(first_tick, len);
                latency.record_ms(now_unix_ms - unix_ms);
            }
            Frame::Gap { from_tick, missed } => {
                self.frames.gap += 1;
                self.continuity.on_gap(from_tick, missed);
            }
            Frame::Alarm => self.frames.alarm += 1,
            Frame::Experiment => self.frames.experiment += 1,
            Frame::Other => self.frames.other += 1,
            Frame::Invalid => self.frames.invalid += 1,
        }
    }

    /// Counts one binary message.
    pub fn on_binary(&mut self) {
        self.frames.total += 1;
        self.frames.binary += 1;
    }
}
