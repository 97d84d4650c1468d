//! The WebSocket frames (`/ws`): one type per frame, and [`encode`], the only place
//! a frame becomes text.
//!
//! The key decision: **frames are typed and serialized in one place, and their
//! compatibility is additive only**: a field may be added, none removed, renamed or
//! given another meaning, and a `null` stays a `null` (a field absent from some
//! frames of a type, such as a gap's `missed_frames`, stays absent there). What
//! they carry is described, a schema per frame, in the AsyncAPI document
//! ([`crate::http::asyncapi`]), which a test checks every frame the daemon sends against.
//!
//! Frames say what the daemon knows, so that no client has to guess it: an alarm's
//! clearing carries the side of the raise it ends (`raised_side`), `hello` the
//! raises still in force (`alarms`), a raise's `tick` is the loop tick of the
//! sample it was raised at (where the samples' `alarm` flag turns on), and a loop
//! stop says whether it is a fault and how severe it is (`fault`, `severity`).
//!
//! [`encode`] writes a frame's text straight from its type, once for every client
//! (the hub serializes a samples frame of up to 512 samples about 30 times a
//! second, more in an accelerated run). The fields and their values are those of
//! the `json!` literals these types replaced; only the order of the keys changed.

use motorlab_fdd::Side;
use serde::{Deserialize, Serialize};
use serde_json::Value;

pub use crate::alarms::record::{
    AlarmName, AlarmRecord, BandLimits, ClosedBy, DetectorName, Shelving,
};
use crate::model::{ExperimentState, Mode};

/// One frame of the stream: its `type` and its fields.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Frame {
    /// The first frame a client gets.
    Hello(Hello),
    /// Consecutive samples of the loop.
    Samples(Samples),
    /// An alarm raised or cleared.
    Alarm(Alarm),
    /// An experiment changed state.
    Experiment(Experiment),
    /// Ticks this client will not get.
    Gap(Gap),
    /// The real-time loop stopped.
    Stopped(Stopped),
    /// Someone acknowledged an alarm episode.
    AlarmAcknowledged(AlarmAcknowledged),
    /// Shelving started, was replaced, ended or expired.
    Shelving(ShelvingFrame),
    /// An alarm episode was diagnosed.
    AlarmDiagnosed(AlarmDiagnosed),
}

impl Frame {
    /// The `type` of the frame, as sent.
    pub fn type_name(&self) -> &'static str {
        match self {
            Frame::Hello(_) => "hello",
            Frame::Samples(_) => "samples",
            Frame::Alarm(_) => "alarm",
            Frame::Experiment(_) => "experiment",
            Frame::Gap(_) => "gap",
            Frame::Stopped(_) => "stopped",
            Frame::AlarmAcknowledged(_) => "alarm_acknowledged",
            Frame::Shelving(_) => "shelving",
            Frame::AlarmDiagnosed(_) => "alarm_diagnosed",
        }
    }

    /// Every `type` a frame can have: what the AsyncAPI document must describe.
    pub const TYPES: [&'static str; 9] = [
        "hello",
        "samples",
        "alarm",
        "experiment",
        "gap",
        "stopped",
        "alarm_acknowledged",
        "shelving",
        "alarm_diagnosed",
    ];
}

/// The text of `frame`: the only place frames are serialized.
pub fn encode(frame: &Frame) -> String {
    serde_json::to_string(frame).expect("the frame types always serialize")
}

/// `value` as JSON. The frame types serialize infallibly (no maps with non-string
/// keys, no fallible `Serialize` of their own): a failure is a bug in this module.
fn to_value(value: &impl Serialize) -> Value {
    serde_json::to_value(value).expect("the frame types always serialize")
}

/// `hello`: who is streaming, at what period, with which band.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Hello {
    /// The daemon's version.
    pub version: &'static str,
    /// The loop period (s).
    pub period_s: f64,
    /// The alarm band in force.
    pub band: BandLimits,
    /// What the daemon is doing.
    pub mode: Mode,
    /// The experiment in progress.
    pub experiment_id: Option<i64>,
    /// How far back a client's backfill reaches (s).
    pub backfill_s: f64,
    /// The alarms raised when the connection began, as their raise frames said
    /// (added: a client that connects during an alarm knows it, and its side),
    /// latched ones waiting for an acknowledgement included.
    pub alarms: Vec<Alarm>,
    /// The shelving in force, if any (added).
    pub shelving: Option<Shelving>,
}

