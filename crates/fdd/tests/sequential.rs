//! The sequential detectors of issue 16 (CUSUM, the ramp GLR) against values worked
//! out by hand from their recursions, and their arming and NaN rules; then the bank
//! of them inside the detector's tick, beside the band.

mod util;

use motorlab_fdd::{
    Cusum, CusumConfig, CusumError, Detector, Edge, EpisodeLog, Fault, FaultInjector, GlrError,
    GlrRamp, GlrRampConfig, Schedule, Sequential, SequentialConfig, Side, Target, TickOutput,
    Transition,
};

const UNIT: CusumConfig = CusumConfig {
    sigma_rad_s: 1.0,
    mean_rad_s: 0.0,
    drift_k: 0.5,
    threshold_h: 2.0,
};

#[test]
fn cusum_follows_its_recursion_capped_at_twice_the_threshold() {
    let mut c = Cusum::new(UNIT, 0);
    // g⁺ = min(4, max(0, g⁺ + z − 0.5)): 1, 2, 3 (raised: 3 > 2), then 4 (capped).
    assert_eq!(c.update(0, 1.5), [None, None]);
    assert_eq!(c.statistics(), [1.0, 0.0]);
    assert_eq!(c.update(1, 1.5), [None, None]);
    assert_eq!(c.statistics(), [2.0, 0.0], "2 is not above h");
    assert_eq!(c.update(2, 1.5), [Some(Edge::Raised), None]);
    assert_eq!(c.update(3, 1.5), [None, None]);
    assert_eq!(c.statistics(), [4.0, 0.0], "capped at 2h");
    // A step down: g⁺ = max(0, 4 − 5 − 0.5) = 0 clears the upper alarm, and
    // g⁻ = min(4, 0 + 5 − 0.5) = 4 > 2 raises the lower one at the same tick.
    assert_eq!(c.update(4, -5.0), [Some(Edge::Cleared), Some(Edge::Raised)]);
    assert_eq!(c.statistics(), [0.0, 4.0]);
    assert_eq!(c.sides().collect::<Vec<_>>(), vec![Side::Lower]);
}

#[test]
fn both_sides_can_be_raised_at_once_for_a_large_step() {
    // |z| > 3k: g⁻ passes h before g⁺ has drained from 2h.
    let mut c = Cusum::new(UNIT, 0);
    for t in 0..3 {
        c.update(t, 2.5); // g⁺: 2, 4, 4
    }
    assert_eq!(c.raised(), [true, false]);
    // z = −3: g⁺ = 4 − 3.5 = 0.5 (still raised), g⁻ = 2.5 (> 2: raised).
    assert_eq!(c.update(3, -3.0), [None, Some(Edge::Raised)]);
    assert_eq!(c.raised(), [true, true]);
    assert_eq!(c.update(4, -3.0), [Some(Edge::Cleared), None]);
}

#[test]
fn cusum_standardises_and_ignores_what_comes_before_arming_and_nan() {
    let cfg = CusumConfig {
        sigma_rad_s: 0.01,
        mean_rad_s: 0.002,
        ..UNIT
    };
    let mut c = Cusum::new(cfg, 10);
    // Before its arming tick nothing accumulates, however large.
    for t in 0..10 {
        assert_eq!(c.update(t, 1.0), [None, None]);
    }
    assert_eq!(c.statistics(), [0.0, 0.0]);
    // z = (0.017 − 0.002)/0.01 = 1.5: g⁺ = 1.
    c.update(10, 0.017);
    assert!(
        (c.statistics()[0] - 1.0).abs() < 1e-12,
        "{:?}",
        c.statistics()
    );
    // A NaN leaves both sums as they were.
    assert_eq!(c.update(11, f64::NAN), [None, None]);
    assert!((c.statistics()[0] - 1.0).abs() < 1e-12);
}

#[test]
fn cusum_settings_are_checked_naming_the_key() {
    let bad = CusumConfig {
        sigma_rad_s: 0.0,
        ..UNIT
    };
    assert_eq!(bad.validate(), Err(CusumError::Sigma(0.0)));
    assert_eq!(bad.validate().unwrap_err().field(), "sigma_rad_s");
    let bad = CusumConfig {
        threshold_h: f64::NAN,
        ..UNIT
    };
    assert_eq!(bad.validate().unwrap_err().field(), "threshold_h");
    let bad = CusumConfig {
        drift_k: -1.0,
        ..UNIT
    };
    assert_eq!(bad.validate().unwrap_err().field(), "drift_k");
    assert_eq!(UNIT.validate(), Ok(()));
}

