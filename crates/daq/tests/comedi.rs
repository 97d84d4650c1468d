//! The Comedi card against the emulated PCI-6229 under the real libcomedi: the
//! start-up self-check, volts in and out through the calibration, and every bad
//! configuration as one error that names the device and the value, with the motor
//! output left at 0 V.

use std::path::{Path, PathBuf};

use comedi_emu::{Board, EmulatedDevice, Fault};
use motorlab_daq::{
    AnalogInput, AnalogOutput, Aref, CalibrationChoice, Card, CardSetup, ComediConfig, Daq,
    ErrorKind, force_safe_state,
};

/// Raw 0 V on a ±10 V, 16-bit output, nominal conversion: 32767.5 rounded to even.
const ZERO_RAW: u32 = 32768;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../comedi/tests/fixtures/ni_pcimio_pci-6229_comedi0")
}

fn config(dev: &EmulatedDevice) -> ComediConfig {
    ComediConfig {
        device: PathBuf::from(dev.path()),
        board: "pci-6229".to_string(),
        ai_subdevice: None,
        ai_channel: 0,
        ai_range: 0,
        ai_aref: Aref::Diff,
        ao_subdevice: None,
        ao_channel: 0,
        ao_range: 0,
        calibration: CalibrationChoice::Nominal,
        tach_v_per_rad_s: 1.0,
    }
}

fn open(cfg: &ComediConfig) -> Result<Card, motorlab_daq::DaqError> {
    Card::open(&CardSetup::Comedi(cfg.clone()))
}

/// Puts 6 V on AO0 the way an earlier, crashed run would have left it.
fn leave_six_volts(dev: &EmulatedDevice) {
    let d = comedi::Device::open(dev.path()).unwrap();
    d.data_write(1, 0, 0, comedi::Aref::Ground, 52428).unwrap();
    assert_eq!(dev.ao_raw(0), Some(52428));
}

#[test]
fn the_self_check_reports_the_board_the_channels_and_the_calibration_source() {
    let dev = EmulatedDevice::new(Board::pci6229());
    let card = open(&config(&dev)).unwrap();
    let report = card.self_check().join("\n");
    assert!(
        report.contains("driver ni_pcimio, board pci-6229"),
        "{report}"
    );
    assert!(
        report.contains("analog input subdevice 0 channel 0 range 0 [-10, 10] V, aref diff"),
        "{report}"
    );
    assert!(
        report.contains("analog output subdevice 1 channel 0 range 0 [-10, 10] V"),
        "{report}"
    );
    assert!(report.contains("nominal (hardcal)"), "{report}");
    // The PCI-6229 needs software calibration: the nominal conversion is a warning.
    let warnings = card.warnings().join("\n");
    assert!(
        warnings.contains("NOMINAL") && warnings.contains("comedi_soft_calibrate"),
        "{warnings}"
    );
    let info = card.info();
    assert_eq!((info.kind, info.board.as_str()), ("comedi", "pci-6229"));

    let mut cfg = config(&dev);
    cfg.calibration = CalibrationChoice::File(fixture());
    let card = open(&cfg).unwrap();
    assert!(
        card.info()
            .calibration
            .contains("software calibration from")
    );
    assert!(card.warnings().is_empty());
}

#[test]
fn six_volts_out_and_the_tachogenerator_in() {
    let dev = EmulatedDevice::new(Board::pci6229());
    dev.set_ai_volts(0, 4.9728);
    let mut card = open(&config(&dev)).unwrap();
    card.write_volts(AnalogOutput(0), 6.0).unwrap();
    assert_eq!(dev.ao_raw(0), Some(52428), "the paper's 6 V, offset binary");
    let v = card.read_volts(AnalogInput(0)).unwrap();
    assert!((v - 4.9728).abs() < 20.0 / 65535.0, "{v}");

    // With the bench's software calibration the same 6 V is a corrected code.
    let mut cfg = config(&dev);
    cfg.calibration = CalibrationChoice::File(fixture());
    let mut card = open(&cfg).unwrap();
    card.write_volts(AnalogOutput(0), 6.0).unwrap();
    assert_eq!(dev.ao_raw(0), Some(52429));
}

