//! An open Comedi device (`comedi_t`): queries, synchronous reads and writes.

use std::ffi::{CStr, CString};
use std::os::unix::ffi::{OsStrExt, OsStringExt};
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::Arc;

use comedi_sys as sys;

use crate::error::{Context, Error, Result, last_error, last_transfer_error};
use crate::{Aref, Direction, Polynomial, Range, SubdeviceFlags, SubdeviceType, Unit};

/// An open device; closed on drop (`comedi_close`).
///
/// `Send` (libcomedi has no thread affinity, and its errno is thread-local, read on
/// the thread that made the call) but not `Sync`: a handle is used by one thread at a
/// time.
///
/// ```
/// fn assert_send<T: Send>() {}
/// assert_send::<comedi::Device>();
/// ```
///
/// ```compile_fail
/// fn assert_sync<T: Sync>() {}
/// assert_sync::<comedi::Device>();
/// ```
#[derive(Debug)]
pub struct Device {
    ptr: NonNull<sys::comedi_t>,
    /// Shared with the errors of failed sample transfers, which then need not copy it.
    path: Arc<Path>,
}

// SAFETY: a comedi_t is a heap block plus a file descriptor, with no thread-local
// state or thread affinity; libcomedi's error variable is thread-local and read on the
// thread that made the failing call. Moving the handle to another thread is sound.
// Device is deliberately not Sync (the raw pointer keeps it !Sync).
unsafe impl Send for Device {}

impl Device {
    /// Opens a device node (`comedi_open`), e.g. `/dev/comedi0`.
    ///
    /// A path with a NUL byte is an [`Error`] (function `comedi_open`, `EINVAL`), not a
    /// panic.
    pub fn open(path: impl AsRef<Path>) -> Result<Device> {
        let path: Arc<Path> = Arc::from(path.as_ref());
        let c_path = path_to_cstring(&path, "comedi_open")?;
        // SAFETY: c_path is a valid NUL-terminated string that outlives the call.
        let ptr = unsafe { sys::comedi_open(c_path.as_ptr()) };
        match NonNull::new(ptr) {
            Some(ptr) => Ok(Device { ptr, path }),
            None => Err(last_error("comedi_open", || path.display().to_string())),
        }
    }

    /// The path the device was opened with.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The driver's name, e.g. `ni_pcimio` (`comedi_get_driver_name`).
    pub fn driver_name(&self) -> Result<&str> {
        // SAFETY: self.ptr is a live handle from comedi_open.
        let ptr = unsafe { sys::comedi_get_driver_name(self.raw()) };
        self.name(ptr, "comedi_get_driver_name")
    }

    /// The board's name, e.g. `pci-6229` (`comedi_get_board_name`).
    pub fn board_name(&self) -> Result<&str> {
        // SAFETY: self.ptr is a live handle from comedi_open.
        let ptr = unsafe { sys::comedi_get_board_name(self.raw()) };
        self.name(ptr, "comedi_get_board_name")
    }

    /// Number of subdevices (`comedi_get_n_subdevices`).
    pub fn n_subdevices(&self) -> Result<u32> {
        // SAFETY: self.ptr is a live handle from comedi_open.
        let n = unsafe { sys::comedi_get_n_subdevices(self.raw()) };
        u32::try_from(n).map_err(|_| last_error("comedi_get_n_subdevices", || self.ctx()))
    }

    /// A subdevice's type (`comedi_get_subdevice_type`).
    pub fn subdevice_type(&self, subdevice: u32) -> Result<SubdeviceType> {
        // SAFETY: self.ptr is a live handle; libcomedi checks the index (0.11: valid_subd).
        let t = unsafe { sys::comedi_get_subdevice_type(self.raw(), subdevice) };
        if t < 0 {
            return Err(last_error("comedi_get_subdevice_type", || {
                self.ctx_sub(subdevice)
            }));
        }
        Ok(SubdeviceType::from_raw(t))
    }

    /// The first subdevice of this type (`comedi_find_subdevice_by_type` from 0);
    /// `Ok(None)` when the board has none.
    pub fn find_subdevice(&self, kind: SubdeviceType) -> Result<Option<u32>> {
        // A board without subdevices would make the start index 0 itself invalid.
        if self.n_subdevices()? == 0 {
            return Ok(None);
        }
        // SAFETY: self.ptr is a live handle; start index 0 < n_subdevices.
        let s = unsafe { sys::comedi_find_subdevice_by_type(self.raw(), kind.raw(), 0) };
        // −1 is "none of that type" here (the only other failure, a bad start index,
        // is excluded above).
        Ok(u32::try_from(s).ok())
    }

