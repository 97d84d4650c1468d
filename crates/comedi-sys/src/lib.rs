//! # comedi-sys: raw bindings to libcomedi
//!
//! The subset of comedilib 0.11 (`comedilib.h`, `comedi.h`, `comedi_errno.h`) that
//! motorlab uses: device and subdevice queries, synchronous instructions, the
//! conversion polynomials of software calibration, and errors. It also declares the
//! kernel ioctl structures of `comedi.h`, which the test emulator (`comedi-emu`)
//! answers.
//!
//! The bindings are written by hand from the installed headers and committed. They are
//! checked, not trusted: `tests/header.rs` compiles a C program against the installed
//! `comedilib.h` and compares every struct size, field offset and constant declared
//! here (`cargo test -p comedi-sys`). After a comedilib upgrade, run that test; if it
//! fails, fix the declaration it names here. Use the safe wrapper (`comedi` crate)
//! rather than these functions.
//!
//! Only `comedilib.h` is ever included by the check, never the kernel's
//! `<linux/comedi.h>`: the two share one include guard.

#![allow(non_camel_case_types, non_upper_case_globals, non_snake_case)]
#![no_std]

use core::ffi::{c_char, c_double, c_int, c_uint, c_void};

/// A 32-bit sample (`lsampl_t`).
pub type lsampl_t = c_uint;
/// A 16-bit sample (`sampl_t`).
pub type sampl_t = u16;

/// An open device (`comedi_t`), opaque.
#[repr(C)]
pub struct comedi_t {
    _private: [u8; 0],
    // Opaque and neither Send, Sync nor Unpin: only ever used behind a pointer.
    _marker: core::marker::PhantomData<(*mut u8, core::marker::PhantomPinned)>,
}

/// A parsed calibration file (`comedi_calibration_t`), opaque here: its layout is not
/// part of comedilib's ABI (the header says so), and only the library reads it.
#[repr(C)]
pub struct comedi_calibration_t {
    _private: [u8; 0],
    _marker: core::marker::PhantomData<(*mut u8, core::marker::PhantomPinned)>,
}

/// A range of a channel in physical units (`comedi_range`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct comedi_range {
    /// Lowest value (units of `unit`).
    pub min: c_double,
    /// Highest value.
    pub max: c_double,
    /// `UNIT_*` in bits 7:0, flags above.
    pub unit: c_uint,
}

/// Most coefficients a conversion polynomial has.
pub const COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS: usize = 4;

/// A conversion polynomial (`comedi_polynomial_t`):
/// `Σ coefficients[i] · (x − expansion_origin)^i` for `i ≤ order`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct comedi_polynomial_t {
    /// Coefficients, lowest power first.
    pub coefficients: [c_double; COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS],
    /// The point the polynomial is expanded around.
    pub expansion_origin: c_double,
    /// The highest power used.
    pub order: c_uint,
}

/// One instruction (`comedi_insn`), the payload of the `COMEDI_INSN` ioctl.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct comedi_insn {
    /// `INSN_*`.
    pub insn: c_uint,
    /// Length of `data`.
    pub n: c_uint,
    /// The samples read or written.
    pub data: *mut lsampl_t,
    /// Subdevice index.
    pub subdev: c_uint,
    /// `CR_PACK(chan, range, aref)`.
    pub chanspec: c_uint,
    /// Reserved.
    pub unused: [c_uint; 3],
}

/// A list of instructions (`comedi_insnlist`), the payload of `COMEDI_INSNLIST`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct comedi_insnlist {
    /// Number of instructions.
    pub n_insns: c_uint,
    /// The instructions.
    pub insns: *mut comedi_insn,
}

/// Length of the name fields of [`comedi_devinfo`].
pub const COMEDI_NAMELEN: usize = 20;

/// Kernel answer to `COMEDI_DEVINFO` (`comedi_devinfo`).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct comedi_devinfo {
    /// Comedi version code, `(major << 16) | (minor << 8) | micro`.
    pub version_code: c_uint,
    /// Number of subdevices.
    pub n_subdevs: c_uint,
    /// NUL-terminated driver name.
    pub driver_name: [c_char; COMEDI_NAMELEN],
    /// NUL-terminated board name.
    pub board_name: [c_char; COMEDI_NAMELEN],
    /// The subdevice `read()` streams from, or −1.
    pub read_subdevice: c_int,
    /// The subdevice `write()` streams to, or −1.
    pub write_subdevice: c_int,
    /// Reserved.
    pub unused: [c_int; 30],
}

