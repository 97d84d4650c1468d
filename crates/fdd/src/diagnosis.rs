//! Diagnosis of an alarm episode: which fault (kind, target), since when, how large,
//! and how sure.
//!
//! With one speed sensor, a sensor fault and an actuator fault are told apart only by
//! the *shape* of what they do to the residual, under a one-fault-at-a-time
//! assumption. The diagnoser fits a bank of fault signatures to the recorded ticks
//! around the raise and keeps the best explanation.
//!
//! Key decision: **the signatures are fitted to the whitened residual**, not to `r`
//! itself. Measurement noise reaches `r` through the same filter as a sensor fault,
//! `H(z) = 1 − C·(zI − Ad + L·C)⁻¹·L`, so `r` is coloured noise; its inverse
//! `H⁻¹(z) = 1 + C·(zI − Ad)⁻¹·L` is stable because the motor is, and it is run over
//! the window as `w[k] = r[k] + C·d[k]`, `d[k+1] = Ad·d[k] + L·r[k]` (`d = 0` at the
//! window's first tick; a tick whose measurement was invalid has no `r` and advances
//! `d[k+1] = Ad·d[k]`, exactly as the observer predicts open loop). `w` is the
//! measurement less the model's open-loop prediction from the observer's estimate at
//! the window's start, so
//!
//! ```text
//! w[k] = fs[k] + (G·fa)[k] + v[k],   G(z) = C·(zI − Ad)⁻¹·Bd
//! ```
//!
//! with `v` the (white) measurement noise: a sensor fault appears as itself, an
//! actuator fault through the motor's own response. Least squares on `w` is then the
//! maximum-likelihood fit, its residual sum of squares (RSS) is chi-square, and the
//! likelihood gaps between hypotheses mean what they say (on `r`, the correlated
//! noise would make every gap look several times more decisive than it is). The
//! observer's gain drops out: the observer only decides *when* the band raises.
//!
//! The bank, each signature a unit response starting at onset tick `j` (0 before):
//!
//! | hypothesis        | `w` for a unit fault, `m = k − j ≥ 0`             |
//! |-------------------|---------------------------------------------------|
//! | sensor step       | 1                                                 |
//! | sensor ramp       | `m·Ts` (the injector's ramp: 0 at its first tick) |
//! | actuator step     | motor response to 1 V from `j` (0 at `j`)         |
//! | actuator ramp     | motor response to `m·Ts` V                        |
//! | sensor pulse      | sensor step at `j` minus one at the end `j₂`      |
//! | actuator pulse    | actuator step at `j` minus one at `j₂`            |
//!
//! Three nuisance regressors are projected out of every fit: a constant and the two
//! modes of the motor's free response, `C·Adᵏ`. They absorb the observer's error
//! at the window's start (the whitening starts from `d = 0`, not from the truth) and
//! a steady residual offset, which model mismatch gives on a real bench (the paper's
//! band is [−0.15, −0.06]): a constant `r` whitens to a constant plus a free
//! response, exactly their span. Every size and RSS below is of `Pw` and `Pt`,
//! `P` the projection away from them.
//!
//! For each hypothesis and each onset `j` from [`DiagnosisConfig::min_history_s`]
//! after the window's start to the raise, the size is `θ = ⟨w,t⟩/⟨t,t⟩` and
//! `RSS = ‖w‖² − ⟨w,t⟩²/⟨t,t⟩` (sums over valid ticks); the best onset is kept. A
//! pulse searches its onset likewise and its end over the rest of the window,
//! leaving at least [`DiagnosisConfig::pulse_min_after_s`] after it. The noise
//! variance `σ²` is the best fit's `RSS/(n − 6)` (floored at
//! [`DiagnosisConfig::min_sigma_rad_s`]²), and each hypothesis scores the
//! log-likelihood `ℓ = −RSS/(2σ²)` (in nats), less
//! [`DiagnosisConfig::pulse_margin_nats`] for a pulse (its end is one more searched
//! parameter: a pulse must fit *clearly* better than the lasting step).
//!
//! The decision, in order:
//!
//! 1. **unknown** if there are fewer than 16 valid ticks (or the nuisance cannot
//!    be fitted), or if the best hypothesis explains less than
//!    [`DiagnosisConfig::min_evidence_nats`] over "no fault", `(‖w‖² − RSS)/(2σ²)`
//!    (fault-free noise: nothing to diagnose), or if it leaves
//!    a misfit after its onset: the mean square of what it leaves there above
//!    [`DiagnosisConfig::max_misfit_ratio`] times the noise variance estimated
//!    independently of any fit (robustly, from the median absolute second
//!    difference of `w`, which a step moves at two ticks only and a ramp not at
//!    all). An unknown has no size and confidence 0.
//! 2. **target**: the best sensor hypothesis against the best actuator one;
//!    **ambiguous** when their `ℓ` are within [`DiagnosisConfig::ambiguity_nats`]
//!    (by default 3 nats: odds below 20 to 1).
//! 3. **kind**: that of the best hypothesis. A step is a **disconnect** when its
//!    size is minus the target's own signal within
//!    [`DiagnosisConfig::disconnect_tolerance`] (relative): minus the estimate `ŷ`
//!    just before the onset for the sensor (which then reads 0), minus the mean
//!    commanded voltage after it for the actuator (the motor gets 0 V); a pulse of
//!    that size is a disconnect that ended. This assumes the speed and the command
//!    are steady around the onset, as in a constant-voltage run.
//! 4. **confidence**: the posterior of the reported explanation among the six
//!    hypotheses, `exp ℓ` normalised (flat prior; each at its best onset): of the
//!    best hypothesis when the target is decided, of all the hypotheses of the
//!    reported kind when it is ambiguous.
//!
//! The physics sets what can be told apart: a sensor step jumps `w` at its onset,
//! an actuator step rises with the motor's time constants (poles −7.2 and −115 s⁻¹
//! for the paper's motor). A sensor ramp and an actuator ramp differ only in the
//! first ~0.3 s after the onset, where the actuator's ramp is delayed and bent by
//! the motor (after it, both are straight lines): a slow ramp is below the noise
//! exactly there, so slow ramps are honestly called ambiguous. An actuator step
//! and a sensor ramp separate once the motor's response has levelled off, which
//! is why the diagnosis waits [`DiagnosisConfig::after_raise_s`] after the raise.
//!
//! Not on the real-time path: `diagnose` allocates a few vectors of the window's
//! length and does `O(n²)` work on them (`n` = ticks in the window, 601 by default).