    /// A subdevice's `SDF_*` flags (`comedi_get_subdevice_flags`, which re-reads them
    /// from the kernel).
    pub fn subdevice_flags(&self, subdevice: u32) -> Result<SubdeviceFlags> {
        // SAFETY: self.ptr is a live handle; libcomedi checks the index.
        let f = unsafe { sys::comedi_get_subdevice_flags(self.raw(), subdevice) };
        if f == -1 {
            return Err(last_error("comedi_get_subdevice_flags", || {
                self.ctx_sub(subdevice)
            }));
        }
        Ok(SubdeviceFlags::from_raw(f as u32))
    }

    /// Number of channels of a subdevice (`comedi_get_n_channels`).
    pub fn n_channels(&self, subdevice: u32) -> Result<u32> {
        // SAFETY: self.ptr is a live handle; libcomedi checks the index.
        let n = unsafe { sys::comedi_get_n_channels(self.raw(), subdevice) };
        u32::try_from(n)
            .map_err(|_| last_error("comedi_get_n_channels", || self.ctx_sub(subdevice)))
    }

    /// The largest raw value of a channel, e.g. 65535 (`comedi_get_maxdata`, which
    /// returns 0 on error; 0 for a valid channel, as on a calibration subdevice, is
    /// returned as `Ok(0)`).
    pub fn maxdata(&self, subdevice: u32, channel: u32) -> Result<u32> {
        // SAFETY: self.ptr is a live handle; libcomedi checks the indices.
        let m = unsafe { sys::comedi_get_maxdata(self.raw(), subdevice, channel) };
        if m == 0 {
            // Read errno first: it is fresh if the indices were bad.
            let err = last_error("comedi_get_maxdata", || self.ctx_chan(subdevice, channel));
            // A valid channel whose maxdata really is 0 (a calibration subdevice) also
            // returns 0, with a stale errno: that is not an error.
            // SAFETY: self.ptr is a live handle; libcomedi checks the index.
            let n = unsafe { sys::comedi_get_n_channels(self.raw(), subdevice) };
            return match u32::try_from(n) {
                Ok(n) if channel < n => Ok(0),
                _ => Err(err),
            };
        }
        Ok(m)
    }

    /// Number of ranges of a channel (`comedi_get_n_ranges`).
    pub fn n_ranges(&self, subdevice: u32, channel: u32) -> Result<u32> {
        // SAFETY: self.ptr is a live handle; libcomedi checks the indices.
        let n = unsafe { sys::comedi_get_n_ranges(self.raw(), subdevice, channel) };
        u32::try_from(n)
            .map_err(|_| last_error("comedi_get_n_ranges", || self.ctx_chan(subdevice, channel)))
    }

    /// One range of a channel (`comedi_get_range`), borrowed from the device:
    /// libcomedi frees it in `comedi_close`, so it cannot outlive the device.
    ///
    /// ```compile_fail
    /// let device = comedi::Device::open("/dev/comedi0").unwrap();
    /// let range = device.range(0, 0, 0).unwrap();
    /// drop(device); // error: `device` is still borrowed by `range`
    /// println!("{}", range.max());
    /// ```
    pub fn range(&self, subdevice: u32, channel: u32, range: u32) -> Result<&Range> {
        self.check_range("comedi_get_range", subdevice, channel, range)?;
        // SAFETY: self.ptr is a live handle; indices checked above.
        let ptr = unsafe { sys::comedi_get_range(self.raw(), subdevice, channel, range) };
        if ptr.is_null() {
            return Err(last_error("comedi_get_range", || {
                self.ctx_range(subdevice, channel, range)
            }));
        }
        // SAFETY: non-null; the comedi_range lives in the device's range table, which
        // libcomedi frees only in comedi_close (in our Drop), so it outlives &self.
        Ok(unsafe { Range::from_ptr(ptr) })
    }

