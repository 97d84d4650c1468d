//! The wrapper against an emulated PCI-6229 under the real libcomedi (`comedi-emu`):
//! queries, conversions with and without the fixture calibration, reads and writes
//! through a plant, saturation, and every error path naming the C function and errno.
//! Each test registers its own emulated device, so they run in parallel.

use std::path::{Path, PathBuf};

use comedi::{
    Aref, Calibration, CalibrationSource, Device, Direction, HardcalReason, InputConverter,
    OutputConverter, Saturated, SubdeviceType, Unit,
};
use comedi_emu::{Board, EmulatedDevice, Fault, Plant};

const AI: u32 = 0;
const AO: u32 = 1;
/// One nominal step of the ±10 V range.
const LSB_10V: f64 = 20.0 / 65535.0;
/// comedilib's "Invalid channel" (`comedi_errno.h`), which libcomedi reports itself.
const COMEDILIB_BADCHAN: i32 = comedi_sys::COMEDI_NOERROR + 4;
/// comedilib's "Invalid subdevice".
const COMEDILIB_BADSUBD: i32 = comedi_sys::COMEDI_NOERROR + 3;

/// Asserts an error's function and errno, showing the whole error when it differs.
fn expect(e: &comedi::Error, function: &str, errno: i32) {
    assert_eq!((e.function(), e.errno()), (function, errno), "{e}");
}

fn fixture_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ni_pcimio_pci-6229_comedi0")
}

fn fixture() -> Calibration {
    Calibration::from_file(fixture_path()).unwrap()
}

fn board() -> (EmulatedDevice, Device) {
    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Device::open(emu.path()).unwrap();
    (emu, dev)
}

/// A tachogenerator on AI channel 3 reading half the voltage of AO channel 0.
struct HalfTach {
    ao0_volts: f64,
}

impl Plant for HalfTach {
    fn write(&mut self, channel: u32, volts: f64) {
        if channel == 0 {
            self.ao0_volts = volts;
        }
    }
    fn read(&mut self, channel: u32, _aref: u32) -> f64 {
        if channel == 3 {
            0.5 * self.ao0_volts
        } else {
            0.0
        }
    }
}

#[test]
fn open_names_and_subdevice_lookup() {
    let (emu, dev) = board();
    assert_eq!(dev.path(), Path::new(emu.path()));
    assert_eq!(dev.driver_name().unwrap(), "ni_pcimio");
    assert_eq!(dev.board_name().unwrap(), "pci-6229");
    assert_eq!(dev.n_subdevices().unwrap(), 14);
    assert_eq!(
        dev.find_subdevice(SubdeviceType::AnalogInput).unwrap(),
        Some(AI)
    );
    assert_eq!(
        dev.find_subdevice(SubdeviceType::AnalogOutput).unwrap(),
        Some(AO)
    );
    assert_eq!(
        dev.find_subdevice(SubdeviceType::DigitalIo).unwrap(),
        Some(2)
    );
    assert_eq!(
        dev.find_subdevice(SubdeviceType::Counter).unwrap(),
        Some(11)
    );
    assert_eq!(dev.find_subdevice(SubdeviceType::Pwm).unwrap(), None);
    assert_eq!(dev.subdevice_type(AI).unwrap(), SubdeviceType::AnalogInput);
    assert_eq!(dev.subdevice_type(3).unwrap(), SubdeviceType::Unused);

    let ai = dev.subdevice_flags(AI).unwrap();
    assert!(ai.readable() && !ai.writable() && ai.soft_calibrated());
    let ao = dev.subdevice_flags(AO).unwrap();
    assert!(ao.writable() && ao.soft_calibrated());
}

