//! The per-tick step never allocates: a counting global allocator (this binary only)
//! counts every allocation made on the measuring thread while the step runs.

mod util;

use std::hint::black_box;

use motorlab_fdd::{Detector, Fault, FaultInjector, Pulse, Schedule, Target};
use motorlab_testkit::{Count, CountingAllocator, heap_calls_in};
use util::{TS, alarm, paper_design};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Allocations made by `f` on this thread.
fn allocations_in(f: impl FnOnce()) -> usize {
    heap_calls_in(Count::Allocations, f)
}

fn busy_schedule() -> Schedule {
    let pulses = (0..8)
        .map(|i| Pulse {
            start_s: 1.0 + 2.0 * f64::from(i),
            duration_s: 0.25,
            magnitude: 1.0,
        })
        .collect();
    let schedule = Schedule {
        duration_s: 20.0,
        voltage_v: Some(6.0),
        faults: vec![
            Fault::Abrupt {
                target: Target::Sensor,
                start_s: 3.0,
                end_s: Some(6.0),
                magnitude: 0.5,
            },
            Fault::Incipient {
                target: Target::Sensor,
                start_s: 8.0,
                end_s: None,
                slope_per_s: 0.2,
            },
            Fault::Intermittent {
                target: Target::Sensor,
                pulses,
            },
            Fault::Disconnect {
                target: Target::Sensor,
                start_s: 12.0,
                duration_s: 1.0,
            },
            Fault::Abrupt {
                target: Target::Actuator,
                start_s: 4.0,
                end_s: None,
                magnitude: -1.0,
            },
            Fault::Disconnect {
                target: Target::Actuator,
                start_s: 15.0,
                duration_s: 0.5,
            },
        ],
    };
    schedule.validate(TS).expect("valid schedule");
    schedule
}

// Thousands of ticks with every fault kind and NaN/inf measurements: no allocation.
#[test]
fn detector_step_does_not_allocate() {
    let design = paper_design();
    let schedule = busy_schedule();
    let ticks = schedule.ticks(TS);
    // The band and, beside it, a CUSUM and a ramp GLR (issue 16): their windows
    // are allocated here, before the count.
    let sequential = motorlab_fdd::Sequential::new(
        &[
            motorlab_fdd::SequentialConfig::Cusum(motorlab_fdd::CusumConfig {
                sigma_rad_s: 0.005,
                mean_rad_s: 0.0,
                drift_k: 0.5,
                threshold_h: 8.0,
            }),
            motorlab_fdd::SequentialConfig::GlrRamp(motorlab_fdd::GlrRampConfig {
                sigma_rad_s: 0.005,
                mean_rad_s: 0.0,
                window: 400,
                threshold: 20.0,
                clear_after: 20,
            }),
        ],
        0,
    )
    .unwrap();
    let mut det =
        Detector::new(&design.observer, alarm(-0.05, 0.05, 2, 3, 0.5)).with_sequential(sequential);
    det.start(FaultInjector::new(&schedule.faults, TS)).unwrap();
    let m = *design.discrete();
    let mut x = nalgebra::Vector2::<f64>::zeros();
    let (mut raised, mut invalid, mut sequential_events) = (0_u32, 0_u32, 0_u32);

    assert!(
        allocations_in(|| drop(black_box(vec![0_u8; 64]))) >= 1,
        "counter not installed"
    );

    let n = allocations_in(|| {
        for k in 0..ticks {
            let mut y = (m.C * x)[0];
            if k % 97 == 0 {
                y = f64::NAN;
            } else if k % 389 == 0 {
                y = f64::INFINITY;
            }
            let out = det.step(black_box(y), black_box(6.0));
            x = m.Ad * x + m.Bd * out.u_applied;
            raised += u32::from(out.residual_event.is_some());
            invalid += u32::from(out.invalid_event.is_some());
            sequential_events += out.sequential.events().count() as u32;
        }
    });
    assert!(raised >= 4 && invalid >= 4, "{raised} {invalid}");
    assert!(
        sequential_events >= 4,
        "{sequential_events} sequential edges"
    );
    assert_eq!(n, 0, "Detector::step allocated {n} times");
}

/// The sequential detectors (issue 16) allocate their window once, at
/// construction, and nothing per tick: through their arming, a ramp that raises
/// and clears both, NaN residuals, and a full window.
#[test]
fn sequential_detectors_do_not_allocate_per_tick() {
    let mut cusum = motorlab_fdd::Cusum::new(
        motorlab_fdd::CusumConfig {
            sigma_rad_s: 0.01,
            mean_rad_s: 0.0,
            drift_k: 0.5,
            threshold_h: 8.0,
        },
        100,
    );
    let mut glr = motorlab_fdd::GlrRamp::new(
        motorlab_fdd::GlrRampConfig {
            sigma_rad_s: 0.01,
            mean_rad_s: 0.0,
            window: 400,
            threshold: 20.0,
            clear_after: 20,
        },
        100,
    );
    assert!(allocations_in(|| drop(black_box(vec![0_u8; 64]))) >= 1);
    let (mut edges, mut transitions) = (0_u32, 0_u32);
    let n = allocations_in(|| {
        for k in 0..20_000_u64 {
            // Noise-like, a ramp from 5 000 to 8 000, NaN every 997th tick.
            let noise = 0.01 * (((k * 7919) % 1000) as f64 / 500.0 - 1.0);
            let ramp = if (5_000..8_000).contains(&k) {
                0.0002 * (k - 5_000) as f64
            } else {
                0.0
            };
            let r = if k % 997 == 0 { f64::NAN } else { noise + ramp };
            edges += cusum.update(k, r).iter().flatten().count() as u32;
            transitions += u32::from(glr.update(k, r).is_some());
        }
    });
    assert_eq!(n, 0, "allocations in 20 000 ticks");
    assert!(
        edges >= 2 && transitions >= 2,
        "{edges} {transitions}: both raised and cleared"
    );
}