use nalgebra::{Matrix1x2, Matrix2, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::ObserverDesign;

/// The longest window (s) before plus after the raise: 60 s. The work of a diagnosis
/// grows with the square of the window's length.
pub const MAX_WINDOW_S: f64 = 60.0;

/// Fewer valid ticks than this in the window, and the diagnosis is `unknown`.
const MIN_VALID_TICKS: usize = 16;

/// Parameters a fit estimates: onset, end and size, and the three of the nuisance.
const PARAMETERS: usize = 6;

/// How many ticks before an onset the sensor's reading is averaged over, for the
/// disconnect test.
const DISCONNECT_REFERENCE_TICKS: usize = 20;

/// The kind of fault a diagnosis names. Serialised in lowercase, like
/// [`crate::Fault`]'s `kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DiagnosedKind {
    /// A lasting step.
    Abrupt,
    /// A ramp.
    Incipient,
    /// A step that ended inside the window: a pulse.
    Intermittent,
    /// The target reads 0: a step of minus its own signal.
    Disconnect,
    /// Nothing in the bank fits, or there is nothing to explain.
    Unknown,
}

impl DiagnosedKind {
    /// `"abrupt"`, `"incipient"`, `"intermittent"`, `"disconnect"` or `"unknown"`.
    pub fn as_str(self) -> &'static str {
        match self {
            DiagnosedKind::Abrupt => "abrupt",
            DiagnosedKind::Incipient => "incipient",
            DiagnosedKind::Intermittent => "intermittent",
            DiagnosedKind::Disconnect => "disconnect",
            DiagnosedKind::Unknown => "unknown",
        }
    }
}

/// What a diagnosis says the fault acts on. Serialised in lowercase, like
/// [`crate::Target`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DiagnosedTarget {
    /// The speed sensor (sizes in rad/s).
    Sensor,
    /// The actuator, the motor voltage (sizes in V).
    Actuator,
    /// The best sensor and the best actuator explanation fit about equally well.
    Ambiguous,
}

impl DiagnosedTarget {
    /// `"sensor"`, `"actuator"` or `"ambiguous"`.
    pub fn as_str(self) -> &'static str {
        match self {
            DiagnosedTarget::Sensor => "sensor",
            DiagnosedTarget::Actuator => "actuator",
            DiagnosedTarget::Ambiguous => "ambiguous",
        }
    }
}

/// One recorded tick, as the detector produced it ([`crate::TickOutput`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiagnosisTick {
    /// The residual `r[k]` (rad/s); NaN for an invalid measurement (skipped).
    pub r: f64,
    /// The measurement the observer saw, after any sensor fault (rad/s).
    pub y: f64,
    /// The estimate `ŷ[k]` it was compared with (rad/s).
    pub y_hat: f64,
    /// The commanded voltage `u[k]` the observer was fed (V), before any actuator
    /// fault.
    pub u_command_v: f64,
}

