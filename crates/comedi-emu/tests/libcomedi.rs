//! The unmodified system libcomedi against the emulated PCI-6229, through the raw
//! `comedi-sys` calls: what `comedi_open` learns, conversions, the plant loop, and
//! every error path. libcomedi's errno is thread-local: each check reads
//! `comedi_errno()` on the calling thread right after the failing call.

use std::ffi::{CStr, CString};
use std::sync::{Arc, Mutex};

use comedi_emu::{Board, EmulatedDevice, Fault, Plant};
use comedi_sys::*;

const AI: u32 = 0;
const AO: u32 = 1;
const DIO: u32 = 2;

/// An open libcomedi device, closed on drop.
struct Dev(*mut comedi_t);

impl Dev {
    fn open(path: &str) -> Result<Dev, i32> {
        let c = CString::new(path).unwrap();
        // SAFETY: NUL-terminated path.
        let it = unsafe { comedi_open(c.as_ptr()) };
        if it.is_null() {
            Err(errno())
        } else {
            Ok(Dev(it))
        }
    }

    fn close(mut self) -> i32 {
        let it = std::mem::replace(&mut self.0, std::ptr::null_mut());
        // SAFETY: `it` came from comedi_open and is closed once (Drop sees NULL).
        unsafe { comedi_close(it) }
    }

    fn fileno(&self) -> i32 {
        // SAFETY: valid device.
        unsafe { comedi_fileno(self.0) }
    }

    fn read(&self, subd: u32, chan: u32, range: u32, aref: u32) -> Result<u32, i32> {
        let mut raw = 0;
        // SAFETY: valid device, `raw` is writable.
        let r = unsafe { comedi_data_read(self.0, subd, chan, range, aref, &mut raw) };
        if r < 0 { Err(errno()) } else { Ok(raw) }
    }

    fn read_delayed(&self, chan: u32, range: u32, ns: u32) -> Result<(i32, u32), i32> {
        let mut raw = 0;
        // SAFETY: valid device, `raw` is writable.
        let r =
            unsafe { comedi_data_read_delayed(self.0, AI, chan, range, AREF_DIFF, &mut raw, ns) };
        if r < 0 { Err(errno()) } else { Ok((r, raw)) }
    }

    fn write(&self, subd: u32, chan: u32, range: u32, raw: u32) -> Result<i32, i32> {
        // SAFETY: valid device.
        let r = unsafe { comedi_data_write(self.0, subd, chan, range, AREF_GROUND, raw) };
        if r < 0 { Err(errno()) } else { Ok(r) }
    }

    fn range(&self, subd: u32, chan: u32, range: u32) -> *mut comedi_range {
        // SAFETY: valid device; the range is owned by it.
        unsafe { comedi_get_range(self.0, subd, chan, range) }
    }

    fn range_of(&self, subd: u32, range: u32) -> comedi_range {
        let r = self.range(subd, 0, range);
        assert!(!r.is_null(), "range {range} of subdevice {subd}");
        // SAFETY: non-null range owned by the open device.
        unsafe { *r }
    }

    fn insn(&self, insn: u32, subdev: u32, chanspec: u32, data: &mut [u32]) -> Result<i32, i32> {
        let mut i = comedi_insn {
            insn,
            n: data.len() as u32,
            data: data.as_mut_ptr(),
            subdev,
            chanspec,
            unused: [0; 3],
        };
        // SAFETY: valid device; `data` holds `n` samples.
        let r = unsafe { comedi_do_insn(self.0, &mut i) };
        if r < 0 { Err(errno()) } else { Ok(r) }
    }

    fn raw_ioctl(&self, request: u32, arg: usize) -> Result<i32, i32> {
        // SAFETY: an integer-argument request on the device's descriptor.
        let r = unsafe { libc::ioctl(self.fileno(), request as libc::c_ulong, arg) };
        if r < 0 { Err(last_os_errno()) } else { Ok(r) }
    }
}

