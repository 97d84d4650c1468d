//! Scoring a run against its schedule: detection delays, misses, false alarms.

use approx::assert_relative_eq;
use motorlab_fdd::{
    AlarmEpisode, AlarmKind, EpisodeLog, Fault, FaultTruth, Pulse, Schedule, Side, Target,
    TickOutput, Transition, score,
};

const TS: f64 = 0.005;

fn residual(start_tick: u64, end_tick: Option<u64>) -> AlarmEpisode {
    AlarmEpisode {
        kind: AlarmKind::Residual,
        side: Some(Side::Upper),
        detector: None,
        start_tick,
        end_tick,
    }
}

fn abrupt_at(start_s: f64, end_s: Option<f64>) -> Schedule {
    Schedule {
        duration_s: 10.0,
        voltage_v: None,
        faults: vec![Fault::Abrupt {
            target: Target::Sensor,
            start_s,
            end_s,
            magnitude: 0.5,
        }],
    }
}

/// A tick output carrying only alarm transitions.
fn tick(
    k: u64,
    residual_event: Option<Transition>,
    invalid_event: Option<Transition>,
) -> TickOutput {
    TickOutput {
        tick: k,
        t_s: k as f64 * TS,
        y: 0.0,
        y_hat: 0.0,
        r: 0.0,
        u_applied: 6.0,
        valid: true,
        residual_alarm: None,
        invalid_alarm: false,
        residual_event,
        invalid_event,
        sequential: Default::default(),
        truth: FaultTruth::default(),
    }
}

// The log turns raise/clear transitions into episodes, one per alarm kind.
#[test]
fn episode_log_collects_episodes() {
    let mut log = EpisodeLog::new();
    log.record(&tick(10, Some(Transition::Raised(Some(Side::Lower))), None));
    log.record(&tick(12, None, Some(Transition::Raised(None))));
    log.record(&tick(15, Some(Transition::Cleared), None));
    log.record(&tick(
        20,
        Some(Transition::Raised(Some(Side::Upper))),
        Some(Transition::Cleared),
    ));
    log.record(&tick(21, None, None));
    assert_eq!(
        log.episodes(),
        &[
            AlarmEpisode {
                kind: AlarmKind::Residual,
                side: Some(Side::Lower),
                detector: None,
                start_tick: 10,
                end_tick: Some(15)
            },
            AlarmEpisode {
                kind: AlarmKind::MeasurementInvalid,
                side: None,
                detector: None,
                start_tick: 12,
                end_tick: Some(20)
            },
            AlarmEpisode {
                kind: AlarmKind::Residual,
                side: Some(Side::Upper),
                detector: None,
                start_tick: 20,
                end_tick: None
            },
        ]
    );
}

// Delay = first alarmed tick at or after the onset minus the onset.
#[test]
fn detection_delay() {
    // Fault at 3.0 s (tick 600); a false alarm at 0.5 s, then detection at tick 610.
    let eps = [residual(100, Some(110)), residual(610, Some(700))];
    let s = score(&abrupt_at(3.0, None), TS, &eps, 0.5);
    let f = &s.faults[0];
    assert_eq!(
        (f.kind, f.target, f.start_s),
        ("abrupt", Target::Sensor, 3.0)
    );
    assert_relative_eq!(f.detected_at_s.unwrap(), 3.05, epsilon = 1e-9);
    assert_relative_eq!(f.delay_s.unwrap(), 0.05, epsilon = 1e-9);
    assert_eq!(f.pulses, None);
    assert_eq!(s.false_alarms, 1);
    assert_relative_eq!(s.false_alarm_starts_s[0], 0.5, epsilon = 1e-9);
}

// An alarm already raised when the fault starts detects it at once (delay 0); it is a
// false alarm, since it began before the fault.
#[test]
fn alarm_already_raised_at_onset() {
    let s = score(&abrupt_at(3.0, None), TS, &[residual(590, None)], 0.5);
    assert_eq!(s.faults[0].delay_s, Some(0.0));
    assert_eq!(s.false_alarms, 1);
    // An episode that cleared before the onset detects nothing.
    let s = score(&abrupt_at(3.0, None), TS, &[residual(590, Some(600))], 0.5);
    assert_eq!(s.faults[0].delay_s, None);
}

// A fault with no alarm is missed: no detection time, no delay.
#[test]
fn missed_fault() {
    let s = score(&abrupt_at(3.0, None), TS, &[], 0.5);
    assert_eq!(s.faults[0].detected_at_s, None);
    assert_eq!(s.faults[0].delay_s, None);
    assert_eq!(s.false_alarms, 0);
}

// An alarm long after a fault ended (beyond the settle allowance) neither detects it
// nor escapes being a false alarm.
#[test]
fn late_alarm_is_not_a_detection() {
    // Fault 3.0..4.0 s, settle 0.5 s: the window for detection ends at 4.5 s (tick 900).
    let s = score(
        &abrupt_at(3.0, Some(4.0)),
        TS,
        &[residual(1200, Some(1210))],
        0.5,
    );
    assert_eq!(s.faults[0].delay_s, None);
    assert_eq!(s.false_alarms, 1);
    assert_relative_eq!(s.false_alarm_starts_s[0], 6.0, epsilon = 1e-9);
}