/// The diagnosis of one alarm episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Diagnosis {
    /// The kind of fault.
    pub kind: DiagnosedKind,
    /// What it acts on.
    pub target: DiagnosedTarget,
    /// The estimated onset tick (the caller turns it into seconds): the first tick
    /// the fault acts (for a ramp, the tick at which it is still 0). For an
    /// `unknown`, the detector's hint if it gave one, else the best fit's onset if
    /// any fit was significant, else the raise.
    pub onset_tick: u64,
    /// The size of a step, pulse or disconnect: rad/s on the sensor, V on the
    /// actuator (when ambiguous, of the better-fitting target). `None` for a ramp
    /// and an unknown.
    pub magnitude: Option<f64>,
    /// The slope of a ramp, per second: rad/s per s on the sensor, V per s on the
    /// actuator. `None` otherwise.
    pub slope_per_s: Option<f64>,
    /// How sure, in [0, 1]: the posterior of the reported explanation (module
    /// doc). 0 for an unknown.
    pub confidence: f64,
}

impl Diagnosis {
    fn unknown(onset_tick: u64) -> Self {
        Self {
            kind: DiagnosedKind::Unknown,
            target: DiagnosedTarget::Ambiguous,
            onset_tick,
            magnitude: None,
            slope_per_s: None,
            confidence: 0.0,
        }
    }
}

/// The diagnosis's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiagnosisConfig {
    /// History kept before the raise (s). Long enough to hold the onset of the
    /// slowest fault the band catches, plus `min_history_s`: a 0.06 rad/s-per-s
    /// sensor ramp crosses the paper's ±0.05 band about 1.6 s after its onset, so
    /// 2.5 s by default.
    pub before_s: f64,
    /// How long after the raise the diagnosis waits for data (s); 1.5 s by default.
    /// A few of the motor's and the observer's time constants (module doc) tell an
    /// actuator step from a sensor ramp; a sequential detector raises on a slow
    /// sensor ramp so early (0.1 s after its onset for the paper's) that its bend
    /// against an actuator ramp needs longer: `motorlab evaluate` measured the
    /// paper's ramp ambiguous in 40–50 % of a GLR's and a CUSUM's alarms at 0.5 s,
    /// 15 % at 1.5 s (and 1.0 s ends on a 1 s disconnect's reconnection, which no
    /// signature fits).
    pub after_raise_s: f64,
    /// The earliest onset considered is this long after the window's first tick
    /// (s), so that an onset has history to stand out from and the nuisance (the
    /// residual's offset, the observer's initial error) is pinned down before it;
    /// 0.25 s by default.
    pub min_history_s: f64,
    /// A pulse must end at least this long before the window's last tick (s), so
    /// that its end is seen; 0.05 s by default.
    pub pulse_min_after_s: f64,
    /// How much better (nats) a pulse must fit than the lasting step to be called
    /// intermittent; 10 by default (searching the end over a few hundred ticks
    /// gains noise alone about 4).
    pub pulse_margin_nats: f64,
    /// The target is ambiguous when the best sensor and the best actuator
    /// explanation are within this many nats; 3 by default (odds of 20 to 1).
    pub ambiguity_nats: f64,
    /// Below this much evidence (nats) for the best explanation against "no
    /// fault", the diagnosis is unknown; 12 by default (the search over onsets
    /// and hypotheses gains noise alone about 8).
    pub min_evidence_nats: f64,
    /// Above this ratio of the best fit's mean square misfit after its onset to
    /// the noise variance, the diagnosis is unknown; 2 by default.
    pub max_misfit_ratio: f64,
    /// A step is a disconnect when it is minus the target's signal within this
    /// fraction of it; 0.1 by default.
    pub disconnect_tolerance: f64,
    /// The noise level below which σ is not taken (rad/s): keeps a noise-free
    /// recording from dividing by zero; 1e-4 by default.
    pub min_sigma_rad_s: f64,
}

impl Default for DiagnosisConfig {
    fn default() -> Self {
        Self {
            before_s: 2.5,
            after_raise_s: 1.5,
            min_history_s: 0.25,
            pulse_min_after_s: 0.05,
            pulse_margin_nats: 10.0,
            ambiguity_nats: 3.0,
            min_evidence_nats: 12.0,
            max_misfit_ratio: 2.0,
            disconnect_tolerance: 0.1,
            min_sigma_rad_s: 1e-4,
        }
    }
}

/// A setting the diagnosis cannot run with, naming it.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DiagnosisError {
    /// A setting that must be a finite number of at least 0 is not.
    #[error("{name} = {value}: must be a finite number of at least 0")]
    Negative {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// A setting that must be a finite number greater than 0 is not.
    #[error("{name} = {value}: must be a finite number greater than 0")]
    NotPositive {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// `before_s + after_raise_s` is beyond [`MAX_WINDOW_S`].
    #[error(
        "before_s + after_raise_s = {0} s: beyond the limit of {MAX_WINDOW_S} s (the work grows with its square)"
    )]
    WindowTooLong(f64),
    /// `min_history_s` leaves no onset before the raise.
    #[error("min_history_s = {min_history_s}: must be shorter than before_s = {before_s}")]
    HistoryTooLong {
        /// The setting.
        min_history_s: f64,
        /// The history kept.
        before_s: f64,
    },
}

