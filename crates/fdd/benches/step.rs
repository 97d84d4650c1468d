//! Criterion benchmarks of the per-tick step and of offline replay.
//!
//! Target (issue 2): the whole step — fault injection, observer, residual, alarm —
//! at most 10 ns per tick. `step/*` runs batches of ticks on a recorded-like speed
//! signal and reports time per tick (throughput in elements = ticks); `replay` runs
//! one 1,000,000-sample record, the same size the scipy comparison uses
//! (`crates/motorlab/bench/replay_vs_lfilter.py`).

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use motorlab_fdd::{
    AlarmConfig, Band, Detector, Fault, FaultInjector, MotorDesign, MotorParams, Pole, PoleSpec,
    Pulse, Target,
};

const BATCH: usize = 10_000;

fn design() -> MotorDesign {
    MotorDesign::new(
        MotorParams::PAPER,
        0.005,
        &PoleSpec::S(vec![Pole::Real(-15.0), Pole::Real(-115.0)]),
    )
    .expect("the paper's design is valid")
}

fn alarm() -> AlarmConfig {
    AlarmConfig {
        band: Band {
            lower: -0.15,
            upper: -0.06,
        },
        raise_after: 1,
        clear_after: 20,
        arm_after_s: 1.0,
    }
}

/// A speed record like the bench's: a first-order rise to 4.76 rad/s plus a
/// deterministic pseudo-noise (no RNG crate needed here).
fn record(n: usize) -> Vec<f64> {
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    (0..n)
        .map(|k| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let noise = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            4.76 * (1.0 - (-(k as f64) * 0.005 / 0.138).exp()) + 0.02 * noise
        })
        .collect()
}

fn all_faults() -> Vec<Fault> {
    vec![
        Fault::Abrupt {
            target: Target::Sensor,
            start_s: 3.0,
            end_s: Some(20.0),
            magnitude: 0.5,
        },
        Fault::Incipient {
            target: Target::Sensor,
            start_s: 25.0,
            end_s: None,
            slope_per_s: 0.12,
        },
        Fault::Intermittent {
            target: Target::Sensor,
            pulses: vec![
                Pulse {
                    start_s: 5.0,
                    duration_s: 0.25,
                    magnitude: 1.0,
                },
                Pulse {
                    start_s: 7.0,
                    duration_s: 0.25,
                    magnitude: 2.0,
                },
            ],
        },
        Fault::Disconnect {
            target: Target::Sensor,
            start_s: 40.0,
            duration_s: 1.0,
        },
        Fault::Abrupt {
            target: Target::Actuator,
            start_s: 45.0,
            end_s: None,
            magnitude: -0.5,
        },
    ]
}

/// The detector's tick over a recorded `y` at 6 V: the alarms raised, kept so
/// that nothing is optimised away.
fn steps(det: &mut Detector, y: &[f64]) -> u32 {
    let mut alarms = 0u32;
    for &yk in y {
        let out = det.step(black_box(yk), black_box(6.0));
        alarms += u32::from(out.alarm());
    }
    black_box(alarms)
}

fn bench_step(c: &mut Criterion) {
    let d = design();
    let y = record(BATCH);
    let mut group = c.benchmark_group("step");
    group.throughput(Throughput::Elements(BATCH as u64));
    for (name, faults) in [("no_faults", vec![]), ("five_faults", all_faults())] {
        let mut det = Detector::new(&d.observer, alarm());
        det.start(FaultInjector::new(&faults, 0.005))
            .expect("compiled at the detector's period");
        group.bench_function(name, |b| b.iter(|| steps(&mut det, &y)));
    }
    group.finish();
}

fn bench_replay(c: &mut Criterion) {
    const N: usize = 1_000_000;
    let d = design();
    let y = record(N);
    let u = vec![6.0; N];
    let mut r = vec![0.0; N];
    let mut group = c.benchmark_group("replay");
    group.throughput(Throughput::Elements(N as u64));
    group.sample_size(20);
    group.bench_function("1M_samples", |b| {
        b.iter(|| {
            let mut det = Detector::new(&d.observer, alarm());
            let mut i = 0;
            det.replay(&y, &u, |out| {
                r[i] = out.r;
                i += 1;
            });
            black_box(r[N - 1])
        })
    });
    group.finish();
}

/// Issue 16's sequential detectors on the same residual-sized signal, per tick:
/// the CUSUM, the ramp GLR at a 400-tick window (2 s at 5 ms; its work is linear
/// in the window), and both, beside the band's whole step above. Target: all
/// detectors together at most 1 µs a tick.
fn bench_sequential(c: &mut Criterion) {
    let r: Vec<f64> = record(BATCH).iter().map(|y| (y - 4.76) * 0.5).collect();
    let cusum_cfg = motorlab_fdd::CusumConfig {
        sigma_rad_s: 0.005,
        mean_rad_s: 0.0,
        drift_k: 0.5,
        threshold_h: 8.0,
    };
    let glr_cfg = motorlab_fdd::GlrRampConfig {
        sigma_rad_s: 0.005,
        mean_rad_s: 0.0,
        window: 400,
        threshold: 20.0,
        clear_after: 20,
    };
    let mut group = c.benchmark_group("sequential");
    group.throughput(Throughput::Elements(BATCH as u64));
    group.bench_function("cusum", |b| {
        let mut d = motorlab_fdd::Cusum::new(cusum_cfg, 0);
        let mut k = 0_u64;
        b.iter(|| {
            for &x in &r {
                black_box(d.update(k, black_box(x)));
                k += 1;
            }
        })
    });
    group.bench_function("glr_ramp_400", |b| {
        let mut d = motorlab_fdd::GlrRamp::new(glr_cfg, 0);
        let mut k = 0_u64;
        b.iter(|| {
            for &x in &r {
                black_box(d.update(k, black_box(x)));
                k += 1;
            }
        })
    });
    // The whole tick with every detector: observer, band, CUSUM, GLR, as the loop
    // runs it; compare with `step/no_faults`, the band alone.
    let dsn = design();
    let y = record(BATCH);
    let bank = motorlab_fdd::Sequential::new(
        &[
            motorlab_fdd::SequentialConfig::Cusum(cusum_cfg),
            motorlab_fdd::SequentialConfig::GlrRamp(glr_cfg),
        ],
        0,
    )
    .expect("valid detectors");
    let mut det = Detector::new(&dsn.observer, alarm()).with_sequential(bank);
    det.start(FaultInjector::none()).expect("no faults");
    group.bench_function("step_with_band_cusum_glr_400", |b| {
        b.iter(|| steps(&mut det, &y))
    });
    group.finish();
}

criterion_group!(benches, bench_step, bench_replay, bench_sequential);
criterion_main!(benches);
