//! The interposed libc entry points and the registries behind them.
//!
//! `open`, `close` and `ioctl` are defined here with C linkage. A test executable
//! that links this rlib defines them itself; the static linker then exports them in
//! the executable's dynamic symbol table because `libcomedi.so.0`, on the same link
//! line, references them, and the dynamic linker binds libcomedi's imports
//! (`open@GLIBC_2.2.5`, …; an unversioned definition in the executable satisfies a
//! versioned reference) to the executable's definitions, which come first in the
//! global lookup scope. Every call that is not for an emulated device goes on to the
//! next definition, libc's, found once with `dlsym(RTLD_NEXT, ..)`.
//!
//! An archive member (rlib object) is linked only when something references a symbol
//! in it. [`ensure_interposed`], called by `EmulatedDevice::new`, takes the address of
//! all three functions, so whichever object holds them is pulled in by any test that
//! creates a device; it also checks with `dlsym(RTLD_DEFAULT, ..)` that the process's
//! global scope resolves the three names to these functions, which is exactly the
//! lookup libcomedi's imports go through.
//!
//! Each emulated open is backed by a real file descriptor from `memfd_create`, so the
//! descriptor number is unique in the process and `fstat`/`close` on it are honest.

use std::collections::BTreeMap;
use std::ffi::{CStr, c_void};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::ptr;
use std::sync::atomic::{AtomicPtr, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use comedi_sys::{
    COMEDI_CANCEL, COMEDI_CHANINFO, COMEDI_CMD, COMEDI_CMDTEST, COMEDI_DEVINFO, COMEDI_INSN,
    COMEDI_INSNLIST, COMEDI_LOCK, COMEDI_NAMELEN, COMEDI_POLL, COMEDI_RANGEINFO, COMEDI_SUBDINFO,
    COMEDI_UNLOCK, RANGE_LENGTH, comedi_chaninfo, comedi_devinfo, comedi_insn, comedi_insnlist,
    comedi_krange, comedi_rangeinfo, comedi_subdinfo,
};
use libc::{c_char, c_int, c_uint, c_ulong};

use crate::board::Kind;
use crate::device::{INSN_MASK_READ, INSN_MASK_WRITE, Insn, KResult, MAX_SAMPLES, MIN_SAMPLES};
use crate::{Shared, lock};

/// Where emulated device paths live (never created on disk).
pub(crate) const PATH_PREFIX: &str = "/dev/comedi-emu/";

/// `COMEDI_DEVCONFIG` (`_IOW('d', 0, comedi_devconfig)`, 148 bytes).
pub(crate) const COMEDI_DEVCONFIG: u32 = 0x4094_6400;
/// `COMEDI_BUFCONFIG` (`_IOR('d', 13, comedi_bufconfig)`).
pub(crate) const COMEDI_BUFCONFIG: u32 = 0x8020_640d;
/// `COMEDI_BUFINFO` (`_IOWR('d', 14, comedi_bufinfo)`).
pub(crate) const COMEDI_BUFINFO: u32 = 0xc02c_640e;
/// `COMEDI_SETRSUBD` (`_IO('d', 16)`).
pub(crate) const COMEDI_SETRSUBD: u32 = 0x6410;
/// `COMEDI_SETWSUBD` (`_IO('d', 17)`).
pub(crate) const COMEDI_SETWSUBD: u32 = 0x6411;
/// The version the kernel's `comedi.h` declares (0.7.76).
pub(crate) const COMEDI_VERSION_CODE: u32 = 0x074c;
/// `insn_bits_support`: supported.
pub(crate) const COMEDI_SUPPORTED: u32 = 1;
/// `insn_bits_support`: unsupported.
pub(crate) const COMEDI_UNSUPPORTED: u32 = 2;
/// `TIMER_nanosec`.
const TIMER_NANOSEC: u32 = 5;

/// The longest instruction list accepted (more: ENOMEM).
const MAX_INSNS: u32 = 1 << 20;

/// An empty instruction, to fill a [`Scratch`] of them.
const NO_INSN: comedi_insn = comedi_insn {
    insn: 0,
    n: 0,
    data: ptr::null_mut(),
    subdev: 0,
    chanspec: 0,
    unused: [0; 3],
};

/// Elements a [`Scratch`] holds on the stack: the kernel's smallest sample buffer.
const SMALL_SCRATCH: usize = MIN_SAMPLES as usize;

/// The scratch buffer of an instruction (the kernel's `kmalloc`'d one): on the stack
/// when small, as for every single-sample read and write and for the short lists of
/// `comedi_data_read_delayed`, so that the emulated ioctl takes no more of the
/// process's heap than the real one does (none), and the no-allocation tests of the
/// code above it measure that code alone. Larger requests go to the heap.
struct Scratch<T> {
    zero: T,
    small: [T; SMALL_SCRATCH],
    large: Vec<T>,
}

impl<T: Copy> Scratch<T> {
    /// An empty buffer whose elements start as `zero`.
    fn new(zero: T) -> Self {
        Self {
            zero,
            small: [zero; SMALL_SCRATCH],
            large: Vec::new(),
        }
    }

    /// `n` elements, all `zero`.
    fn take(&mut self, n: usize) -> &mut [T] {
        if n <= SMALL_SCRATCH {
            &mut self.small[..n]
        } else {
            self.large = vec![self.zero; n];
            &mut self.large
        }
    }
}

/// Registered device paths → devices.
static DEVICES: Mutex<BTreeMap<String, Arc<Shared>>> = Mutex::new(BTreeMap::new());
/// Open emulated descriptors → devices.
static FDS: Mutex<BTreeMap<c_int, Arc<Shared>>> = Mutex::new(BTreeMap::new());
/// Number of registered devices and open emulated fds: while zero, every call goes
/// straight to libc without taking a lock.
static REGISTERED: AtomicUsize = AtomicUsize::new(0);
static OPEN_FDS: AtomicUsize = AtomicUsize::new(0);

fn guard<T>(m: &'static Mutex<T>) -> MutexGuard<'static, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

pub(crate) fn register(path: String, dev: Arc<Shared>) {
    guard(&DEVICES).insert(path, dev);
    REGISTERED.fetch_add(1, Ordering::SeqCst);
}

pub(crate) fn unregister(path: &str) {
    if guard(&DEVICES).remove(path).is_some() {
        REGISTERED.fetch_sub(1, Ordering::SeqCst);
    }
}

// ---------------------------------------------------------------------------------
// The next definitions (libc's)

type OpenFn = unsafe extern "C" fn(*const c_char, c_int, ...) -> c_int;
type CloseFn = unsafe extern "C" fn(c_int) -> c_int;
type IoctlFn = unsafe extern "C" fn(c_int, c_ulong, ...) -> c_int;

static REAL_OPEN: AtomicPtr<c_void> = AtomicPtr::new(ptr::null_mut());
static REAL_CLOSE: AtomicPtr<c_void> = AtomicPtr::new(ptr::null_mut());
static REAL_IOCTL: AtomicPtr<c_void> = AtomicPtr::new(ptr::null_mut());

/// The next definition of `name` after this executable (libc's), cached in `slot`.
fn next_symbol(slot: &AtomicPtr<c_void>, name: &CStr) -> Option<*mut c_void> {
    let p = slot.load(Ordering::Acquire);
    if !p.is_null() {
        return Some(p);
    }
    // SAFETY: `name` is NUL-terminated; RTLD_NEXT is a valid pseudo-handle. dlsym does
    // not call open/close/ioctl, so this cannot recurse.
    let p = unsafe { libc::dlsym(libc::RTLD_NEXT, name.as_ptr()) };
    if p.is_null() {
        return None;
    }
    // Racing threads store the same value.
    slot.store(p, Ordering::Release);
    Some(p)
}

fn set_errno(e: c_int) {
    // SAFETY: __errno_location returns this thread's errno, always valid.
    unsafe { *libc::__errno_location() = e };
}

/// `-1` with `errno = e`, the C convention.
fn fail(e: c_int) -> c_int {
    set_errno(e);
    -1
}

fn real_open(path: *const c_char, flags: c_int, mode: c_uint) -> c_int {
    let Some(p) = next_symbol(&REAL_OPEN, c"open") else {
        return fail(libc::ENOSYS);
    };
    // SAFETY: `p` is libc's `open`, whose type is OpenFn; the arguments are the
    // caller's, passed on unchanged (mode is read by libc only with O_CREAT/O_TMPFILE,
    // when the caller passed it).
    unsafe {
        let f = std::mem::transmute::<*mut c_void, OpenFn>(p);
        f(path, flags, mode)
    }
}

fn real_close(fd: c_int) -> c_int {
    let Some(p) = next_symbol(&REAL_CLOSE, c"close") else {
        return fail(libc::ENOSYS);
    };
    // SAFETY: `p` is libc's `close`, of type CloseFn.
    unsafe {
        let f = std::mem::transmute::<*mut c_void, CloseFn>(p);
        f(fd)
    }
}

fn real_ioctl(fd: c_int, request: c_ulong, arg: *mut c_void) -> c_int {
    let Some(p) = next_symbol(&REAL_IOCTL, c"ioctl") else {
        return fail(libc::ENOSYS);
    };
    // SAFETY: `p` is libc's `ioctl`, of type IoctlFn; the caller's arguments are passed
    // on unchanged, so libc sees what it would have seen without the interposer.
    unsafe {
        let f = std::mem::transmute::<*mut c_void, IoctlFn>(p);
        f(fd, request, arg)
    }
}

// ---------------------------------------------------------------------------------
// The interposed entry points

/// libc's `open`, interposed: an emulated device path opens the emulated device (a
/// fresh `memfd`), anything else is passed to libc.
///
/// # Safety
/// The contract of `open(2)`: `path` is NULL or a NUL-terminated string.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn open(path: *const c_char, flags: c_int, mode: c_uint) -> c_int {
    if REGISTERED.load(Ordering::SeqCst) == 0 || path.is_null() {
        return real_open(path, flags, mode);
    }
    // SAFETY: non-null and NUL-terminated per the contract of open(2).
    let bytes = unsafe { CStr::from_ptr(path) }.to_bytes();
    if !bytes.starts_with(PATH_PREFIX.as_bytes()) {
        return real_open(path, flags, mode);
    }
    match catch_unwind(AssertUnwindSafe(|| open_emulated(bytes, flags))) {
        Ok(Some(r)) => r,
        Ok(None) => real_open(path, flags, mode),
        Err(_) => fail(libc::EIO),
    }
}

/// `Some(result)` for a registered path, `None` to pass the call on.
fn open_emulated(path: &[u8], flags: c_int) -> Option<c_int> {
    let path = std::str::from_utf8(path).ok()?;
    let dev = guard(&DEVICES).get(path).cloned()?;
    if lock(&dev.state).gone {
        return Some(fail(libc::ENODEV));
    }
    let mfd_flags = if flags & libc::O_CLOEXEC != 0 {
        libc::MFD_CLOEXEC
    } else {
        0
    };
    // SAFETY: the name is NUL-terminated; memfd_create only allocates a descriptor.
    let fd = unsafe { libc::memfd_create(c"comedi-emu".as_ptr(), mfd_flags) };
    if fd < 0 {
        return Some(-1); // errno set by memfd_create
    }
    guard(&FDS).insert(fd, Arc::clone(&dev));
    OPEN_FDS.fetch_add(1, Ordering::SeqCst);
    lock(&dev.state).counters.opens += 1;
    Some(fd)
}

/// libc's `close`, interposed: forgets an emulated descriptor, then closes the fd.
///
/// # Safety
/// None beyond `close(2)`'s; marked unsafe for symmetry with the other entry points.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn close(fd: c_int) -> c_int {
    if OPEN_FDS.load(Ordering::SeqCst) != 0 {
        let _ = catch_unwind(|| forget_fd(fd));
    }
    // Forgotten before it is closed, so the number cannot be reused by a new emulated
    // open while it is still in the table.
    real_close(fd)
}