#[test]
fn a_saturated_tachogenerator_is_not_a_number() {
    let dev = EmulatedDevice::new(Board::pci6229());
    dev.set_ai_volts(0, 12.0);
    let mut card = open(&config(&dev)).unwrap();
    let e = card.read_volts(AnalogInput(0)).unwrap_err();
    assert_eq!(e.kind, ErrorKind::Saturated);
    assert!(e.to_string().contains("saturated"), "{e}");
    // Fields, worded as before.
    assert_eq!(
        e.to_string(),
        format!(
            "comedi card {}: analog input 0: input out of range: raw sample 65535 is at the \
             high end of the ADC's scale (saturated) (range [-10, 10] V)",
            dev.path()
        )
    );
    let e = card.write_volts(AnalogOutput(0), 10.5).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "comedi card {}: output 10.5 V on analog output 0 is outside [-10, 10] V",
            dev.path()
        )
    );
    let e = card.read_volts(AnalogInput(2)).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "comedi card {}: analog input 2 is not configured (card.comedi.ai_channel = 0)",
            dev.path()
        )
    );
}

#[test]
fn outputs_outside_the_range_are_refused_and_nothing_is_written() {
    let dev = EmulatedDevice::new(Board::pci6229());
    let mut card = open(&config(&dev)).unwrap();
    card.write_volts(AnalogOutput(0), 2.0).unwrap();
    let before = dev.ao_raw(0);
    for v in [12.0, -10.5, f64::NAN] {
        let e = card.write_volts(AnalogOutput(0), v).unwrap_err();
        assert_eq!(e.kind, ErrorKind::OutOfRange, "{v}");
    }
    assert_eq!(dev.ao_raw(0), before);
}

#[test]
fn dropping_the_card_leaves_zero_volts() {
    let dev = EmulatedDevice::new(Board::pci6229());
    let mut card = open(&config(&dev)).unwrap();
    card.write_volts(AnalogOutput(0), 6.0).unwrap();
    drop(card);
    assert_eq!(dev.ao_raw(0), Some(ZERO_RAW));
}

#[test]
fn a_missing_device_is_one_clear_error() {
    let dev = EmulatedDevice::new(Board::pci6229());
    let mut cfg = config(&dev);
    cfg.device = PathBuf::from("/dev/comedi-emu/never-registered");
    let e = open(&cfg).unwrap_err();
    assert_eq!(e.kind, ErrorKind::NotFound);
    assert!(
        e.to_string().contains("/dev/comedi-emu/never-registered"),
        "{e}"
    );
    assert!(e.to_string().contains("comedi_open"), "{e}");
}

#[test]
fn a_wrong_board_is_refused_without_touching_it() {
    let dev = EmulatedDevice::new(Board::pci6229().with_board_name("pci-6221"));
    leave_six_volts(&dev);
    let e = open(&config(&dev)).unwrap_err();
    assert!(
        e.to_string().contains("\"pci-6221\"")
            && e.to_string().contains("card.comedi.board = \"pci-6229\""),
        "{e}"
    );
    assert!(e.to_string().contains(dev.path()), "{e}");
    // Not the board the configuration describes: nothing is written to it.
    assert_eq!(dev.ao_raw(0), Some(52428));
}