#[test]
fn channels_maxdata_and_ranges() {
    let (_emu, dev) = board();
    assert_eq!(dev.n_channels(AI).unwrap(), 32);
    assert_eq!(dev.n_channels(AO).unwrap(), 4);
    assert_eq!(dev.maxdata(AI, 31).unwrap(), 65535);
    assert_eq!(dev.maxdata(AO, 3).unwrap(), 65535);
    // The calibration subdevice's maxdata really is 0: not an error.
    assert_eq!(dev.maxdata(5, 0).unwrap(), 0);
    assert_eq!(dev.n_ranges(AI, 0).unwrap(), 4);
    assert_eq!(dev.n_ranges(AO, 0).unwrap(), 1);

    let expected = [10.0, 5.0, 1.0, 0.2];
    let ranges: Vec<&comedi::Range> = (0..4).map(|r| dev.range(AI, 0, r).unwrap()).collect();
    for (range, max) in ranges.iter().zip(expected) {
        // The kernel gives µV as integers: ±0.2 V is 0.19999999999999998.
        assert!((range.min() + max).abs() < 1e-12 && (range.max() - max).abs() < 1e-12);
        assert_eq!(range.unit(), Unit::Volt);
    }
    let ao = dev.range(AO, 0, 0).unwrap();
    assert_eq!((ao.min(), ao.max()), (-10.0, 10.0));
    assert_eq!(dev.find_range(AI, 0, Unit::Volt, -1.0, 1.0).unwrap(), 2);
    assert_eq!(dev.find_range(AI, 0, Unit::Volt, -0.1, 0.15).unwrap(), 3);
    let e = dev.find_range(AI, 0, Unit::Volt, -20.0, 20.0).unwrap_err();
    expect(&e, "comedi_find_range", libc::EINVAL);
}

#[test]
fn hardcal_is_the_nominal_line() {
    let (_emu, dev) = board();
    let to = dev
        .hardcal_converter(AI, 0, 0, Direction::ToPhysical)
        .unwrap();
    assert_eq!(to.order, 1);
    assert_eq!(to.eval(0.0), -10.0);
    assert!((to.eval(65535.0) - 10.0).abs() < 1e-12);
    let from = dev
        .hardcal_converter(AO, 0, 0, Direction::FromPhysical)
        .unwrap();
    assert!((from.eval(6.0) - 52428.0).abs() < 1e-9);
}

#[test]
fn converters_with_the_fixture_are_softcal() {
    let (_emu, dev) = board();
    let cal = fixture();
    for range in 0..4 {
        let input = InputConverter::new(&dev, Some(&cal), AI, 3, range).unwrap();
        assert_eq!(
            input.source(),
            &CalibrationSource::Softcal {
                path: fixture_path()
            }
        );
        assert_eq!(input.maxdata(), 65535);
        assert_eq!(input.polynomial().order, 3);
    }
    let output = OutputConverter::new(&dev, Some(&cal), AO, 0, 0).unwrap();
    assert!(output.source().is_softcal());
    assert!(
        output
            .source()
            .to_string()
            .contains("ni_pcimio_pci-6229_comedi0")
    );
}

#[test]
fn converters_without_calibration_are_hardcal() {
    let (_emu, dev) = board();
    let input = InputConverter::new(&dev, None, AI, 3, 0).unwrap();
    let hardcal = CalibrationSource::Hardcal {
        reason: HardcalReason::NoCalibrationFile,
    };
    assert_eq!(input.source(), &hardcal);
    let output = OutputConverter::new(&dev, None, AO, 0, 0).unwrap();
    assert_eq!(output.source(), &hardcal);
    assert_eq!(
        output.source().to_string(),
        "nominal (hardcal) conversion: no software calibration (no calibration file)"
    );
}

#[test]
fn a_calibration_without_the_entry_falls_back_to_hardcal() {
    let (_emu, dev) = board();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("range0_only");
    std::fs::write(
        &path,
        "{ driver_name => \"ni_pcimio\", board_name => \"pci-6229\", calibrations => [ \
         { subdevice => 0, channels => [], ranges => [0,], arefs => [], caldacs => [ ], \
         softcal_to_phys => { expansion_origin => 32768, \
         coefficients => [-0.0007,0.000305,], }, }, ], }\n",
    )
    .unwrap();
    let cal = Calibration::from_file(&path).unwrap();
    assert!(
        InputConverter::new(&dev, Some(&cal), AI, 0, 0)
            .unwrap()
            .source()
            .is_softcal()
    );
    let r1 = InputConverter::new(&dev, Some(&cal), AI, 0, 1).unwrap();
    assert_eq!(
        r1.source(),
        &CalibrationSource::Hardcal {
            reason: HardcalReason::NoEntry { path: path.clone() }
        }
    );
    let ao = OutputConverter::new(&dev, Some(&cal), AO, 0, 0).unwrap();
    assert!(!ao.source().is_softcal());
}