impl DiagnosisError {
    /// The setting at fault.
    pub fn field(&self) -> &'static str {
        match self {
            DiagnosisError::Negative { name, .. } | DiagnosisError::NotPositive { name, .. } => {
                name
            }
            DiagnosisError::WindowTooLong(_) => "before_s",
            DiagnosisError::HistoryTooLong { .. } => "min_history_s",
        }
    }
}

impl DiagnosisConfig {
    /// Checks every setting.
    pub fn validate(&self) -> Result<(), DiagnosisError> {
        let non_negative = [
            ("before_s", self.before_s),
            ("after_raise_s", self.after_raise_s),
            ("min_history_s", self.min_history_s),
            ("pulse_min_after_s", self.pulse_min_after_s),
            ("pulse_margin_nats", self.pulse_margin_nats),
            ("ambiguity_nats", self.ambiguity_nats),
            ("min_evidence_nats", self.min_evidence_nats),
            ("disconnect_tolerance", self.disconnect_tolerance),
        ];
        for (name, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(DiagnosisError::Negative { name, value });
            }
        }
        let positive = [
            ("max_misfit_ratio", self.max_misfit_ratio),
            ("min_sigma_rad_s", self.min_sigma_rad_s),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(DiagnosisError::NotPositive { name, value });
            }
        }
        let window = self.before_s + self.after_raise_s;
        if window > MAX_WINDOW_S {
            return Err(DiagnosisError::WindowTooLong(window));
        }
        if self.min_history_s >= self.before_s {
            return Err(DiagnosisError::HistoryTooLong {
                min_history_s: self.min_history_s,
                before_s: self.before_s,
            });
        }
        Ok(())
    }
}

/// The six hypotheses of the bank.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Hypothesis {
    SensorStep,
    SensorRamp,
    SensorPulse,
    ActuatorStep,
    ActuatorRamp,
    ActuatorPulse,
}

impl Hypothesis {
    fn is_sensor(self) -> bool {
        matches!(
            self,
            Hypothesis::SensorStep | Hypothesis::SensorRamp | Hypothesis::SensorPulse
        )
    }

    fn is_pulse(self) -> bool {
        matches!(self, Hypothesis::SensorPulse | Hypothesis::ActuatorPulse)
    }

    fn target(self) -> DiagnosedTarget {
        if self.is_sensor() {
            DiagnosedTarget::Sensor
        } else {
            DiagnosedTarget::Actuator
        }
    }
}

/// One hypothesis at its best onset (window indices).
#[derive(Debug, Clone, Copy)]
struct Fit {
    hypothesis: Hypothesis,
    onset: usize,
    /// The pulse's end (first index it no longer acts).
    end: Option<usize>,
    theta: f64,
    rss: f64,
}

/// The correlations of `w` with one signature at every onset, over valid ticks:
/// `num[j] = ⟨Pw, t_j⟩` (with the nuisance projected out), `den[j] = ⟨t_j, t_j⟩`
/// and `nt[j] = Nᵀ·t_j`, `u[j] = G⁻¹·nt[j]`, `q[j] = nt[j]ᵀ·u[j]`, so that
/// `⟨Pt_j, Pt_j⟩ = den[j] − q[j]`.
struct Scan {
    num: Vec<f64>,
    den: Vec<f64>,
    nt: Vec<[f64; 3]>,
    u: Vec<[f64; 3]>,
    q: Vec<f64>,
}

/// The nuisance of a window: `N`'s Gram matrix inverted, `G⁻¹ = (NᵀN)⁻¹`, and
/// `Nᵀ·w`.
struct Nuisance {
    g_inv: Matrix3<f64>,
    nw: Vector3<f64>,
}

impl Nuisance {
    /// `⟨Pw, t⟩` from `⟨w, t⟩` and `Nᵀt`.
    fn num(&self, num: f64, nt: &Vector3<f64>) -> f64 {
        num - self.nw.dot(&(self.g_inv * nt))
    }

    /// `⟨Pt, Pt⟩` from `⟨t, t⟩` and `Nᵀt`.
    fn den(&self, den: f64, nt: &Vector3<f64>) -> f64 {
        den - nt.dot(&(self.g_inv * nt))
    }
}

/// The diagnoser of one design: built once, its signatures precomputed.
#[derive(Debug, Clone)]
pub struct Diagnoser {
    config: DiagnosisConfig,
    period_s: f64,
    ad: Matrix2<f64>,
    l: Vector2<f64>,
    c: Matrix1x2<f64>,
    ticks_before: usize,
    ticks_after: usize,
    min_history: usize,
    pulse_min_after: usize,
    /// Unit signatures (see the module doc), one value per tick after the onset,
    /// as long as the longest window.
    sensor_step: Vec<f64>,
    sensor_ramp: Vec<f64>,
    actuator_step: Vec<f64>,
    actuator_ramp: Vec<f64>,
    /// The nuisance regressors at each tick of the window: `[1, C·Adⁱ]`.
    nuisance: Vec<[f64; 3]>,
}

