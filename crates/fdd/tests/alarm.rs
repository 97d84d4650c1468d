//! The residual alarm state machine and its settings, as the operator sees them.

mod util;

use motorlab_fdd::{AlarmConfig, AlarmConfigError, Band, ResidualAlarm, Side, Transition};
use util::alarm;

/// Feeds residuals from tick `first` on; returns (event, active side) per tick.
fn run(a: &mut ResidualAlarm, first: u64, rs: &[f64]) -> Vec<(Option<Transition>, Option<Side>)> {
    rs.iter()
        .enumerate()
        .map(|(i, &r)| {
            let e = a.update(first + i as u64, r);
            (e, a.active())
        })
        .collect()
}

const IN: f64 = 0.0;
const HI: f64 = 1.0;
const LO: f64 = -1.0;

// raise_after consecutive out-of-band ticks raise; one fewer does not.
#[test]
fn raises_after_consecutive_out_of_band_ticks() {
    let mut a = ResidualAlarm::new(alarm(-0.5, 0.5, 3, 2, 0.0), 0.1);
    let out = run(&mut a, 0, &[HI, HI]);
    assert!(
        out.iter().all(|&(e, s)| e.is_none() && s.is_none()),
        "{out:?}"
    );
    let out = run(&mut a, 2, &[HI]);
    assert_eq!(
        out,
        vec![(
            Some(Transition::Raised(Some(Side::Upper))),
            Some(Side::Upper)
        )]
    );
}

// A single in-band sample resets the out-of-band count.
#[test]
fn in_band_sample_resets_raise_count() {
    let mut a = ResidualAlarm::new(alarm(-0.5, 0.5, 3, 2, 0.0), 0.1);
    let out = run(&mut a, 0, &[HI, HI, IN, HI, HI]);
    assert!(out.iter().all(|&(_, s)| s.is_none()), "{out:?}");
    let out = run(&mut a, 5, &[HI]);
    assert_eq!(out[0].1, Some(Side::Upper));
}

// clear_after consecutive in-band ticks clear; an out-of-band sample restarts that count.
#[test]
fn clears_after_consecutive_in_band_ticks() {
    let mut a = ResidualAlarm::new(alarm(-0.5, 0.5, 1, 3, 0.0), 0.1);
    assert_eq!(a.update(0, LO), Some(Transition::Raised(Some(Side::Lower))));
    let out = run(&mut a, 1, &[IN, IN, LO, IN, IN]);
    assert!(
        out.iter()
            .all(|&(e, s)| e.is_none() && s == Some(Side::Lower)),
        "{out:?}"
    );
    assert_eq!(a.update(6, IN), Some(Transition::Cleared));
    assert_eq!(a.active(), None);
    // Once cleared, it can be raised again.
    assert_eq!(a.update(7, HI), Some(Transition::Raised(Some(Side::Upper))));
}

// Nothing is raised before arm_after_s, however far out the residual is; from the
// arming tick on it raises normally.
#[test]
fn nothing_raised_before_arming() {
    // arm_after_s = 0.5 at Ts = 0.1 → armed from tick 5.
    let mut a = ResidualAlarm::new(alarm(-0.5, 0.5, 1, 1, 0.5), 0.1);
    let out = run(&mut a, 0, &[1e9, -1e9, HI, LO, HI]);
    assert!(
        out.iter().all(|&(e, s)| e.is_none() && s.is_none()),
        "{out:?}"
    );
    assert_eq!(a.update(5, LO), Some(Transition::Raised(Some(Side::Lower))));
}

// Arming at the paper's rate: 3.0 s at 5 ms is tick 600, not 601 (rounding).
#[test]
fn arming_tick_survives_rounding() {
    let mut a = ResidualAlarm::new(alarm(-0.5, 0.5, 1, 1, 3.0), 0.005);
    assert_eq!(a.update(599, HI), None);
    assert_eq!(
        a.update(600, HI),
        Some(Transition::Raised(Some(Side::Upper)))
    );
    assert_eq!(motorlab_fdd::first_tick_at_or_after(3.0, 0.005), 600);
    assert_eq!(motorlab_fdd::first_tick_at_or_after(3.001, 0.005), 601);
    assert_eq!(motorlab_fdd::first_tick_at_or_after(0.0, 0.005), 0);
}

// The alarm reports the side of the sample that raised it.
#[test]
fn side_is_that_of_the_raising_sample() {
    let mut a = ResidualAlarm::new(alarm(-0.5, 0.5, 3, 1, 0.0), 0.1);
    // Out of band on either side counts as consecutive; the third (lower) raises.
    let out = run(&mut a, 0, &[HI, HI, LO]);
    assert_eq!(
        out[2],
        (
            Some(Transition::Raised(Some(Side::Lower))),
            Some(Side::Lower)
        )
    );
    // While raised, samples on the other side neither re-raise nor change the side.
    let out = run(&mut a, 3, &[HI, HI]);
    assert!(
        out.iter()
            .all(|&(e, s)| e.is_none() && s == Some(Side::Lower)),
        "{out:?}"
    );
}

