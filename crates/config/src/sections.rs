//! The file's tables as written: one type per table, each denying unknown keys, with
//! the defaults a missing key takes.
//!
//! Key decision: these types say what may be written, not whether it works:
//! `validate.rs` checks each value (naming the key) and derives the design,
//! so a parsed but unchecked `Config` is never mistaken for a usable one.

use std::path::PathBuf;

use motorlab_daq::{Aref, VoltRange};
use motorlab_fdd::{MotorParams, Pole};
use serde::{Deserialize, Serialize};

use crate::redact;

/// The file as written (after parsing, before validation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// `[motor]`: the model's parameters.
    pub motor: MotorParams,
    /// `[loop]`: period and voltage.
    #[serde(rename = "loop")]
    pub loop_: LoopSection,
    /// `[observer]`: the observer poles.
    pub observer: ObserverSection,
    /// `[residual]`: the band and the alarm counts.
    pub residual: ResidualSection,
    /// `[[detectors]]`: sequential detectors beside the band.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub detectors: Vec<DetectorSection>,
    /// `[scoring]`: how runs are scored against their schedule.
    #[serde(default)]
    pub scoring: ScoringSection,
    /// `[card]`: which card and its settings.
    pub card: CardSection,
    /// `[server]`: the daemon's HTTP side.
    #[serde(default)]
    pub server: ServerSection,
    /// `[monitor]`: what the daemon does outside experiments.
    #[serde(default)]
    pub monitor: MonitorSection,
    /// `[storage]`: where the daemon records.
    #[serde(default)]
    pub storage: StorageSection,
    /// `[[webhooks]]`: endpoints that get alarms and experiment results.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub webhooks: Vec<WebhookSection>,
    /// `[nats]`: the lab bus (absent: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nats: Option<crate::nats::NatsSection>,
}

/// `[server]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServerSection {
    /// Address to listen on (default `127.0.0.1:8080`).
    #[serde(default = "default_listen")]
    pub listen: String,
    /// Bearer token required for mutating requests (default: none; env
    /// `MOTORLAB_TOKEN` overrides). A non-loopback `listen` needs one.
    #[serde(default, skip_serializing)]
    pub token: Option<String>,
    /// Origins allowed for CORS and WebSocket upgrades besides the daemon's own
    /// (default: none).
    #[serde(default)]
    pub allowed_origins: Vec<String>,
    /// Names besides the daemon's own (its listen address, `localhost`,
    /// `127.0.0.1`, `[::1]`, on its port) that a request's `Host` may carry:
    /// `name` (on the daemon's port) or `name:port` (behind a proxy). Any other
    /// `Host` is refused (421), so that a page on a rebinding DNS name cannot
    /// reach the daemon. Default: none.
    #[serde(default)]
    pub allowed_hosts: Vec<String>,
    /// Connections served at once (default 256); one more is answered 503 and
    /// closed.
    #[serde(default = "default_max_connections")]
    pub max_connections: usize,
}

fn default_max_connections() -> usize {
    256
}

fn default_listen() -> String {
    "127.0.0.1:8080".to_string()
}

impl Default for ServerSection {
    fn default() -> Self {
        Self {
            listen: default_listen(),
            token: None,
            allowed_origins: Vec::new(),
            allowed_hosts: Vec::new(),
            max_connections: default_max_connections(),
        }
    }
}

/// `[monitor]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorSection {
    /// Apply `[loop] voltage_v` and watch the residual from start-up (default true).
    /// False on a real bench, so that a motor is never energised at boot unasked.
    #[serde(default = "yes")]
    pub autostart: bool,
}

fn yes() -> bool {
    true
}

impl Default for MonitorSection {
    fn default() -> Self {
        Self { autostart: true }
    }
}

/// `[storage]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StorageSection {
    /// Directory of the SQLite database (default `data`, relative to the working
    /// directory).
    #[serde(default = "default_storage_dir")]
    pub dir: PathBuf,
    /// Largest size of the database file (bytes), if any: past it, writes fail as on
    /// a full disk (counted, reported, 507 for new experiments) until rows are
    /// deleted. Unset: the disk's own size is the limit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_bytes: Option<u64>,
    /// Hours of monitoring kept (default 168, a week): older monitoring is deleted
    /// in the background. Experiments are kept until deleted, and so is the
    /// monitoring around every alarm (`alarm_context_s`).
    #[serde(default = "default_retain_monitoring_h")]
    pub retain_monitoring_h: f64,
    /// Seconds of monitoring kept beyond retention before each alarm's raise and
    /// after its clear (default 30).
    #[serde(default = "default_alarm_context_s")]
    pub alarm_context_s: f64,
}

