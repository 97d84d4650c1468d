//! Calibration files without a device: the PCI-6229 fixture parsed by the real
//! libcomedi, softcal entry selection, `Polynomial::eval` against libcomedi's own
//! `comedi_to_physical` / `comedi_from_physical`, and every parse failure as an
//! `Error` naming the function and the path.

use std::path::{Path, PathBuf};

use comedi::{Calibration, Direction, Polynomial};
use comedi_sys as sys;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn pci6229() -> Calibration {
    Calibration::from_file(fixture("ni_pcimio_pci-6229_comedi0")).expect("fixture parses")
}

/// libcomedi's value of a to-physical polynomial.
fn c_to_physical(p: &Polynomial, raw: u32) -> f64 {
    let c: sys::comedi_polynomial_t = (*p).into();
    // SAFETY: `c` is a valid polynomial of order ≤ 3 (libcomedi asserts order < 4),
    // passed by pointer for the duration of the call.
    unsafe { sys::comedi_to_physical(raw, &c) }
}

/// libcomedi's value of a from-physical polynomial (nearbyint, no clamping).
fn c_from_physical(p: &Polynomial, volts: f64) -> u32 {
    let c: sys::comedi_polynomial_t = (*p).into();
    // SAFETY: as in c_to_physical.
    unsafe { sys::comedi_from_physical(volts, &c) }
}

const AI: u32 = 0;
const AO: u32 = 1;
/// The nominal ±10 V step of a 16-bit converter.
const LSB_10V: f64 = 20.0 / 65535.0;

#[test]
fn fixture_names_the_board() {
    let cal = pci6229();
    assert_eq!(cal.path(), fixture("ni_pcimio_pci-6229_comedi0"));
    assert_eq!(cal.driver_name(), Some("ni_pcimio"));
    assert_eq!(cal.board_name(), Some("pci-6229"));
}

#[test]
fn analog_input_has_an_order_3_polynomial_per_range_for_every_channel() {
    let cal = pci6229();
    for range in 0..4 {
        // `channels => []` covers every channel, `arefs` is not consulted.
        for channel in [0, 7, 15, 31] {
            let p = cal
                .softcal_converter(AI, channel, range, Direction::ToPhysical)
                .unwrap_or_else(|e| panic!("range {range} channel {channel}: {e}"));
            assert_eq!(p.order, 3);
            assert_eq!(p.expansion_origin, 32768.0);
        }
    }
    // AI entries have no from-physical polynomial (only order 1 gets an inverse).
    let e = cal
        .softcal_converter(AI, 0, 0, Direction::FromPhysical)
        .unwrap_err();
    assert_eq!(e.function(), "comedi_get_softcal_converter");
}

#[test]
fn analog_output_has_a_linear_polynomial_per_channel_and_its_inverse() {
    let cal = pci6229();
    for channel in 0..4 {
        let from = cal
            .softcal_converter(AO, channel, 0, Direction::FromPhysical)
            .unwrap();
        assert_eq!(from.order, 1);
        // The parser adds the inverse of every order-1 polynomial.
        let to = cal
            .softcal_converter(AO, channel, 0, Direction::ToPhysical)
            .unwrap();
        assert_eq!(to.order, 1);
        for volts in [-9.5, -1.0, 0.0, 2.5, 9.5] {
            let back = to.eval(from.eval(volts));
            assert!(
                (back - volts).abs() < 1e-9,
                "channel {channel}: {volts} → {back}"
            );
        }
    }
    // Channels differ: each has its own entry.
    let p0 = cal
        .softcal_converter(AO, 0, 0, Direction::FromPhysical)
        .unwrap();
    let p1 = cal
        .softcal_converter(AO, 1, 0, Direction::FromPhysical)
        .unwrap();
    assert_ne!(p0, p1);
}

#[test]
fn softcal_is_not_the_nominal_conversion() {
    let cal = pci6229();
    let p = cal
        .softcal_converter(AI, 0, 0, Direction::ToPhysical)
        .unwrap();
    let nominal = |raw: u32| -10.0 + f64::from(raw) * LSB_10V;
    // A few counts of offset and a few hundred ppm of gain: more than one LSB apart
    // at mid-scale and at 6 V, yet well under 0.1 %.
    for raw in [32768, 52428] {
        let d = (p.eval(f64::from(raw)) - nominal(raw)).abs();
        assert!(
            d > LSB_10V && d < 0.01,
            "raw {raw}: softcal − nominal = {d} V"
        );
    }
    let ao = cal
        .softcal_converter(AO, 0, 0, Direction::FromPhysical)
        .unwrap();
    assert_ne!(ao.eval(6.0).round() as u32, 52428);
}

#[test]
fn eval_equals_comedi_to_physical_on_every_raw_value() {
    let cal = pci6229();
    for range in 0..4 {
        let p = cal
            .softcal_converter(AI, 3, range, Direction::ToPhysical)
            .unwrap();
        for raw in 0..=65535u32 {
            let ours = p.eval(f64::from(raw));
            let theirs = c_to_physical(&p, raw);
            assert!(
                (ours - theirs).abs() <= 1e-12 * theirs.abs().max(1.0),
                "range {range} raw {raw}: {ours} vs libcomedi {theirs}"
            );
        }
    }
    // The AO inverses (to physical), too.
    for channel in 0..4 {
        let p = cal
            .softcal_converter(AO, channel, 0, Direction::ToPhysical)
            .unwrap();
        for raw in (0..=65535u32).step_by(7) {
            let (ours, theirs) = (p.eval(f64::from(raw)), c_to_physical(&p, raw));
            assert!((ours - theirs).abs() <= 1e-12 * theirs.abs().max(1.0));
        }
    }
}

