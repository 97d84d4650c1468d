//! An alarm episode as the log keeps it and the API, the stream and the webhooks
//! show it ([`AlarmRecord`]), and a shelving ([`Shelving`]).
//!
//! Key decision: **one record type for every reader.** `GET /api/alarms`, the
//! `alarm_acknowledged` frame and the `alarm.acknowledged` webhook serialize this
//! same struct, so what an operator, a browser and a receiver see of an episode
//! cannot drift apart. It depends on nothing in the crate (the frames that carry
//! it sit above it).

use motorlab_fdd::Side;
use serde::{Deserialize, Serialize};

/// Which alarm an episode is of (`"the detector's name once there are several"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlarmName {
    /// The residual left the band.
    Residual,
    /// The measurement was not a number.
    MeasurementInvalid,
}

impl AlarmName {
    /// As the API and the database spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            AlarmName::Residual => "residual",
            AlarmName::MeasurementInvalid => "measurement_invalid",
        }
    }

    /// The name `s` spells, if any.
    pub fn parse(s: &str) -> Option<AlarmName> {
        [AlarmName::Residual, AlarmName::MeasurementInvalid]
            .into_iter()
            .find(|k| k.as_str() == s)
    }
}

impl From<motorlab_fdd::AlarmKind> for AlarmName {
    fn from(kind: motorlab_fdd::AlarmKind) -> Self {
        match kind {
            motorlab_fdd::AlarmKind::Residual => AlarmName::Residual,
            motorlab_fdd::AlarmKind::MeasurementInvalid => AlarmName::MeasurementInvalid,
        }
    }
}

/// The detector behind an alarm: `band` (the paper's), `validity` (the
/// measurement-invalid alarm) or a `[[detectors]]` name (at most
/// [`DetectorName::MAX_LEN`] ASCII letters, digits, `-`, `_`, as the configuration
/// checks). A fixed-size copyable value, so a raise the daemon keeps stays `Copy`.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct DetectorName {
    len: u8,
    bytes: [u8; DetectorName::MAX_LEN],
}

impl DetectorName {
    /// The longest name.
    pub const MAX_LEN: usize = 32;
    /// The band's alarms.
    pub const BAND: DetectorName = DetectorName::from_ascii(b"band");
    /// The measurement-invalid alarm.
    pub const VALIDITY: DetectorName = DetectorName::from_ascii(b"validity");

    const fn from_ascii(s: &[u8]) -> DetectorName {
        let mut bytes = [0; DetectorName::MAX_LEN];
        let mut i = 0;
        while i < s.len() && i < DetectorName::MAX_LEN {
            bytes[i] = s[i];
            i += 1;
        }
        DetectorName {
            len: i as u8,
            bytes,
        }
    }

    /// `s` as a name, if it is one (1 to [`DetectorName::MAX_LEN`] ASCII letters,
    /// digits, `-`, `_`).
    pub fn new(s: &str) -> Option<DetectorName> {
        let ok = !s.is_empty()
            && s.len() <= DetectorName::MAX_LEN
            && s.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
        ok.then(|| DetectorName::from_ascii(s.as_bytes()))
    }

    /// The detector of an alarm kind's own alarms: the band's or validity.
    pub fn of_kind(kind: AlarmName) -> DetectorName {
        match kind {
            AlarmName::Residual => DetectorName::BAND,
            AlarmName::MeasurementInvalid => DetectorName::VALIDITY,
        }
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        // Only ever made from ASCII (`new`, the constants).
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or_default()
    }
}

impl std::fmt::Debug for DetectorName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl std::fmt::Display for DetectorName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for DetectorName {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for DetectorName {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        DetectorName::new(&s)
            .ok_or_else(|| serde::de::Error::custom(format!("{s:?} is not a detector name")))
    }
}

impl Default for DetectorName {
    fn default() -> Self {
        DetectorName::BAND
    }
}

/// Who ended an alarm's condition when no clearing did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClosedBy {
    /// The daemon stopped (SIGTERM) while it was raised.
    Shutdown,
    /// The daemon died while it was raised; the next start closed it.
    Restart,
    /// The detector restarted (a new band, an experiment's start) and raised anew.
    Reset,
}

impl ClosedBy {
    /// As the API and the database spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            ClosedBy::Shutdown => "shutdown",
            ClosedBy::Restart => "restart",
            ClosedBy::Reset => "reset",
        }
    }

    /// The value `s` spells, if any.
    pub fn parse(s: &str) -> Option<ClosedBy> {
        [ClosedBy::Shutdown, ClosedBy::Restart, ClosedBy::Reset]
            .into_iter()
            .find(|k| k.as_str() == s)
    }
}

/// Where an episode is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeState {
    /// Raised, or latched: its condition ended and it waits for an acknowledgement.
    Open,
    /// Ended: its condition cleared or was closed (and, latched, it was acknowledged).
    Cleared,
    /// The daemon died while it was open; the next start closed it.
    Interrupted,
}