/// The default `[storage] retain_monitoring_h`: one week.
pub const DEFAULT_RETAIN_MONITORING_H: f64 = 168.0;
/// The default `[storage] alarm_context_s`.
pub const DEFAULT_ALARM_CONTEXT_S: f64 = 30.0;
/// The longest `[storage] retain_monitoring_h` and `alarm_context_s` (ten years, a
/// day): bounds that keep the arithmetic on instants exact.
pub const MAX_RETAIN_MONITORING_H: f64 = 87_600.0;
/// See [`MAX_RETAIN_MONITORING_H`].
pub const MAX_ALARM_CONTEXT_S: f64 = 86_400.0;

fn default_retain_monitoring_h() -> f64 {
    DEFAULT_RETAIN_MONITORING_H
}

fn default_alarm_context_s() -> f64 {
    DEFAULT_ALARM_CONTEXT_S
}

/// The smallest `[storage] max_bytes`: the schema and a batch of samples.
pub const MIN_STORAGE_BYTES: u64 = 64 * 1024;

fn default_storage_dir() -> PathBuf {
    PathBuf::from("data")
}

impl Default for StorageSection {
    fn default() -> Self {
        Self {
            dir: default_storage_dir(),
            max_bytes: None,
            retain_monitoring_h: DEFAULT_RETAIN_MONITORING_H,
            alarm_context_s: DEFAULT_ALARM_CONTEXT_S,
        }
    }
}

/// The events a webhook can subscribe to.
pub const WEBHOOK_EVENTS: [&str; 5] = [
    "alarm.raised",
    "alarm.cleared",
    "alarm.acknowledged",
    "alarm.diagnosed",
    "experiment.finished",
];

/// `[[webhooks]]`: one endpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WebhookSection {
    /// `http://` or `https://` URL that receives the POSTs. Serialized (the
    /// provenance's effective configuration) with its secrets hidden:
    /// [`redact::url`].
    #[serde(serialize_with = "redact::serialize_url")]
    pub url: String,
    /// Signing secret, `whsec_` + base64 (Standard Webhooks).
    #[serde(skip_serializing)]
    pub secret: String,
    /// Event types to send (default: all of [`WEBHOOK_EVENTS`]).
    #[serde(default = "all_events")]
    pub events: Vec<String>,
    /// The detectors whose alarm events are sent (`band`, `validity`, a
    /// `[[detectors]]` name; default: every detector's). Experiment events are
    /// not filtered.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detectors: Option<Vec<String>>,
    /// Seconds one attempt may take (default 5).
    #[serde(default = "default_webhook_timeout_s")]
    pub timeout_s: f64,
}

fn all_events() -> Vec<String> {
    WEBHOOK_EVENTS.iter().map(|e| e.to_string()).collect()
}

fn default_webhook_timeout_s() -> f64 {
    5.0
}

/// `[loop]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopSection {
    /// Loop period `Ts` (s); the paper's is 0.005.
    pub period_s: f64,
    /// Armature voltage applied (V); the paper's is 6.
    pub voltage_v: f64,
    /// How the real-time loop is paced (default `"periodic"`).
    #[serde(default)]
    pub pace: PaceSetting,
    /// `SCHED_FIFO` priority of the loop thread, 1..=99 (default: none, the normal
    /// scheduler). Needs `CAP_SYS_NICE` or an `rtprio` limit; refused: runs anyway,
    /// says so.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub priority: Option<i32>,
    /// Lock the process's memory (`mlockall`) so no page fault stalls a tick
    /// (default false). Needs a `memlock` limit; refused: runs anyway, says so.
    #[serde(default)]
    pub lock_memory: bool,
    /// Pin the loop thread to this CPU (default: not pinned).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<usize>,
    /// Consecutive missed periods that stop the loop at 0 V (default 20).
    #[serde(default = "default_deadman_misses")]
    pub deadman_misses: u64,
    /// Over-speed trip on the measured speed (rad/s): the loop stops at 0 V above it.
    /// Independent of the observer. Default: no trip.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_speed_rad_s: Option<f64>,
    /// Largest |voltage| an experiment may ask for (V), below the card's range.
    /// Default: the card's range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_voltage_v: Option<f64>,
}

