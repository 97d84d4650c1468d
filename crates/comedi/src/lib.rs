//! # comedi: a safe wrapper over libcomedi
//!
//! The subset motorlab needs to drive an NI PCI-6229 through `ni_pcimio`: open a device,
//! look up subdevices, channels and ranges, read and write single samples, and convert
//! between raw samples and volts with the board's software calibration. Raw bindings
//! are in `comedi-sys`; every wrapper's doc line names the C function it calls.
//!
//! Design decisions:
//!
//! - **One error type.** Every failure is an [`Error`] holding the C function's name,
//!   the context (device or file path, subdevice, channel, range), `comedi_errno()` and
//!   `comedi_strerror()` text. It is built by one helper that reads the thread-local
//!   errno right after the call; the context string is only built on failure, so
//!   successful reads and writes allocate nothing. Where libcomedi fails without
//!   setting an errno (a range index past the table, no softcal entry, a garbled
//!   calibration file), the wrapper checks first and reports the errno the kernel
//!   would have used.
//! - **RAII handles.** [`Device`] closes in `Drop` (`comedi_close`), [`Calibration`]
//!   frees in `Drop` (`comedi_cleanup_calibration`). Ranges are borrowed from the
//!   device (`&Range` cannot outlive it), because `comedi_close` frees them. Handles
//!   are `Send`, not `Sync`.
//! - **Conversions in Rust.** [`InputConverter`] and [`OutputConverter`] ask libcomedi
//!   once, at start, for one polynomial per channel and range — the software
//!   calibration from a [`Calibration`] file when it has an entry, else the nominal
//!   (hardcal) conversion, and [`CalibrationSource`] says which — and evaluate it in
//!   Rust on every tick: no allocation, lock or C call. Hence
//!   `comedi_set_global_oor_behavior` (process-global, NaN by default) is never needed:
//!   raw 0 and raw ≥ maxdata are reported as [`Saturated`], and outputs are rounded
//!   and clamped to `0..=maxdata` (`comedi_from_physical` does not clamp).
//! - **libcomedi's log level is left alone.** At its default level (1) libcomedi prints
//!   nothing on a failed call (comedilib `lib/error.c` prints from level 2), so
//!   there is nothing to quiet, and a user can still debug with
//!   `COMEDILIB_LOGLEVEL=3`. The one unconditional print is the calibration parser's
//!   "syntax error / input error on line N" on stderr, which does help.

pub mod calibration;
pub mod converter;
pub mod device;
pub mod error;
pub mod polynomial;
pub mod range;
pub mod subdevice;

pub use calibration::Calibration;
pub use converter::{CalibrationSource, HardcalReason, InputConverter, OutputConverter, Saturated};
pub use device::Device;
pub use error::{Error, Result};
pub use polynomial::{Direction, Polynomial};
pub use range::{Range, Unit};
pub use subdevice::{Aref, SubdeviceFlags, SubdeviceType};
