//! The real-time path allocates nothing: `InputConverter::to_volts` and
//! `OutputConverter::to_raw`, and a failed `data_read` or `data_write` (the error a
//! loop meets at a tick), run under a counting global allocator (counting only on the
//! test's own thread) with zero allocations.

use std::path::Path;

use comedi::{Calibration, Device, InputConverter, OutputConverter};
use comedi_emu::{Board, EmulatedDevice};
use motorlab_testkit::{Count, CountingAllocator, heap_calls_in};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn conversions_do_not_allocate() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Device::open(emu.path()).unwrap();
    let cal = Calibration::from_file(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ni_pcimio_pci-6229_comedi0"),
    )
    .unwrap();
    let inputs: Vec<InputConverter> = (0..4)
        .map(|range| InputConverter::new(&dev, Some(&cal), 0, 3, range).unwrap())
        .chain(std::iter::once(
            InputConverter::new(&dev, None, 0, 3, 0).unwrap(),
        ))
        .collect();
    let outputs = [
        OutputConverter::new(&dev, Some(&cal), 1, 0, 0).unwrap(),
        OutputConverter::new(&dev, None, 1, 0, 0).unwrap(),
    ];

    let mut sink = 0.0;
    let allocations = heap_calls_in(Count::HeapCalls, || {
        for raw in (0..=65535u32).step_by(3) {
            for input in &inputs {
                // Saturated samples (raw 0, 65535) take the error path: no allocation either.
                sink += input.to_volts(raw).unwrap_or(0.0);
            }
            let volts = -12.0 + 24.0 * f64::from(raw) / 65535.0;
            for output in &outputs {
                sink += f64::from(output.to_raw(volts));
            }
        }
        for output in &outputs {
            sink += f64::from(output.to_raw(f64::NAN) + output.to_raw(f64::INFINITY));
        }
    });

    assert!(sink.is_finite());
    assert_eq!(allocations, 0);
}

// A failed sample transfer is a real-time loop's error path: its error keeps the
// context as fields and the errno, and says it in words only when displayed.
#[test]
fn failed_transfers_do_not_allocate() {
    use comedi::Aref;
    use comedi_emu::Fault;

    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Device::open(emu.path()).unwrap();
    let mut errors = Vec::with_capacity(4);
    let mut allocations = 0;
    let mut measure = |fault: Option<Fault>, call: &dyn Fn() -> comedi::Error| {
        if let Some(fault) = fault {
            emu.inject(fault);
        }
        let mut error = None;
        allocations += heap_calls_in(Count::HeapCalls, || error = Some(call()));
        errors.push(error.unwrap());
    };
    measure(Some(Fault::ReadError(libc::EIO)), &|| {
        dev.data_read(0, 3, 0, Aref::Diff).unwrap_err()
    });
    measure(Some(Fault::ReadError(libc::EIO)), &|| {
        dev.data_read_delayed(0, 3, 0, Aref::Diff, 1000)
            .unwrap_err()
    });
    measure(Some(Fault::WriteError(libc::EIO)), &|| {
        dev.data_write(1, 0, 0, Aref::Ground, 32768).unwrap_err()
    });
    // Not injected: the kernel's own check of the subdevice's type.
    measure(None, &|| {
        dev.data_write(0, 0, 0, Aref::Ground, 32768).unwrap_err()
    });
    assert_eq!(allocations, 0);
    let path = emu.path();
    assert_eq!(
        errors[0].to_string(),
        format!(
            "comedi_data_read({path}, subdevice 0, channel 3, range 0, aref diff): \
             Input/output error (errno 5)"
        )
    );
    assert_eq!(errors[0].message(), "Input/output error");
    assert_eq!(
        errors[1].context(),
        format!("{path}, subdevice 0, channel 3, range 0, aref diff")
    );
    assert_eq!(errors[1].function(), "comedi_data_read_delayed");
    assert_eq!(
        errors[2].to_string(),
        format!(
            "comedi_data_write({path}, subdevice 1, channel 0, range 0, aref ground, raw 32768): \
             Input/output error (errno 5)"
        )
    );
    assert_ne!(errors[3].errno(), 0, "{}", errors[3]);
}