impl Drop for Dev {
    fn drop(&mut self) {
        if !self.0.is_null() {
            // SAFETY: from comedi_open, closed once.
            unsafe { comedi_close(self.0) };
        }
    }
}

fn errno() -> i32 {
    // SAFETY: no arguments; thread-local read.
    unsafe { comedi_errno() }
}

fn last_os_errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap()
}

fn to_phys(raw: u32, rng: *mut comedi_range) -> f64 {
    // SAFETY: `rng` is a valid range from an open device.
    unsafe { comedi_to_phys(raw, rng, 65535) }
}

/// Every AO write the plant saw: (channel, volts).
type Seen = Arc<Mutex<Vec<(u32, f64)>>>;

/// AI channel `c` reads `gain · AO channel c`; records every AO write.
struct Gain {
    gain: f64,
    ao: [f64; 4],
    seen: Seen,
}

impl Gain {
    fn new(gain: f64) -> (Gain, Seen) {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let g = Gain {
            gain,
            ao: [0.0; 4],
            seen: Arc::clone(&seen),
        };
        (g, seen)
    }
}

impl Plant for Gain {
    fn write(&mut self, channel: u32, volts: f64) {
        self.ao[channel as usize] = volts;
        self.seen.lock().unwrap().push((channel, volts));
    }
    fn read(&mut self, channel: u32, _aref: u32) -> f64 {
        self.gain * self.ao.get(channel as usize).copied().unwrap_or(0.0)
    }
}

#[test]
fn the_symbols_are_interposed() {
    let _dev = EmulatedDevice::new(Board::pci6229());
    assert!(comedi_emu::interposition_active());
    // libc's definitions are still there, behind ours.
    for name in [c"open", c"close", c"ioctl"] {
        // SAFETY: NUL-terminated names, pseudo-handles.
        let (ours, next) = unsafe {
            (
                libc::dlsym(libc::RTLD_DEFAULT, name.as_ptr()),
                libc::dlsym(libc::RTLD_NEXT, name.as_ptr()),
            )
        };
        assert!(
            !ours.is_null() && !next.is_null() && ours != next,
            "{name:?}"
        );
    }
}

#[test]
fn open_describes_a_pci_6229() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Dev::open(emu.path()).expect("comedi_open of the emulated path");
    let it = dev.0;
    // SAFETY: valid device throughout; returned strings are owned by it.
    unsafe {
        assert_eq!(
            CStr::from_ptr(comedi_get_driver_name(it)).to_str(),
            Ok("ni_pcimio")
        );
        assert_eq!(
            CStr::from_ptr(comedi_get_board_name(it)).to_str(),
            Ok("pci-6229")
        );
        assert_eq!(comedi_get_n_subdevices(it), 14);
        assert!(comedi_get_version_code(it) >= 0x074c);
        assert_eq!(comedi_find_subdevice_by_type(it, COMEDI_SUBD_AI, 0), 0);
        assert_eq!(comedi_find_subdevice_by_type(it, COMEDI_SUBD_AO, 0), 1);
        assert_eq!(comedi_find_subdevice_by_type(it, COMEDI_SUBD_DIO, 0), 2);
        let types: Vec<i32> = (0..14).map(|s| comedi_get_subdevice_type(it, s)).collect();
        assert_eq!(types, [1, 2, 5, 0, 0, 9, 8, 5, 0, 11, 5, 6, 6, 6]);
        assert_eq!(comedi_get_n_channels(it, AI), 32);
        assert_eq!(comedi_get_n_channels(it, AO), 4);
        assert_eq!(comedi_get_n_channels(it, DIO), 32);
        assert_eq!(comedi_get_maxdata(it, AI, 0), 65535);
        assert_eq!(comedi_get_maxdata(it, AO, 0), 65535);
        assert_eq!(comedi_get_n_ranges(it, AI, 0), 4);
        assert_eq!(comedi_get_n_ranges(it, AO, 0), 1);
        let ai_flags = comedi_get_subdevice_flags(it, AI) as u32;
        let want = SDF_READABLE | SDF_GROUND | SDF_COMMON | SDF_DIFF | SDF_SOFT_CALIBRATED;
        assert_eq!(ai_flags & want, want);
        assert_eq!(
            ai_flags & (SDF_CMD | SDF_CMD_READ | SDF_LSAMPL | SDF_BUSY),
            0
        );
        let ao_flags = comedi_get_subdevice_flags(it, AO) as u32;
        assert_eq!(
            ao_flags & (SDF_WRITABLE | SDF_SOFT_CALIBRATED),
            SDF_WRITABLE | SDF_SOFT_CALIBRATED
        );
        // the kernel does not check the aref: a tachogenerator on AREF_DIFF
        assert_eq!(comedi_find_range(it, AI, 0, UNIT_volt, -1.0, 1.0), 2);
    }
    for (i, v) in [10.0, 5.0, 1.0, 0.2].into_iter().enumerate() {
        let r = dev.range_of(AI, i as u32);
        assert!(
            (r.min + v).abs() < 1e-12 && (r.max - v).abs() < 1e-12,
            "AI range {i}"
        );
        assert_eq!(r.unit & 0xff, UNIT_volt);
    }
    assert!(dev.range(AI, 0, 4).is_null());
    let ao = dev.range_of(AO, 0);
    assert_eq!((ao.min, ao.max, ao.unit & 0xff), (-10.0, 10.0, UNIT_volt));
    // a real descriptor stands behind it
    // SAFETY: a zeroed stat is a valid out-buffer.
    let mut st: libc::stat = unsafe { std::mem::zeroed() };
    // SAFETY: valid fd, writable buffer.
    assert_eq!(unsafe { libc::fstat(dev.fileno(), &mut st) }, 0);
    assert_eq!(dev.close(), 0);
    assert_eq!(emu.counters().opens, 1);
    assert_eq!(emu.counters().closes, 1);
}