const RAMP: GlrRampConfig = GlrRampConfig {
    sigma_rad_s: 1.0,
    mean_rad_s: 0.0,
    window: 3,
    threshold: 10.0,
    clear_after: 2,
};

#[test]
fn the_ramp_glr_maximises_over_the_onsets_in_its_window() {
    let mut g = GlrRamp::new(RAMP, 0);
    // k = 0: one onset, S = 1·1, Σm² = 1: g = 1/2.
    assert_eq!(g.update(0, 1.0), None);
    let e = g.estimate().unwrap();
    assert_eq!((e.g, e.onset_tick), (0.5, 0));
    // k = 1: onset 0: S = 1 + 2·2 = 5, Σm² = 5, g = 2.5; onset 1: S = 2, g = 2.
    g.update(1, 2.0);
    let e = g.estimate().unwrap();
    assert_eq!((e.g, e.onset_tick), (2.5, 0));
    // k = 2: onset 0: S = 5 + 3·3 = 14, Σm² = 14, g = 7, slope 14/14 = 1;
    // onset 1: S = 2 + 2·3 = 8, g = 6.4; onset 2: g = 4.5.
    g.update(2, 3.0);
    let e = g.estimate().unwrap();
    assert_eq!((e.g, e.onset_tick, e.slope_rad_s_per_tick), (7.0, 0, 1.0));
    assert_eq!(e.side, Side::Upper);
    // k = 3: onset 0 has left the window (it would give S = 30, Σm² = 30, g = 15);
    // onset 1: S = 8 + 3·4 = 20, Σm² = 14, g = 400/28 (raised: above 10).
    assert_eq!(
        g.update(3, 4.0),
        Some(Transition::Raised(Some(Side::Upper)))
    );
    let e = g.estimate().unwrap();
    assert_eq!(e.onset_tick, 1);
    assert!((e.g - 400.0 / 28.0).abs() < 1e-12, "{e:?}");
    assert!((e.slope_rad_s_per_tick - 20.0 / 14.0).abs() < 1e-12);
}

#[test]
fn the_ramp_glr_clears_after_its_count_and_follows_a_ramp_down() {
    let cfg = GlrRampConfig {
        sigma_rad_s: 0.5,
        window: 50,
        threshold: 8.0,
        ..RAMP
    };
    let mut g = GlrRamp::new(cfg, 5);
    for t in 0..5 {
        assert_eq!(g.update(t, -100.0), None, "not armed");
    }
    assert_eq!(g.estimate(), None);
    // A ramp down of 0.05 rad/s a tick from tick 5: raised on its side.
    let mut raised = None;
    for t in 5..60u64 {
        if let Some(tr) = g.update(t, -0.05 * (t - 4) as f64) {
            raised = Some((t, tr));
            break;
        }
    }
    let (at, tr) = raised.expect("raised");
    assert_eq!(tr, Transition::Raised(Some(Side::Lower)));
    let e = g.estimate().unwrap();
    assert_eq!(e.onset_tick, 5, "the onset estimate is the ramp's start");
    assert!((e.slope_rad_s_per_tick + 0.05).abs() < 1e-9, "{e:?}");
    // A NaN moves nothing; then back to 0: g decays below the threshold, and the
    // alarm clears on the second tick at or below it.
    let before = g.estimate();
    assert_eq!(g.update(at + 1, f64::NAN), None);
    assert_eq!(g.estimate(), before);
    let mut cleared = None;
    let mut below = 0;
    for t in at + 2..at + 200 {
        let tr = g.update(t, 0.0);
        if g.estimate().unwrap().g <= 8.0 {
            below += 1;
        } else {
            below = 0;
        }
        if let Some(tr) = tr {
            cleared = Some(tr);
            break;
        }
    }
    assert_eq!(cleared, Some(Transition::Cleared));
    assert_eq!(below, 2, "cleared after clear_after ticks at or below");
}

#[test]
fn ramp_glr_settings_are_checked_naming_the_key() {
    let bad = GlrRampConfig { window: 0, ..RAMP };
    assert_eq!(bad.validate(), Err(GlrError::Window(0)));
    assert_eq!(bad.validate().unwrap_err().field(), "window");
    let bad = GlrRampConfig {
        clear_after: 0,
        ..RAMP
    };
    assert_eq!(bad.validate().unwrap_err().field(), "clear_after");
    assert_eq!(RAMP.validate(), Ok(()));
}

// ---- The bank beside the band, inside the detector's tick ----