impl Diagnoser {
    /// The diagnoser of `design` (settings checked by the caller with
    /// [`DiagnosisConfig::validate`]).
    pub fn new(design: &ObserverDesign<2, 1>, config: DiagnosisConfig) -> Self {
        let period_s = design.model.period_s;
        let ticks = |s: f64| (s / period_s).round().max(0.0) as usize;
        let ticks_before = ticks(config.before_s).max(1);
        let ticks_after = ticks(config.after_raise_s);
        let len = ticks_before + ticks_after + 1;
        let ad = design.model.Ad;
        let bd = design.model.Bd;
        let c = design.model.C;
        let motor = |input: &dyn Fn(usize) -> f64| -> Vec<f64> {
            let mut z = Vector2::zeros();
            (0..len)
                .map(|m| {
                    let out = (c * z)[0];
                    z = ad * z + bd * input(m);
                    out
                })
                .collect()
        };
        let ramp = |m: usize| m as f64 * period_s;
        let mut power = Matrix1x2::new(c[0], c[1]);
        let nuisance = (0..len)
            .map(|_| {
                let row = [1.0, power[0], power[1]];
                power *= ad;
                row
            })
            .collect();
        Self {
            config,
            period_s,
            ad,
            l: design.gain.column(0).into_owned(),
            c,
            ticks_before,
            ticks_after,
            min_history: ticks(config.min_history_s).min(ticks_before - 1),
            pulse_min_after: ticks(config.pulse_min_after_s),
            sensor_step: vec![1.0; len],
            sensor_ramp: (0..len).map(ramp).collect(),
            actuator_step: motor(&|_| 1.0),
            actuator_ramp: motor(&ramp),
            nuisance,
        }
    }

    /// How many ticks of history before the raise the caller must keep.
    pub fn ticks_before(&self) -> usize {
        self.ticks_before
    }

    /// How many ticks after the raise the caller must collect before diagnosing.
    pub fn ticks_after(&self) -> usize {
        self.ticks_after
    }

    /// The settings.
    pub fn config(&self) -> &DiagnosisConfig {
        &self.config
    }

    /// Diagnoses one alarm episode.
    ///
    /// `ticks`: consecutive recorded ticks, the first of them tick `first_tick`,
    /// ending at the diagnosis time (fewer than [`Diagnoser::ticks_after`] after the
    /// raise if the run ended or the episode's data stopped); ticks more than
    /// [`Diagnoser::ticks_before`] before the raise or `ticks_after` after it are
    /// ignored. `raise_tick`: the alarm's raising tick. `onset_hint`: a detector's
    /// onset estimate if it has one (the ramp GLR's onset, CUSUM's last zero); the
    /// fit finds its own onset, so the hint is only the onset reported for an
    /// `unknown`.
    pub fn diagnose(
        &self,
        first_tick: u64,
        ticks: &[DiagnosisTick],
        raise_tick: u64,
        onset_hint: Option<u64>,
    ) -> Diagnosis {
        let fallback = onset_hint.unwrap_or(raise_tick);
        let end_tick = first_tick + ticks.len() as u64;
        if raise_tick < first_tick || raise_tick >= end_tick {
            return Diagnosis::unknown(fallback);
        }
        // The window: at most ticks_before before the raise, ticks_after after it.
        let start = raise_tick
            .saturating_sub(self.ticks_before as u64)
            .max(first_tick);
        let stop = (raise_tick + self.ticks_after as u64 + 1).min(end_tick);
        let window = &ticks[(start - first_tick) as usize..(stop - first_tick) as usize];
        let raise = (raise_tick - start) as usize;
        match self.fit(window, raise) {
            Some(d) if d.kind == DiagnosedKind::Unknown => {
                Diagnosis::unknown(onset_hint.unwrap_or(start + d.onset_tick))
            }
            Some(d) => Diagnosis {
                onset_tick: start + d.onset_tick,
                ..d
            },
            None => Diagnosis::unknown(fallback),
        }
    }