#[test]
fn eval_rounds_like_comedi_from_physical() {
    let cal = pci6229();
    for channel in 0..4 {
        let p = cal
            .softcal_converter(AO, channel, 0, Direction::FromPhysical)
            .unwrap();
        for i in 0..=20_000 {
            let volts = -9.99 + 19.98 * f64::from(i) / 20_000.0;
            let ours = p.eval(volts).round_ties_even() as u32;
            assert_eq!(
                ours,
                c_from_physical(&p, volts),
                "channel {channel}, {volts} V"
            );
        }
    }
}

#[test]
fn eval_equals_libcomedi_on_arbitrary_polynomials() {
    let polys = [
        Polynomial {
            coefficients: [-10.0, LSB_10V, 0.0, 0.0],
            expansion_origin: 0.0,
            order: 1,
        },
        Polynomial {
            coefficients: [0.25, 1.5e-4, -3.0e-12, 7.0e-17],
            expansion_origin: 30000.5,
            order: 3,
        },
        Polynomial {
            coefficients: [1.0, 2.0e-3, 4.0e-9, 0.0],
            expansion_origin: -5.0,
            order: 2,
        },
        Polynomial {
            coefficients: [42.0, 99.0, 99.0, 99.0],
            expansion_origin: 0.0,
            order: 0,
        },
    ];
    for p in &polys {
        for raw in (0..=65535u32).step_by(13) {
            let (ours, theirs) = (p.eval(f64::from(raw)), c_to_physical(p, raw));
            assert!(
                (ours - theirs).abs() <= 1e-12 * theirs.abs().max(1.0),
                "{p:?} at {raw}: {ours} vs {theirs}"
            );
        }
    }
}

#[test]
fn no_entry_is_an_error_from_comedi_get_softcal_converter() {
    let cal = pci6229();
    let cases = [
        (AI, 0, 4, Direction::ToPhysical),   // no range 4
        (AO, 4, 0, Direction::FromPhysical), // no AO channel 4
        (AO, 0, 1, Direction::FromPhysical), // no AO range 1
        (2, 0, 0, Direction::ToPhysical),    // DIO: nothing
    ];
    for (subdevice, channel, range, direction) in cases {
        let e = cal
            .softcal_converter(subdevice, channel, range, direction)
            .unwrap_err();
        assert_eq!(e.function(), "comedi_get_softcal_converter");
        assert_eq!(e.errno(), libc::EINVAL);
        let expected = format!("subdevice {subdevice}, channel {channel}, range {range}");
        assert!(e.context().contains(&expected), "{e}");
        assert!(e.context().contains("ni_pcimio_pci-6229_comedi0"), "{e}");
    }
}

#[test]
fn a_missing_file_is_an_error_naming_the_path() {
    let path = fixture("no_such_calibration");
    let e = Calibration::from_file(&path).unwrap_err();
    assert_eq!(e.function(), "comedi_parse_calibration_file");
    assert_eq!(e.errno(), libc::ENOENT);
    assert_eq!(e.context(), path.display().to_string());
    assert_eq!(e.message(), "No such file or directory");
    assert!(e.to_string().starts_with("comedi_parse_calibration_file("));
}

#[test]
fn a_garbled_file_is_an_error_naming_the_path() {
    let path = fixture("garbled_calibration");
    let e = Calibration::from_file(&path).unwrap_err();
    assert_eq!(e.function(), "comedi_parse_calibration_file");
    assert_eq!(e.errno(), libc::EINVAL);
    assert_eq!(e.context(), path.display().to_string());
    assert!(e.message().contains("not a valid comedi calibration file"));
}

#[test]
fn an_empty_file_is_garbled_too() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty");
    std::fs::write(&path, "").unwrap();
    let e = Calibration::from_file(&path).unwrap_err();
    assert_eq!(e.function(), "comedi_parse_calibration_file");
    assert_eq!(e.errno(), libc::EINVAL);
}

#[test]
fn a_directory_is_an_error_not_an_exit() {
    // libcomedi's scanner would call exit(2) on the read error.
    let dir = tempfile::tempdir().unwrap();
    let e = Calibration::from_file(dir.path()).unwrap_err();
    assert_eq!(e.function(), "comedi_parse_calibration_file");
    assert_eq!(e.errno(), libc::EISDIR);
    assert_eq!(e.context(), dir.path().display().to_string());
}

#[test]
fn a_nul_in_the_path_is_an_error_not_a_panic() {
    let e = Calibration::from_file("/tmp/cal\0ibration").unwrap_err();
    assert_eq!(e.function(), "comedi_parse_calibration_file");
    assert_eq!(e.errno(), libc::EINVAL);
}

#[test]
fn a_file_without_names_parses() {
    // libcomedi's grammar makes every element optional.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("anonymous");
    std::fs::write(
        &path,
        "{ calibrations => [ { subdevice => 0, softcal_to_phys => \
         { expansion_origin => 0, coefficients => [-10.0,0.000305,], }, }, ], }\n",
    )
    .unwrap();
    let cal = Calibration::from_file(&path).unwrap();
    assert_eq!((cal.driver_name(), cal.board_name()), (None, None));
    let p = cal
        .softcal_converter(0, 9, 2, Direction::ToPhysical)
        .unwrap();
    assert_eq!((p.order, p.coefficients[0]), (1, -10.0));
}