#[test]
fn six_volts_hardcal_is_raw_52428_on_the_output() {
    let (emu, dev) = board();
    let output = OutputConverter::new(&dev, None, AO, 0, 0).unwrap();
    let raw = output.to_raw(6.0);
    assert_eq!(raw, 52428);
    dev.data_write(AO, 0, 0, Aref::Ground, raw).unwrap();
    assert_eq!(emu.ao_raw(0), Some(52428));
    assert!((emu.ao_volts(0).unwrap() - 6.0).abs() < LSB_10V);
}

#[test]
fn six_volts_softcal_corrects_the_channel() {
    let (emu, dev) = board();
    let cal = fixture();
    let output = OutputConverter::new(&dev, Some(&cal), AO, 0, 0).unwrap();
    let raw = output.to_raw(6.0);
    // 32765.2 + 6 · 3277.339815 = 52429.24: channel 0's offset and gain, not nominal.
    assert_eq!(raw, 52429);
    dev.data_write(AO, 0, 0, Aref::Ground, raw).unwrap();
    assert_eq!(emu.ao_raw(0), Some(52429));
    // Out of range is clamped, never wrapped, and the kernel accepts it.
    dev.data_write(AO, 0, 0, Aref::Ground, output.to_raw(-12.0))
        .unwrap();
    assert_eq!(emu.ao_raw(0), Some(0));
    dev.data_write(AO, 0, 0, Aref::Ground, output.to_raw(12.0))
        .unwrap();
    assert_eq!(emu.ao_raw(0), Some(65535));
}

#[test]
fn a_plant_voltage_reads_back_through_data_read_and_to_volts() {
    let (emu, dev) = board();
    emu.set_plant(HalfTach { ao0_volts: 0.0 });
    let output = OutputConverter::new(&dev, None, AO, 0, 0).unwrap();
    let input = InputConverter::new(&dev, None, AI, 3, 0).unwrap();
    dev.data_write(AO, 0, 0, Aref::Ground, output.to_raw(6.0))
        .unwrap();
    let raw = dev.data_read(AI, 3, 0, Aref::Diff).unwrap();
    let volts = input.to_volts(raw).unwrap();
    assert!((volts - 3.0).abs() < 1.5 * LSB_10V, "{volts} V");

    // The delayed read sees the same value.
    let raw_delayed = dev.data_read_delayed(AI, 3, 0, Aref::Diff, 10_000).unwrap();
    assert!(raw_delayed.abs_diff(raw) <= 1);

    // With the fixture, the same raw value reads a few counts differently.
    let cal = fixture();
    let soft = InputConverter::new(&dev, Some(&cal), AI, 3, 0).unwrap();
    let soft_volts = soft.to_volts(raw).unwrap();
    let d = (soft_volts - volts).abs();
    assert!(
        d > LSB_10V && d < 0.01,
        "raw {raw}: softcal {soft_volts} V, nominal {volts} V"
    );
}

#[test]
fn over_range_input_is_saturated_never_nan() {
    let (emu, dev) = board();
    let input = InputConverter::new(&dev, None, AI, 5, 0).unwrap();
    emu.set_ai_volts(5, 12.0);
    let raw = dev.data_read(AI, 5, 0, Aref::Ground).unwrap();
    assert_eq!(raw, 65535);
    assert_eq!(input.to_volts(raw), Err(Saturated { raw: 65535 }));
    emu.set_ai_volts(5, -12.0);
    let raw = dev.data_read(AI, 5, 0, Aref::Ground).unwrap();
    assert_eq!(input.to_volts(raw), Err(Saturated { raw: 0 }));
    // 1 V on the ±0.2 V range, with the fixture's calibration too.
    let cal = fixture();
    let narrow = InputConverter::new(&dev, Some(&cal), AI, 5, 3).unwrap();
    emu.set_ai_volts(5, 1.0);
    let raw = dev.data_read(AI, 5, 3, Aref::Ground).unwrap();
    let e = narrow.to_volts(raw).unwrap_err();
    assert_eq!(e, Saturated { raw: 65535 });
    assert!(e.to_string().contains("out of range"));
}