/// `samples`: consecutive loop ticks of one experiment (or of none), a column per
/// quantity. A value that is not a number (NaN) is sent as `null`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Samples {
    /// The experiment they belong to, `null` outside experiments.
    pub experiment_id: Option<i64>,
    /// The loop tick of the first sample; the others follow one tick apart.
    pub first_tick: u64,
    /// When the frame was sent (Unix ms).
    pub unix_ms: f64,
    /// Time (s): from the experiment's start, or from the monitoring's.
    pub t_s: Vec<f64>,
    /// The voltage applied (V).
    pub u_v: Vec<f64>,
    /// The measured speed (rad/s).
    pub y: Vec<f64>,
    /// The observer's estimate (rad/s).
    pub y_hat: Vec<f64>,
    /// The residual `y - y_hat` (rad/s).
    pub r: Vec<f64>,
    /// 1 where an alarm is raised after that tick, else 0.
    pub alarm: Vec<u8>,
}

/// Whether an alarm frame raises or clears.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlarmState {
    /// The alarm was raised.
    Raised,
    /// The alarm cleared (or was closed: see [`Alarm::closed_by`]).
    Cleared,
    /// The condition of a latched alarm ended (a clearing or a closing); the
    /// alarm stays raised until it is acknowledged, and its clearing is sent then.
    Latched,
}

/// `alarm`: a raise or a clearing. It is also the data of the `alarm.raised` and
/// `alarm.cleared` webhook events (without the frame's `type`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alarm {
    /// Raised or cleared.
    pub state: AlarmState,
    /// Which alarm.
    pub kind: AlarmName,
    /// The detector behind it: `band`, `validity` or a `[[detectors]]` name
    /// (added; a daemon before it had only the band's and validity's).
    #[serde(default)]
    pub detector: DetectorName,
    /// The loop tick of the transition, `null` for a closing. For a raise, the
    /// tick of the sample it was raised at: the samples' `alarm` flag is set from
    /// that tick on.
    pub tick: Option<u64>,
    /// The experiment's tick, `null` outside experiments and for a closing.
    pub experiment_tick: Option<u64>,
    /// Time (s) of the transition, as a sample's `t_s`; `null` for a closing.
    pub t_s: Option<f64>,
    /// For a residual raise, the side of the band it left; else `null`.
    pub side: Option<Side>,
    /// The residual at the transition (rad/s); `null` for a closing or when the
    /// measurement was not a number.
    pub residual: Option<f64>,
    /// The experiment in progress, `null` outside experiments.
    pub experiment_id: Option<i64>,
    /// When the daemon saw it (Unix ms).
    pub unix_ms: f64,
    /// For a clearing, the loop tick of the raise it ends.
    pub raised_tick: Option<u64>,
    /// For a clearing, the experiment of the raise it ends.
    pub raised_experiment_id: Option<i64>,
    /// For a clearing, the `side` of the raise it ends (added: a client that
    /// missed the raise still knows which side the episode was on).
    #[serde(default)]
    pub raised_side: Option<Side>,
    /// For a closing only (absent otherwise): who closed the alarm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closed_by: Option<ClosedBy>,
    /// The episode in the alarm log (`GET /api/alarms/{id}`) this frame is of
    /// (added; absent only in what a daemon before the log sent).
    #[serde(default)]
    pub alarm_id: Option<i64>,
    /// Alarms were shelved at the episode's raise: no webhook is sent for it
    /// (added).
    #[serde(default)]
    pub shelved: bool,
    /// A clearing held by the latch, sent at the acknowledgement that released
    /// it (present and true only then).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub latched: bool,
}

/// A raise as the daemon keeps it until its clearing: enough to close it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Raise {
    /// Which alarm.
    pub kind: AlarmName,
    /// The detector behind it.
    pub detector: DetectorName,
    /// The loop tick of the raise.
    pub tick: u64,
    /// The experiment in progress at the raise.
    pub experiment_id: Option<i64>,
    /// The side of a residual raise.
    pub side: Option<Side>,
    /// Its episode in the alarm log.
    pub alarm_id: Option<i64>,
    /// Whether alarms were shelved at the raise.
    pub shelved: bool,
}

impl Alarm {
    /// A transition (`state`) of `kind` at loop tick `tick`, seen at `unix_ms`, with
    /// every other field unset: the caller fills in what it knows.
    pub fn transition(state: AlarmState, kind: AlarmName, tick: u64, unix_ms: f64) -> Alarm {
        Alarm {
            state,
            kind,
            detector: DetectorName::of_kind(kind),
            tick: Some(tick),
            experiment_tick: None,
            t_s: None,
            side: None,
            residual: None,
            experiment_id: None,
            unix_ms,
            raised_tick: None,
            raised_experiment_id: None,
            raised_side: None,
            closed_by: None,
            alarm_id: None,
            shelved: false,
            latched: false,
        }
    }