/// Kernel answer to `COMEDI_SUBDINFO`, one per subdevice (`comedi_subdinfo`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct comedi_subdinfo {
    /// `COMEDI_SUBD_*`.
    pub type_: c_uint,
    /// Number of channels.
    pub n_chan: c_uint,
    /// `SDF_*`.
    pub subd_flags: c_uint,
    /// Always 5 (nanosecond timer).
    pub timer_type: c_uint,
    /// Longest channel list of a command.
    pub len_chanlist: c_uint,
    /// Maximum sample value, unless `SDF_MAXDATA`.
    pub maxdata: lsampl_t,
    /// Channel flags, unless `SDF_FLAGS`.
    pub flags: c_uint,
    /// Range table: subdevice 27:24, channel 23:16, length 15:0.
    pub range_type: c_uint,
    /// Settling time (ns).
    pub settling_time_0: c_uint,
    /// `INSN_BITS` support: 0 unknown, 1 yes, 2 no.
    pub insn_bits_support: c_uint,
    /// Reserved.
    pub unused: [c_uint; 8],
}

/// Payload of `COMEDI_CHANINFO` (`comedi_chaninfo`): user buffers to fill.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct comedi_chaninfo {
    /// Subdevice index.
    pub subdev: c_uint,
    /// Per-channel maxdata, or NULL.
    pub maxdata_list: *mut lsampl_t,
    /// Per-channel flags, or NULL.
    pub flaglist: *mut c_uint,
    /// Per-channel range type, or NULL.
    pub rangelist: *mut c_uint,
    /// Reserved.
    pub unused: [c_uint; 4],
}

/// Payload of `COMEDI_RANGEINFO` (`comedi_rangeinfo`).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct comedi_rangeinfo {
    /// The range type whose table is wanted.
    pub range_type: c_uint,
    /// `RANGE_LENGTH(range_type)` [`comedi_krange`] entries to fill.
    pub range_ptr: *mut c_void,
}

/// One range as the kernel describes it (`comedi_krange`), in millionths of a unit.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct comedi_krange {
    /// Lowest value (µV for volts).
    pub min: c_int,
    /// Highest value.
    pub max: c_int,
    /// `UNIT_*` in bits 7:0, flags above.
    pub flags: c_uint,
}

/// Analog reference: ground (RSE).
pub const AREF_GROUND: c_uint = 0x00;
/// Analog reference: common (NRSE).
pub const AREF_COMMON: c_uint = 0x01;
/// Analog reference: differential.
pub const AREF_DIFF: c_uint = 0x02;
/// Analog reference: other.
pub const AREF_OTHER: c_uint = 0x03;

/// Subdevice type: unused.
pub const COMEDI_SUBD_UNUSED: c_int = 0;
/// Subdevice type: analog input.
pub const COMEDI_SUBD_AI: c_int = 1;
/// Subdevice type: analog output.
pub const COMEDI_SUBD_AO: c_int = 2;
/// Subdevice type: digital input.
pub const COMEDI_SUBD_DI: c_int = 3;
/// Subdevice type: digital output.
pub const COMEDI_SUBD_DO: c_int = 4;
/// Subdevice type: digital input/output.
pub const COMEDI_SUBD_DIO: c_int = 5;
/// Subdevice type: counter.
pub const COMEDI_SUBD_COUNTER: c_int = 6;
/// Subdevice type: timer.
pub const COMEDI_SUBD_TIMER: c_int = 7;
/// Subdevice type: memory (EEPROM, DPRAM).
pub const COMEDI_SUBD_MEMORY: c_int = 8;
/// Subdevice type: calibration DACs.
pub const COMEDI_SUBD_CALIB: c_int = 9;
/// Subdevice type: processor, DSP.
pub const COMEDI_SUBD_PROC: c_int = 10;
/// Subdevice type: serial I/O.
pub const COMEDI_SUBD_SERIAL: c_int = 11;
/// Subdevice type: PWM output.
pub const COMEDI_SUBD_PWM: c_int = 12;

