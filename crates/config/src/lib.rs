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
//! [nats]       # url, bench, subject_prefix, user/password or token, samples,
//!              # status_interval_s, stream_max_age_h, stream_max_bytes,
//!              # duplicate_window_s, commands (the lab bus; absent: none)
//! ```

#![forbid(unsafe_code)]

pub mod environment;
pub mod nats;
pub mod redact;
pub mod secret;
mod sections;
mod validate;

use std::path::{Path, PathBuf};

pub use environment::Environment;
pub use motorlab_daq::CardSetup;
use motorlab_fdd::{AlarmConfig, ArlCalibration, MotorDesign, SequentialConfig};
pub use sections::*;
use validate::validate;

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
    /// The sequential detectors, in `[[detectors]]` order.
    pub detectors: Vec<DetectorSetup>,
    /// The card.
    pub card: CardSetup,
    /// The environment's variables that took a key's place (`MOTORLAB_TOKEN`, …),
    /// for `check-config` to say where a secret came from.
    pub from_environment: Vec<&'static str>,
}

/// One validated `[[detectors]]` entry.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorSetup {
    /// Its name on its alarms.
    pub name: String,
    /// Its settings, thresholds resolved.
    pub config: SequentialConfig,
    /// For a CUSUM given `arl0_h`: the target and the calibration that turned it
    /// into `threshold_h`.
    pub calibration: Option<(f64, ArlCalibration)>,
}

impl Setup {
    /// The sequential detectors' settings, in order.
    pub fn sequential_configs(&self) -> Vec<SequentialConfig> {
        self.detectors.iter().map(|d| d.config).collect()
    }

    /// The sequential detectors, built (their windows allocated) for one loop.
    pub fn sequential(&self) -> motorlab_fdd::Sequential {
        // Every entry was checked when the setup was made (each `validate`d, at
        // most MAX_SEQUENTIAL of them), so this cannot be refused.
        motorlab_fdd::Sequential::new(&self.sequential_configs(), 0).unwrap_or_default()
    }

    /// The name of the detector behind an alarm: `band`, `validity` (the
    /// measurement-invalid alarm) or a `[[detectors]]` name.
    pub fn detector_name(&self, source: motorlab_fdd::AlarmSource) -> &str {
        match source {
            motorlab_fdd::AlarmSource::Band => BAND,
            motorlab_fdd::AlarmSource::Validity => VALIDITY,
            motorlab_fdd::AlarmSource::Sequential { index, .. } => self
                .detectors
                .get(usize::from(index))
                .map_or("unknown", |d| d.name.as_str()),
        }
    }
}

/// The band's name on its alarms (the paper's detector).
pub const BAND: &str = "band";
/// The measurement-invalid alarm's detector name.
pub const VALIDITY: &str = "validity";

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
        let v = validate(&config).map_err(|message| ConfigError {
            file: self.source.display().to_string(),
            message,
        })?;
        Ok(Setup {
            source: self.source.clone(),
            config,
            design: v.design,
            alarm: v.alarm,
            detectors: v.detectors,
            card: v.card,
            from_environment: self.from_environment.clone(),
        })
    }
}

/// Reads, parses and validates a configuration file, as written (no environment).
pub fn load(path: &Path) -> Result<Setup, ConfigError> {
    load_in(path, &Environment::default())
}

/// Reads a configuration file, puts `env`'s secrets in the file's place, and
/// validates the result: what the daemon will run with.
pub fn load_in(path: &Path, env: &Environment) -> Result<Setup, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
        file: path.display().to_string(),
        message: format!("cannot read the configuration file: {e}"),
    })?;
    parse_in(&text, path, env)
}

/// Parses and validates configuration text, as written; `source` names it in
/// errors.
pub fn parse(text: &str, source: &Path) -> Result<Setup, ConfigError> {
    parse_in(text, source, &Environment::default())
}

/// [`parse`], with `env`'s secrets in the file's place before the validation.
pub fn parse_in(text: &str, source: &Path, env: &Environment) -> Result<Setup, ConfigError> {
    let err = |message: String| ConfigError {
        file: source.display().to_string(),
        message,
    };
    let mut config: Config = toml::from_str(text).map_err(|e| err(toml_message(&e)))?;
    let from_environment = env.apply(&mut config).map_err(err)?;
    let v = validate(&config).map_err(err)?;
    Ok(Setup {
        source: source.to_path_buf(),
        config,
        design: v.design,
        alarm: v.alarm,
        detectors: v.detectors,
        card: v.card,
        from_environment,
    })
}

/// toml's message already names the key and quotes the offending line; keep it as
/// is, without the trailing newline.
fn toml_message(e: &toml::de::Error) -> String {
    format!("invalid configuration: {}", e.to_string().trim_end())
}