    /// The raise this alarm frame is, as the daemon keeps it; `None` for a
    /// clearing (or a raise without a tick, which the daemon never sends).
    pub fn raise(&self) -> Option<Raise> {
        match (self.state, self.tick) {
            (AlarmState::Raised, Some(tick)) => Some(Raise {
                kind: self.kind,
                detector: self.detector,
                tick,
                experiment_id: self.experiment_id,
                side: self.side,
                alarm_id: self.alarm_id,
                shelved: self.shelved,
            }),
            _ => None,
        }
    }

    /// The closing of `raise`, which no clearing will end: no residual and no tick
    /// of its own, the raise it ends, and who closed it.
    pub fn closing(raise: Raise, closed_by: ClosedBy, unix_ms: f64) -> Alarm {
        Alarm {
            state: AlarmState::Cleared,
            kind: raise.kind,
            detector: raise.detector,
            tick: None,
            experiment_tick: None,
            t_s: None,
            side: None,
            residual: None,
            experiment_id: raise.experiment_id,
            unix_ms,
            raised_tick: Some(raise.tick),
            raised_experiment_id: raise.experiment_id,
            raised_side: raise.side,
            closed_by: Some(closed_by),
            alarm_id: raise.alarm_id,
            shelved: raise.shelved,
            latched: false,
        }
    }

    /// The webhook event's data: the frame without its `type`.
    pub fn data(&self) -> Value {
        to_value(self)
    }
}

/// `alarm_acknowledged`: someone acknowledged an alarm episode. Its record is
/// also the data of the `alarm.acknowledged` webhook event.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AlarmAcknowledged {
    /// The episode as the log has it now.
    pub alarm: AlarmRecord,
}

/// `alarm_diagnosed`: an alarm episode's diagnosis was made (once the samples
/// after its raise were in): its record in the alarm log, `diagnosis` set.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AlarmDiagnosed {
    /// The episode as the log has it now.
    pub alarm: AlarmRecord,
}

/// `shelving`: the shelving in force now (`null`: none; it ended or expired).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShelvingFrame {
    /// The shelving in force.
    pub shelving: Option<Shelving>,
}

/// The data of an `alarm.acknowledged` or `alarm.diagnosed` webhook event: the
/// episode's record.
pub fn record_data(record: &AlarmRecord) -> Value {
    to_value(record)
}

/// `experiment`: an experiment changed state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Experiment {
    /// Its id.
    pub id: i64,
    /// Its new state.
    pub state: ExperimentState,
}

/// Why a client misses ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum GapReason {
    /// `?since_tick` asked for ticks the backfill no longer keeps.
    #[serde(rename = "older than the backfill kept")]
    OlderThanBackfill,
    /// The client read slower than the stream and lost frames.
    #[serde(rename = "this client fell behind")]
    FellBehind,
}

/// `gap`: the ticks `from_tick..=to_tick` will not reach this client.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Gap {
    /// The first tick missed.
    pub from_tick: u64,
    /// The last tick missed.
    pub to_tick: u64,
    /// How many ticks are missed.
    pub missed: u64,
    /// For a client that fell behind only (absent otherwise): the frames it lost.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub missed_frames: Option<u64>,
    /// Why.
    pub reason: GapReason,
}

/// How a loop stop should be shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    /// An orderly stop (shutdown, an experiment or a tick limit that ends the run).
    Info,
    /// A fault, the control side gone, or an output that could not be driven to 0 V.
    Error,
}