/// Deterministic noise of standard deviation about `std` (a sum of 12 uniforms from
/// a 64-bit LCG): the runs below are the same on every machine.
struct Noise(u64);
impl Noise {
    fn next(&mut self, std: f64) -> f64 {
        let mut s = 0.0;
        for _ in 0..12 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            s += (self.0 >> 11) as f64 / (1u64 << 53) as f64;
        }
        (s - 6.0) * std
    }
}

fn bank() -> Sequential {
    Sequential::new(
        &[
            SequentialConfig::Cusum(CusumConfig {
                sigma_rad_s: 0.005,
                mean_rad_s: 0.0,
                drift_k: 0.5,
                threshold_h: 10.0,
            }),
            SequentialConfig::GlrRamp(GlrRampConfig {
                sigma_rad_s: 0.005,
                mean_rad_s: 0.0,
                window: 400,
                threshold: 25.0,
                clear_after: 20,
            }),
        ],
        0,
    )
    .unwrap()
}

/// The paper's motor at 6 V from rest with noise, through `det`, for `schedule`.
fn run(det: &mut Detector, schedule: &Schedule, seed: u64) -> Vec<TickOutput> {
    let design = util::paper_design();
    let m = *design.discrete();
    det.start(FaultInjector::new(&schedule.faults, util::TS))
        .unwrap();
    let mut x = nalgebra::Vector2::<f64>::zeros();
    let mut noise = Noise(seed);
    (0..schedule.ticks(util::TS))
        .map(|_| {
            let y = (m.C * x)[0] + noise.next(0.005);
            let out = det.step(y, 6.0);
            x = m.Ad * x + m.Bd * out.u_applied;
            out
        })
        .collect()
}

fn ramp(start_s: f64, slope_per_s: f64) -> Schedule {
    let s = Schedule {
        duration_s: 6.0,
        voltage_v: Some(6.0),
        faults: vec![Fault::Incipient {
            target: Target::Sensor,
            start_s,
            end_s: None,
            slope_per_s,
        }],
    };
    s.validate(util::TS).unwrap();
    s
}

// The band's alarms, the estimate and the residual are the same bit for bit with
// sequential detectors beside it: the paper's runs are unchanged.
#[test]
fn sequential_detectors_leave_the_band_unchanged() {
    let design = util::paper_design();
    let band = util::alarm(-0.05, 0.05, 2, 20, 0.0);
    let schedule = ramp(3.0, 0.12);
    let plain = run(&mut Detector::new(&design.observer, band), &schedule, 7);
    let both = run(
        &mut Detector::new(&design.observer, band).with_sequential(bank()),
        &schedule,
        7,
    );
    assert!(both.iter().any(|o| o.sequential.any()), "the bank raised");
    for (a, b) in plain.iter().zip(&both) {
        assert!(a.sequential == Default::default());
        let mut b = *b;
        b.sequential = a.sequential;
        assert!(a.same_bits(&b), "tick {}", a.tick);
    }
}

// On the paper's incipient fault the GLR's upper alarm comes before the band's, its
// episode is in the log under its own index, and its onset estimate is near 3 s.
#[test]
fn the_glr_sees_the_papers_ramp_before_the_band() {
    let design = util::paper_design();
    let mut det = Detector::new(&design.observer, util::alarm(-0.05, 0.05, 2, 20, 0.0))
        .with_sequential(bank());
    let mut log = EpisodeLog::new();
    let mut onset = None;
    for out in run(&mut det, &ramp(3.0, 0.12), 11) {
        log.record(&out);
        if out
            .sequential
            .events()
            .any(|e| e.index == 1 && e.edge == Edge::Raised)
        {
            onset = onset.or(Some(out.tick));
        }
    }
    let band = log.episodes_of(None);
    let glr = log.episodes_of(Some(1));
    assert_eq!(glr.len(), 1, "{glr:?}");
    assert_eq!(glr[0].side, Some(Side::Upper));
    assert_eq!(glr[0].detector, Some(1));
    assert!(
        glr[0].start_tick >= 600,
        "no alarm before the fault: {glr:?}"
    );
    assert!(
        glr[0].start_tick + 10 < band[0].start_tick,
        "the GLR at tick {}, the band at {}",
        glr[0].start_tick,
        band[0].start_tick
    );
    assert!(onset.is_some());
}

