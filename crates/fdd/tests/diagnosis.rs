//! The diagnosis of alarm episodes (issue 16) on honest simulations: the paper's
//! motor as the plant (no mismatch) at 6 V from rest, Gaussian measurement noise of
//! σ = 0.005 rad/s (seeded), faults injected from 3 s by the crate's own schedule
//! through `Detector::step`, the plant fed `u_applied`, and the alarms raised by the
//! detector's own band (±0.05 rad/s, 2 ticks to raise, 20 to clear). Every raise is
//! diagnosed from the ticks recorded around it.
//!
//! Why the sizes of the grid: the band must see each fault within about a second.
//! - Sensor steps `f` jump `r` to `f` at once (then it settles at `g·f`, g = 0.49):
//!   any |f| > 0.05 raises on the second tick; 0.15, 0.3, −0.5 rad/s.
//! - An actuator step `a` settles `r` at 0.408·a (the observer's error dynamics):
//!   0.2 V crosses 0.05 after ~0.07 s, 1 V after ~0.02 s; 0.2, 0.5, −1 V.
//! - A sensor ramp `s` grows `r` as ≈ 0.49·s·t: 0.06 rad/s per s crosses after
//!   ~1.6 s (the slowest: why the history kept is 2.5 s), 0.24 after ~0.35 s.
//! - An actuator ramp `b` grows `r` as ≈ 0.408·b·(t − 0.07 s): 0.2 V/s crosses
//!   after ~0.7 s, 1 V/s after ~0.2 s; 0.2, 0.5, −1 V per s.
//! - Pulses of 0.25 s (at 3 s and 6 s, two episodes a run): sensor 0.15, 0.3,
//!   −0.5 rad/s; actuator 0.3 V (`r` reaches 0.12 by the pulse's end), 0.6, −1 V.
//! - Disconnects of 1 s: the sensor reads 0 (a step of −4.97 rad/s), the motor
//!   gets 0 V (a step of −6 V).

mod util;

