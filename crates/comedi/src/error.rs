//! The one error type: which libcomedi function failed, on what, and why.
//!
//! Every failing call is turned into an [`Error`] by [`last_error`], which reads
//! `comedi_errno()` right after the call, on the same thread (libcomedi keeps it in a
//! thread-local variable), before anything else can overwrite it.
//!
//! **A failed sample transfer allocates nothing either.** `comedi_data_read`,
//! `comedi_data_read_delayed` and `comedi_data_write` are what a real-time loop calls
//! every tick, and their failure is the loop's error path: their error keeps its
//! context as fields (the device's shared path, subdevice, channel, range, aref, raw)
//! and its text as the errno, both turned into words only when displayed
//! (`comedi_strerror` is asked then). Every other call (opening, queries, ranges,
//! converters, calibration files: start-up work) builds its context string on failure
//! and copies `comedi_strerror`'s text at once; a successful call allocates nothing.
//!
//! Some libcomedi functions fail without setting any errno (`comedi_get_range` for a
//! range index past the table, `comedi_get_softcal_converter`, the calibration parser):
//! `comedi_errno()` would then report a stale value. The wrapper checks those cases
//! itself and builds the error with [`Error::wrapper`], using the libc errno a kernel
//! would have used (`EINVAL` for a bad argument, `ENOENT`, `EISDIR`, …) and a message
//! that says what was wrong.

use std::borrow::Cow;
use std::ffi::CStr;
use std::fmt;
use std::path::Path;
use std::sync::Arc;

use crate::Aref;

/// An error of a libcomedi call: which C function, on what, `comedi_errno()` and
/// `comedi_strerror()` text.
///
/// Display: `comedi_data_read(/dev/comedi0, subdevice 0, channel 3, range 0, aref diff):
/// Input/output error (errno 5)`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Error {
    function: &'static str,
    context: Context,
    errno: i32,
    message: Message,
}

/// What a failed call was about.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Context {
    /// Words built on failure (start-up calls).
    Text(String),
    /// A sample transfer, as fields: nothing is built until it is displayed.
    Sample {
        /// The device's path, shared with the [`Device`](crate::Device): cloning it
        /// counts a reference, it does not allocate.
        path: Arc<Path>,
        subdevice: u32,
        channel: u32,
        range: u32,
        aref: Aref,
        /// The raw value written, for a write.
        raw: Option<u32>,
    },
}

impl fmt::Display for Context {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Context::Text(text) => f.write_str(text),
            Context::Sample {
                path,
                subdevice,
                channel,
                range,
                aref,
                raw,
            } => {
                write!(
                    f,
                    "{}, subdevice {subdevice}, channel {channel}, range {range}, aref {aref}",
                    path.display()
                )?;
                match raw {
                    Some(raw) => write!(f, ", raw {raw}"),
                    None => Ok(()),
                }
            }
        }
    }
}

/// Why a call failed, in words.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Message {
    /// `comedi_strerror(errno)`, asked when displayed.
    Strerror,
    /// Text copied or written at the failure.
    Text(String),
}

