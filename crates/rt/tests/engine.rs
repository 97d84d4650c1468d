//! The shared tick on a card: what reaches the motor, what an experiment ends with,
//! and what a failing card leaves behind.

mod util;

use motorlab_config::{CardSetup, Setup};
use motorlab_daq::{ErrorKind, SimCard};
use motorlab_fdd::{Fault, Scenario, Schedule, Target, TickOutput};
use motorlab_rt::{RunError, run_unpaced};
use util::{Cue, ScriptedCard, engine, setup, sim};

fn run(setup: &Setup, schedule: &Schedule) -> (Vec<TickOutput>, SimCard) {
    let mut e = engine(setup, sim(setup));
    let mut out = Vec::new();
    run_unpaced(&mut e, schedule, 6.0, |o| out.push(*o)).unwrap();
    (out, e.into_card())
}

// The paper's input reaches the motor during the run, and the run ends at 0 V.
#[test]
fn an_experiment_drives_six_volts_and_ends_at_zero() {
    let s = setup("paper.toml");
    let (out, card) = run(&s, &Scenario::FaultFree.schedule());
    assert_eq!(out.len(), 2000);
    assert!(out.iter().all(|o| o.u_applied == 6.0));
    assert_eq!(card.output_v(), 0.0);
    assert!(card.speed_rad_s() > 4.5, "the motor was running at the end");
}

// A card that fails mid-run stops the run with an error naming the tick and the
// card's message, and the last thing written is 0 V.
#[test]
fn a_card_error_mid_run_ends_at_zero_volts() {
    let s = setup("paper.toml");
    let card = ScriptedCard::new(sim(&s), Some((300, Cue::Fail)));
    let mut e = engine(&s, card);
    let err = run_unpaced(&mut e, &Scenario::Abrupt.schedule(), 6.0, |_| {}).unwrap_err();
    let RunError::Card {
        tick,
        ref error,
        ref safe_state,
    } = err
    else {
        panic!("expected a card error, got {err}");
    };
    assert_eq!(tick, 300);
    assert_eq!(error.kind, ErrorKind::Io);
    assert!(safe_state.is_none());
    assert!(err.to_string().contains("comedi_data_read"));
    let card = e.into_card();
    assert_eq!(card.writes.last(), Some(&0.0));
    assert_eq!(card.inner.output_v(), 0.0);
}

// An actuator fault changes what the motor gets; the observer still assumes the
// commanded voltage, so the residual sees the difference.
#[test]
fn actuator_faults_reach_the_card_and_the_residual() {
    let s = setup("default.toml");
    let schedule = Schedule {
        duration_s: 6.0,
        voltage_v: None,
        faults: vec![Fault::Abrupt {
            target: Target::Actuator,
            start_s: 3.0,
            end_s: None,
            magnitude: -1.0,
        }],
    };
    let (out, card) = run(&s, &schedule);
    assert_eq!(out[599].u_applied, 6.0);
    assert_eq!(out[600].u_applied, 5.0);
    assert!(
        out[1199].r < -0.1,
        "a lower voltage slows the motor below the estimate"
    );
    assert!(out.iter().skip(600).any(|o| o.residual_alarm.is_some()));
    assert_eq!(card.output_v(), 0.0);
}

// A saturated tach reading is an invalid measurement with its own alarm, not a
// card failure: the run goes on.
#[test]
fn a_saturated_input_raises_the_measurement_invalid_alarm() {
    let mut s = setup("default.toml");
    let CardSetup::Sim(cfg) = &mut s.card else {
        panic!("not a simulated card")
    };
    cfg.tach_v_per_rad_s = 3.0; // 4.97 rad/s → 14.9 V, beyond ±10 V
    let card = SimCard::new(cfg.clone()).unwrap();
    let mut e = engine(&s, card);
    let mut out = Vec::new();
    run_unpaced(&mut e, &Scenario::FaultFree.schedule(), 6.0, |o| {
        out.push(*o)
    })
    .unwrap();
    assert_eq!(out.len(), 2000);
    let last = out.last().unwrap();
    assert!(!last.valid && last.r.is_nan());
    assert!(last.invalid_alarm);
    assert!(last.y_hat.is_finite(), "NaN never entered the observer");
}

// A voltage the card cannot produce is refused before anything is written.
#[test]
fn an_impossible_voltage_is_refused_up_front() {
    let s = setup("default.toml");
    let mut e = engine(&s, sim(&s));
    let mut schedule = Scenario::FaultFree.schedule();
    schedule.voltage_v = Some(12.0);
    let err = run_unpaced(&mut e, &schedule, 6.0, |_| {}).unwrap_err();
    assert!(matches!(err, RunError::Voltage { .. }));
    assert!(err.to_string().contains("voltage_v = 12"), "{err}");
    assert_eq!(e.card().output_v(), 0.0);
}

// The same configuration, schedule and seed give the same run, tick for tick.
#[test]
fn runs_are_reproducible() {
    let s = setup("paper.toml");
    let (a, _) = run(&s, &Scenario::Intermittent.schedule());
    let (b, _) = run(&s, &Scenario::Intermittent.schedule());
    assert_eq!(a.len(), b.len());
    assert!(
        a.iter()
            .zip(&b)
            .all(|(x, y)| x.r.to_bits() == y.r.to_bits())
    );
}

// Fault-free runs of the paper's configuration stay inside the paper's band for any
// noise seed, not just the shipped one.
#[test]
fn the_paper_band_holds_for_other_seeds() {
    for seed in 0..10 {
        let mut s = setup("paper.toml");
        let CardSetup::Sim(cfg) = &mut s.card else {
            panic!("not a simulated card")
        };
        cfg.seed = seed;
        let (out, _) = run(&s, &Scenario::FaultFree.schedule());
        let alarms = out.iter().filter(|o| o.alarm()).count();
        assert_eq!(alarms, 0, "seed {seed} raised an alarm");
    }
}