#[test]
fn six_volts_out_half_of_it_in() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let (plant, seen) = Gain::new(0.5);
    emu.set_plant(plant);
    let dev = Dev::open(emu.path()).unwrap();
    let ao_range = dev.range(AO, 0, 0);
    // SAFETY: a valid range of the open device.
    let raw = unsafe { comedi_from_phys(6.0, ao_range, 65535) };
    assert_eq!(raw, 52428);
    assert_eq!(emu.ao_raw(0), None);
    assert_eq!(dev.write(AO, 0, 0, raw), Ok(1));
    assert_eq!(emu.ao_raw(0), Some(52428));
    assert!((emu.ao_volts(0).unwrap() - 6.0).abs() < 1e-3);
    let seen = seen.lock().unwrap().clone();
    assert_eq!(seen.len(), 1);
    assert_eq!(seen[0].0, 0);
    assert!((seen[0].1 - 6.0).abs() < 1e-3);

    // 3 V on ±10 V: round(13/20 · 65535)
    assert_eq!(dev.read(AI, 0, 0, AREF_DIFF), Ok(42598));
    // 3 V on ±5 V: round(8/10 · 65535)
    assert_eq!(dev.read(AI, 0, 1, AREF_DIFF), Ok(52428));
    assert_eq!(dev.read_delayed(0, 0, 20_000), Ok((3, 42598)));
    let c = emu.counters();
    assert_eq!((c.reads, c.writes), (3, 1));
    // AO readback (INSN_READ on AO) gives the last value, as the kernel's readback
    assert_eq!(dev.read(AO, 0, 0, AREF_GROUND), Ok(52428));
}

#[test]
fn an_input_beyond_the_range_saturates_and_to_phys_gives_nan() {
    let emu = EmulatedDevice::new(Board::pci6229());
    emu.set_ai_volts(3, 12.0);
    emu.set_ai_volts(4, -1.5);
    let dev = Dev::open(emu.path()).unwrap();
    assert_eq!(dev.read(AI, 3, 0, AREF_GROUND), Ok(65535));
    assert!(to_phys(65535, dev.range(AI, 3, 0)).is_nan());
    // -1.5 V on ±1 V reads raw 0: NaN too
    assert_eq!(dev.read(AI, 4, 2, AREF_GROUND), Ok(0));
    assert!(to_phys(0, dev.range(AI, 4, 2)).is_nan());
    // unset channels read 0 V
    assert_eq!(dev.read(AI, 5, 0, AREF_GROUND), Ok(32768));
}

