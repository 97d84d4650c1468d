//! The real-time path allocates nothing: `InputConverter::to_volts` and
//! `OutputConverter::to_raw` run under a counting global allocator (counting only on
//! the test's own thread) with zero allocations.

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