#[test]
fn default_calibration_path_follows_comedi_soft_calibrate() {
    let (_emu, dev) = board();
    let path = dev.default_calibration_path().unwrap();
    // Driver, board, minor number (the emulator's descriptor has minor 0).
    assert_eq!(
        path,
        Path::new("/var/lib/comedi/calibrations/ni_pcimio_pci-6229_comedi0")
    );
    match Calibration::default_for(&dev).unwrap() {
        None => assert!(!path.exists()),
        Some(cal) => assert_eq!(cal.path(), path),
    }
}

#[test]
fn a_calibration_for_another_board_is_refused() {
    let emu = EmulatedDevice::new(Board::pci6229().with_board_name("pci-6221"));
    let dev = Device::open(emu.path()).unwrap();
    assert_eq!(dev.board_name().unwrap(), "pci-6221");
    let cal = fixture();
    let e = InputConverter::new(&dev, Some(&cal), AI, 0, 0).unwrap_err();
    assert_eq!(e.errno(), libc::EINVAL);
    assert!(
        e.message().contains("pci-6229") && e.message().contains("pci-6221"),
        "{e}"
    );
    assert!(e.context().contains("ni_pcimio_pci-6229_comedi0"), "{e}");
    assert!(OutputConverter::new(&dev, Some(&cal), AO, 0, 0).is_err());
    // Without a calibration the other board works, nominally.
    assert!(InputConverter::new(&dev, None, AI, 0, 0).is_ok());
}

#[test]
fn a_missing_device_is_an_error_from_comedi_open() {
    let e = Device::open("/dev/comedi-emu/no-such-device").unwrap_err();
    assert_eq!(e.function(), "comedi_open");
    assert_eq!(e.errno(), libc::ENOENT);
    assert_eq!(e.context(), "/dev/comedi-emu/no-such-device");
    assert_eq!(
        e.to_string(),
        "comedi_open(/dev/comedi-emu/no-such-device): No such file or directory (errno 2)"
    );
    let e = Device::open("/dev/comedi\0").unwrap_err();
    expect(&e, "comedi_open", libc::EINVAL);
}

#[test]
fn out_of_bounds_indices_name_the_function_and_errno() {
    let (emu, dev) = board();
    let path = emu.path();

    // The kernel checks the channel and range of an instruction: EINVAL.
    let e = dev.data_read(AI, 32, 0, Aref::Ground).unwrap_err();
    expect(&e, "comedi_data_read", libc::EINVAL);
    assert_eq!(
        e.context(),
        format!("{path}, subdevice 0, channel 32, range 0, aref ground")
    );
    let e = dev.data_read(AI, 0, 4, Aref::Ground).unwrap_err();
    expect(&e, "comedi_data_read", libc::EINVAL);
    let e = dev.data_write(AO, 0, 0, Aref::Ground, 65536).unwrap_err();
    expect(&e, "comedi_data_write", libc::EINVAL);
    assert!(e.context().ends_with("raw 65536"), "{e}");

    // libcomedi checks channels itself where it knows the count: its own code.
    let e = dev.data_write(AO, 4, 0, Aref::Ground, 0).unwrap_err();
    expect(&e, "comedi_data_write", COMEDILIB_BADCHAN);
    assert_eq!(e.message(), "Invalid channel");
    let e = dev.maxdata(AI, 32).unwrap_err();
    expect(&e, "comedi_get_maxdata", COMEDILIB_BADCHAN);
    assert_eq!(e.context(), format!("{path}, subdevice 0, channel 32"));
    let e = dev.n_channels(14).unwrap_err();
    expect(&e, "comedi_get_n_channels", COMEDILIB_BADSUBD);
    let e = dev.subdevice_type(99).unwrap_err();
    expect(&e, "comedi_get_subdevice_type", COMEDILIB_BADSUBD);

    // A range past the table: libcomedi sets no errno, the wrapper reports EINVAL.
    let e = dev.range(AI, 0, 4).unwrap_err();
    expect(&e, "comedi_get_range", libc::EINVAL);
    assert_eq!(
        e.context(),
        format!("{path}, subdevice 0, channel 0, range 4")
    );
    let e = dev.range(AI, 40, 0).unwrap_err();
    expect(&e, "comedi_get_range", COMEDILIB_BADCHAN);
    let e = dev
        .hardcal_converter(AO, 0, 1, Direction::FromPhysical)
        .unwrap_err();
    expect(&e, "comedi_get_hardcal_converter", libc::EINVAL);
    let e = InputConverter::new(&dev, None, AI, 0, 7).unwrap_err();
    expect(&e, "comedi_get_range", libc::EINVAL);
    assert!(OutputConverter::new(&dev, None, AO, 9, 0).is_err());
}

