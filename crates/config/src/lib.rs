//! # motorlab-config: the configuration file
//!
//! One TOML file describes a bench. Every table denies unknown keys (a typo is an
//! error, not a silently ignored setting), and every error names the file, the key and
//! the bad value. [`load`] parses *and* validates everything a run needs — the observer
//! design included — so a file that passes `motorlab check-config` cannot fail later
//! for a reason the file could have shown.
//!
//! ```toml
//! [motor]      # resistance_ohm, inductance_h, back_emf_v_s_per_rad,
//!              # torque_constant_nm_per_a, inertia_kg_m2, damping_nm_s_per_rad
//! [loop]       # period_s, voltage_v; pace, priority, lock_memory, cpu,
//!              # deadman_misses, max_speed_rad_s (the real-time loop)
//! [observer]   # poles_s = [..] or poles_z = [..]; a complex pole is [re, im]
//! [residual]   # upper, lower, raise_after, clear_after, arm_after_s
//! [scoring]    # settle_s (optional, default 1.0)
//! [card]       # kind = "sim" | "comedi"
//! [card.sim]   # tach_v_per_rad_s, noise_std_rad_s, seed, quantize;
//!              # [card.sim.plant] overrides any [motor] key
//! [card.comedi] # device, board, ai_subdevice, ai_channel, ai_range, ai_aref,
//!              # ao_subdevice, ao_channel, ao_range, calibration, tach_v_per_rad_s
//! ```

#![forbid(unsafe_code)]

pub mod redact;
pub mod secret;

use std::path::{Path, PathBuf};

pub use motorlab_daq::CardSetup;
use motorlab_daq::{Aref, CalibrationChoice, ComediConfig, SimConfig, VoltRange};
use motorlab_fdd::{AlarmConfig, Band, DesignError, MotorDesign, MotorParams, Pole, PoleSpec};
use serde::{Deserialize, Serialize};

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
        }
    }
}

/// The events a webhook can subscribe to.
pub const WEBHOOK_EVENTS: [&str; 3] = ["alarm.raised", "alarm.cleared", "experiment.finished"];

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
}

fn one() -> u32 {
    1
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

/// A configuration that cannot be used; the message names the file, key and value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {message}")]
pub struct ConfigError {
    /// The file (or source name) the configuration came from.
    pub file: String,
    /// What is wrong, naming the key and the value.
    pub message: String,
}

/// A validated configuration and everything derived from it.
#[derive(Debug, Clone, PartialEq)]
pub struct Setup {
    /// Where it came from.
    pub source: PathBuf,
    /// The file as written.
    pub config: Config,
    /// Model, discretization and observer.
    pub design: MotorDesign,
    /// The residual alarm.
    pub alarm: AlarmConfig,
    /// The card.
    pub card: CardSetup,
}

/// The shortest bearer token accepted, from the file or from `MOTORLAB_TOKEN`.
pub const MIN_TOKEN_CHARS: usize = 16;

/// The output range every supported card has on the motor channel.
pub const OUTPUT_RANGE: VoltRange = VoltRange::BIPOLAR_10V;

impl Setup {
    /// The same configuration at another loop period (for `loop-bench --period-s`):
    /// revalidated, the observer redesigned. Poles given in the z-plane belong to one
    /// period and are refused.
    pub fn at_period(&self, period_s: f64) -> Result<Setup, ConfigError> {
        let mut config = self.config.clone();
        if config.observer.poles_z.is_some() && period_s != config.loop_.period_s {
            return Err(ConfigError {
                file: self.source.display().to_string(),
                message: format!(
                    "observer.poles_z are z-plane poles for loop.period_s = {}; at period {period_s} s give poles_s instead",
                    config.loop_.period_s
                ),
            });
        }
        config.loop_.period_s = period_s;
        let (design, alarm, card) = validate(&config).map_err(|message| ConfigError {
            file: self.source.display().to_string(),
            message,
        })?;
        Ok(Setup {
            source: self.source.clone(),
            config,
            design,
            alarm,
            card,
        })
    }
}

/// Reads, parses and validates a configuration file.
pub fn load(path: &Path) -> Result<Setup, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
        file: path.display().to_string(),
        message: format!("cannot read the configuration file: {e}"),
    })?;
    parse(&text, path)
}

/// Parses and validates configuration text; `source` names it in errors.
pub fn parse(text: &str, source: &Path) -> Result<Setup, ConfigError> {
    let err = |message: String| ConfigError {
        file: source.display().to_string(),
        message,
    };
    let config: Config = toml::from_str(text).map_err(|e| err(toml_message(&e)))?;
    let setup = validate(&config).map_err(err)?;
    Ok(Setup {
        source: source.to_path_buf(),
        config,
        design: setup.0,
        alarm: setup.1,
        card: setup.2,
    })
}

/// toml's message already names the key and quotes the offending line; keep it as
/// is, without the trailing newline.
fn toml_message(e: &toml::de::Error) -> String {
    format!("invalid configuration: {}", e.to_string().trim_end())
}