impl LoopSection {
    /// What an experiment may command at any instant: the card's output range
    /// ([`OUTPUT_RANGE`]) narrowed by `max_voltage_v`. The REST API and `motorlab
    /// simulate` check every schedule against it ([`motorlab_fdd::check_output`]).
    pub fn output_limits(&self) -> motorlab_fdd::OutputLimits {
        motorlab_fdd::OutputLimits {
            card_min_v: OUTPUT_RANGE.min_v,
            card_max_v: OUTPUT_RANGE.max_v,
            max_abs_v: self.max_voltage_v,
        }
    }
}

fn default_deadman_misses() -> u64 {
    20
}

/// `[loop] pace`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PaceSetting {
    /// One tick per period on the monotonic clock.
    #[default]
    Periodic,
    /// As fast as the CPU allows (the simulated card only).
    Free,
}

/// `[observer]`: exactly one of the two keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObserverSection {
    /// Poles in the s-plane (s⁻¹), mapped with `z = exp(s·Ts)`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub poles_s: Option<Vec<Pole>>,
    /// Poles in the z-plane.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub poles_z: Option<Vec<Pole>>,
}

/// `[residual]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResidualSection {
    /// Upper threshold (rad/s).
    pub upper: f64,
    /// Lower threshold (rad/s).
    pub lower: f64,
    /// Consecutive out-of-band ticks that raise an alarm (default 1: the paper's rule).
    #[serde(default = "one")]
    pub raise_after: u32,
    /// Consecutive in-band ticks that clear it (default 1).
    #[serde(default = "one")]
    pub clear_after: u32,
    /// Seconds after the start during which nothing is raised (default 0).
    #[serde(default)]
    pub arm_after_s: f64,
    /// Keep an alarm raised after its condition ended until someone acknowledges
    /// it (default false). Applies to alarms raised while it is on.
    #[serde(default)]
    pub latch: bool,
}

fn one() -> u32 {
    1
}

/// `[[detectors]]`: one sequential detector, run beside the band on the same
/// residual at every tick, with alarm episodes of its own (named by `name`).
///
/// Read through [`DetectorTable`], one flat table whatever the kind: inside an
/// internally tagged enum toml's errors lose the key and its line (`name = 5`
/// would be reported at the `[[detectors]]` header as "expected a string").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(
    tag = "kind",
    rename_all = "kebab-case",
    deny_unknown_fields,
    try_from = "DetectorTable"
)]
pub enum DetectorSection {
    /// `kind = "cusum"`: a two-sided CUSUM on the standardised residual.
    Cusum {
        /// The detector's name on its alarms.
        name: String,
        /// The residual's fault-free standard deviation (rad/s).
        sigma_rad_s: f64,
        /// The residual's fault-free mean (rad/s; default 0).
        #[serde(default)]
        mean_rad_s: f64,
        /// The drift `k` (σ; default 0.5).
        #[serde(default = "half")]
        drift_k: f64,
        /// The threshold `h` (σ); or give `arl0_h`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        threshold_h: Option<f64>,
        /// The target mean time between false alarms (hours), calibrated into `h`
        /// on the design's residual noise.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        arl0_h: Option<f64>,
    },
    /// `kind = "glr-ramp"`: the likelihood ratio of a ramp with an unknown onset.
    GlrRamp {
        /// The detector's name on its alarms.
        name: String,
        /// The residual's fault-free standard deviation (rad/s).
        sigma_rad_s: f64,
        /// The residual's fault-free mean (rad/s; default 0).
        #[serde(default)]
        mean_rad_s: f64,
        /// Onsets considered: the last `window` ticks.
        window: usize,
        /// The threshold on the statistic.
        threshold: f64,
        /// Consecutive ticks at or below the threshold that clear the alarm
        /// (default: `[residual] clear_after`).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        clear_after: Option<u32>,
    },
}

/// The kinds of `[[detectors]]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum DetectorKind {
    Cusum,
    GlrRamp,
}

/// A `[[detectors]]` table as written: every kind's keys, each checked against
/// its kind in [`DetectorSection`]'s `TryFrom`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct DetectorTable {
    kind: DetectorKind,
    name: String,
    sigma_rad_s: f64,
    #[serde(default)]
    mean_rad_s: f64,
    drift_k: Option<f64>,
    threshold_h: Option<f64>,
    arl0_h: Option<f64>,
    window: Option<usize>,
    threshold: Option<f64>,
    clear_after: Option<u32>,
}