/// Subdevice flag: busy.
pub const SDF_BUSY: c_uint = 0x0001;
/// Subdevice flag: maxdata depends on the channel.
pub const SDF_MAXDATA: c_uint = 0x0010;
/// Subdevice flag: flags depend on the channel.
pub const SDF_FLAGS: c_uint = 0x0020;
/// Subdevice flag: range table depends on the channel.
pub const SDF_RANGETYPE: c_uint = 0x0040;
/// Subdevice flag: can do commands.
pub const SDF_CMD: c_uint = 0x1000;
/// Subdevice flag: corrected by software calibration.
pub const SDF_SOFT_CALIBRATED: c_uint = 0x2000;
/// Subdevice flag: can do output commands.
pub const SDF_CMD_WRITE: c_uint = 0x4000;
/// Subdevice flag: can do input commands.
pub const SDF_CMD_READ: c_uint = 0x8000;
/// Subdevice flag: readable.
pub const SDF_READABLE: c_uint = 0x0001_0000;
/// Subdevice flag: writable.
pub const SDF_WRITABLE: c_uint = 0x0002_0000;
/// Subdevice flag: internal.
pub const SDF_INTERNAL: c_uint = 0x0004_0000;
/// Subdevice flag: can do `AREF_GROUND`.
pub const SDF_GROUND: c_uint = 0x0010_0000;
/// Subdevice flag: can do `AREF_COMMON`.
pub const SDF_COMMON: c_uint = 0x0020_0000;
/// Subdevice flag: can do `AREF_DIFF`.
pub const SDF_DIFF: c_uint = 0x0040_0000;
/// Subdevice flag: can do `AREF_OTHER`.
pub const SDF_OTHER: c_uint = 0x0080_0000;
/// Subdevice flag: 32-bit samples.
pub const SDF_LSAMPL: c_uint = 0x1000_0000;

/// Instruction: read samples.
pub const INSN_READ: c_uint = 0x0400_0000;
/// Instruction: write samples.
pub const INSN_WRITE: c_uint = 0x0800_0001;
/// Instruction: read/write digital bits.
pub const INSN_BITS: c_uint = 0x0c00_0002;
/// Instruction: time of day (two words: seconds, microseconds).
pub const INSN_GTOD: c_uint = 0x0600_0004;
/// Instruction: wait `data[0]` ns.
pub const INSN_WAIT: c_uint = 0x0a00_0005;

/// Unit: volts.
pub const UNIT_volt: c_uint = 0;
/// Unit: milliamperes.
pub const UNIT_mA: c_uint = 1;
/// Unit: none.
pub const UNIT_none: c_uint = 2;

/// `comedi_oor_behavior`: out-of-range samples convert to the range's end.
pub const COMEDI_OOR_NUMBER: c_uint = 0;
/// `comedi_oor_behavior`: out-of-range samples convert to NaN (the default).
pub const COMEDI_OOR_NAN: c_uint = 1;

/// `comedi_conversion_direction`: raw to physical.
pub const COMEDI_TO_PHYSICAL: c_uint = 0;
/// `comedi_conversion_direction`: physical to raw.
pub const COMEDI_FROM_PHYSICAL: c_uint = 1;

/// The first comedilib error code (`comedi_errno.h`); below it are libc errnos.
pub const COMEDI_NOERROR: c_int = 0x1000;

