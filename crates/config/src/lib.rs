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
//! [loop]       # period_s, voltage_v
//! [observer]   # poles_s = [..] or poles_z = [..]; a complex pole is [re, im]
//! [residual]   # upper, lower, raise_after, clear_after, arm_after_s
//! [scoring]    # settle_s (optional, default 1.0)
//! [card]       # kind = "sim"
//! [card.sim]   # tach_v_per_rad_s, noise_std_rad_s, seed, quantize;
//!              # [card.sim.plant] overrides any [motor] key
//! ```

#![forbid(unsafe_code)]

use std::path::{Path, PathBuf};

use motorlab_daq::{SimConfig, VoltRange};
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
}

/// `[loop]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopSection {
    /// Loop period `Ts` (s); the paper's is 0.005.
    pub period_s: f64,
    /// Armature voltage applied (V); the paper's is 6.
    pub voltage_v: f64,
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
}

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

/// The card, ready to be opened.
#[derive(Debug, Clone, PartialEq)]
pub enum CardSetup {
    /// The loopback simulated card.
    Sim(SimConfig),
}

impl CardSetup {
    /// Tachogenerator gain (V per rad/s): the loop divides the tach volts by it.
    pub fn tach_v_per_rad_s(&self) -> f64 {
        match self {
            CardSetup::Sim(s) => s.tach_v_per_rad_s,
        }
    }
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

/// The output range every supported card has on the motor channel.
pub const OUTPUT_RANGE: VoltRange = VoltRange::BIPOLAR_10V;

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
        other => format!("observer: {other}"),
    }
}

fn validate(c: &Config) -> Result<(MotorDesign, AlarmConfig, CardSetup), String> {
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
    };
    Ok((design, alarm, card))
}
