//! The real-time path allocates nothing: `InputConverter::to_volts` and
//! `OutputConverter::to_raw` run under a counting global allocator (counting only on
//! the test's own thread) with zero allocations.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use comedi::{Calibration, Device, InputConverter, OutputConverter};
use comedi_emu::{Board, EmulatedDevice};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if COUNTING.with(Cell::get) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards every call unchanged to the system allocator; the bookkeeping
// touches only an atomic and a const-initialised thread-local (no allocation).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract is passed through.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract is passed through.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: the caller's contract is passed through.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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

    COUNTING.with(|c| c.set(true));
    let mut sink = 0.0;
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
    COUNTING.with(|c| c.set(false));

    assert!(sink.is_finite());
    assert_eq!(ALLOCATIONS.load(Ordering::Relaxed), 0);
}