fn forget_fd(fd: c_int) {
    let Some(dev) = guard(&FDS).remove(&fd) else {
        return;
    };
    OPEN_FDS.fetch_sub(1, Ordering::SeqCst);
    let mut st = lock(&dev.state);
    st.release(fd);
    st.counters.closes += 1;
}

/// libc's `ioctl`, interposed: answers the Comedi ioctls on emulated descriptors,
/// passes everything else to libc.
///
/// # Safety
/// The contract of `ioctl(2)` for the request: `arg` points to the payload the request
/// defines (or is the integer argument).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn ioctl(fd: c_int, request: c_ulong, arg: *mut c_void) -> c_int {
    if OPEN_FDS.load(Ordering::SeqCst) == 0 {
        return real_ioctl(fd, request, arg);
    }
    let Ok(dev) = catch_unwind(|| guard(&FDS).get(&fd).cloned()) else {
        return fail(libc::EIO);
    };
    let Some(dev) = dev else {
        return real_ioctl(fd, request, arg);
    };
    // libcomedi passes the request as an int: compare the low 32 bits.
    let req = request as u32;
    // SAFETY: forwarded from this function's contract.
    let r = catch_unwind(AssertUnwindSafe(|| unsafe {
        emulated_ioctl(&dev, fd, req, arg)
    }));
    match r {
        Ok(Ok(v)) => v,
        Ok(Err(e)) => fail(e),
        Err(_) => fail(libc::EIO),
    }
}