    /// The smallest range of `unit` containing `[min, max]` (`comedi_find_range`).
    /// No such range is an error (`EINVAL`).
    pub fn find_range(
        &self,
        subdevice: u32,
        channel: u32,
        unit: Unit,
        min: f64,
        max: f64,
    ) -> Result<u32> {
        // Checks the indices with a meaningful errno: comedi_find_range's −1 for
        // "no range fits" sets none.
        self.n_ranges(subdevice, channel)
            .map_err(|e| e.in_function("comedi_find_range"))?;
        // SAFETY: self.ptr is a live handle; indices checked above.
        let r =
            unsafe { sys::comedi_find_range(self.raw(), subdevice, channel, unit.raw(), min, max) };
        u32::try_from(r).map_err(|_| {
            Error::wrapper(
                "comedi_find_range",
                self.ctx_chan(subdevice, channel),
                libc::EINVAL,
                format!("no range in {unit} contains [{min}, {max}]"),
            )
        })
    }

    /// Reads one sample (`comedi_data_read`). No allocation, even when it fails.
    pub fn data_read(&self, subdevice: u32, channel: u32, range: u32, aref: Aref) -> Result<u32> {
        let mut data: sys::lsampl_t = 0;
        // SAFETY: self.ptr is a live handle; `data` is a valid out-pointer for one
        // sample. libcomedi checks the subdevice, the kernel the rest.
        let ret = unsafe {
            sys::comedi_data_read(self.raw(), subdevice, channel, range, aref.raw(), &mut data)
        };
        if ret < 0 {
            return Err(last_transfer_error(
                "comedi_data_read",
                self.ctx_io(subdevice, channel, range, aref, None),
            ));
        }
        Ok(data)
    }

    /// Selects the channel, waits `nanoseconds`, then reads one sample
    /// (`comedi_data_read_delayed`): for settling after a channel or gain switch.
    pub fn data_read_delayed(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
        aref: Aref,
        nanoseconds: u32,
    ) -> Result<u32> {
        let mut data: sys::lsampl_t = 0;
        // SAFETY: as in data_read; the delay is passed by value.
        let ret = unsafe {
            sys::comedi_data_read_delayed(
                self.raw(),
                subdevice,
                channel,
                range,
                aref.raw(),
                &mut data,
                nanoseconds,
            )
        };
        // Success is 3 (instructions executed), not 1: only negative is failure.
        if ret < 0 {
            return Err(last_transfer_error(
                "comedi_data_read_delayed",
                self.ctx_io(subdevice, channel, range, aref, None),
            ));
        }
        Ok(data)
    }

    /// Writes one sample (`comedi_data_write`). The kernel rejects `raw > maxdata`
    /// (`EINVAL`); [`OutputConverter`](crate::OutputConverter) clamps first. No
    /// allocation, even when it fails.
    pub fn data_write(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
        aref: Aref,
        raw: u32,
    ) -> Result<()> {
        // SAFETY: self.ptr is a live handle; all arguments are plain integers.
        let ret = unsafe {
            sys::comedi_data_write(self.raw(), subdevice, channel, range, aref.raw(), raw)
        };
        if ret < 0 {
            return Err(last_transfer_error(
                "comedi_data_write",
                self.ctx_io(subdevice, channel, range, aref, Some(raw)),
            ));
        }
        Ok(())
    }

    /// The nominal linear conversion of a channel and range
    /// (`comedi_get_hardcal_converter`): what the range table says, with no
    /// correction of the board's gain and offset errors.
    pub fn hardcal_converter(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
        direction: Direction,
    ) -> Result<Polynomial> {
        // comedi_get_hardcal_converter fails without an errno for a range past the
        // table (its comedi_get_range returns NULL silently): check first.
        self.check_range("comedi_get_hardcal_converter", subdevice, channel, range)?;
        let mut poly = sys::comedi_polynomial_t::default();
        // SAFETY: self.ptr is a live handle; `poly` is a valid out-pointer.
        let ret = unsafe {
            sys::comedi_get_hardcal_converter(
                self.raw(),
                subdevice,
                channel,
                range,
                direction.raw(),
                &mut poly,
            )
        };
        if ret < 0 {
            return Err(last_error("comedi_get_hardcal_converter", || {
                self.ctx_range(subdevice, channel, range)
            }));
        }
        Ok(poly.into())
    }