fn design_error(section: &str, e: DesignError) -> String {
    match e {
        DesignError::Parameter { .. } => format!("{section}.{e}"),
        DesignError::Period(_) => format!("loop.{e}"),
        // A model this far out of scale comes from a [motor] value, not from the
        // observer's poles (the message said "observer:" for resistance_ohm = 1e308).
        DesignError::Discretization(_) => format!(
            "{section}: {e}: the model's time constants are out of any physical scale; check the [{section}] values"
        ),
        other => format!("observer: {other}"),
    }
}

fn validate_daemon(c: &Config) -> Result<(), String> {
    let listen = &c.server.listen;
    let addr: std::net::SocketAddr = listen.parse().map_err(|_| {
        format!("server.listen = {listen:?}: not an address and port like \"127.0.0.1:8080\"")
    })?;
    // The file's own check; the daemon checks again on the address it really
    // listens on (`--listen`) with the token it really has (the environment's).
    if !addr.ip().is_loopback()
        && c.server.token.is_none()
        && std::env::var("MOTORLAB_TOKEN").map_or(true, |t| t.is_empty())
    {
        return Err(format!(
            "server.listen = {listen:?}: listening beyond this machine needs server.token (or MOTORLAB_TOKEN)"
        ));
    }
    if let Some(t) = &c.server.token
        && t.chars().count() < MIN_TOKEN_CHARS
    {
        return Err(format!(
            "server.token: must be at least {MIN_TOKEN_CHARS} characters"
        ));
    }
    if c.server.max_connections == 0 || c.server.max_connections > 65_536 {
        return Err(format!(
            "server.max_connections = {}: must be 1..=65536",
            c.server.max_connections
        ));
    }
    for (i, h) in c.server.allowed_hosts.iter().enumerate() {
        if h.is_empty() || h.contains(['/', ' ', '@']) || h.contains("://") {
            return Err(format!(
                "server.allowed_hosts[{i}] = {h:?}: a host name, optionally with :port (e.g. \"bench.lab.example\" or \"bench.lab.example:443\")"
            ));
        }
    }
    if c.storage.dir.as_os_str().is_empty() {
        return Err("storage.dir = \"\": name a directory".to_string());
    }
    if let Some(n) = c.storage.max_bytes
        && n < MIN_STORAGE_BYTES
    {
        return Err(format!(
            "storage.max_bytes = {n}: must be at least {MIN_STORAGE_BYTES} (64 KiB)"
        ));
    }
    for (i, w) in c.webhooks.iter().enumerate() {
        let key = format!("webhooks[{i}]");
        if !(w.url.starts_with("http://") || w.url.starts_with("https://")) {
            return Err(format!(
                "{key}.url = {:?}: must start with http:// or https://",
                redact::url(&w.url)
            ));
        }
        if let Err(e) = secret::webhook_key(&w.secret) {
            return Err(format!("{key}.secret: {e}"));
        }
        if c.webhooks[..i].iter().any(|o| o.url == w.url) {
            return Err(format!(
                "{key}.url = {:?}: this endpoint is configured twice",
                redact::url(&w.url)
            ));
        }
        for e in &w.events {
            if !WEBHOOK_EVENTS.contains(&e.as_str()) {
                return Err(format!(
                    "{key}.events: {e:?} is not one of {}",
                    WEBHOOK_EVENTS.join(", ")
                ));
            }
        }
        if !(w.timeout_s.is_finite() && w.timeout_s > 0.0 && w.timeout_s <= 60.0) {
            return Err(format!(
                "{key}.timeout_s = {}: must be in (0, 60] seconds",
                w.timeout_s
            ));
        }
    }
    Ok(())
}