/// Takes the address of the interposed functions (so their object file is linked into
/// any executable that calls this) and checks that the process resolves `open`,
/// `close` and `ioctl` to them.
pub(crate) fn ensure_interposed() -> bool {
    let ours = std::hint::black_box([
        open as unsafe extern "C" fn(*const c_char, c_int, c_uint) -> c_int as *mut c_void,
        close as unsafe extern "C" fn(c_int) -> c_int as *mut c_void,
        ioctl as unsafe extern "C" fn(c_int, c_ulong, *mut c_void) -> c_int as *mut c_void,
    ]);
    let names = [c"open", c"close", c"ioctl"];
    names.iter().zip(ours).all(|(name, f)| {
        // SAFETY: NUL-terminated name, RTLD_DEFAULT pseudo-handle.
        let resolved = unsafe { libc::dlsym(libc::RTLD_DEFAULT, name.as_ptr()) };
        resolved == f
    })
}

// ---------------------------------------------------------------------------------
// Payloads

/// Reads a `T` from a caller pointer; EFAULT for NULL.
///
/// # Safety
/// `p` is NULL or valid for reading a `T`.
unsafe fn read_user<T: Copy>(p: *const T) -> Result<T, c_int> {
    if p.is_null() {
        return Err(libc::EFAULT);
    }
    // SAFETY: non-null and valid per the contract; unaligned reads are allowed.
    Ok(unsafe { p.read_unaligned() })
}