// The paper's band [-0.15, -0.06]: r > upper or r < lower; the edges are in band.
#[test]
fn band_edges_are_in_band() {
    let band = Band {
        lower: -0.15,
        upper: -0.06,
    };
    assert_eq!(band.classify(-0.06), None);
    assert_eq!(band.classify(-0.15), None);
    assert_eq!(band.classify(-0.1), None);
    assert_eq!(band.classify(-0.059_999), Some(Side::Upper));
    assert_eq!(band.classify(-0.150_001), Some(Side::Lower));
    // The paper's band excludes 0: a residual of exactly 0 is an upper alarm.
    assert_eq!(band.classify(0.0), Some(Side::Upper));

    let mut a = ResidualAlarm::new(alarm(-0.15, -0.06, 1, 2, 0.0), 0.005);
    assert_eq!(
        run(&mut a, 0, &[-0.06, -0.15, -0.06])
            .iter()
            .filter(|o| o.1.is_some())
            .count(),
        0
    );
    // While raised, edge samples count towards clearing.
    a.update(3, 0.0);
    assert_eq!(a.active(), Some(Side::Upper));
    assert_eq!(a.update(4, -0.06), None);
    assert_eq!(a.update(5, -0.15), Some(Transition::Cleared));
}

// reset() clears an active alarm and its counts.
#[test]
fn reset_clears() {
    let mut a = ResidualAlarm::new(alarm(-0.5, 0.5, 2, 1, 0.0), 0.1);
    a.update(0, HI);
    a.update(1, HI);
    assert!(a.active().is_some());
    a.reset();
    assert_eq!(a.active(), None);
    // The count restarted: one out-of-band sample is not enough.
    assert_eq!(a.update(2, HI), None);
}

// Live re-configuration keeps a raised alarm raised and applies the new counts.
#[test]
fn set_config_keeps_state() {
    let mut a = ResidualAlarm::new(alarm(-0.5, 0.5, 1, 1, 0.0), 0.1);
    a.update(0, HI);
    a.set_config(alarm(-2.0, 2.0, 1, 2, 0.0), 0.1);
    assert_eq!(a.active(), Some(Side::Upper));
    assert_eq!(a.config().band.upper, 2.0);
    assert_eq!(a.update(1, HI), None); // HI = 1.0 is inside the wider band: 1 of 2
    assert_eq!(a.update(2, HI), Some(Transition::Cleared));
}

// Invalid alarm settings are rejected and the message names the key.
#[test]
fn validate_rejects_bad_settings() {
    let good = AlarmConfig {
        band: Band {
            lower: -0.15,
            upper: -0.06,
        },
        raise_after: 1,
        clear_after: 1,
        arm_after_s: 0.0,
    };
    assert_eq!(good.validate(), Ok(()));

    let with = |f: fn(&mut AlarmConfig)| {
        let mut c = good;
        f(&mut c);
        c.validate().unwrap_err()
    };
    let empty = with(|c| {
        c.band = Band {
            lower: -0.06,
            upper: -0.15,
        }
    });
    assert_eq!(
        empty,
        AlarmConfigError::EmptyBand {
            lower: -0.06,
            upper: -0.15
        }
    );
    assert!(empty.to_string().contains("lower") && empty.to_string().contains("upper"));
    let equal = with(|c| {
        c.band = Band {
            lower: 0.1,
            upper: 0.1,
        }
    });
    assert!(matches!(equal, AlarmConfigError::EmptyBand { .. }));

    let e = with(|c| c.raise_after = 0);
    assert_eq!(
        e,
        AlarmConfigError::ZeroCount {
            name: "raise_after"
        }
    );
    assert!(e.to_string().contains("raise_after"));
    let e = with(|c| c.clear_after = 0);
    assert_eq!(
        e,
        AlarmConfigError::ZeroCount {
            name: "clear_after"
        }
    );
    assert!(e.to_string().contains("clear_after"));

    for arm in [-0.1, f64::NAN, f64::INFINITY] {
        let mut c = good;
        c.arm_after_s = arm;
        let e = c.validate().unwrap_err();
        assert!(matches!(e, AlarmConfigError::ArmAfter(_)), "{e:?}");
        assert!(e.to_string().contains("arm_after_s"));
    }

    let e = with(|c| c.band.upper = f64::NAN);
    assert!(
        matches!(e, AlarmConfigError::NotFinite { name: "upper", .. }),
        "{e:?}"
    );
    let e = with(|c| c.band.lower = f64::NEG_INFINITY);
    assert!(
        matches!(e, AlarmConfigError::NotFinite { name: "lower", .. }),
        "{e:?}"
    );
    assert!(e.to_string().starts_with("lower"));
}

/// The REST API names the setting at fault from `field()`: it is the key a user
/// edits, and the one the message names first.
#[test]
fn every_settings_error_names_its_field() {
    let ok = AlarmConfig {
        band: Band {
            lower: -0.15,
            upper: -0.06,
        },
        raise_after: 1,
        clear_after: 1,
        arm_after_s: 0.0,
    };
    assert!(ok.validate().is_ok());
    let band = |lower, upper| AlarmConfig {
        band: Band { lower, upper },
        ..ok
    };
    let cases = [
        (band(f64::NAN, 1.0), "lower"),
        (band(-1.0, f64::INFINITY), "upper"),
        (band(1.0, 1.0), "lower"),
        (band(-1.0, 1e12), "upper"),
        (
            AlarmConfig {
                raise_after: 0,
                ..ok
            },
            "raise_after",
        ),
        (
            AlarmConfig {
                clear_after: 0,
                ..ok
            },
            "clear_after",
        ),
        (
            AlarmConfig {
                clear_after: u32::MAX,
                ..ok
            },
            "clear_after",
        ),
        (
            AlarmConfig {
                arm_after_s: -1.0,
                ..ok
            },
            "arm_after_s",
        ),
    ];
    for (config, field) in cases {
        let e = config.validate().expect_err("an invalid setting");
        assert_eq!(e.field(), field, "{e}");
        assert!(
            e.to_string().starts_with(field),
            "{e} does not start with {field}"
        );
    }
}