/// `stopped`: the real-time loop stopped.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stopped {
    /// Why, in words.
    pub reason: String,
    /// Whether the stop is a fault (deadman, card, over-speed, panic) rather than
    /// an orderly stop (added).
    pub fault: bool,
    /// How it should be shown, as the daemon logs it (added).
    pub severity: Severity,
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// A frame as a client reads it: the JSON value of its text.
    fn json_of(f: &Frame) -> Value {
        serde_json::from_str(&encode(f)).unwrap()
    }

    fn raise() -> Alarm {
        Alarm {
            state: AlarmState::Raised,
            kind: AlarmName::Residual,
            detector: DetectorName::BAND,
            tick: Some(1200),
            experiment_tick: Some(200),
            t_s: Some(1.0),
            side: Some(Side::Upper),
            residual: Some(0.5),
            experiment_id: Some(3),
            unix_ms: 1.5e12,
            raised_tick: None,
            raised_experiment_id: None,
            raised_side: None,
            closed_by: None,
            alarm_id: Some(17),
            shelved: false,
            latched: false,
        }
    }

    // What the `json!` literals wrote before the types: the same keys and values,
    // the added ones aside (a client reads a value; the keys' order is not one).
    #[test]
    fn frames_are_the_json_they_replaced() {
        let a = raise();
        let before = json!({"type": "alarm", "state": "raised", "kind": "residual", "detector": "band",
            "tick": 1200, "experiment_tick": 200, "t_s": 1.0, "side": "upper",
            "residual": 0.5, "experiment_id": 3, "unix_ms": 1.5e12, "raised_tick": null,
            "raised_experiment_id": null, "raised_side": null,
            "alarm_id": 17, "shelved": false});
        assert_eq!(json_of(&Frame::Alarm(a.clone())), before);
        let mut data = before.clone();
        data.as_object_mut().unwrap().remove("type");
        assert_eq!(a.data(), data);

        let gap = Gap {
            from_tick: 5,
            to_tick: 9,
            missed: 5,
            missed_frames: None,
            reason: GapReason::OlderThanBackfill,
        };
        assert_eq!(
            json_of(&Frame::Gap(gap)),
            json!({"type": "gap", "from_tick": 5, "to_tick": 9, "missed": 5,
                "reason": "older than the backfill kept"})
        );
        let behind = Gap {
            missed_frames: Some(7),
            reason: GapReason::FellBehind,
            ..gap
        };
        assert_eq!(
            json_of(&Frame::Gap(behind)),
            json!({"type": "gap", "from_tick": 5, "to_tick": 9, "missed": 5,
                "missed_frames": 7, "reason": "this client fell behind"})
        );

        let e = Experiment {
            id: 4,
            state: ExperimentState::NotRun,
        };
        assert_eq!(
            json_of(&Frame::Experiment(e)),
            json!({"type": "experiment", "id": 4, "state": "not_run"})
        );
    }

    #[test]
    fn a_sample_that_is_not_a_number_is_null() {
        let s = Samples {
            experiment_id: None,
            first_tick: 0,
            unix_ms: 1.0,
            t_s: vec![0.0],
            u_v: vec![0.0],
            y: vec![f64::NAN],
            y_hat: vec![0.0],
            r: vec![f64::NAN],
            alarm: vec![1],
        };
        let v: Value = serde_json::from_str(&encode(&Frame::Samples(s))).unwrap();
        assert_eq!(v["y"], json!([null]));
        assert_eq!(v["r"], json!([null]));
        assert_eq!(v["alarm"], json!([1]));
    }

    #[test]
    fn a_closing_carries_its_raise() {
        let r = raise().raise().unwrap();
        let c = Alarm::closing(r, ClosedBy::Shutdown, 2.0).data();
        assert_eq!(
            c,
            json!({"state": "cleared", "kind": "residual", "detector": "band", "tick": null,
                "experiment_tick": null, "t_s": null, "side": null, "residual": null,
                "experiment_id": 3, "unix_ms": 2.0, "raised_tick": 1200,
                "raised_experiment_id": 3, "raised_side": "upper", "closed_by": "shutdown",
                "alarm_id": 17, "shelved": false})
        );
        // A clearing is no raise, and a raise read back (as the next start reads
        // the outbox) is the same raise.
        assert_eq!(Alarm::closing(r, ClosedBy::Reset, 2.0).raise(), None);
        let back: Alarm = serde_json::from_value(raise().data()).unwrap();
        assert_eq!(back.raise(), Some(r));
    }

    #[test]
    fn every_type_is_listed() {
        let hello = Frame::Hello(Hello {
            version: "0",
            period_s: 0.005,
            band: BandLimits {
                lower: -1.0,
                upper: 1.0,
            },
            mode: Mode::Idle,
            experiment_id: None,
            backfill_s: 10.0,
            alarms: vec![raise()],
            shelving: None,
        });
        let stopped = Frame::Stopped(Stopped {
            reason: "shut down".into(),
            fault: false,
            severity: Severity::Info,
        });
        for f in [hello, stopped, Frame::Alarm(raise())] {
            let v: Value = serde_json::from_str(&encode(&f)).unwrap();
            assert_eq!(v["type"], f.type_name());
            assert!(Frame::TYPES.contains(&f.type_name()));
        }
    }
}
