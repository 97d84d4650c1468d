//! A parsed calibration file (`comedi_calibration_t`), as `comedi_soft_calibrate`
//! writes it.
//!
//! The file is comedilib's Perl-hash text (grammar: comedilib `lib/calib_yacc.y`,
//! tokens: `lib/calib_lex.l`):
//!
//! ```text
//! {
//!     driver_name => "ni_pcimio",
//!     board_name => "pci-6229",
//!     calibrations =>
//!     [
//!         {
//!             subdevice => 0,
//!             channels => [],          # empty: every channel
//!             ranges => [0,],          # empty: every range
//!             arefs => [],             # empty: every aref
//!             caldacs => [ ],
//!             softcal_to_phys => { expansion_origin => 32768, coefficients => [c0,c1,c2,c3,], },
//!         },
//!     ],
//! }
//! ```
//!
//! Entry selection (`comedi_get_softcal_converter`, `lib/calib.c`): the first entry,
//! in file order, whose `subdevice` equals the one asked for, whose `channels` list is
//! empty or contains the channel, whose `ranges` list is empty or contains the range,
//! and which has a polynomial for the direction asked for. `arefs` is not consulted
//! (only `comedi_apply_parsed_calibration`, for caldac boards, looks at it). The parser
//! adds the inverse of every order-1 polynomial, so an analog-output entry with only
//! `softcal_from_phys` also answers `ToPhysical`.
//!
//! Two parser behaviours are guarded against here: flex's scanner calls `exit(2)`
//! when reading fails (a directory path ends the whole process: "input in flex scanner
//! failed"), so the path must be a readable regular file before the parser sees it;
//! and a syntax error makes the parser print "syntax error / input error on line N" to
//! stderr whatever the log level, then return NULL without an errno.

use std::path::{Path, PathBuf};
use std::ptr::NonNull;

use comedi_sys as sys;

use crate::Device;
use crate::device::path_to_cstring;
use crate::error::{Error, Result, strerror};
use crate::{Direction, Polynomial};

const PARSE: &str = "comedi_parse_calibration_file";

/// A parsed calibration file; `comedi_cleanup_calibration` on drop. `Send`.
#[derive(Debug)]
pub struct Calibration {
    ptr: NonNull<sys::comedi_calibration_t>,
    path: PathBuf,
    driver_name: Option<String>,
    board_name: Option<String>,
}

// SAFETY: a parsed calibration is plain heap memory owned by this value, with no
// thread affinity; libcomedi only reads it after parsing.
unsafe impl Send for Calibration {}

impl Calibration {
    /// Parses a calibration file (`comedi_parse_calibration_file`). A missing,
    /// unreadable or garbled file is an [`Error`] naming the path.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Calibration> {
        let path = path.as_ref().to_path_buf();
        let c_path = path_to_cstring(&path, PARSE)?;
        let context = || path.display().to_string();

        // The parser cannot be trusted with a path it cannot read (see module docs),
        // and reports no errno for it: check with std first.
        let meta = std::fs::metadata(&path).map_err(|e| io_error(&e, context()))?;
        if !meta.is_file() {
            let errno = if meta.is_dir() {
                libc::EISDIR
            } else {
                libc::EINVAL
            };
            return Err(Error::wrapper(
                PARSE,
                context(),
                errno,
                format!("{}: not a regular file", strerror(errno)),
            ));
        }
        let bytes = std::fs::read(&path).map_err(|e| io_error(&e, context()))?;
        let text = String::from_utf8_lossy(&bytes);