/// Writes `src` to a caller array; EFAULT for NULL (unless there is nothing to write).
///
/// # Safety
/// `dst` is NULL or valid for writing `src.len()` elements.
unsafe fn write_user<T: Copy>(dst: *mut T, src: &[T]) -> Result<(), c_int> {
    if src.is_empty() {
        return Ok(());
    }
    if dst.is_null() {
        return Err(libc::EFAULT);
    }
    // SAFETY: valid for src.len() writes per the contract; the regions cannot overlap
    // (src is emulator memory).
    unsafe { ptr::copy_nonoverlapping(src.as_ptr(), dst, src.len()) };
    Ok(())
}

/// Copies `dst.len()` elements from a caller array; EFAULT for NULL.
///
/// # Safety
/// `src` is NULL or valid for reading `dst.len()` elements.
unsafe fn read_user_slice<T: Copy>(src: *const T, dst: &mut [T]) -> Result<(), c_int> {
    if dst.is_empty() {
        return Ok(());
    }
    if src.is_null() {
        return Err(libc::EFAULT);
    }
    // SAFETY: valid for dst.len() reads per the contract; no overlap with emulator memory.
    unsafe { ptr::copy_nonoverlapping(src, dst.as_mut_ptr(), dst.len()) };
    Ok(())
}