#[test]
fn bad_channels_ranges_and_data_are_einval() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Dev::open(emu.path()).unwrap();
    assert_eq!(dev.read(AI, 32, 0, AREF_GROUND), Err(libc::EINVAL));
    assert_eq!(dev.read(AI, 0, 4, AREF_GROUND), Err(libc::EINVAL));
    assert_eq!(dev.read(AO, 0, 1, AREF_GROUND), Err(libc::EINVAL));
    assert_eq!(dev.write(AO, 0, 0, 65536), Err(libc::EINVAL));
    assert_eq!(emu.ao_raw(0), None);
    // INSN_WRITE on the AI subdevice: the kernel's insn_inval
    assert_eq!(dev.write(AI, 0, 0, 100), Err(libc::EINVAL));
    // a subdevice past the table never reaches the kernel: libcomedi refuses it
    assert!(dev.read(14, 0, 0, AREF_GROUND).is_err());
    // the kernel's own check, through a raw instruction
    let mut d = [0u32; 1];
    assert_eq!(dev.insn(INSN_READ, 14, 0, &mut d), Err(libc::EINVAL));
    // INSN_WAIT must be below 100 µs, INSN_GTOD needs n = 2
    assert_eq!(dev.read_delayed(0, 0, 100_000), Err(libc::EINVAL));
    assert_eq!(dev.insn(INSN_GTOD, 0, 0, &mut [0u32; 1]), Err(libc::EINVAL));
    let mut tod = [0u32; 2];
    assert_eq!(dev.insn(INSN_GTOD, 0, 0, &mut tod), Ok(2));
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs();
    assert!(u64::from(tod[0]).abs_diff(now) <= 2);
    assert!(tod[1] < 1_000_000);
    let c = emu.counters();
    assert_eq!((c.reads, c.writes), (0, 0));
}

#[test]
fn unused_subdevices_are_eio() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Dev::open(emu.path()).unwrap();
    for subd in [3, 4, 8] {
        assert_eq!(
            dev.read(subd, 0, 0, AREF_GROUND),
            Err(libc::EIO),
            "subdevice {subd}"
        );
    }
}

#[test]
fn a_read_error_fails_exactly_the_next_read() {
    let emu = EmulatedDevice::new(Board::pci6229());
    emu.set_ai_volts(0, 1.0);
    let dev = Dev::open(emu.path()).unwrap();
    emu.inject(Fault::ReadError(libc::EIO));
    // writes are unaffected
    assert_eq!(dev.write(AO, 0, 0, 40000), Ok(1));
    assert_eq!(dev.read(AI, 0, 0, AREF_GROUND), Err(libc::EIO));
    let ok = dev.read(AI, 0, 0, AREF_GROUND).unwrap();
    assert_eq!(ok, 36044); // round(11/20 · 65535)
    assert_eq!(dev.read(AI, 0, 0, AREF_GROUND), Ok(ok));
    assert_eq!(emu.counters().reads, 2);
}

#[test]
fn a_write_error_fails_exactly_the_next_write() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Dev::open(emu.path()).unwrap();
    assert_eq!(dev.write(AO, 1, 0, 1000), Ok(1));
    emu.inject(Fault::WriteError(libc::ETIMEDOUT));
    assert_eq!(dev.write(AO, 1, 0, 2000), Err(libc::ETIMEDOUT));
    assert_eq!(emu.ao_raw(1), Some(1000));
    assert_eq!(dev.write(AO, 1, 0, 3000), Ok(1));
    assert_eq!(emu.ao_raw(1), Some(3000));
    assert_eq!(emu.counters().writes, 2);
}