// `[residual] arm_after_s` arms the bank too; an experiment's start puts it back to
// rest, its raised alarms cleared.
#[test]
fn the_bank_is_armed_with_the_band_and_reset_at_a_start() {
    let design = util::paper_design();
    let schedule = Schedule {
        duration_s: 2.0,
        voltage_v: Some(6.0),
        faults: vec![Fault::Abrupt {
            target: Target::Sensor,
            start_s: 0.1,
            end_s: None,
            magnitude: 0.5,
        }],
    };
    let mut det = Detector::new(&design.observer, util::alarm(-0.05, 0.05, 2, 20, 1.0))
        .with_sequential(bank());
    let outs = run(&mut det, &schedule, 3);
    let first = outs.iter().find(|o| o.sequential.any()).map(|o| o.tick);
    assert_eq!(
        first,
        Some(200),
        "raised at the arming tick, 1 s = tick 200"
    );
    assert!(outs.last().unwrap().sequential.is_raised(0, Side::Upper));
    det.start(FaultInjector::none()).unwrap();
    let out = det.step(0.0, 0.0);
    assert_eq!(out.sequential, Default::default(), "back to rest");
}

// ---- arl0_h: the threshold for a target time between false alarms ----

/// Alarms (raises, both sides) of a CUSUM at `threshold_h` on `hours` of the
/// paper's motor at 6 V with white sensor noise of σ = 0.005 rad/s, the CUSUM's σ
/// measured on that residual as a user would.
fn false_alarms(threshold_h: f64, hours: f64, seed: u64) -> (u64, f64) {
    let design = util::paper_design();
    let m = *design.discrete();
    let ticks = (hours * 3600.0 / util::TS) as u64;
    let sigma = 0.005 * motorlab_fdd::residual_noise_gain(&design.observer);
    let bank = Sequential::new(
        &[SequentialConfig::Cusum(CusumConfig {
            sigma_rad_s: sigma,
            mean_rad_s: 0.0,
            drift_k: 0.5,
            threshold_h,
        })],
        0,
    )
    .unwrap();
    let mut det =
        Detector::new(&design.observer, util::alarm(-1.0, 1.0, 1, 1, 0.0)).with_sequential(bank);
    let mut x = nalgebra::Vector2::<f64>::zeros();
    let mut noise = Noise(seed);
    let (mut alarms, mut sum_sq) = (0, 0.0);
    // 20 s from rest first: the start-up transient is not in the count.
    let settle = 4000;
    for k in 0..settle + ticks {
        let y = (m.C * x)[0] + noise.next(0.005);
        let out = det.step(y, 6.0);
        x = m.Ad * x + m.Bd * out.u_applied;
        if k >= settle {
            alarms += out.sequential.rose.count_ones() as u64;
            sum_sq += out.r * out.r;
        }
    }
    (alarms, (sum_sq / ticks as f64).sqrt())
}

// The calibrated threshold raises at the target rate on an independent run (another
// noise generator, the whole detector): 1 alarm per 36 s asked, 8 hours measured
// (800 expected): within ±20 % (the count's own spread is ±3.5 %).
#[test]
fn an_arl0_h_threshold_raises_at_its_target_rate() {
    let design = util::paper_design();
    let target_h = 0.01;
    let cal = motorlab_fdd::cusum_threshold_for_arl0(&design.observer, 0.5, target_h).unwrap();
    let hours = 8.0;
    let (alarms, sigma) = false_alarms(cal.threshold_h, hours, 5);
    let expected = hours / target_h;
    eprintln!(
        "arl0_h {target_h}: h = {:.3} σ, {alarms} alarms in {hours} h (expected {expected}); residual σ {sigma:.5}; ladder {:?}",
        cal.threshold_h, cal.measured
    );
    assert!(
        (sigma / (0.005 * motorlab_fdd::residual_noise_gain(&design.observer)) - 1.0).abs() < 0.01,
        "the residual's σ is the noise gain's: {sigma}"
    );
    let ratio = alarms as f64 / expected;
    assert!(
        (0.8..=1.2).contains(&ratio),
        "{alarms} alarms, {ratio:.2} of the target"
    );
    // A longer target is a higher threshold, by the fit's slope.
    let longer = motorlab_fdd::cusum_threshold_for_arl0(&design.observer, 0.5, 10.0).unwrap();
    assert!(longer.threshold_h > cal.threshold_h + 1.0, "{longer:?}");
    assert!(
        motorlab_fdd::cusum_threshold_for_arl0(&design.observer, 0.5, -1.0).is_err()
            && motorlab_fdd::cusum_threshold_for_arl0(&design.observer, f64::NAN, 1.0).is_err()
    );
}