    /// The diagnosis on window indices (its onset relative to the window's first
    /// tick); `None` when there is too little to fit.
    fn fit(&self, window: &[DiagnosisTick], raise: usize) -> Option<Diagnosis> {
        let cfg = &self.config;
        let (w, valid) = self.whiten(window);
        let n_valid = valid.iter().filter(|&&v| v).count();
        if n_valid < MIN_VALID_TICKS {
            return None;
        }
        // The nuisance: a constant and the free response from an unknown state.
        let mut gram = Matrix3::zeros();
        let mut nw = Vector3::zeros();
        for (i, (&wi, &vi)) in w.iter().zip(&valid).enumerate() {
            if vi {
                let row = Vector3::from(self.nuisance[i]);
                gram += row * row.transpose();
                nw += row * wi;
            }
        }
        let g_inv = gram.try_inverse()?;
        let nuisance = Nuisance { g_inv, nw };
        let raw_energy: f64 = w.iter().map(|x| x * x).sum();
        let energy = nuisance.den(raw_energy, &nw);
        // Onsets with some history before them, up to the raise.
        let lo = self.min_history.min(raise);
        let hi = raise;

        let scan = |signature: &[f64]| self.scan(&w, &valid, signature, &nuisance, lo);
        let sensor_step = scan(&self.sensor_step);
        let actuator_step = scan(&self.actuator_step);
        let sensor_ramp = scan(&self.sensor_ramp);
        let actuator_ramp = scan(&self.actuator_ramp);
        let best = |h: Hypothesis, s: &Scan| best_onset(h, s, energy, lo, hi);
        let mut fits: Vec<Fit> = [
            best(Hypothesis::SensorStep, &sensor_step),
            best(Hypothesis::SensorRamp, &sensor_ramp),
            best(Hypothesis::ActuatorStep, &actuator_step),
            best(Hypothesis::ActuatorRamp, &actuator_ramp),
        ]
        .into_iter()
        .flatten()
        .collect();
        let pulses = [
            (Hypothesis::SensorPulse, &sensor_step, &self.sensor_step),
            (
                Hypothesis::ActuatorPulse,
                &actuator_step,
                &self.actuator_step,
            ),
        ];
        for (pulse, scan, signature) in pulses {
            fits.extend(self.best_pulse(
                pulse, &w, &valid, scan, signature, &nuisance, energy, lo, hi,
            ));
        }
        let best_rss = fits.iter().map(|f| f.rss).fold(f64::INFINITY, f64::min);
        if !best_rss.is_finite() {
            return None;
        }
        let floor = cfg.min_sigma_rad_s * cfg.min_sigma_rad_s;
        let sigma2 = (best_rss / (n_valid - PARAMETERS) as f64).max(floor);
        let score = |f: &Fit| {
            -f.rss / (2.0 * sigma2)
                - if f.hypothesis.is_pulse() {
                    cfg.pulse_margin_nats
                } else {
                    0.0
                }
        };
        let (top, top_score) = fits
            .iter()
            .map(|f| (*f, score(f)))
            .max_by(|a, b| a.1.total_cmp(&b.1))?;

        // 1. Is there anything to explain, and does the explanation fit?
        let evidence = (energy - top.rss) / (2.0 * sigma2);
        if evidence < cfg.min_evidence_nats {
            return None;
        }
        let noise2 = robust_variance(&w, &valid).max(floor);
        if self.misfit(&w, &valid, &nuisance, &top) > cfg.max_misfit_ratio * noise2 {
            return Some(Diagnosis::unknown(top.onset as u64));
        }

        // 2. Target: the best of each side.
        let side_best = |sensor: bool| {
            fits.iter()
                .filter(|f| f.hypothesis.is_sensor() == sensor)
                .map(score)
                .fold(f64::NEG_INFINITY, f64::max)
        };
        let gap = side_best(true) - side_best(false);
        let target = if gap.abs() < cfg.ambiguity_nats {
            DiagnosedTarget::Ambiguous
        } else {
            top.hypothesis.target()
        };

        // 3. Kind, and 4. the posterior.
        let kind = self.kind_of(window, &top);
        let total: f64 = fits.iter().map(|f| (score(f) - top_score).exp()).sum();
        let claimed: f64 = fits
            .iter()
            .filter(|f| match target {
                DiagnosedTarget::Ambiguous => self.kind_of(window, f) == kind,
                _ => f.hypothesis == top.hypothesis,
            })
            .map(|f| (score(f) - top_score).exp())
            .sum();
        let confidence = (claimed / total).clamp(0.0, 1.0);
        let is_ramp = matches!(
            top.hypothesis,
            Hypothesis::SensorRamp | Hypothesis::ActuatorRamp
        );
        Some(Diagnosis {
            kind,
            target,
            onset_tick: top.onset as u64,
            magnitude: (!is_ramp).then_some(top.theta),
            slope_per_s: is_ramp.then_some(top.theta),
            confidence,
        })
    }

    /// `w = H⁻¹·r` over the window, and which ticks had a valid measurement.
    fn whiten(&self, window: &[DiagnosisTick]) -> (Vec<f64>, Vec<bool>) {
        let mut d = Vector2::zeros();
        let mut w = Vec::with_capacity(window.len());
        let mut valid = Vec::with_capacity(window.len());
        for t in window {
            if t.r.is_finite() {
                w.push(t.r + (self.c * d)[0]);
                valid.push(true);
                d = self.ad * d + self.l * t.r;
            } else {
                w.push(0.0);
                valid.push(false);
                d = self.ad * d;
            }
        }
        (w, valid)
    }