/// One Comedi ioctl on an emulated descriptor (`comedi_unlocked_ioctl`). The device
/// mutex is held throughout, as the kernel holds `dev->mutex`.
///
/// # Safety
/// `arg` is what `req` defines: a valid payload pointer (or NULL → EFAULT), or the
/// integer argument.
unsafe fn emulated_ioctl(dev: &Shared, fd: c_int, req: u32, arg: *mut c_void) -> KResult {
    let board = &dev.board;
    let mut st = lock(&dev.state);
    if st.gone || dev.is_detached() {
        return Err(libc::ENODEV);
    }
    let n_subdevs = board.subdevices.len();
    match req {
        COMEDI_DEVINFO => {
            let mut info = comedi_devinfo {
                version_code: COMEDI_VERSION_CODE,
                n_subdevs: n_subdevs as u32,
                driver_name: [0; COMEDI_NAMELEN],
                board_name: [0; COMEDI_NAMELEN],
                read_subdevice: -1,
                write_subdevice: -1,
                unused: [0; 30],
            };
            copy_name(&mut info.driver_name, &board.driver_name);
            copy_name(&mut info.board_name, &board.board_name);
            // SAFETY: per this function's contract, arg points to a comedi_devinfo.
            unsafe { write_user(arg.cast::<comedi_devinfo>(), &[info])? };
            Ok(0)
        }
        COMEDI_SUBDINFO => {
            let infos: Vec<comedi_subdinfo> = board
                .subdevices
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    let unused = s.kind == Kind::Unused;
                    comedi_subdinfo {
                        type_: s.type_ as u32,
                        n_chan: s.n_chan,
                        subd_flags: st.subd_flags(board, i, fd),
                        timer_type: TIMER_NANOSEC,
                        // postconfig sets 1 for every subdevice it does not skip
                        len_chanlist: u32::from(!unused),
                        maxdata: s.maxdata,
                        flags: 0,
                        range_type: if s.ranges.is_empty() {
                            0
                        } else {
                            ((i as u32) << 24) | s.ranges.len() as u32
                        },
                        settling_time_0: 0,
                        // an UNUSED subdevice's insn_bits stays NULL, which the kernel
                        // reports as "supported" (it compares with insn_inval)
                        insn_bits_support: if s.has_insn_bits || unused {
                            COMEDI_SUPPORTED
                        } else {
                            COMEDI_UNSUPPORTED
                        },
                        unused: [0; 8],
                    }
                })
                .collect();
            // SAFETY: per the contract, arg points to n_subdevs comedi_subdinfo.
            unsafe { write_user(arg.cast::<comedi_subdinfo>(), &infos)? };
            Ok(0)
        }
        COMEDI_CHANINFO => {
            // SAFETY: per the contract, arg points to a comedi_chaninfo.
            let ci = unsafe { read_user(arg.cast::<comedi_chaninfo>())? };
            if ci.subdev as usize >= n_subdevs {
                return Err(libc::EINVAL);
            }
            // No subdevice has per-channel maxdata, flags or range tables: the kernel
            // rejects a request for any of them.
            if !ci.maxdata_list.is_null() || !ci.flaglist.is_null() || !ci.rangelist.is_null() {
                return Err(libc::EINVAL);
            }
            Ok(0)
        }
        COMEDI_RANGEINFO => {
            // SAFETY: per the contract, arg points to a comedi_rangeinfo.
            let ri = unsafe { read_user(arg.cast::<comedi_rangeinfo>())? };
            let subd = ((ri.range_type >> 24) & 0xf) as usize;
            let s = board.subdevices.get(subd).ok_or(libc::EINVAL)?;
            if s.ranges.is_empty() || RANGE_LENGTH(ri.range_type) as usize != s.ranges.len() {
                return Err(libc::EINVAL);
            }
            // SAFETY: range_ptr holds RANGE_LENGTH(range_type) krange entries (the
            // ioctl's contract), which equals s.ranges.len().
            unsafe { write_user(ri.range_ptr.cast::<comedi_krange>(), &s.ranges)? };
            Ok(0)
        }
        COMEDI_INSN => {
            // SAFETY: per the contract, arg points to a comedi_insn.
            let raw = unsafe { read_user(arg.cast::<comedi_insn>())? };
            let mut insn = head(&raw);
            insn.n = insn.n.min(MAX_SAMPLES);
            let mut scratch = Scratch::new(0u32);
            let data = scratch.take(insn.n.max(MIN_SAMPLES) as usize);
            // SAFETY: raw.data holds raw.n samples (the ioctl's contract), ≥ insn.n.
            unsafe { run_insn(&mut st, dev, fd, &insn, raw.data, data)? };
            Ok(insn.n as c_int)
        }
        COMEDI_INSNLIST => {
            // SAFETY: per the contract, arg points to a comedi_insnlist.
            let list = unsafe { read_user(arg.cast::<comedi_insnlist>())? };
            // where the kernel's kcalloc would give up; keeps a garbage count from
            // aborting the test process on allocation failure
            if list.n_insns > MAX_INSNS {
                return Err(libc::ENOMEM);
            }
            let mut scratch = Scratch::new(NO_INSN);
            let insns = scratch.take(list.n_insns as usize);
            // SAFETY: list.insns holds n_insns instructions (the ioctl's contract).
            unsafe { read_user_slice(list.insns, insns)? };
            if insns.iter().any(|i| i.n > MAX_SAMPLES) {
                return Err(libc::EINVAL);
            }
            let max_n = insns.iter().map(|i| i.n).fold(MIN_SAMPLES, u32::max);
            let mut samples = Scratch::new(0u32);
            let data = samples.take(max_n as usize);
            for raw in insns.iter() {
                // SAFETY: each raw.data holds raw.n samples (the ioctl's contract).
                unsafe { run_insn(&mut st, dev, fd, &head(raw), raw.data, data)? };
            }
            Ok(insns.len() as c_int)
        }
        COMEDI_LOCK => st.lock(board, arg as usize, fd),
        COMEDI_UNLOCK => st.unlock(board, arg as usize, fd),
        COMEDI_CANCEL => st.cancel(board, arg as usize),
        COMEDI_POLL => st.poll(board, arg as usize),
        COMEDI_SETRSUBD | COMEDI_SETWSUBD => {
            // no subdevice can do commands
            if arg as usize >= n_subdevs {
                return Err(libc::EINVAL);
            }
            Err(libc::EINVAL)
        }
        COMEDI_CMD | COMEDI_CMDTEST => {
            // SAFETY: per the contract, arg points to a comedi_cmd, whose first field
            // is the subdevice.
            let subdev = unsafe { read_user(arg.cast::<u32>())? } as usize;
            // __comedi_get_user_cmd: no such subdevice → ENODEV; UNUSED or no command
            // support → EIO.
            if subdev >= n_subdevs {
                return Err(libc::ENODEV);
            }
            Err(libc::EIO)
        }
        COMEDI_BUFCONFIG => {
            // SAFETY: per the contract, arg points to a comedi_bufconfig (8 words).
            let mut bc = unsafe { read_user(arg.cast::<[u32; 8]>())? };
            if bc[0] as usize >= n_subdevs {
                return Err(libc::EINVAL);
            }
            // no async part: maximum_size and size read 0
            bc[2] = 0;
            bc[3] = 0;
            // SAFETY: as above.
            unsafe { write_user(arg.cast::<[u32; 8]>(), &[bc])? };
            Ok(0)
        }
        COMEDI_BUFINFO => {
            // SAFETY: per the contract, arg points to a comedi_bufinfo (11 words).
            let bi = unsafe { read_user(arg.cast::<[u32; 11]>())? };
            let _ = bi; // subdevice out of range or without async part: EINVAL either way
            Err(libc::EINVAL)
        }
        // attaching/detaching needs CAP_SYS_ADMIN; the emulator never reconfigures
        COMEDI_DEVCONFIG => Err(libc::EPERM),
        _ => Err(libc::ENOTTY),
    }
}