/// ioctl `COMEDI_DEVINFO`.
pub const COMEDI_DEVINFO: u32 = 0x80b0_6401;
/// ioctl `COMEDI_SUBDINFO`.
pub const COMEDI_SUBDINFO: u32 = 0x8048_6402;
/// ioctl `COMEDI_CHANINFO`.
pub const COMEDI_CHANINFO: u32 = 0x8030_6403;
/// ioctl `COMEDI_LOCK`.
pub const COMEDI_LOCK: u32 = 0x6405;
/// ioctl `COMEDI_UNLOCK`.
pub const COMEDI_UNLOCK: u32 = 0x6406;
/// ioctl `COMEDI_CANCEL`.
pub const COMEDI_CANCEL: u32 = 0x6407;
/// ioctl `COMEDI_RANGEINFO`.
pub const COMEDI_RANGEINFO: u32 = 0x8010_6408;
/// ioctl `COMEDI_CMD`.
pub const COMEDI_CMD: u32 = 0x8050_6409;
/// ioctl `COMEDI_CMDTEST`.
pub const COMEDI_CMDTEST: u32 = 0x8050_640a;
/// ioctl `COMEDI_INSNLIST`.
pub const COMEDI_INSNLIST: u32 = 0x8010_640b;
/// ioctl `COMEDI_INSN`.
pub const COMEDI_INSN: u32 = 0x8028_640c;
/// ioctl `COMEDI_POLL`.
pub const COMEDI_POLL: u32 = 0x640f;

/// `CR_PACK(chan, rng, aref)`: the channel is not masked, as in the C macro.
#[inline]
pub const fn CR_PACK(chan: c_uint, rng: c_uint, aref: c_uint) -> c_uint {
    ((aref & 0x3) << 24) | ((rng & 0xff) << 16) | chan
}

/// `CR_CHAN(a)`.
#[inline]
pub const fn CR_CHAN(a: c_uint) -> c_uint {
    a & 0xffff
}

/// `CR_RANGE(a)`.
#[inline]
pub const fn CR_RANGE(a: c_uint) -> c_uint {
    (a >> 16) & 0xff
}

/// `CR_AREF(a)`.
#[inline]
pub const fn CR_AREF(a: c_uint) -> c_uint {
    (a >> 24) & 0x03
}

/// `RANGE_LENGTH(b)`: the table length of a range type.
#[inline]
pub const fn RANGE_LENGTH(b: c_uint) -> c_uint {
    b & 0xffff
}