    /// The correlations of [`Scan`] for every onset `j ≥ lo` (0 below).
    fn scan(
        &self,
        w: &[f64],
        valid: &[bool],
        signature: &[f64],
        nuisance: &Nuisance,
        lo: usize,
    ) -> Scan {
        let n = w.len();
        let mut out = Scan {
            num: vec![0.0; n],
            den: vec![0.0; n],
            nt: vec![[0.0; 3]; n],
            u: vec![[0.0; 3]; n],
            q: vec![0.0; n],
        };
        for j in lo..n {
            let (mut a, mut b) = (0.0, 0.0);
            let mut nt = [0.0; 3];
            let ticks = w[j..].iter().zip(&valid[j..]).zip(&self.nuisance[j..n]);
            for (((&wi, &vi), row), &ti) in ticks.zip(signature) {
                if vi {
                    a += wi * ti;
                    b += ti * ti;
                    nt[0] += row[0] * ti;
                    nt[1] += row[1] * ti;
                    nt[2] += row[2] * ti;
                }
            }
            let nt_v = Vector3::from(nt);
            let u = nuisance.g_inv * nt_v;
            out.num[j] = a - nuisance.nw.dot(&u);
            out.den[j] = b;
            out.nt[j] = nt;
            out.u[j] = u.into();
            out.q[j] = nt_v.dot(&u);
        }
        out
    }

