//! The cost of one control-loop I/O round trip through the real libcomedi into the
//! emulator: `comedi_data_write` of AO0 then `comedi_data_read` of AI0, with a plant
//! (AI0 = 0.5 · AO0) behind the card. That is two libcomedi calls and two interposed
//! `ioctl`s answered in user space, so it measures libcomedi plus the emulator, not
//! the ~8–15 µs a real M-series AI read costs in the kernel.
//!
//! Peers in the same run, for context: one real system call of similar shape, an
//! `ioctl(FIONREAD)` on a pipe (through the interposer's pass-through, as every
//! `ioctl` in a test binary) and a 4-byte `read` of `/dev/zero` (not interposed).
//!
//! Run: `cargo bench -p comedi-emu --bench roundtrip -- --warm-up-time 1 --measurement-time 3`

use std::ffi::CString;
use std::hint::black_box;

use comedi_emu::{Board, EmulatedDevice, Plant};
use comedi_sys::{
    AREF_DIFF, AREF_GROUND, comedi_close, comedi_data_read, comedi_data_write, comedi_open,
};
use criterion::{Criterion, criterion_group, criterion_main};

/// AI0 reads half of what AO0 was set to.
struct Gain {
    ao0: f64,
}

impl Plant for Gain {
    fn write(&mut self, channel: u32, volts: f64) {
        if channel == 0 {
            self.ao0 = volts;
        }
    }
    fn read(&mut self, _channel: u32, _aref: u32) -> f64 {
        0.5 * self.ao0
    }
}

fn roundtrip(c: &mut Criterion) {
    let emu = EmulatedDevice::new(Board::pci6229());
    emu.set_plant(Gain { ao0: 0.0 });
    let path = CString::new(emu.path()).unwrap();
    // SAFETY: NUL-terminated path.
    let dev = unsafe { comedi_open(path.as_ptr()) };
    assert!(!dev.is_null(), "comedi_open of the emulated device");

    let mut group = c.benchmark_group("roundtrip");
    let mut raw_out = 40000u32;
    group.bench_function("libcomedi_emu/write_ao0+read_ai0", |b| {
        b.iter(|| {
            raw_out = if raw_out == 40000 { 40001 } else { 40000 };
            let mut raw_in = 0u32;
            // SAFETY: valid device for the whole benchmark; `raw_in` is writable.
            let (w, r) = unsafe {
                (
                    comedi_data_write(dev, 1, 0, 0, AREF_GROUND, black_box(raw_out)),
                    comedi_data_read(dev, 0, 0, 0, AREF_DIFF, &mut raw_in),
                )
            };
            assert!(w == 1 && r == 1);
            black_box(raw_in)
        })
    });
    group.bench_function("libcomedi_emu/read_ai0", |b| {
        b.iter(|| {
            let mut raw_in = 0u32;
            // SAFETY: as above.
            let r = unsafe { comedi_data_read(dev, 0, 0, 0, AREF_DIFF, &mut raw_in) };
            assert_eq!(r, 1);
            black_box(raw_in)
        })
    });

    let mut fds = [0; 2];
    // SAFETY: writable array of two fds.
    assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
    group.bench_function("syscall/ioctl_fionread_pipe", |b| {
        b.iter(|| {
            let mut n: libc::c_int = 0;
            // SAFETY: FIONREAD writes one int to a valid pointer.
            let r = unsafe { libc::ioctl(fds[0], libc::FIONREAD, &mut n) };
            assert_eq!(r, 0);
            black_box(n)
        })
    });
    let zero = std::fs::File::open("/dev/zero").unwrap();
    let zfd = std::os::fd::AsRawFd::as_raw_fd(&zero);
    group.bench_function("syscall/read_4B_dev_zero", |b| {
        b.iter(|| {
            let mut buf = [0u8; 4];
            // SAFETY: valid fd, 4-byte writable buffer.
            let r = unsafe { libc::read(zfd, buf.as_mut_ptr().cast(), 4) };
            assert_eq!(r, 4);
            black_box(buf)
        })
    });
    group.finish();

    // SAFETY: from comedi_open, closed once; fds from pipe.
    unsafe {
        comedi_close(dev);
        libc::close(fds[0]);
        libc::close(fds[1]);
    }
}

criterion_group!(benches, roundtrip);
criterion_main!(benches);
