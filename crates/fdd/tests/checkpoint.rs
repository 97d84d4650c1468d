//! A detector resumed from a checkpoint and fed the recorded measurements, voltages
//! and fault truth continues the online run bit for bit: what lets a recording keep
//! the inputs and recompute the estimate, the residual and the alarms.

mod util;

use motorlab_fdd::{Detector, DetectorState, FaultInjector, Scenario, TickOutput};

use util::{TS, alarm, paper_design};

struct Tick {
    before: DetectorState,
    measured: f64,
    u: f64,
    out: TickOutput,
}

/// An online run with everything that changes a detector between ticks: the
/// paper's sensor-failure run (NaN-free disconnection, alarms raised and cleared), a
/// band change, an observer reset, skipped periods and NaN measurements.
fn online() -> (Detector, Vec<Tick>) {
    let design = paper_design();
    let mut det = Detector::new(&design.observer, alarm(-0.05, 0.05, 2, 20, 0.5));
    let faults = FaultInjector::new(&Scenario::SensorFailure.schedule().faults, TS);
    det.start(faults).unwrap();
    let mut plant_w = 0.0_f64;
    let mut ticks = Vec::new();
    for k in 0..3000u64 {
        match k {
            1200 => det.set_alarm_config(alarm(-0.02, 0.03, 1, 5, 0.0)),
            1500 => det.reset_observer(),
            1800 => det.skip(3, 6.0),
            _ => {}
        }
        // A first-order approach to 4.97 rad/s with a deterministic ripple; NaN
        // for a few ticks (an invalid measurement).
        plant_w += (4.97 - plant_w) * 0.03;
        let measured = if (2000..2004).contains(&k) {
            f64::NAN
        } else {
            plant_w + 0.004 * ((k * 7919 % 23) as f64 - 11.0) / 11.0
        };
        let before = det.state();
        let out = det.step(measured, 6.0);
        ticks.push(Tick {
            before,
            measured,
            u: 6.0,
            out,
        });
    }
    (det, ticks)
}

#[test]
fn a_resumed_detector_continues_the_online_run_bit_for_bit() {
    let design = paper_design();
    let (_, ticks) = online();
    assert!(
        ticks.iter().any(|t| t.out.residual_event.is_some())
            && ticks.iter().any(|t| t.out.invalid_alarm),
        "the run raises and clears alarms"
    );
    // From every 97th tick, through every change the run makes.
    for start in (0..ticks.len()).step_by(97) {
        let mut det = Detector::resume(&design.observer, &ticks[start].before);
        let mut expected_tick = ticks[start].out.tick;
        for (i, t) in ticks[start..].iter().enumerate() {
            // A skip, a band change or a reset happens between two ticks: the
            // recording starts a new checkpoint there, and so does this replay.
            if t.out.tick != expected_tick || !t.before.same_bits(&det.state()) {
                det = Detector::resume(&design.observer, &t.before);
            }
            let replayed = det.step_with(t.measured, t.u, t.out.truth);
            assert!(
                replayed.same_bits(&t.out),
                "tick {} (resumed at {start}, {i} in): {replayed:?} != {:?}",
                t.out.tick,
                t.out
            );
            expected_tick = t.out.tick + 1;
        }
    }
}

#[test]
fn the_changes_between_ticks_show_in_the_state() {
    // Each of them must be seen as a break by a replay that compares the state it
    // reached with the state recorded before the next tick.
    let design = paper_design();
    let (_, ticks) = online();
    let mut breaks = Vec::new();
    let mut det = Detector::resume(&design.observer, &ticks[0].before);
    for t in &ticks {
        if !det.state().same_bits(&t.before) {
            breaks.push(t.out.tick);
            det = Detector::resume(&design.observer, &t.before);
        }
        det.step_with(t.measured, t.u, t.out.truth);
    }
    assert_eq!(breaks, vec![1200, 1500, 1803], "band change, reset, skip");
}

#[test]
fn a_checkpoint_round_trips_through_its_bytes() {
    let (_, ticks) = online();
    for t in &ticks {
        let bytes = t.before.to_bytes();
        let back = DetectorState::from_bytes(&bytes).unwrap();
        assert_eq!(back.to_bytes(), bytes);
        assert!(back.same_bits(&t.before));
    }
    let b = ticks[0].before.to_bytes();
    assert!(DetectorState::from_bytes(&b[1..]).is_err(), "short");
    // Bits, not values: -0 is not +0.
    let mut neg = ticks[0].before;
    neg.x_hat[0] = -0.0;
    assert!(neg == ticks[0].before && !neg.same_bits(&ticks[0].before));
    let mut bad = b;
    bad[DetectorState::BYTES - 1] = 7;
    assert!(DetectorState::from_bytes(&bad).is_err(), "a flag of 7");
}