#[test]
fn busy_is_ebusy_until_cleared() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Dev::open(emu.path()).unwrap();
    emu.inject(Fault::Busy);
    assert_eq!(dev.read(AI, 0, 0, AREF_GROUND), Err(libc::EBUSY));
    assert_eq!(dev.write(AO, 0, 0, 1), Err(libc::EBUSY));
    // SAFETY: valid device.
    let flags = unsafe { comedi_get_subdevice_flags(dev.0, AI) } as u32;
    assert_ne!(flags & SDF_BUSY, 0);
    assert_eq!(dev.raw_ioctl(COMEDI_LOCK, AI as usize), Err(libc::EBUSY));
    // other subdevices are free
    assert!(dev.read(DIO, 0, 0, AREF_GROUND).is_ok());
    emu.clear_faults();
    assert!(dev.read(AI, 0, 0, AREF_GROUND).is_ok());
    assert_eq!(dev.write(AO, 0, 0, 1), Ok(1));
}

#[test]
fn gone_is_enodev_for_reads_and_opens() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Dev::open(emu.path()).unwrap();
    emu.inject(Fault::Gone);
    assert_eq!(dev.read(AI, 0, 0, AREF_GROUND), Err(libc::ENODEV));
    assert_eq!(dev.write(AO, 0, 0, 1), Err(libc::ENODEV));
    assert_eq!(Dev::open(emu.path()).err(), Some(libc::ENODEV));
    emu.clear_faults();
    assert!(dev.read(AI, 0, 0, AREF_GROUND).is_ok());
    assert!(Dev::open(emu.path()).is_ok());
    assert_eq!(emu.counters().opens, 2);
}

#[test]
fn a_dropped_device_leaves_enodev_behind_and_its_path_unknown() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let path = emu.path().to_owned();
    let dev = Dev::open(&path).unwrap();
    drop(emu);
    assert_eq!(dev.read(AI, 0, 0, AREF_GROUND), Err(libc::ENODEV));
    assert_eq!(dev.close(), 0);
    assert_eq!(Dev::open(&path).err(), Some(libc::ENOENT));
}

#[test]
fn a_path_never_registered_does_not_open() {
    let _emu = EmulatedDevice::new(Board::pci6229());
    assert_eq!(
        Dev::open("/dev/comedi-emu/never-registered").err(),
        Some(libc::ENOENT)
    );
}

#[test]
fn another_board_name_is_reported() {
    let emu = EmulatedDevice::new(Board::pci6229().with_board_name("pci-6221"));
    let dev = Dev::open(emu.path()).unwrap();
    // SAFETY: valid device, string owned by it.
    let name = unsafe { CStr::from_ptr(comedi_get_board_name(dev.0)) };
    assert_eq!(name.to_str(), Ok("pci-6221"));
}

#[test]
fn locks_are_per_open_file() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let a = Dev::open(emu.path()).unwrap();
    let b = Dev::open(emu.path()).unwrap();
    assert_eq!(a.raw_ioctl(COMEDI_LOCK, AI as usize), Ok(0));
    assert_eq!(b.read(AI, 0, 0, AREF_GROUND), Err(libc::EACCES));
    assert_eq!(b.raw_ioctl(COMEDI_LOCK, AI as usize), Err(libc::EBUSY));
    assert_eq!(b.raw_ioctl(COMEDI_UNLOCK, AI as usize), Err(libc::EACCES));
    assert!(a.read(AI, 0, 0, AREF_GROUND).is_ok());
    // closing the owner releases its locks, as the kernel's release does
    assert_eq!(a.close(), 0);
    assert!(b.read(AI, 0, 0, AREF_GROUND).is_ok());
    assert_eq!(b.raw_ioctl(COMEDI_LOCK, 99), Err(libc::EINVAL));
    assert_eq!(b.raw_ioctl(COMEDI_POLL, AI as usize), Ok(0));
    assert_eq!(b.raw_ioctl(COMEDI_CANCEL, AI as usize), Err(libc::EINVAL));
    // an ioctl Comedi does not know
    assert_eq!(b.raw_ioctl(0x64ff, 0), Err(libc::ENOTTY));
    assert_eq!(emu.counters().closes, 1);
}