        // SAFETY: c_path is a valid NUL-terminated string that outlives the call.
        let ptr = unsafe { sys::comedi_parse_calibration_file(c_path.as_ptr()) };
        let Some(ptr) = NonNull::new(ptr) else {
            return Err(Error::wrapper(
                PARSE,
                context(),
                libc::EINVAL,
                "not a valid comedi calibration file (libcomedi's parser printed the \
                 offending line to stderr)",
            ));
        };
        Ok(Calibration {
            ptr,
            driver_name: header_string(&text, "driver_name"),
            board_name: header_string(&text, "board_name"),
            path,
        })
    }

    /// The device's default calibration file, the one `comedi_soft_calibrate` writes
    /// (`comedi_get_default_calibration_path`, then [`from_file`](Self::from_file));
    /// `Ok(None)` when that file does not exist.
    pub fn default_for(device: &Device) -> Result<Option<Calibration>> {
        let path = device.default_calibration_path()?;
        match std::fs::metadata(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            _ => Calibration::from_file(path).map(Some),
        }
    }

    /// The file this calibration was parsed from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's `driver_name`, e.g. `ni_pcimio`, if it has one.
    pub fn driver_name(&self) -> Option<&str> {
        self.driver_name.as_deref()
    }

    /// The file's `board_name`, e.g. `pci-6229`, if it has one.
    pub fn board_name(&self) -> Option<&str> {
        self.board_name.as_deref()
    }

    /// The software-calibration polynomial of a channel and range
    /// (`comedi_get_softcal_converter`; selection rules in the module docs). No entry
    /// is an error (`EINVAL`: libcomedi itself reports no errno).
    pub fn softcal_converter(
        &self,
        subdevice: u32,
        channel: u32,
        range: u32,
        direction: Direction,
    ) -> Result<Polynomial> {
        let mut poly = sys::comedi_polynomial_t::default();
        // SAFETY: self.ptr is a live parsed calibration; `poly` is a valid out-pointer.
        let ret = unsafe {
            sys::comedi_get_softcal_converter(
                subdevice,
                channel,
                range,
                direction.raw(),
                self.ptr.as_ptr(),
                &mut poly,
            )
        };
        if ret != 0 {
            return Err(Error::wrapper(
                "comedi_get_softcal_converter",
                format!(
                    "{}, subdevice {subdevice}, channel {channel}, range {range}",
                    self.path.display()
                ),
                libc::EINVAL,
                format!(
                    "no software calibration {} for this subdevice, channel and range",
                    match direction {
                        Direction::ToPhysical => "to physical units",
                        Direction::FromPhysical => "from physical units",
                    }
                ),
            ));
        }
        Ok(poly.into())
    }

    /// The raw parsed calibration, for calls this wrapper does not cover. It stays
    /// owned by the `Calibration`.
    pub fn as_raw(&self) -> *mut sys::comedi_calibration_t {
        self.ptr.as_ptr()
    }

    /// Whether the file was written for this device's driver and board. A file
    /// without names matches any device (libcomedi's softcal lookup checks neither).
    pub(crate) fn check_device(&self, device: &Device) -> Result<()> {
        let driver = device.driver_name()?;
        let board = device.board_name()?;
        let wrong = |file: Option<&str>, dev: &str| file.is_some_and(|f| f != dev);
        if wrong(self.driver_name(), driver) || wrong(self.board_name(), board) {
            return Err(Error::wrapper(
                "comedi_get_softcal_converter",
                format!(
                    "{}, device {}",
                    self.path.display(),
                    device.path().display()
                ),
                libc::EINVAL,
                format!(
                    "the calibration file is for {} {}, but the device is {driver} {board}",
                    self.driver_name().unwrap_or("(any driver)"),
                    self.board_name().unwrap_or("(any board)"),
                ),
            ));
        }
        Ok(())
    }
}

impl Drop for Calibration {
    /// Frees the parsed file (`comedi_cleanup_calibration`).
    fn drop(&mut self) {
        // SAFETY: self.ptr came from comedi_parse_calibration_file and is freed
        // exactly once, here.
        unsafe { sys::comedi_cleanup_calibration(self.ptr.as_ptr()) }
    }
}

fn io_error(e: &std::io::Error, context: String) -> Error {
    let errno = e.raw_os_error().unwrap_or(libc::EIO);
    Error::from_errno(PARSE, context, errno)
}

/// The string value of a top-level `key => "value"` of a file libcomedi has already
/// parsed: libcomedi's parsed struct is not part of its ABI, so the names are read
/// from the text. Skips `#` comments, as the lexer does.
fn header_string(text: &str, key: &str) -> Option<String> {
    let mut rest = text;
    loop {
        // Drop a comment or a string literal before searching, so neither can fake a key.
        let next = rest.find(['#', '"', key.as_bytes()[0] as char])?;
        rest = &rest[next..];
        if rest.starts_with('#') {
            rest = rest.find('\n').map_or("", |nl| &rest[nl..]);
        } else if rest.starts_with('"') {
            let end = rest[1..].find('"')?;
            rest = &rest[end + 2..];
        } else if let Some(after) = rest.strip_prefix(key) {
            let after = after.trim_start().strip_prefix("=>")?.trim_start();
            let value = after.strip_prefix('"')?;
            return Some(value[..value.find('"')?].to_string());
        } else {
            rest = &rest[1..];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::header_string;

    #[test]
    fn header_names_are_read_outside_comments_and_strings() {
        let text = "# driver_name => \"commented\"\n{\n\tdriver_name => \"ni_pcimio\",\n\
                    \tboard_name => \"pci-6229\",\n}";
        assert_eq!(
            header_string(text, "driver_name").as_deref(),
            Some("ni_pcimio")
        );
        assert_eq!(
            header_string(text, "board_name").as_deref(),
            Some("pci-6229")
        );
        assert_eq!(header_string("{ }", "board_name"), None);
        let tricky = "{ driver_name => \"board_name\", board_name => \"x\" }";
        assert_eq!(header_string(tricky, "board_name").as_deref(), Some("x"));
    }
}