fn validate(c: &Config) -> Result<(MotorDesign, AlarmConfig, CardSetup), String> {
    validate_daemon(c)?;
    let period_s = c.loop_.period_s;
    if !(period_s.is_finite() && period_s > 0.0 && period_s <= 1.0) {
        return Err(format!(
            "loop.period_s = {period_s}: must be a number of seconds in (0, 1]"
        ));
    }
    let v = c.loop_.voltage_v;
    if !OUTPUT_RANGE.contains(v) {
        return Err(format!(
            "loop.voltage_v = {v}: must be a number of volts inside the card's output range {OUTPUT_RANGE}"
        ));
    }
    validate_loop(&c.loop_, c.card.kind)?;
    let poles = match (&c.observer.poles_s, &c.observer.poles_z) {
        (Some(p), None) => PoleSpec::S(p.clone()),
        (None, Some(p)) => PoleSpec::Z(p.clone()),
        (Some(_), Some(_)) => {
            return Err("observer: both poles_s and poles_z are given; give exactly one".into());
        }
        (None, None) => {
            return Err("observer: neither poles_s nor poles_z is given; give exactly one".into());
        }
    };
    let design =
        MotorDesign::new(c.motor, period_s, &poles).map_err(|e| design_error("motor", e))?;
    let r = &c.residual;
    let alarm = AlarmConfig {
        band: Band {
            lower: r.lower,
            upper: r.upper,
        },
        raise_after: r.raise_after,
        clear_after: r.clear_after,
        arm_after_s: r.arm_after_s,
    };
    alarm.validate().map_err(|e| format!("residual.{e}"))?;
    let settle = c.scoring.settle_s;
    if !(settle.is_finite() && settle >= 0.0) {
        return Err(format!(
            "scoring.settle_s = {settle}: must be a finite number of seconds of at least 0"
        ));
    }
    let card = match c.card.kind {
        CardKind::Sim => {
            let s = c.card.sim.as_ref().ok_or_else(|| {
                "card.kind = \"sim\" needs a [card.sim] table (at least tach_v_per_rad_s)"
                    .to_string()
            })?;
            let tach = s.tach_v_per_rad_s;
            if !(tach.is_finite() && tach > 0.0) {
                return Err(format!(
                    "card.sim.tach_v_per_rad_s = {tach}: must be a finite number greater than 0"
                ));
            }
            let noise = s.noise_std_rad_s;
            if !(noise.is_finite() && noise >= 0.0) {
                return Err(format!(
                    "card.sim.noise_std_rad_s = {noise}: must be a finite number of at least 0"
                ));
            }
            let plant = s.plant.apply(&c.motor);
            plant
                .validate()
                .map_err(|e| design_error("card.sim.plant", e))?;
            CardSetup::Sim(SimConfig {
                plant,
                period_s,
                tach_v_per_rad_s: tach,
                noise_std_rad_s: noise,
                seed: s.seed,
                quantize: s.quantize,
            })
        }
        CardKind::Comedi => CardSetup::Comedi(comedi_setup(c.card.comedi.as_ref())?),
    };
    Ok((design, alarm, card))
}

fn validate_loop(l: &LoopSection, kind: CardKind) -> Result<(), String> {
    if let Some(p) = l.priority
        && !(1..=99).contains(&p)
    {
        return Err(format!(
            "loop.priority = {p}: a SCHED_FIFO priority is 1..=99"
        ));
    }
    if l.deadman_misses == 0 {
        return Err("loop.deadman_misses = 0: must be at least 1".to_string());
    }
    if let Some(v) = l.max_speed_rad_s
        && !(v.is_finite() && v > 0.0)
    {
        return Err(format!(
            "loop.max_speed_rad_s = {v}: must be a finite number greater than 0"
        ));
    }
    if let Some(m) = l.max_voltage_v {
        if !(m.is_finite() && m > 0.0 && m <= OUTPUT_RANGE.max_v) {
            return Err(format!(
                "loop.max_voltage_v = {m}: must be in (0, {}] volts",
                OUTPUT_RANGE.max_v
            ));
        }
        if l.voltage_v.abs() > m {
            return Err(format!(
                "loop.voltage_v = {}: above loop.max_voltage_v = {m}",
                l.voltage_v
            ));
        }
    }
    if l.pace == PaceSetting::Free && kind != CardKind::Sim {
        return Err(
            "loop.pace = \"free\": only the simulated card can run unpaced (real hardware runs in real time)"
                .to_string(),
        );
    }
    Ok(())
}

fn comedi_setup(s: Option<&ComediSection>) -> Result<ComediConfig, String> {
    let s = s.ok_or_else(|| {
        "card.kind = \"comedi\" needs a [card.comedi] table (device, ai_channel, ai_range, ai_aref, ao_channel, tach_v_per_rad_s)".to_string()
    })?;
    let tach = s.tach_v_per_rad_s;
    if !(tach.is_finite() && tach > 0.0) {
        return Err(format!(
            "card.comedi.tach_v_per_rad_s = {tach}: must be a finite number greater than 0"
        ));
    }
    if s.device.as_os_str().is_empty() {
        return Err(
            "card.comedi.device = \"\": name the device node, e.g. \"/dev/comedi0\"".to_string(),
        );
    }
    let calibration = match s.calibration.as_deref() {
        None | Some("default") => CalibrationChoice::Default,
        Some("none") => CalibrationChoice::Nominal,
        Some("") => {
            return Err(
                "card.comedi.calibration = \"\": give \"default\", \"none\" or a file's path"
                    .to_string(),
            );
        }
        Some(path) => CalibrationChoice::File(PathBuf::from(path)),
    };
    Ok(ComediConfig {
        device: s.device.clone(),
        board: s.board.clone(),
        ai_subdevice: s.ai_subdevice,
        ai_channel: s.ai_channel,
        ai_range: s.ai_range,
        ai_aref: s.ai_aref,
        ao_subdevice: s.ao_subdevice,
        ao_channel: s.ao_channel,
        ao_range: s.ao_range,
        calibration,
        tach_v_per_rad_s: tach,
    })
}