#[test]
fn an_injected_read_error_is_eio_from_comedi_data_read() {
    let (emu, dev) = board();
    emu.inject(Fault::ReadError(libc::EIO));
    let e = dev.data_read(AI, 3, 0, Aref::Diff).unwrap_err();
    assert_eq!(e.function(), "comedi_data_read");
    assert_eq!(e.errno(), 5);
    assert_eq!(
        e.to_string(),
        format!(
            "comedi_data_read({}, subdevice 0, channel 3, range 0, aref diff): \
             Input/output error (errno 5)",
            emu.path()
        )
    );
    // Once only.
    dev.data_read(AI, 3, 0, Aref::Diff).unwrap();

    emu.inject(Fault::ReadError(libc::EIO));
    let e = dev
        .data_read_delayed(AI, 3, 0, Aref::Diff, 1000)
        .unwrap_err();
    expect(&e, "comedi_data_read_delayed", 5);
}

#[test]
fn an_injected_write_error_keeps_the_output() {
    let (emu, dev) = board();
    dev.data_write(AO, 1, 0, Aref::Ground, 40000).unwrap();
    emu.inject(Fault::WriteError(libc::EIO));
    let e = dev.data_write(AO, 1, 0, Aref::Ground, 50000).unwrap_err();
    expect(&e, "comedi_data_write", libc::EIO);
    assert_eq!(emu.ao_raw(1), Some(40000));
}

#[test]
fn a_busy_subdevice_is_ebusy() {
    let (emu, dev) = board();
    emu.inject(Fault::Busy);
    let e = dev.data_read(AI, 0, 0, Aref::Ground).unwrap_err();
    expect(&e, "comedi_data_read", libc::EBUSY);
    assert_eq!(e.message(), "Device or resource busy");
    let e = dev.data_write(AO, 0, 0, Aref::Ground, 0).unwrap_err();
    expect(&e, "comedi_data_write", libc::EBUSY);
    emu.clear_faults();
    dev.data_read(AI, 0, 0, Aref::Ground).unwrap();
}

#[test]
fn a_gone_device_is_enodev() {
    let (emu, dev) = board();
    emu.inject(Fault::Gone);
    let e = dev.data_read(AI, 0, 0, Aref::Ground).unwrap_err();
    expect(&e, "comedi_data_read", libc::ENODEV);
    let e = dev.data_write(AO, 0, 0, Aref::Ground, 0).unwrap_err();
    expect(&e, "comedi_data_write", libc::ENODEV);
    let e = dev.subdevice_flags(AI).unwrap_err();
    expect(&e, "comedi_get_subdevice_flags", libc::ENODEV);
    let e = Device::open(emu.path()).unwrap_err();
    expect(&e, "comedi_open", libc::ENODEV);
    emu.clear_faults();
    dev.data_read(AI, 0, 0, Aref::Ground).unwrap();
}

#[test]
fn devices_move_between_threads_and_close_on_drop() {
    let (emu, dev) = board();
    let raw = std::thread::spawn(move || {
        let raw = dev.data_read(AI, 0, 0, Aref::Ground).unwrap();
        drop(dev);
        raw
    })
    .join()
    .unwrap();
    assert!(raw.abs_diff(32768) <= 1, "0 V reads mid-scale: {raw}");
    let c = emu.counters();
    assert_eq!((c.opens, c.closes), (1, 1));
}