impl Error {
    /// The libcomedi function that failed, e.g. `"comedi_data_read"`.
    pub fn function(&self) -> &'static str {
        self.function
    }

    /// The error code: a libc errno (`EIO` = 5, `EINVAL` = 22, `ENODEV` = 19, …) or a
    /// comedilib code from `comedi_errno.h` (`0x1000..=0x1008`, e.g. `0x1004`
    /// "Invalid channel", which libcomedi reports itself for a channel past the
    /// subdevice's count). For failures libcomedi reports no errno for, the errno the
    /// kernel would have used (see the module docs).
    pub fn errno(&self) -> i32 {
        self.errno
    }

    /// `comedi_strerror(errno)`, or the wrapper's own description where libcomedi
    /// gives none. Borrowed, except for a failed sample transfer, whose text is only
    /// looked up now (see the module docs).
    pub fn message(&self) -> Cow<'_, str> {
        match &self.message {
            Message::Strerror => Cow::Owned(strerror(self.errno)),
            Message::Text(text) => Cow::Borrowed(text),
        }
    }

    /// What the call was about: the device or file path and the subdevice, channel and
    /// range involved, e.g. `"/dev/comedi0, subdevice 0, channel 3"`. Borrowed, except
    /// for a failed sample transfer, whose context is written out now.
    pub fn context(&self) -> Cow<'_, str> {
        match &self.context {
            Context::Text(text) => Cow::Borrowed(text),
            sample => Cow::Owned(sample.to_string()),
        }
    }

    /// An error the wrapper detected itself, before or instead of trusting
    /// `comedi_errno()`.
    pub(crate) fn wrapper(
        function: &'static str,
        context: impl Into<String>,
        errno: i32,
        message: impl Into<String>,
    ) -> Error {
        Error {
            function,
            context: Context::Text(context.into()),
            errno,
            message: Message::Text(message.into()),
        }
    }

    /// An error carrying a libc errno (e.g. from `std::io`), described by
    /// `comedi_strerror` (which falls back to `strerror` for libc codes).
    pub(crate) fn from_errno(
        function: &'static str,
        context: impl Into<String>,
        errno: i32,
    ) -> Error {
        Error::wrapper(function, context, errno, strerror(errno))
    }

    /// The same error reported under another function name (the public method that
    /// made a helper call).
    pub(crate) fn in_function(mut self, function: &'static str) -> Error {
        self.function = function;
        self
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}({}): {} (errno {})",
            self.function,
            self.context,
            self.message(),
            self.errno
        )
    }
}

impl std::error::Error for Error {}

/// A `Result` whose error is [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// The error of the libcomedi call that just failed on this thread: reads
/// `comedi_errno()` first, then builds the context (only now: no allocation on
/// success paths) and copies `comedi_strerror`'s text.
pub(crate) fn last_error(function: &'static str, context: impl FnOnce() -> String) -> Error {
    let errno = comedi_errno();
    Error::wrapper(function, context(), errno, strerror(errno))
}

/// [`last_error`] for a sample transfer: the context stays fields and the text stays
/// the errno, so the failure allocates nothing (see the module docs).
pub(crate) fn last_transfer_error(function: &'static str, context: Context) -> Error {
    Error {
        function,
        context,
        errno: comedi_errno(),
        message: Message::Strerror,
    }
}

fn comedi_errno() -> i32 {
    // SAFETY: comedi_errno takes no arguments and only reads libcomedi's thread-local
    // error variable.
    unsafe { comedi_sys::comedi_errno() }
}

/// `comedi_strerror(errno)` as an owned string.
pub(crate) fn strerror(errno: i32) -> String {
    // SAFETY: comedi_strerror accepts any integer: comedilib codes index its own
    // static table, anything else goes to libc's strerror. Both return a pointer to a
    // NUL-terminated string that stays valid at least until the next strerror call on
    // this thread; it is copied out immediately.
    let ptr = unsafe { comedi_sys::comedi_strerror(errno) };
    if ptr.is_null() {
        return format!("unknown error {errno}");
    }
    // SAFETY: non-null, NUL-terminated (see above), read before any other call.
    unsafe { CStr::from_ptr(ptr) }
        .to_string_lossy()
        .into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_names_function_context_message_and_errno() {
        let e = Error::from_errno(
            "comedi_data_read",
            "/dev/comedi0, subdevice 0, channel 3",
            libc::EIO,
        );
        assert_eq!(
            e.to_string(),
            "comedi_data_read(/dev/comedi0, subdevice 0, channel 3): Input/output error (errno 5)"
        );
        assert_eq!(e.function(), "comedi_data_read");
        assert_eq!(e.errno(), 5);
        assert_eq!(e.message(), "Input/output error");
        assert_eq!(e.context(), "/dev/comedi0, subdevice 0, channel 3");
    }

    #[test]
    fn comedilib_codes_have_their_own_text() {
        assert_eq!(strerror(comedi_sys::COMEDI_NOERROR + 4), "Invalid channel");
    }
}