fn head(raw: &comedi_insn) -> Insn {
    Insn {
        insn: raw.insn,
        n: raw.n,
        subdev: raw.subdev,
        chanspec: raw.chanspec,
    }
}

/// Copies in, executes, copies out one instruction (`do_insn_ioctl`/`do_insnlist_ioctl`).
///
/// # Safety
/// `user` is NULL or valid for `insn.n` samples.
unsafe fn run_insn(
    st: &mut crate::device::State,
    dev: &Shared,
    fd: c_int,
    insn: &Insn,
    user: *mut u32,
    data: &mut [u32],
) -> Result<(), c_int> {
    let n = insn.n as usize;
    data.fill(0);
    if insn.insn & INSN_MASK_WRITE != 0 {
        // SAFETY: forwarded from this function's contract.
        unsafe { read_user_slice(user, &mut data[..n])? };
    }
    st.parse_insn(&dev.board, fd, insn, data)?;
    if insn.insn & INSN_MASK_READ != 0 {
        // SAFETY: forwarded from this function's contract.
        unsafe { write_user(user, &data[..n])? };
    }
    Ok(())
}

/// `strscpy` into a fixed name field: at most 19 bytes and a NUL.
fn copy_name(dst: &mut [c_char; COMEDI_NAMELEN], name: &str) {
    for (d, &b) in dst
        .iter_mut()
        .zip(name.as_bytes().iter().take(COMEDI_NAMELEN - 1))
    {
        *d = b as c_char;
    }
}