use motorlab_fdd::{
    AlarmConfig, Band, Detector, DiagnosedKind, DiagnosedTarget, Diagnoser, Diagnosis,
    DiagnosisConfig, DiagnosisError, DiagnosisTick, Fault, FaultInjector, Pulse, Target,
    Transition,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use util::{TS, paper_design};

const VOLTAGE_V: f64 = 6.0;
const NOISE_RAD_S: f64 = 0.005;
const ONSET_S: f64 = 3.0;
const DURATION_S: f64 = 7.0;
const SEEDS: u64 = 10;
/// The fault-free speed at 6 V: the motor's DC gain times 6 V.
const SPEED_RAD_S: f64 = 4.973;

fn band_alarm() -> AlarmConfig {
    let config = AlarmConfig {
        band: Band {
            lower: -0.05,
            upper: 0.05,
        },
        raise_after: 2,
        clear_after: 20,
        arm_after_s: 0.0,
    };
    config.validate().unwrap();
    config
}

/// One simulated run: every tick as the diagnoser gets it, and the raising ticks.
struct Run {
    ticks: Vec<DiagnosisTick>,
    raises: Vec<u64>,
}

/// Runs the faults on the perfect-model plant; `noise` seeds the measurement noise
/// (none without); `disturb` adds to the measurement an out-of-bank fault (rad/s at
/// a time), and `invalid` makes some ticks' measurements NaN.
fn simulate(
    faults: &[Fault],
    seed: Option<u64>,
    disturb: &dyn Fn(f64) -> f64,
    invalid: &dyn Fn(u64) -> bool,
) -> Run {
    let design = paper_design();
    let m = *design.discrete();
    let mut det = Detector::new(&design.observer, band_alarm());
    det.start(FaultInjector::new(faults, TS)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed.unwrap_or(0));
    let normal = Normal::new(0.0, NOISE_RAD_S).unwrap();
    let mut x = nalgebra::Vector2::zeros();
    let mut run = Run {
        ticks: Vec::new(),
        raises: Vec::new(),
    };
    let ticks = (DURATION_S / TS).round() as u64;
    for k in 0..ticks {
        let t = k as f64 * TS;
        let noise = if seed.is_some() {
            normal.sample(&mut rng)
        } else {
            0.0
        };
        let mut y = (m.C * x)[0] + noise + disturb(t);
        if invalid(k) {
            y = f64::NAN;
        }
        let out = det.step(y, VOLTAGE_V);
        x = m.Ad * x + m.Bd * out.u_applied;
        run.ticks.push(DiagnosisTick {
            r: out.r,
            y: out.y,
            y_hat: out.y_hat,
            u_command_v: VOLTAGE_V,
        });
        if let Some(Transition::Raised(_)) = out.residual_event {
            run.raises.push(k);
        }
    }
    run
}

fn quiet(_: f64) -> f64 {
    0.0
}

fn all_valid(_: u64) -> bool {
    false
}

/// Diagnoses the episode raised at `raise` from the ticks the caller would have
/// collected: `ticks_before` before it, `ticks_after` after it (fewer at the run's
/// end).
fn diagnose(d: &Diagnoser, run: &Run, raise: u64) -> Diagnosis {
    let first = raise.saturating_sub(d.ticks_before() as u64);
    let last = (raise + d.ticks_after() as u64 + 1).min(run.ticks.len() as u64);
    d.diagnose(
        first,
        &run.ticks[first as usize..last as usize],
        raise,
        None,
    )
}

fn diagnoser() -> Diagnoser {
    let config = DiagnosisConfig::default();
    config.validate().unwrap();
    Diagnoser::new(&paper_design().observer, config)
}

const ONSET_TICK: u64 = 600;

// --- Unit cases -------------------------------------------------------------------

#[test]
fn a_noise_free_sensor_step_is_a_sensor_abrupt_fault_of_its_size() {
    let faults = [Fault::Abrupt {
        target: Target::Sensor,
        start_s: ONSET_S,
        end_s: None,
        magnitude: 0.3,
    }];
    let run = simulate(&faults, None, &quiet, &all_valid);
    assert_eq!(run.raises, [ONSET_TICK + 1], "raised on the second tick");
    let dx = diagnose(&diagnoser(), &run, run.raises[0]);
    assert_eq!(dx.kind, DiagnosedKind::Abrupt, "{dx:?}");
    assert_eq!(dx.target, DiagnosedTarget::Sensor, "{dx:?}");
    assert_eq!(dx.onset_tick, ONSET_TICK);
    let m = dx.magnitude.expect("a step has a magnitude");
    assert!((m - 0.3).abs() < 1e-9, "{m}");
    assert_eq!(dx.slope_per_s, None);
    assert!(dx.confidence > 0.999, "{dx:?}");
}

#[test]
fn a_noise_free_actuator_step_is_an_actuator_abrupt_fault_of_its_size() {
    let faults = [Fault::Abrupt {
        target: Target::Actuator,
        start_s: ONSET_S,
        end_s: None,
        magnitude: -0.5,
    }];
    let run = simulate(&faults, None, &quiet, &all_valid);
    assert_eq!(run.raises.len(), 1);
    let dx = diagnose(&diagnoser(), &run, run.raises[0]);
    assert_eq!(dx.kind, DiagnosedKind::Abrupt, "{dx:?}");
    assert_eq!(dx.target, DiagnosedTarget::Actuator, "{dx:?}");
    assert_eq!(dx.onset_tick, ONSET_TICK);
    let m = dx.magnitude.expect("a step has a magnitude");
    assert!((m + 0.5).abs() < 1e-9, "{m}");
    assert!(dx.confidence > 0.999, "{dx:?}");
}

#[test]
fn noise_free_ramps_and_a_disconnect_are_named_with_their_sizes() {
    let ramp = |target, slope_per_s| Fault::Incipient {
        target,
        start_s: ONSET_S,
        end_s: None,
        slope_per_s,
    };
    for (fault, target) in [
        (ramp(Target::Sensor, 0.12), DiagnosedTarget::Sensor),
        (ramp(Target::Actuator, 0.5), DiagnosedTarget::Actuator),
    ] {
        let run = simulate(std::slice::from_ref(&fault), None, &quiet, &all_valid);
        let dx = diagnose(&diagnoser(), &run, run.raises[0]);
        assert_eq!(
            (dx.kind, dx.target),
            (DiagnosedKind::Incipient, target),
            "{dx:?}"
        );
        assert_eq!(dx.onset_tick, ONSET_TICK, "{dx:?}");
        let want = match fault {
            Fault::Incipient { slope_per_s, .. } => slope_per_s,
            _ => unreachable!(),
        };
        let got = dx.slope_per_s.expect("a ramp has a slope");
        assert!((got - want).abs() < 1e-9 * want.abs(), "{got} vs {want}");
    }
    let faults = [Fault::Disconnect {
        target: Target::Sensor,
        start_s: ONSET_S,
        duration_s: 1.0,
    }];
    let run = simulate(&faults, None, &quiet, &all_valid);
    let dx = diagnose(&diagnoser(), &run, run.raises[0]);
    assert_eq!(
        (dx.kind, dx.target, dx.onset_tick),
        (
            DiagnosedKind::Disconnect,
            DiagnosedTarget::Sensor,
            ONSET_TICK
        ),
        "{dx:?}"
    );
}

// Decision: fault-free noise is diagnosed `unknown` with confidence 0 (and no size):
// the best fit does not explain min_evidence_nats more than "no fault" does. The
// band never raises on σ = 0.005 noise, so the diagnosis is asked at a tick chosen
// by the test, as another detector's false alarm would ask it.
#[test]
fn fault_free_noise_is_unknown() {
    let d = diagnoser();
    for seed in 0..20 {
        let run = simulate(&[], Some(seed), &quiet, &all_valid);
        assert!(
            run.raises.is_empty(),
            "seed {seed}: the band raised on noise"
        );
        for raise in [700, 1000, 1300] {
            let dx = diagnose(&d, &run, raise);
            assert_eq!(
                dx.kind,
                DiagnosedKind::Unknown,
                "seed {seed} at {raise}: {dx:?}"
            );
            assert_eq!(dx.confidence, 0.0);
            assert_eq!((dx.magnitude, dx.slope_per_s), (None, None));
            assert_eq!(dx.onset_tick, raise, "an unknown's onset is the raise");
        }
    }
    // A detector's hint becomes the onset of an unknown.
    let run = simulate(&[], Some(1), &quiet, &all_valid);
    let dx = d.diagnose(600, &run.ticks[600..1101], 1000, Some(950));
    assert_eq!((dx.kind, dx.onset_tick), (DiagnosedKind::Unknown, 950));
}

// A fault outside the bank (a 3 Hz, 0.3 rad/s oscillation on the measurement from
// 3 s) is not forced into one of its explanations.
#[test]
fn a_fault_outside_the_bank_is_unknown() {
    let d = diagnoser();
    let disturb = |t: f64| {
        if t >= ONSET_S {
            0.3 * (2.0 * std::f64::consts::PI * 3.0 * (t - ONSET_S)).sin()
        } else {
            0.0
        }
    };
    for seed in 0..5 {
        let run = simulate(&[], Some(seed), &disturb, &all_valid);
        let raise = run.raises[0];
        let dx = diagnose(&d, &run, raise);
        assert_eq!(dx.kind, DiagnosedKind::Unknown, "seed {seed}: {dx:?}");
        assert_eq!(dx.confidence, 0.0);
    }
}

// Invalid measurements (NaN) are skipped: the observer predicts open loop at them,
// and so does the whitening.
#[test]
fn invalid_ticks_are_skipped() {
    let faults = [Fault::Abrupt {
        target: Target::Actuator,
        start_s: ONSET_S,
        end_s: None,
        magnitude: 0.5,
    }];
    let invalid = |k: u64| k % 17 == 3;
    let run = simulate(&faults, None, &quiet, &invalid);
    let dx = diagnose(&diagnoser(), &run, run.raises[0]);
    assert_eq!(
        (dx.kind, dx.target, dx.onset_tick),
        (DiagnosedKind::Abrupt, DiagnosedTarget::Actuator, ONSET_TICK),
        "{dx:?}"
    );
    assert!((dx.magnitude.unwrap() - 0.5).abs() < 1e-9, "{dx:?}");
}

// A steady residual offset, as model mismatch gives on the bench (the paper's band
// is [−0.15, −0.06]), does not disturb the diagnosis: the nuisance absorbs it. Here
// a sensor bias of −0.2 rad/s from the start holds r at g·(−0.2) ≈ −0.1 rad/s, the
// band is moved to sit around it, and a fault comes at 3 s.
#[test]
fn a_steady_residual_offset_is_absorbed() {
    let design = paper_design();
    let m = *design.discrete();
    let d = diagnoser();
    let mut alarm = band_alarm();
    alarm.band = Band {
        lower: -0.1 - 0.05,
        upper: -0.1 + 0.05,
    };
    alarm.arm_after_s = 1.0;
    let bias = Fault::Abrupt {
        target: Target::Sensor,
        start_s: 0.0,
        end_s: None,
        magnitude: -0.2,
    };
    let cases = [
        (
            Fault::Abrupt {
                target: Target::Sensor,
                start_s: ONSET_S,
                end_s: None,
                magnitude: 0.3,
            },
            DiagnosedKind::Abrupt,
            DiagnosedTarget::Sensor,
        ),
        (
            Fault::Abrupt {
                target: Target::Actuator,
                start_s: ONSET_S,
                end_s: None,
                magnitude: 0.5,
            },
            DiagnosedKind::Abrupt,
            DiagnosedTarget::Actuator,
        ),
        (
            Fault::Incipient {
                target: Target::Actuator,
                start_s: ONSET_S,
                end_s: None,
                slope_per_s: 0.5,
            },
            DiagnosedKind::Incipient,
            DiagnosedTarget::Actuator,
        ),
    ];
    for (fault, kind, target) in cases {
        for seed in 0..5 {
            let mut det = Detector::new(&design.observer, alarm);
            det.start(FaultInjector::new(&[bias.clone(), fault.clone()], TS))
                .unwrap();
            let normal = Normal::new(0.0, NOISE_RAD_S).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut x = nalgebra::Vector2::zeros();
            let mut run = Run {
                ticks: Vec::new(),
                raises: Vec::new(),
            };
            for k in 0..(DURATION_S / TS) as u64 {
                let out = det.step((m.C * x)[0] + normal.sample(&mut rng), VOLTAGE_V);
                x = m.Ad * x + m.Bd * out.u_applied;
                run.ticks.push(DiagnosisTick {
                    r: out.r,
                    y: out.y,
                    y_hat: out.y_hat,
                    u_command_v: VOLTAGE_V,
                });
                if let Some(Transition::Raised(_)) = out.residual_event {
                    run.raises.push(k);
                }
            }
            assert!(run.raises[0] >= ONSET_TICK, "{:?}: {:?}", fault, run.raises);
            let dx = diagnose(&d, &run, run.raises[0]);
            assert_eq!(
                (dx.kind, dx.target),
                (kind, target),
                "{fault:?} seed {seed}: {dx:?}"
            );
            assert!(dx.onset_tick.abs_diff(ONSET_TICK) <= 10, "{dx:?}");
            let want = size_of(&fault);
            let got = dx.magnitude.or(dx.slope_per_s).unwrap();
            assert!((got - want).abs() <= 0.05 * want.abs(), "{got} vs {want}");
        }
    }
}

#[test]
fn settings_are_checked_naming_the_key() {
    let ok = DiagnosisConfig::default();
    assert_eq!(ok.validate(), Ok(()));
    let bad = DiagnosisConfig {
        after_raise_s: -1.0,
        ..ok
    };
    assert_eq!(bad.validate().unwrap_err().field(), "after_raise_s");
    let bad = DiagnosisConfig {
        max_misfit_ratio: 0.0,
        ..ok
    };
    assert_eq!(bad.validate().unwrap_err().field(), "max_misfit_ratio");
    let bad = DiagnosisConfig {
        ambiguity_nats: f64::NAN,
        ..ok
    };
    assert_eq!(bad.validate().unwrap_err().field(), "ambiguity_nats");
    let bad = DiagnosisConfig {
        before_s: 100.0,
        ..ok
    };
    assert!(matches!(
        bad.validate(),
        Err(DiagnosisError::WindowTooLong(_))
    ));
    let bad = DiagnosisConfig {
        min_history_s: 3.0,
        ..ok
    };
    assert_eq!(bad.validate().unwrap_err().field(), "min_history_s");
    let d = Diagnoser::new(&paper_design().observer, ok);
    assert_eq!((d.ticks_before(), d.ticks_after()), (500, 300));
}

#[test]
fn diagnoses_serialise_with_lowercase_names() {
    let dx = Diagnosis {
        kind: DiagnosedKind::Intermittent,
        target: DiagnosedTarget::Ambiguous,
        onset_tick: 600,
        magnitude: Some(0.3),
        slope_per_s: None,
        confidence: 0.5,
    };
    let v = serde_json::to_value(dx).unwrap();
    assert_eq!(v["kind"], "intermittent");
    assert_eq!(v["target"], "ambiguous");
    assert_eq!(v["onset_tick"], 600);
    for (k, s) in [
        (DiagnosedKind::Abrupt, "abrupt"),
        (DiagnosedKind::Incipient, "incipient"),
        (DiagnosedKind::Disconnect, "disconnect"),
        (DiagnosedKind::Unknown, "unknown"),
    ] {
        assert_eq!(serde_json::to_value(k).unwrap(), s);
        assert_eq!(k.as_str(), s);
    }
    assert_eq!(
        serde_json::to_value(DiagnosedTarget::Actuator).unwrap(),
        "actuator"
    );
}

// --- The grid -----------------------------------------------------------------------

/// The kind a scenario's fault is.
fn kind_of(f: &Fault) -> DiagnosedKind {
    match f {
        Fault::Abrupt { .. } => DiagnosedKind::Abrupt,
        Fault::Incipient { .. } => DiagnosedKind::Incipient,
        Fault::Intermittent { .. } => DiagnosedKind::Intermittent,
        Fault::Disconnect { .. } => DiagnosedKind::Disconnect,
    }
}

/// The size the diagnosis should find: the step, the pulse, the slope, or minus the
/// disconnected signal.
fn size_of(f: &Fault) -> f64 {
    match f {
        Fault::Abrupt { magnitude, .. } => *magnitude,
        Fault::Incipient { slope_per_s, .. } => *slope_per_s,
        Fault::Intermittent { pulses, .. } => pulses[0].magnitude,
        Fault::Disconnect { target, .. } => match target {
            Target::Sensor => -SPEED_RAD_S,
            Target::Actuator => -VOLTAGE_V,
        },
    }
}

fn scenarios() -> Vec<(String, Fault)> {
    let mut out = Vec::new();
    let name = |f: &Fault, size: &str| format!("{} {} {size}", f.kind(), f.target().as_str());
    for (target, sizes) in [
        (Target::Sensor, [0.15, 0.3, -0.5]),
        (Target::Actuator, [0.2, 0.5, -1.0]),
    ] {
        for m in sizes {
            let f = Fault::Abrupt {
                target,
                start_s: ONSET_S,
                end_s: None,
                magnitude: m,
            };
            out.push((name(&f, &m.to_string()), f));
        }
    }
    for (target, slopes) in [
        (Target::Sensor, [0.06, 0.12, 0.24]),
        (Target::Actuator, [0.2, 0.5, -1.0]),
    ] {
        for s in slopes {
            let f = Fault::Incipient {
                target,
                start_s: ONSET_S,
                end_s: None,
                slope_per_s: s,
            };
            out.push((name(&f, &format!("{s}/s")), f));
        }
    }
    for (target, sizes) in [
        (Target::Sensor, [0.15, 0.3, -0.5]),
        (Target::Actuator, [0.3, 0.6, -1.0]),
    ] {
        for m in sizes {
            let f = Fault::Intermittent {
                target,
                pulses: [ONSET_S, 6.0]
                    .into_iter()
                    .map(|start_s| Pulse {
                        start_s,
                        duration_s: 0.25,
                        magnitude: m,
                    })
                    .collect(),
            };
            out.push((name(&f, &m.to_string()), f));
        }
    }
    for target in [Target::Sensor, Target::Actuator] {
        let f = Fault::Disconnect {
            target,
            start_s: ONSET_S,
            duration_s: 1.0,
        };
        out.push((name(&f, "1 s"), f));
    }
    out
}

/// One scenario's figures.
#[derive(Default, Clone, Copy)]
struct Tally {
    alarms: usize,
    kind_right: usize,
    decided: usize,
    target_right: usize,
    ambiguous: usize,
    onset_right: usize,
    size_right: usize,
    /// Alarms whose kind and target were right: onset and size are checked on
    /// those (an ambiguous diagnosis reports the better-fitting target's onset and
    /// size, in its unit: for a ramp, the actuator's is the motor's lag earlier).
    sized: usize,
    /// The largest onset error (ticks) and relative size error among those.
    worst_onset: u64,
    worst_size: f64,
    micros: f64,
}

impl Tally {
    fn add(&mut self, o: &Tally) {
        self.alarms += o.alarms;
        self.kind_right += o.kind_right;
        self.decided += o.decided;
        self.target_right += o.target_right;
        self.ambiguous += o.ambiguous;
        self.onset_right += o.onset_right;
        self.size_right += o.size_right;
        self.sized += o.sized;
        self.worst_onset = self.worst_onset.max(o.worst_onset);
        self.worst_size = self.worst_size.max(o.worst_size);
        self.micros += o.micros;
    }
}

fn pct(a: usize, b: usize) -> f64 {
    if b == 0 {
        100.0
    } else {
        100.0 * a as f64 / b as f64
    }
}

/// Onset tolerance (ticks) and relative size tolerance for a fault: a step's
/// onset is where `w` jumps (sensor) or starts to rise (actuator), ±3 ticks
/// (15 ms); a ramp starts from 0 and its onset is looser, ±10 ticks (50 ms).
/// Sizes within 5 %.
fn tolerances(f: &Fault) -> (u64, f64) {
    match f {
        Fault::Incipient { .. } => (10, 0.05),
        _ => (3, 0.05),
    }
}

/// The most alarms a scenario may call ambiguous (%). The slowest sensor ramp is
/// the exception, by physics: a sensor ramp and an actuator ramp (delayed by the
/// motor's lag, ~0.14 s) differ only in how they bend in the first ~0.3 s, by
/// about 0.04·b rad/s for b V/s; at 0.06 rad/s per s (b ≈ 0.07 V/s) that is
/// 0.003 rad/s, below the noise's 0.005, so most of its alarms cannot be told
/// apart and are honestly called ambiguous.
fn max_ambiguous_pct(f: &Fault) -> f64 {
    match f {
        Fault::Incipient {
            target: Target::Sensor,
            slope_per_s,
            ..
        } if *slope_per_s < 0.1 => 80.0,
        _ => 20.0,
    }
}

#[test]
fn the_grid_is_diagnosed() {
    let d = diagnoser();
    let mut rows = Vec::new();
    for (name, fault) in scenarios() {
        let mut t = Tally::default();
        let windows = fault.windows();
        let (onset_tol, size_tol) = tolerances(&fault);
        for seed in 0..SEEDS {
            let run = simulate(std::slice::from_ref(&fault), Some(seed), &quiet, &all_valid);
            assert!(!run.raises.is_empty(), "{name} seed {seed}: never raised");
            for &raise in &run.raises {
                // The truth: the fault window that started last before the raise.
                let start = windows
                    .iter()
                    .map(|w| motorlab_fdd::first_tick_at_or_after(w.start_s, TS))
                    .filter(|&s| s <= raise)
                    .max()
                    .unwrap_or_else(|| panic!("{name} seed {seed}: false alarm at {raise}"));
                let clock = std::time::Instant::now();
                let dx = diagnose(&d, &run, raise);
                t.micros += clock.elapsed().as_secs_f64() * 1e6;
                t.alarms += 1;
                let want_target = match fault.target() {
                    Target::Sensor => DiagnosedTarget::Sensor,
                    Target::Actuator => DiagnosedTarget::Actuator,
                };
                let kind_ok = dx.kind == kind_of(&fault);
                t.kind_right += kind_ok as usize;
                if dx.target == DiagnosedTarget::Ambiguous {
                    t.ambiguous += 1;
                } else {
                    t.decided += 1;
                    t.target_right += (dx.target == want_target) as usize;
                }
                if kind_ok && dx.target == want_target {
                    t.sized += 1;
                    let onset_error = dx.onset_tick.abs_diff(start);
                    t.onset_right += (onset_error <= onset_tol) as usize;
                    let got = dx.magnitude.or(dx.slope_per_s).unwrap_or(f64::NAN);
                    let want = size_of(&fault);
                    let size_error = (got - want).abs() / want.abs();
                    t.size_right += (size_error <= size_tol) as usize;
                    t.worst_onset = t.worst_onset.max(onset_error);
                    t.worst_size = t.worst_size.max(size_error);
                }
                if std::env::var_os("DIAGNOSIS_VERBOSE").is_some() {
                    eprintln!("{name} seed {seed} raise {raise}: {dx:?}");
                }
            }
        }
        rows.push((name, t, max_ambiguous_pct(&fault)));
    }

    eprintln!(
        "\n{:<28} {:>6} {:>6} {:>7} {:>6} {:>6} {:>6} {:>9} {:>8} {:>8}",
        "scenario",
        "alarms",
        "kind%",
        "target%",
        "ambig%",
        "onset%",
        "size%",
        "max onset",
        "max size",
        "µs/diag"
    );
    let mut all = Tally::default();
    let mut failures = Vec::new();
    let mut check = |name: &str, what: &str, value: f64, ok: bool| {
        if !ok {
            failures.push(format!("{name}: {what} = {value:.1} %"));
        }
    };
    for (name, t, max_ambiguous) in &rows {
        eprintln!(
            "{:<28} {:>6} {:>6.1} {:>7.1} {:>6.1} {:>6.1} {:>6.1} {:>9} {:>7.1}% {:>8.0}",
            name,
            t.alarms,
            pct(t.kind_right, t.alarms),
            pct(t.target_right, t.decided),
            pct(t.ambiguous, t.alarms),
            pct(t.onset_right, t.sized),
            pct(t.size_right, t.sized),
            t.worst_onset,
            100.0 * t.worst_size,
            t.micros / t.alarms as f64,
        );
        all.add(t);
        let kind = pct(t.kind_right, t.alarms);
        let target = pct(t.target_right, t.decided);
        let ambiguous = pct(t.ambiguous, t.alarms);
        let onset = pct(t.onset_right, t.sized);
        let size = pct(t.size_right, t.sized);
        check(name, "kind right", kind, kind >= 90.0);
        check(name, "target right", target, target >= 95.0);
        check(name, "ambiguous", ambiguous, ambiguous <= *max_ambiguous);
        check(name, "onset within tolerance", onset, onset >= 95.0);
        check(name, "size within tolerance", size, size >= 95.0);
    }
    eprintln!(
        "{:<28} {:>6} {:>6.1} {:>7.1} {:>6.1} {:>6.1} {:>6.1} {:>9} {:>7.1}% {:>8.0}\n",
        "all",
        all.alarms,
        pct(all.kind_right, all.alarms),
        pct(all.target_right, all.decided),
        pct(all.ambiguous, all.alarms),
        pct(all.onset_right, all.sized),
        pct(all.size_right, all.sized),
        all.worst_onset,
        100.0 * all.worst_size,
        all.micros / all.alarms as f64,
    );
    let kind = pct(all.kind_right, all.alarms);
    let target = pct(all.target_right, all.decided);
    let ambiguous = pct(all.ambiguous, all.alarms);
    check("all", "kind right", kind, kind >= 90.0);
    check("all", "target right", target, target >= 95.0);
    check("all", "ambiguous", ambiguous, ambiguous <= 20.0);
    assert!(failures.is_empty(), "{failures:#?}");
}