#[test]
fn digital_lines_are_well_formed() {
    const INSN_CONFIG: u32 = 0x0c00_0003;
    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Dev::open(emu.path()).unwrap();
    // lines start as inputs: nothing drives them
    let mut d = [0xff, 0x5a];
    assert_eq!(dev.insn(INSN_BITS, DIO, 0, &mut d), Ok(2));
    assert_eq!(d, [0xff, 0]);
    for line in 0..8 {
        assert_eq!(dev.insn(INSN_CONFIG, DIO, line, &mut [1]), Ok(1)); // DIO_OUTPUT
    }
    let mut q = [28, 0]; // DIO_QUERY
    assert_eq!(dev.insn(INSN_CONFIG, DIO, 3, &mut q), Ok(2));
    assert_eq!(q[1], 1);
    let mut d = [0xff, 0x5a];
    assert_eq!(dev.insn(INSN_BITS, DIO, 0, &mut d), Ok(2));
    assert_eq!(d, [0xff, 0x5a]);
    assert_eq!(dev.read(DIO, 1, 0, AREF_GROUND), Ok(1));
    assert_eq!(dev.read(DIO, 0, 0, AREF_GROUND), Ok(0));
    // INSN_BITS needs exactly two words
    assert_eq!(dev.insn(INSN_BITS, DIO, 0, &mut [0; 3]), Err(libc::EINVAL));
    // the AI subdevice has no insn_bits
    assert_eq!(dev.insn(INSN_BITS, AI, 0, &mut [0; 2]), Err(libc::EINVAL));
}

#[test]
fn other_files_still_work_through_the_interposer() {
    let _emu = EmulatedDevice::new(Board::pci6229());
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("plain.txt");
    std::fs::write(&file, b"plain").unwrap();
    assert_eq!(std::fs::read(&file).unwrap(), b"plain");
    let c = CString::new(file.to_str().unwrap()).unwrap();
    // SAFETY: NUL-terminated path; plain flags.
    let fd = unsafe { libc::open(c.as_ptr(), libc::O_RDONLY) };
    assert!(fd >= 0);
    let mut buf = [0u8; 8];
    // SAFETY: valid fd and buffer.
    let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
    assert_eq!(&buf[..n as usize], b"plain");
    // SAFETY: fd from open, closed once.
    assert_eq!(unsafe { libc::close(fd) }, 0);
    // creating a file passes the mode through
    let made = CString::new(dir.path().join("made").to_str().unwrap()).unwrap();
    // SAFETY: NUL-terminated path; O_CREAT with a mode.
    let fd = unsafe {
        libc::open(
            made.as_ptr(),
            libc::O_CREAT | libc::O_WRONLY,
            0o600 as libc::c_uint,
        )
    };
    assert!(fd >= 0);
    // SAFETY: fd from open.
    unsafe { libc::close(fd) };
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(dir.path().join("made"))
        .unwrap()
        .permissions()
        .mode();
    assert_eq!(mode & 0o777, 0o600);
    // a missing file fails as usual
    // SAFETY: NUL-terminated path.
    let missing = unsafe { libc::open(c"/nonexistent/x".as_ptr(), libc::O_RDONLY) };
    assert_eq!(missing, -1);
    assert_eq!(last_os_errno(), libc::ENOENT);

    // ioctl on an ordinary descriptor: FIONREAD on a pipe
    let mut fds = [0; 2];
    // SAFETY: writable array of two fds.
    assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
    // SAFETY: valid fd and buffer.
    assert_eq!(unsafe { libc::write(fds[1], b"abc".as_ptr().cast(), 3) }, 3);
    let mut avail: libc::c_int = 0;
    // SAFETY: FIONREAD writes one int.
    let r = unsafe { libc::ioctl(fds[0], libc::FIONREAD, &mut avail) };
    assert_eq!(r, 0);
    assert_eq!(avail, 3);
    // and an ioctl a pipe does not know fails with the kernel's errno
    // SAFETY: TCGETS on a pipe only fails; the buffer is large enough.
    let mut tio: libc::termios = unsafe { std::mem::zeroed() };
    // SAFETY: as above.
    assert_eq!(unsafe { libc::ioctl(fds[0], libc::TCGETS, &mut tio) }, -1);
    assert_eq!(last_os_errno(), libc::ENOTTY);
    // SAFETY: fds from pipe, closed once.
    unsafe {
        libc::close(fds[0]);
        libc::close(fds[1]);
    }
}