unsafe extern "C" {
    /// Opens a device node; NULL on error.
    pub fn comedi_open(filename: *const c_char) -> *mut comedi_t;
    /// Closes a device and frees everything it handed out (ranges included).
    pub fn comedi_close(it: *mut comedi_t) -> c_int;
    /// Sets how much libcomedi prints on errors (≥ 2: every failure).
    pub fn comedi_loglevel(loglevel: c_int) -> c_int;
    /// The last error of this thread: a libc errno or a `COMEDI_*` code.
    pub fn comedi_errno() -> c_int;
    /// A static description of an error code.
    pub fn comedi_strerror(errnum: c_int) -> *const c_char;
    /// The device's file descriptor.
    pub fn comedi_fileno(it: *mut comedi_t) -> c_int;
    /// Sets the process-global out-of-range conversion behaviour; returns the old one.
    pub fn comedi_set_global_oor_behavior(behavior: c_uint) -> c_uint;

    /// Number of subdevices.
    pub fn comedi_get_n_subdevices(it: *mut comedi_t) -> c_int;
    /// Comedi version code.
    pub fn comedi_get_version_code(it: *mut comedi_t) -> c_int;
    /// Driver name (owned by the device).
    pub fn comedi_get_driver_name(it: *mut comedi_t) -> *const c_char;
    /// Board name (owned by the device).
    pub fn comedi_get_board_name(it: *mut comedi_t) -> *const c_char;

    /// A subdevice's `COMEDI_SUBD_*` type.
    pub fn comedi_get_subdevice_type(it: *mut comedi_t, subdevice: c_uint) -> c_int;
    /// The first subdevice of `type_` at or after `subd`.
    pub fn comedi_find_subdevice_by_type(it: *mut comedi_t, type_: c_int, subd: c_uint) -> c_int;
    /// `SDF_*` flags (re-read from the kernel).
    pub fn comedi_get_subdevice_flags(it: *mut comedi_t, subdevice: c_uint) -> c_int;
    /// Number of channels.
    pub fn comedi_get_n_channels(it: *mut comedi_t, subdevice: c_uint) -> c_int;

    /// Maximum raw value of a channel; 0 on error.
    pub fn comedi_get_maxdata(it: *mut comedi_t, subdevice: c_uint, chan: c_uint) -> lsampl_t;
    /// Number of ranges of a channel.
    pub fn comedi_get_n_ranges(it: *mut comedi_t, subdevice: c_uint, chan: c_uint) -> c_int;
    /// One range of a channel (owned by the device, freed by `comedi_close`).
    pub fn comedi_get_range(
        it: *mut comedi_t,
        subdevice: c_uint,
        chan: c_uint,
        range: c_uint,
    ) -> *mut comedi_range;
    /// The smallest range of `unit` containing `[min, max]`.
    pub fn comedi_find_range(
        it: *mut comedi_t,
        subd: c_uint,
        chan: c_uint,
        unit: c_uint,
        min: c_double,
        max: c_double,
    ) -> c_int;

    /// Executes several instructions in one system call.
    pub fn comedi_do_insnlist(it: *mut comedi_t, il: *mut comedi_insnlist) -> c_int;
    /// Executes one instruction.
    pub fn comedi_do_insn(it: *mut comedi_t, insn: *mut comedi_insn) -> c_int;

    /// Nominal raw→physical conversion (NaN out of range by default).
    pub fn comedi_to_phys(data: lsampl_t, rng: *mut comedi_range, maxdata: lsampl_t) -> c_double;
    /// Nominal physical→raw conversion.
    pub fn comedi_from_phys(data: c_double, rng: *mut comedi_range, maxdata: lsampl_t) -> lsampl_t;

    /// Reads one sample; returns 1 on success, −1 on error.
    pub fn comedi_data_read(
        it: *mut comedi_t,
        subd: c_uint,
        chan: c_uint,
        range: c_uint,
        aref: c_uint,
        data: *mut lsampl_t,
    ) -> c_int;
    /// Selects a channel ahead of a read (settling).
    pub fn comedi_data_read_hint(
        it: *mut comedi_t,
        subd: c_uint,
        chan: c_uint,
        range: c_uint,
        aref: c_uint,
    ) -> c_int;
    /// Selects, waits `nano_sec`, then reads; returns 3 on success, −1 on error.
    pub fn comedi_data_read_delayed(
        it: *mut comedi_t,
        subd: c_uint,
        chan: c_uint,
        range: c_uint,
        aref: c_uint,
        data: *mut lsampl_t,
        nano_sec: c_uint,
    ) -> c_int;
    /// Writes one sample; returns 1 on success, −1 on error.
    pub fn comedi_data_write(
        it: *mut comedi_t,
        subd: c_uint,
        chan: c_uint,
        range: c_uint,
        aref: c_uint,
        data: lsampl_t,
    ) -> c_int;

    /// Parses a calibration file; NULL on error.
    pub fn comedi_parse_calibration_file(cal_file_path: *const c_char)
    -> *mut comedi_calibration_t;
    /// The default calibration path of a device (malloc'd: `free` it).
    pub fn comedi_get_default_calibration_path(dev: *mut comedi_t) -> *mut c_char;
    /// Frees a parsed calibration.
    pub fn comedi_cleanup_calibration(calibration: *mut comedi_calibration_t);
    /// The software-calibration polynomial of a channel and range; 0 on success.
    pub fn comedi_get_softcal_converter(
        subdevice: c_uint,
        channel: c_uint,
        range: c_uint,
        direction: c_uint,
        calibration: *const comedi_calibration_t,
        polynomial: *mut comedi_polynomial_t,
    ) -> c_int;
    /// The nominal (linear) polynomial of a channel and range; 0 on success.
    pub fn comedi_get_hardcal_converter(
        dev: *mut comedi_t,
        subdevice: c_uint,
        channel: c_uint,
        range: c_uint,
        direction: c_uint,
        polynomial: *mut comedi_polynomial_t,
    ) -> c_int;
    /// Evaluates a `COMEDI_TO_PHYSICAL` polynomial.
    pub fn comedi_to_physical(
        data: lsampl_t,
        conversion_polynomial: *const comedi_polynomial_t,
    ) -> c_double;
    /// Evaluates a `COMEDI_FROM_PHYSICAL` polynomial (does not clamp).
    pub fn comedi_from_physical(
        data: c_double,
        conversion_polynomial: *const comedi_polynomial_t,
    ) -> lsampl_t;
}