impl EpisodeState {
    /// As the API and the database spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            EpisodeState::Open => "open",
            EpisodeState::Cleared => "cleared",
            EpisodeState::Interrupted => "interrupted",
        }
    }

    /// The state `s` spells, if any.
    pub fn parse(s: &str) -> Option<EpisodeState> {
        [
            EpisodeState::Open,
            EpisodeState::Cleared,
            EpisodeState::Interrupted,
        ]
        .into_iter()
        .find(|k| k.as_str() == s)
    }
}

/// The residual band of an episode (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BandLimits {
    /// Lower threshold (rad/s).
    pub lower: f64,
    /// Upper threshold (rad/s).
    pub upper: f64,
}

/// What a residual alarm looks like: the diagnosis of its episode
/// ([`motorlab_fdd::Diagnoser`]), made once the samples after its raise are in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AlarmDiagnosis {
    /// `abrupt`, `incipient`, `intermittent`, `disconnect` or `unknown`.
    pub kind: motorlab_fdd::DiagnosedKind,
    /// `sensor`, `actuator` or `ambiguous` (the two explanations fit about equally).
    pub target: motorlab_fdd::DiagnosedTarget,
    /// The loop tick the fault began at, as estimated.
    pub onset_tick: u64,
    /// The same instant (Unix ms).
    pub onset_unix_ms: f64,
    /// How long before the raise it began (s).
    pub onset_before_raise_s: f64,
    /// The same instant on the alarm's own clock, its `t_s`: from the experiment's
    /// start inside one, from monitoring's start outside (s; absent in a record
    /// diagnosed before it was added).
    #[serde(default)]
    pub onset_s: Option<f64>,
    /// The step's size: rad/s on the sensor, V on the actuator (abrupt,
    /// intermittent, disconnect).
    pub magnitude: Option<f64>,
    /// The ramp's slope per second (incipient).
    pub slope_per_s: Option<f64>,
    /// The posterior of this explanation among those tried, in [0, 1].
    pub confidence: f64,
}

/// One alarm episode: from its raise to its end, with its acknowledgement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlarmRecord {
    /// Its id, given at the raise; it names this episode for good.
    pub id: i64,
    /// Which alarm.
    pub kind: AlarmName,
    /// The detector that raised it.
    pub detector: DetectorName,
    /// Its diagnosis, once made (residual alarms; `null` before and for an invalid
    /// measurement).
    #[serde(default)]
    pub diagnosis: Option<AlarmDiagnosis>,
    /// Where it is in its life.
    pub state: EpisodeState,
    /// For a residual raise, the side of the band it left.
    pub side: Option<Side>,
    /// The experiment in progress at the raise.
    pub experiment_id: Option<i64>,
    /// The band in force at the raise.
    pub band: BandLimits,
    /// The loop tick of the raise (the samples' alarm flag is set from it on).
    pub raised_tick: u64,
    /// When the daemon saw the raise (Unix ms).
    pub raised_unix_ms: f64,
    /// The residual at the raise (rad/s); `null` when it was not a number.
    pub residual_at_raise: Option<f64>,
    /// The largest |r| over the episode's raised ticks, so far while it is raised
    /// (rad/s); `null` for an invalid measurement.
    pub peak_abs_r: Option<f64>,
    /// The loop tick at which the condition cleared; `null` while raised and for a
    /// closing.
    pub cleared_tick: Option<u64>,
    /// When the condition ended: its clearing or its closing (Unix ms).
    pub cleared_unix_ms: Option<f64>,
    /// Who ended the condition when no clearing did.
    pub closed_by: Option<ClosedBy>,
    /// When the episode ended (Unix ms); a latched one, at the acknowledgement
    /// that released it.
    pub ended_unix_ms: Option<f64>,
    /// Latching was on at the raise: the episode stays open after its condition
    /// ends until it is acknowledged.
    pub latched: bool,
    /// Alarms were shelved at the raise: no alarm webhook is sent for it.
    pub shelved: bool,
    /// Whether someone acknowledged it.
    pub acknowledged: bool,
    /// Who acknowledged it.
    pub acknowledged_by: Option<String>,
    /// When (Unix ms).
    pub acknowledged_unix_ms: Option<f64>,
    /// Why, in their words.
    pub comment: Option<String>,
}

/// Alarms shelved: still detected, logged and streamed, but no alarm webhook is
/// sent for an episode raised meanwhile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Shelving {
    /// Who shelved them.
    pub by: String,
    /// Why.
    pub reason: String,
    /// Since when (Unix ms).
    pub since_unix_ms: f64,
    /// Until when: it ends by itself then (Unix ms).
    pub until_unix_ms: f64,
}

impl Shelving {
    /// Whether it is in force at `unix_ms`.
    pub fn in_force(&self, unix_ms: f64) -> bool {
        unix_ms < self.until_unix_ms
    }
}