#[test]
fn two_devices_in_parallel_do_not_interfere() {
    let run = |gain: f64, chan: u32| {
        std::thread::spawn(move || {
            let emu = EmulatedDevice::new(Board::pci6229());
            let (plant, _) = Gain::new(gain);
            emu.set_plant(plant);
            let dev = Dev::open(emu.path()).unwrap();
            for i in 0..2000u32 {
                let raw = 30000 + (i % 1000) * 20;
                assert_eq!(dev.write(AO, chan, 0, raw), Ok(1));
                let volts = -10.0 + f64::from(raw) * 20.0 / 65535.0;
                let expect = ((gain * volts + 10.0) / 20.0 * 65535.0).round() as u32;
                assert_eq!(dev.read(AI, chan, 0, AREF_DIFF), Ok(expect));
                // errors stay on their own thread and device
                assert_eq!(dev.read(AI, 40, 0, AREF_DIFF), Err(libc::EINVAL));
            }
            assert_eq!(emu.counters().reads, 2000);
            assert_eq!(emu.counters().writes, 2000);
        })
    };
    let a = run(0.5, 0);
    let b = run(-0.25, 2);
    a.join().unwrap();
    b.join().unwrap();
}

#[test]
fn a_panicking_plant_fails_one_call_with_eio() {
    struct Flaky(bool);
    impl Plant for Flaky {
        fn write(&mut self, _channel: u32, _volts: f64) {}
        fn read(&mut self, _channel: u32, _aref: u32) -> f64 {
            assert!(!std::mem::take(&mut self.0), "the plant fails once");
            1.0
        }
    }
    let emu = EmulatedDevice::new(Board::pci6229());
    emu.set_plant(Flaky(true));
    let dev = Dev::open(emu.path()).unwrap();
    assert_eq!(dev.read(AI, 0, 0, AREF_GROUND), Err(libc::EIO));
    assert_eq!(dev.read(AI, 0, 0, AREF_GROUND), Ok(36044));
    assert_eq!(dev.write(AO, 0, 0, 7), Ok(1));
    assert_eq!(emu.ao_raw(0), Some(7));
}

// Not declared by comedi-sys (the project does not use them).
unsafe extern "C" {
    fn comedi_get_read_subdevice(it: *mut comedi_t) -> libc::c_int;
    fn comedi_get_write_subdevice(it: *mut comedi_t) -> libc::c_int;
}

#[test]
fn the_card_has_no_commands() {
    let emu = EmulatedDevice::new(Board::pci6229());
    let dev = Dev::open(emu.path()).unwrap();
    // SAFETY: valid device.
    let (rd, wr) = unsafe {
        (
            comedi_get_read_subdevice(dev.0),
            comedi_get_write_subdevice(dev.0),
        )
    };
    assert_eq!((rd, wr), (-1, -1));
    let mut cmd = [0u32; 20]; // a comedi_cmd, subdevice first
    assert_eq!(
        dev.raw_ioctl(COMEDI_CMDTEST, cmd.as_mut_ptr() as usize),
        Err(libc::EIO)
    );
    cmd[0] = 20;
    assert_eq!(
        dev.raw_ioctl(COMEDI_CMD, cmd.as_mut_ptr() as usize),
        Err(libc::ENODEV)
    );
}