    /// The best pulse of a target: any onset in `lo..=hi`, any end after it that
    /// leaves `pulse_min_after` ticks. `⟨t,t⟩ = den_j − 2·⟨s_j, s_j₂⟩ + den_j₂` for
    /// `t = s_j − s_j₂`; the cross term is taken over every tick from `j₂` on
    /// (`Σ_{m < n−j₂} s[m+d]·s[m]`, `d = j₂ − j`: a prefix sum per `d`, so the
    /// search is `O(n²)`), which is exact when every tick is valid; the winner is
    /// then refitted exactly over the valid ticks.
    #[allow(clippy::too_many_arguments)]
    fn best_pulse(
        &self,
        hypothesis: Hypothesis,
        w: &[f64],
        valid: &[bool],
        step: &Scan,
        signature: &[f64],
        nuisance: &Nuisance,
        energy: f64,
        lo: usize,
        hi: usize,
    ) -> Option<Fit> {
        let n = w.len();
        let last_end = n.checked_sub(self.pulse_min_after + 1)?;
        let all_valid = valid.iter().all(|&v| v);
        // Unmasked energies when some tick is invalid, so that the search's ⟨t,t⟩
        // stays consistent (and positive); the refit below is exact.
        let mut energy_from = vec![0.0; n + 1];
        for j in (0..n).rev() {
            energy_from[j] = energy_from[j + 1] + signature[n - 1 - j] * signature[n - 1 - j];
        }
        let den = |j: usize| {
            if all_valid {
                step.den[j]
            } else {
                energy_from[j]
            }
        };
        let mut best: Option<(usize, usize, f64)> = None;
        let mut prefix = vec![0.0; n + 1];
        for d in 1..=last_end.saturating_sub(lo) {
            // prefix[t] = Σ_{m < t} s[m+d]·s[m]
            for t in 0..n - d {
                prefix[t + 1] = prefix[t] + signature[t + d] * signature[t];
            }
            let j_hi = hi.min(last_end - d);
            for j in lo..=j_hi {
                let j2 = j + d;
                // (nt_j − nt_j2)ᵀ·G⁻¹·(nt_j − nt_j2), G⁻¹ symmetric.
                let (a, b) = (&step.nt[j], &step.u[j2]);
                let q = step.q[j] + step.q[j2] - 2.0 * (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
                let tt = den(j) - 2.0 * prefix[n - j2] + den(j2) - q;
                if tt <= 0.0 {
                    continue;
                }
                let num = step.num[j] - step.num[j2];
                let gain = num * num / tt;
                if best.is_none_or(|b| gain > b.2) {
                    best = Some((j, j2, gain));
                }
            }
        }
        let (j, j2, _) = best?;
        self.refit(hypothesis, w, valid, nuisance, energy, j, Some(j2))
    }

    /// A hypothesis fitted exactly at onset `j` (and end, for a pulse) over the
    /// valid ticks.
    #[allow(clippy::too_many_arguments)]
    fn refit(
        &self,
        hypothesis: Hypothesis,
        w: &[f64],
        valid: &[bool],
        nuisance: &Nuisance,
        energy: f64,
        onset: usize,
        end: Option<usize>,
    ) -> Option<Fit> {
        let mut fit = Fit {
            hypothesis,
            onset,
            end,
            theta: 0.0,
            rss: energy,
        };
        let (mut num, mut den, mut nt) = (0.0, 0.0, Vector3::zeros());
        for i in onset..w.len() {
            if valid[i] {
                let t = self.signature_at(&fit, i);
                num += w[i] * t;
                den += t * t;
                nt += Vector3::from(self.nuisance[i]) * t;
            }
        }
        let num = nuisance.num(num, &nt);
        let den = nuisance.den(den, &nt);
        if den <= 0.0 {
            return None;
        }
        fit.theta = num / den;
        fit.rss = energy - num * num / den;
        Some(fit)
    }

    /// The best fit's mean square misfit from its onset on.
    fn misfit(&self, w: &[f64], valid: &[bool], nuisance: &Nuisance, fit: &Fit) -> f64 {
        // The nuisance's share given the fault: β = G⁻¹·(Nᵀw − θ·Nᵀt).
        let mut nt = Vector3::zeros();
        for (i, _) in valid
            .iter()
            .enumerate()
            .skip(fit.onset)
            .filter(|(_, v)| **v)
        {
            nt += Vector3::from(self.nuisance[i]) * self.signature_at(fit, i);
        }
        let beta = nuisance.g_inv * (nuisance.nw - nt * fit.theta);
        let (mut sum, mut count) = (0.0, 0usize);
        for i in fit.onset..w.len() {
            if valid[i] {
                let e = w[i]
                    - Vector3::from(self.nuisance[i]).dot(&beta)
                    - fit.theta * self.signature_at(fit, i);
                sum += e * e;
                count += 1;
            }
        }
        if count == 0 { 0.0 } else { sum / count as f64 }
    }

    /// A fit's unit signature at window index `i`.
    fn signature_at(&self, fit: &Fit, i: usize) -> f64 {
        let at = |s: &[f64], j: usize| if i >= j { s[i - j] } else { 0.0 };
        let j = fit.onset;
        match fit.hypothesis {
            Hypothesis::SensorStep => at(&self.sensor_step, j),
            Hypothesis::SensorRamp => at(&self.sensor_ramp, j),
            Hypothesis::ActuatorStep => at(&self.actuator_step, j),
            Hypothesis::ActuatorRamp => at(&self.actuator_ramp, j),
            Hypothesis::SensorPulse | Hypothesis::ActuatorPulse => {
                let s = if fit.hypothesis == Hypothesis::SensorPulse {
                    &self.sensor_step
                } else {
                    &self.actuator_step
                };
                at(s, j) - fit.end.map_or(0.0, |e| at(s, e))
            }
        }
    }

    /// The kind a fit names: a step or pulse of minus the target's own signal is a
    /// disconnect.
    fn kind_of(&self, window: &[DiagnosisTick], fit: &Fit) -> DiagnosedKind {
        let lasting = match fit.hypothesis {
            Hypothesis::SensorRamp | Hypothesis::ActuatorRamp => {
                return DiagnosedKind::Incipient;
            }
            Hypothesis::SensorStep | Hypothesis::ActuatorStep => DiagnosedKind::Abrupt,
            Hypothesis::SensorPulse | Hypothesis::ActuatorPulse => DiagnosedKind::Intermittent,
        };
        let j = fit.onset;
        let signal = if fit.hypothesis.is_sensor() {
            // The estimate just before the onset: what the sensor read then.
            mean(
                window[j.saturating_sub(DISCONNECT_REFERENCE_TICKS)..=j]
                    .iter()
                    .map(|t| t.y_hat),
            )
        } else {
            // The command while the fault acts.
            let end = fit.end.unwrap_or(window.len()).min(window.len());
            mean(window[j..end].iter().map(|t| t.u_command_v))
        };
        match signal {
            Some(s)
                if s != 0.0
                    && (fit.theta + s).abs() <= self.config.disconnect_tolerance * s.abs() =>
            {
                DiagnosedKind::Disconnect
            }
            _ => lasting,
        }
    }

    /// The loop period the signatures were computed at (s).
    pub fn period_s(&self) -> f64 {
        self.period_s
    }
}

/// The best onset in `lo..=hi` of a lasting hypothesis.
fn best_onset(h: Hypothesis, s: &Scan, energy: f64, lo: usize, hi: usize) -> Option<Fit> {
    let mut best: Option<Fit> = None;
    for j in lo..=hi.min(s.num.len().saturating_sub(1)) {
        let den = s.den[j] - s.q[j];
        if den <= 0.0 {
            continue;
        }
        let rss = energy - s.num[j] * s.num[j] / den;
        if best.is_none_or(|b| rss < b.rss) {
            best = Some(Fit {
                hypothesis: h,
                onset: j,
                end: None,
                theta: s.num[j] / den,
                rss,
            });
        }
    }
    best
}

/// The noise variance from the median absolute second difference of the valid
/// samples (`v[i] − 2v[i+1] + v[i+2]` of white noise has variance `6σ²`; the median
/// absolute value of a normal variable is 0.6745 of its σ).
fn robust_variance(w: &[f64], valid: &[bool]) -> f64 {
    let mut d: Vec<f64> = (0..w.len().saturating_sub(2))
        .filter(|&i| valid[i] && valid[i + 1] && valid[i + 2])
        .map(|i| (w[i] - 2.0 * w[i + 1] + w[i + 2]).abs())
        .collect();
    if d.is_empty() {
        return 0.0;
    }
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable_by(mid, f64::total_cmp);
    let sigma = *m / 0.674_489_75;
    sigma * sigma / 6.0
}

/// The mean of the finite values, `None` if there are none.
fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut sum, mut count) = (0.0, 0usize);
    for v in values.filter(|v| v.is_finite()) {
        sum += v;
        count += 1;
    }
    (count > 0).then(|| sum / count as f64)
}