impl TryFrom<DetectorTable> for DetectorSection {
    type Error = String;

    fn try_from(t: DetectorTable) -> Result<Self, String> {
        let (kind, takes) = match t.kind {
            DetectorKind::Cusum => (
                "cusum",
                "`name`, `sigma_rad_s`, `mean_rad_s`, `drift_k`, `threshold_h`, `arl0_h`",
            ),
            DetectorKind::GlrRamp => (
                "glr-ramp",
                "`name`, `sigma_rad_s`, `mean_rad_s`, `window`, `threshold`, `clear_after`",
            ),
        };
        // Each kind-specific key, given or not, and the kind it belongs to.
        let specific = [
            ("drift_k", t.drift_k.is_some(), DetectorKind::Cusum),
            ("threshold_h", t.threshold_h.is_some(), DetectorKind::Cusum),
            ("arl0_h", t.arl0_h.is_some(), DetectorKind::Cusum),
            ("window", t.window.is_some(), DetectorKind::GlrRamp),
            ("threshold", t.threshold.is_some(), DetectorKind::GlrRamp),
            (
                "clear_after",
                t.clear_after.is_some(),
                DetectorKind::GlrRamp,
            ),
        ];
        // Named with the entry: toml places this error at the first [[detectors]]
        // header, whichever entry it is.
        let entry = format!("the [[detectors]] entry {:?} (kind = \"{kind}\")", t.name);
        if let Some((key, ..)) = specific
            .iter()
            .find(|(_, given, of)| *given && *of != t.kind)
        {
            return Err(format!(
                "unknown field `{key}` in {entry}, expected one of {takes}"
            ));
        }
        match t.kind {
            DetectorKind::Cusum => Ok(Self::Cusum {
                name: t.name,
                sigma_rad_s: t.sigma_rad_s,
                mean_rad_s: t.mean_rad_s,
                drift_k: t.drift_k.unwrap_or_else(half),
                threshold_h: t.threshold_h,
                arl0_h: t.arl0_h,
            }),
            DetectorKind::GlrRamp => match (t.window, t.threshold) {
                (Some(window), Some(threshold)) => Ok(Self::GlrRamp {
                    name: t.name,
                    sigma_rad_s: t.sigma_rad_s,
                    mean_rad_s: t.mean_rad_s,
                    window,
                    threshold,
                    clear_after: t.clear_after,
                }),
                (None, _) => Err(format!("missing field `window` in {entry}")),
                (_, None) => Err(format!("missing field `threshold` in {entry}")),
            },
        }
    }
}

impl DetectorSection {
    /// Its name.
    pub fn name(&self) -> &str {
        match self {
            Self::Cusum { name, .. } | Self::GlrRamp { name, .. } => name,
        }
    }
}

fn half() -> f64 {
    0.5
}

/// `[scoring]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScoringSection {
    /// Allowance after each fault window during which an alarm is not false (s).
    #[serde(default = "default_settle_s")]
    pub settle_s: f64,
}

fn default_settle_s() -> f64 {
    1.0
}

impl Default for ScoringSection {
    fn default() -> Self {
        Self {
            settle_s: default_settle_s(),
        }
    }
}

/// Which card drives the bench.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CardKind {
    /// The loopback simulated card.
    Sim,
    /// A Comedi device (the NI PCI-6229).
    Comedi,
}

/// `[card]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CardSection {
    /// The card kind.
    pub kind: CardKind,
    /// `[card.sim]`, required when `kind = "sim"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim: Option<SimSection>,
    /// `[card.comedi]`, required when `kind = "comedi"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub comedi: Option<ComediSection>,
}