#[test]
fn channels_and_ranges_the_card_lacks_name_the_key_and_leave_zero_volts() {
    let dev = EmulatedDevice::new(Board::pci6229());
    type Edit = fn(&mut ComediConfig);
    let cases: [(&str, Edit, &str); 5] = [
        ("ai_channel = 40", |c| c.ai_channel = 40, "has 32 channels"),
        ("ao_channel = 4", |c| c.ao_channel = 4, "has 4 channels"),
        (
            "ai_range = 7",
            |c| c.ai_range = 7,
            "4 ranges (0 = [-10, 10] V, 1 = [-5, 5] V, 2 = [-1, 1] V, 3 = [-0.2, 0.2] V)",
        ),
        ("ao_range = 1", |c| c.ao_range = 1, "1 ranges"),
        (
            "ai_subdevice = 2",
            |c| c.ai_subdevice = Some(2),
            "not analog-input",
        ),
    ];
    for (key, edit, detail) in cases {
        leave_six_volts(&dev);
        let mut cfg = config(&dev);
        edit(&mut cfg);
        let e = open(&cfg).unwrap_err();
        assert!(
            e.to_string().contains(&format!("card.comedi.{key}")),
            "{key}: {e}"
        );
        assert!(e.to_string().contains(detail), "{key}: {e}");
        assert!(e.to_string().contains(dev.path()), "{key}: {e}");
        assert_eq!(
            dev.ao_raw(0),
            Some(ZERO_RAW),
            "{key}: the output is left at 0 V"
        );
    }
}

#[test]
fn an_unreadable_calibration_file_names_the_file() {
    let dev = EmulatedDevice::new(Board::pci6229());
    for bad in [
        PathBuf::from("/nonexistent/calibration"),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../comedi/tests/fixtures/garbled_calibration"),
    ] {
        leave_six_volts(&dev);
        let mut cfg = config(&dev);
        cfg.calibration = CalibrationChoice::File(bad.clone());
        let e = open(&cfg).unwrap_err();
        assert!(e.to_string().contains("card.comedi.calibration"), "{e}");
        assert!(e.to_string().contains(&bad.display().to_string()), "{e}");
        assert!(
            e.to_string().contains("comedi_parse_calibration_file"),
            "{e}"
        );
        assert_eq!(dev.ao_raw(0), Some(ZERO_RAW));
    }
}

#[test]
fn card_failures_mid_run_say_what_failed() {
    let dev = EmulatedDevice::new(Board::pci6229());
    let mut card = open(&config(&dev)).unwrap();
    dev.inject(Fault::ReadError(5)); // EIO
    let e = card.read_volts(AnalogInput(0)).unwrap_err();
    assert_eq!(e.kind, ErrorKind::Io);
    assert!(
        e.to_string().contains("comedi_data_read") && e.to_string().contains("errno 5"),
        "{e}"
    );
    card.read_volts(AnalogInput(0)).unwrap();

    dev.inject(Fault::Busy);
    assert_eq!(
        card.read_volts(AnalogInput(0)).unwrap_err().kind,
        ErrorKind::Busy
    );
    dev.clear_faults();

    dev.inject(Fault::Gone);
    let e = card.write_volts(AnalogOutput(0), 1.0).unwrap_err();
    assert_eq!(e.kind, ErrorKind::NotFound, "{e}");
    assert!(e.to_string().contains("comedi_data_write"), "{e}");
}

#[test]
fn safe_state_writes_zero_volts_to_every_output() {
    let dev = EmulatedDevice::new(Board::pci6229());
    {
        let d = comedi::Device::open(dev.path()).unwrap();
        for ch in 0..4 {
            d.data_write(1, ch, 0, comedi::Aref::Ground, 60000).unwrap();
        }
    }
    // Even a configuration whose channel keys are wrong stops the motor.
    let mut cfg = config(&dev);
    cfg.ai_channel = 99;
    let done = force_safe_state(&CardSetup::Comedi(cfg)).unwrap();
    for ch in 0..4 {
        assert_eq!(dev.ao_raw(ch), Some(ZERO_RAW), "AO{ch}");
    }
    assert!(done.contains("channel 3: 0 V"), "{done}");

    let mut cfg = config(&dev);
    cfg.device = PathBuf::from("/dev/comedi-emu/absent");
    let e = force_safe_state(&CardSetup::Comedi(cfg)).unwrap_err();
    assert!(e.to_string().contains("/dev/comedi-emu/absent"), "{e}");
}