// An episode in the settle allowance after a fault ends is not a false alarm; one just
// after the allowance is.
#[test]
fn settle_allowance() {
    let sched = abrupt_at(3.0, Some(4.0));
    // 4.2 s (tick 840) and 4.495 s (tick 899): inside [4.0, 4.5).
    let inside = [residual(840, Some(845)), residual(899, Some(905))];
    let s = score(&sched, TS, &inside, 0.5);
    assert_eq!(s.false_alarms, 0);
    // 4.5 s (tick 900) and 4.6 s (tick 920): outside.
    let outside = [residual(900, Some(905)), residual(920, Some(925))];
    let s = score(&sched, TS, &outside, 0.5);
    assert_eq!(s.false_alarms, 2);
    // Without allowance, 4.2 s is already false.
    let s = score(&sched, TS, &inside[..1], 0.0);
    assert_eq!(s.false_alarms, 1);
    // An alarm inside an open-ended fault is never false.
    let s = score(&abrupt_at(3.0, None), TS, &[residual(1900, None)], 0.0);
    assert_eq!(s.false_alarms, 0);
}

// A measurement-invalid episode counts as a detection, as the operator is alerted.
#[test]
fn invalid_alarm_detects() {
    let ep = AlarmEpisode {
        kind: AlarmKind::MeasurementInvalid,
        side: None,
        detector: None,
        start_tick: 601,
        end_tick: Some(602),
    };
    let s = score(&abrupt_at(3.0, None), TS, &[ep], 0.5);
    assert_relative_eq!(s.faults[0].delay_s.unwrap(), 0.005, epsilon = 1e-9);
}

// An intermittent fault is scored per pulse (in order of start); its own delay is the
// first pulse's.
#[test]
fn intermittent_per_pulse() {
    let pulses = [(7.0, 2.0), (3.0, 1.0), (5.0, 1.5)]
        .map(|(start_s, magnitude)| Pulse {
            start_s,
            duration_s: 0.25,
            magnitude,
        })
        .to_vec();
    let sched = Schedule {
        duration_s: 10.0,
        voltage_v: None,
        faults: vec![Fault::Intermittent {
            target: Target::Sensor,
            pulses,
        }],
    };
    // Pulse at 3 s detected at 3.01 s, pulse at 5 s at 5.1 s, pulse at 7 s missed;
    // an episode at 6.0 s is between pulses, beyond the 0.25 s settle: false.
    let eps = [
        residual(602, Some(660)),
        residual(1020, Some(1060)),
        residual(1200, Some(1201)),
    ];
    let s = score(&sched, TS, &eps, 0.25);
    let f = &s.faults[0];
    assert_eq!(f.kind, "intermittent");
    let p = f.pulses.as_ref().expect("per-pulse scores");
    assert_eq!(
        p.iter().map(|w| w.start_s).collect::<Vec<_>>(),
        [3.0, 5.0, 7.0]
    );
    assert_relative_eq!(p[0].delay_s.unwrap(), 0.01, epsilon = 1e-9);
    assert_relative_eq!(p[1].delay_s.unwrap(), 0.1, epsilon = 1e-9);
    assert_eq!(p[2].delay_s, None);
    assert_eq!((f.start_s, f.delay_s), (3.0, p[0].delay_s));
    assert_eq!(s.false_alarms, 1);
    assert_relative_eq!(s.false_alarm_starts_s[0], 6.0, epsilon = 1e-9);
}

// With several faults, each gets its own score, in schedule order.
#[test]
fn several_faults_in_schedule_order() {
    let sched = Schedule {
        duration_s: 10.0,
        voltage_v: None,
        faults: vec![
            Fault::Disconnect {
                target: Target::Sensor,
                start_s: 6.0,
                duration_s: 1.0,
            },
            Fault::Abrupt {
                target: Target::Actuator,
                start_s: 2.0,
                end_s: Some(3.0),
                magnitude: 1.0,
            },
        ],
    };
    let s = score(
        &sched,
        TS,
        &[residual(410, Some(420)), residual(1200, Some(1300))],
        0.5,
    );
    assert_eq!(
        s.faults.iter().map(|f| f.kind).collect::<Vec<_>>(),
        ["disconnect", "abrupt"]
    );
    assert_eq!(s.faults[0].delay_s, Some(0.0));
    assert_relative_eq!(s.faults[1].delay_s.unwrap(), 0.05, epsilon = 1e-9);
    assert_eq!(s.false_alarms, 0);
}

// A delay from a start on the tick grid is a whole number of ticks, printed as such
// (0.595, not 0.5950000000000002); an off-grid start is measured from the start itself.
#[test]
fn delays_are_whole_ticks_on_the_grid() {
    let s = score(&abrupt_at(3.0, None), 0.005, &[residual(719, None)], 1.0);
    assert_eq!(s.faults[0].delay_s, Some(0.595));
    let s = score(&abrupt_at(3.0025, None), 0.005, &[residual(719, None)], 1.0);
    let d = s.faults[0].delay_s.unwrap();
    assert!((d - 0.5925).abs() < 1e-12, "{d}");
}