/// `[card.comedi]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComediSection {
    /// Device node, e.g. `"/dev/comedi0"`.
    pub device: PathBuf,
    /// The board the start-up self-check expects (default `"pci-6229"`).
    #[serde(default = "default_board")]
    pub board: String,
    /// Analog-input subdevice (default: the first one; 0 on the PCI-6229).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ai_subdevice: Option<u32>,
    /// The tachogenerator's channel.
    pub ai_channel: u32,
    /// Input range index (PCI-6229: 0 = ±10 V, 1 = ±5 V, 2 = ±1 V, 3 = ±0.2 V).
    pub ai_range: u32,
    /// Input reference: `"diff"`, `"ground"` (RSE), `"common"` (NRSE) or `"other"`.
    pub ai_aref: Aref,
    /// Analog-output subdevice (default: the first one; 1 on the PCI-6229).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ao_subdevice: Option<u32>,
    /// The motor amplifier's channel.
    pub ao_channel: u32,
    /// Output range index (default 0: ±10 V, the PCI-6229's only one).
    #[serde(default)]
    pub ao_range: u32,
    /// `"default"` (the file `comedi_soft_calibrate` writes, if present; the default),
    /// `"none"` (the nominal conversion, on purpose), or a calibration file's path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<String>,
    /// Tachogenerator gain (V per rad/s).
    pub tach_v_per_rad_s: f64,
}

fn default_board() -> String {
    "pci-6229".to_string()
}

/// `[card.comedi] ai_aref`: the card's own [`Aref`], which deserializes from the
/// same lowercase names.
pub use motorlab_daq::Aref as ArefSetting;

/// `[card.sim]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSection {
    /// Tachogenerator gain (V per rad/s).
    pub tach_v_per_rad_s: f64,
    /// Speed noise standard deviation (rad/s), default 0.
    #[serde(default)]
    pub noise_std_rad_s: f64,
    /// Noise seed, default 0.
    #[serde(default)]
    pub seed: u64,
    /// 16-bit quantization over ±10 V, default false.
    #[serde(default)]
    pub quantize: bool,
    /// `[card.sim.plant]`: the simulated motor's parameters where they differ from
    /// `[motor]`.
    #[serde(default)]
    pub plant: PlantOverrides,
}

/// `[card.sim.plant]`: any `[motor]` key.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantOverrides {
    /// Overrides `motor.resistance_ohm`.
    pub resistance_ohm: Option<f64>,
    /// Overrides `motor.inductance_h`.
    pub inductance_h: Option<f64>,
    /// Overrides `motor.back_emf_v_s_per_rad`.
    pub back_emf_v_s_per_rad: Option<f64>,
    /// Overrides `motor.torque_constant_nm_per_a`.
    pub torque_constant_nm_per_a: Option<f64>,
    /// Overrides `motor.inertia_kg_m2`.
    pub inertia_kg_m2: Option<f64>,
    /// Overrides `motor.damping_nm_s_per_rad`.
    pub damping_nm_s_per_rad: Option<f64>,
}

impl PlantOverrides {
    /// `[motor]` with these keys replaced.
    pub fn apply(&self, motor: &MotorParams) -> MotorParams {
        MotorParams {
            resistance_ohm: self.resistance_ohm.unwrap_or(motor.resistance_ohm),
            inductance_h: self.inductance_h.unwrap_or(motor.inductance_h),
            back_emf_v_s_per_rad: self
                .back_emf_v_s_per_rad
                .unwrap_or(motor.back_emf_v_s_per_rad),
            torque_constant_nm_per_a: self
                .torque_constant_nm_per_a
                .unwrap_or(motor.torque_constant_nm_per_a),
            inertia_kg_m2: self.inertia_kg_m2.unwrap_or(motor.inertia_kg_m2),
            damping_nm_s_per_rad: self
                .damping_nm_s_per_rad
                .unwrap_or(motor.damping_nm_s_per_rad),
        }
    }

    /// The keys that are overridden.
    pub fn keys(&self) -> Vec<&'static str> {
        [
            ("resistance_ohm", self.resistance_ohm),
            ("inductance_h", self.inductance_h),
            ("back_emf_v_s_per_rad", self.back_emf_v_s_per_rad),
            ("torque_constant_nm_per_a", self.torque_constant_nm_per_a),
            ("inertia_kg_m2", self.inertia_kg_m2),
            ("damping_nm_s_per_rad", self.damping_nm_s_per_rad),
        ]
        .into_iter()
        .filter_map(|(k, v)| v.map(|_| k))
        .collect()
    }
}

/// The shortest bearer token accepted, from the file or from `MOTORLAB_TOKEN`.
pub const MIN_TOKEN_CHARS: usize = 16;

/// The output range every supported card has on the motor channel.
pub const OUTPUT_RANGE: VoltRange = VoltRange::BIPOLAR_10V;