    /// Where `comedi_soft_calibrate` writes this device's calibration
    /// (`comedi_get_default_calibration_path`), e.g.
    /// `/var/lib/comedi/calibrations/ni_pcimio_pci-6229_comedi0`. The file may not
    /// exist.
    pub fn default_calibration_path(&self) -> Result<PathBuf> {
        // SAFETY: self.ptr is a live handle.
        let ptr = unsafe { sys::comedi_get_default_calibration_path(self.raw()) };
        if ptr.is_null() {
            // Its failures are fstat's or the allocator's: libc's errno, not
            // comedi_errno (which it does not set).
            let errno = std::io::Error::last_os_error()
                .raw_os_error()
                .filter(|&e| e != 0)
                .unwrap_or(libc::ENOMEM);
            return Err(Error::from_errno(
                "comedi_get_default_calibration_path",
                self.ctx(),
                errno,
            ));
        }
        // SAFETY: non-null, NUL-terminated string malloc'd by libcomedi (asprintf);
        // copied out before it is freed.
        let bytes = unsafe { CStr::from_ptr(ptr) }.to_bytes().to_vec();
        // SAFETY: the string came from malloc (asprintf) and is freed exactly once.
        unsafe { libc::free(ptr.cast()) };
        Ok(PathBuf::from(std::ffi::OsString::from_vec(bytes)))
    }

    /// The raw handle, for calls this wrapper does not cover. It stays owned by the
    /// `Device`: do not `comedi_close` it.
    pub fn as_raw(&self) -> *mut sys::comedi_t {
        self.ptr.as_ptr()
    }

    fn raw(&self) -> *mut sys::comedi_t {
        self.ptr.as_ptr()
    }

    /// Checks a range index against the channel's table, reporting under `function`:
    /// libcomedi's functions return NULL / −1 without an errno for a range past it.
    fn check_range(
        &self,
        function: &'static str,
        subdevice: u32,
        channel: u32,
        range: u32,
    ) -> Result<()> {
        let n = self
            .n_ranges(subdevice, channel)
            .map_err(|e| e.in_function(function))?;
        if range >= n {
            return Err(Error::wrapper(
                function,
                self.ctx_range(subdevice, channel, range),
                libc::EINVAL,
                format!("no such range: the channel has {n}"),
            ));
        }
        Ok(())
    }

    fn name(&self, ptr: *const std::ffi::c_char, function: &'static str) -> Result<&str> {
        if ptr.is_null() {
            return Err(last_error(function, || self.ctx()));
        }
        // SAFETY: non-null pointer into the device's comedi_devinfo (NUL-terminated
        // name field), valid until comedi_close, i.e. for &self.
        let name = unsafe { CStr::from_ptr(ptr) };
        name.to_str().map_err(|_| {
            Error::wrapper(
                function,
                self.ctx(),
                libc::EILSEQ,
                format!("the name is not UTF-8: {}", name.to_string_lossy()),
            )
        })
    }

    pub(crate) fn ctx(&self) -> String {
        self.path.display().to_string()
    }

    fn ctx_sub(&self, subdevice: u32) -> String {
        format!("{}, subdevice {subdevice}", self.path.display())
    }

    fn ctx_chan(&self, subdevice: u32, channel: u32) -> String {
        format!(
            "{}, subdevice {subdevice}, channel {channel}",
            self.path.display()
        )
    }

    pub(crate) fn ctx_range(&self, subdevice: u32, channel: u32, range: u32) -> String {
        format!(
            "{}, subdevice {subdevice}, channel {channel}, range {range}",
            self.path.display()
        )
    }

    /// A sample transfer's context: fields, and a reference to the path, so that a
    /// failed transfer (a real-time loop's error path) allocates nothing.
    fn ctx_io(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
        aref: Aref,
        raw: Option<u32>,
    ) -> Context {
        Context::Sample {
            path: Arc::clone(&self.path),
            subdevice,
            channel,
            range,
            aref,
            raw,
        }
    }
}

impl Drop for Device {
    /// Closes the device (`comedi_close`), freeing every range it handed out (the
    /// borrow checker has ended all `&Range` borrows by now).
    fn drop(&mut self) {
        // SAFETY: self.ptr came from comedi_open and is closed exactly once, here.
        // Its return value (close(2)'s) cannot be acted on in drop.
        unsafe {
            sys::comedi_close(self.ptr.as_ptr());
        }
    }
}

/// A path as a C string; a NUL byte is `EINVAL` from `function`.
pub(crate) fn path_to_cstring(path: &Path, function: &'static str) -> Result<CString> {
    CString::new(path.as_os_str().as_bytes()).map_err(|_| {
        Error::wrapper(
            function,
            path.display().to_string(),
            libc::EINVAL,
            "the path contains a NUL byte",
        )
    })
}
