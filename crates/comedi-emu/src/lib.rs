//! # comedi-emu: an emulated NI PCI-6229 under the real libcomedi
//!
//! **Test support only: never link this crate into a production binary.** It defines
//! the C functions `open`, `close` and `ioctl` for the whole executable.
//!
//! ## The design decision
//! The emulator sits at libcomedi's kernel boundary, not in front of libcomedi: the
//! unmodified system `libcomedi.so.0` runs, and only its system calls are answered
//! by Rust. libcomedi talks to the kernel through `open`, `close`, `fstat` and
//! `ioctl` alone; this crate interposes `open`, `close` and `ioctl` (an executable's
//! definitions win over libc's for every shared library), answers the Comedi ioctls
//! for registered emulated paths the way `drivers/comedi` with `ni_pcimio` would
//! (same payloads, same checks in the same order, same errnos), and passes every other
//! call to libc. So the code under test goes through exactly the libcomedi calls,
//! range tables, conversions and error paths it meets on the real card. See
//! `interpose` for how the symbols are guaranteed to be linked and bound, and
//! [`Board::pci6229`] for the subdevice table and where it comes from.
//!
//! ## Use
//! ```no_run
//! use comedi_emu::{Board, EmulatedDevice, Plant};
//!
//! struct Gain(f64, f64);
//! impl Plant for Gain {
//!     fn write(&mut self, _channel: u32, volts: f64) { self.1 = volts; }
//!     fn read(&mut self, _channel: u32, _aref: u32) -> f64 { self.0 * self.1 }
//! }
//!
//! let dev = EmulatedDevice::new(Board::pci6229());
//! dev.set_plant(Gain(0.5, 0.0));
//! // comedi_open(dev.path()) … comedi_data_write / comedi_data_read as on the card
//! ```
//!
//! In another crate's tests: add `comedi-emu` as a dev-dependency (never a normal
//! one), create the [`EmulatedDevice`] first, then open [`EmulatedDevice::path`]
//! through libcomedi as if it were `/dev/comedi0`. Every test executable that creates
//! a device gets the interposer; in such an executable every `open`/`close`/`ioctl`
//! of the process goes through it (a table lookup, then libc).
//!
//! ## What is and is not modelled
//! Instruction mode: AI reads (offset binary over the selected range, saturating at
//! 0 and maxdata), AO writes (and their readback), digital lines (`INSN_BITS`, and
//! `INSN_READ`/`INSN_WRITE`/`INSN_CONFIG` direction on DIO, PFI and RTSI), counters
//! and the frequency output as plain registers, `INSN_GTOD`, `INSN_WAIT` (busy-waits
//! like the kernel's `udelay`), instruction lists, `COMEDI_LOCK`/`UNLOCK` per open
//! file, `POLL`. The card is described as attached without an IRQ (see
//! [`Board::pci6229`]): there are no commands (`COMEDI_CMD` → EIO, `CANCEL` →
//! EINVAL), so `read()` on the descriptor returns end-of-file. `INSN_CONFIG` other
//! than DIO direction answers EINVAL. Calibration is not emulated: the code under test
//! reads a fixture calibration file, as it would on the real card.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

mod board;
mod device;
#[cfg(test)]
mod header_check;
mod interpose;

pub use board::Board;

use board::Kind;
use device::{State, raw_to_volts};

/// What sits behind the card: receives analog-output voltages, produces analog-input
/// voltages.
///
/// Its methods are called with the device's internal lock held, from whichever thread
/// issued the libcomedi call: they must not call libcomedi nor the device's
/// [`EmulatedDevice`] methods (either would deadlock) and should be quick. A panic in
/// them fails that ioctl with EIO; the device stays usable.
pub trait Plant: Send {
    /// An analog output was written: channel and the nominal volts of the raw value.
    fn write(&mut self, channel: u32, volts: f64);
    /// An analog input is sampled: channel, aref (`AREF_*` value) → volts at the pins.
    fn read(&mut self, channel: u32, aref: u32) -> f64;
}

/// Injectable failures. Several can be active at once; [`EmulatedDevice::clear_faults`]
/// clears all of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// The next analog-input read (an `INSN_READ` on AI with at least one sample; the
    /// zero-sample hint of `comedi_data_read_hint`/`_delayed` does not count) fails
    /// with this errno (e.g. `libc::EIO`), once. An errno ≤ 0 becomes EIO.
    ReadError(i32),
    /// The next analog-output write (at least one sample) fails with this errno, once.
    /// The output keeps its previous value. An errno ≤ 0 becomes EIO.
    WriteError(i32),
    /// Every instruction on AI/AO fails with EBUSY until cleared (another process holds
    /// the subdevice); SUBDINFO reports `SDF_BUSY` on them and `COMEDI_LOCK` fails.
    Busy,
    /// The device is gone (card removed / driver detached): every ioctl on open fds
    /// fails with ENODEV, and opening the path fails with ENODEV, until cleared.
    Gone,
}

/// Activity seen by a device since it was created.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Successful opens of the device path.
    pub opens: u64,
    /// Closes of descriptors opened on it.
    pub closes: u64,
    /// Analog-input conversions delivered (samples of successful AI `INSN_READ`s: one
    /// per `comedi_data_read` or `comedi_data_read_delayed`).
    pub reads: u64,
    /// Analog-output updates performed (samples of successful AO `INSN_WRITE`s: one per
    /// `comedi_data_write`).
    pub writes: u64,
}

/// The part of a device the interposer shares with [`EmulatedDevice`].
pub(crate) struct Shared {
    pub(crate) board: Board,
    pub(crate) state: Mutex<State>,
    detached: AtomicBool,
}

impl Shared {
    pub(crate) fn is_detached(&self) -> bool {
        self.detached.load(Ordering::SeqCst)
    }
}

/// Locks a device's state, recovering from a poisoned mutex (a panicking plant must
/// not take every later call down with it).
pub(crate) fn lock(m: &Mutex<State>) -> MutexGuard<'_, State> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// An emulated device registered at a unique path while it lives (unregistered on
/// drop; fds still open on it then fail with ENODEV).
pub struct EmulatedDevice {
    path: String,
    shared: Arc<Shared>,
}

static NEXT_ID: AtomicU64 = AtomicU64::new(0);

impl EmulatedDevice {
    /// Registers `board` at a fresh unique path (`/dev/comedi-emu/<pid>-<n>`, never
    /// created on disk), so parallel tests in one process each get their own device.
    ///
    /// # Panics
    /// If the process does not resolve `open`, `close` and `ioctl` to this crate's
    /// definitions (the executable was linked in a way that defeats the interposition,
    /// e.g. statically against libc): nothing would reach the emulator then, and a
    /// clear message beats an ENOENT from `comedi_open`.
    pub fn new(board: Board) -> EmulatedDevice {
        assert!(
            interpose::ensure_interposed(),
            "comedi-emu: open/close/ioctl are not interposed in this executable; \
             libcomedi would reach the real kernel"
        );
        let id = NEXT_ID.fetch_add(1, Ordering::Relaxed);
        let path = format!("{}{}-{id}", interpose::PATH_PREFIX, std::process::id());
        let shared = Arc::new(Shared {
            state: Mutex::new(State::new(&board)),
            board,
            detached: AtomicBool::new(false),
        });
        interpose::register(path.clone(), Arc::clone(&shared));
        EmulatedDevice { path, shared }
    }

    /// The device node path to give to `comedi_open`.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Puts a plant behind the card (AO → plant → AI), replacing any previous one;
    /// while a plant is set, the [`set_ai_volts`](Self::set_ai_volts) values are not
    /// used. Its methods are called with the device's internal lock held: they must
    /// not call libcomedi nor this device's methods (either would deadlock).
    pub fn set_plant(&self, plant: impl Plant + 'static) {
        self.state().plant = Some(Box::new(plant));
    }

    /// Without a plant: the constant voltage an input channel reads (default 0 V).
    pub fn set_ai_volts(&self, channel: u32, volts: f64) {
        self.state().ai_volts.insert(channel, volts);
    }

    /// The last raw value written to an analog output channel (None if never written).
    pub fn ao_raw(&self, channel: u32) -> Option<u32> {
        self.ao_last(channel).map(|(raw, _)| raw)
    }

    /// The same as nominal volts (offset binary over the channel's range:
    /// `min + raw·(max−min)/maxdata`).
    pub fn ao_volts(&self, channel: u32) -> Option<f64> {
        let (raw, range) = self.ao_last(channel)?;
        let ao = &self.shared.board.subdevices[self.shared.board.find(Kind::Ao)?];
        let (min, max) = ao.range_volts(range)?;
        Some(raw_to_volts(raw, min, max, ao.maxdata))
    }

    fn ao_last(&self, channel: u32) -> Option<(u32, u32)> {
        self.state()
            .ao_last
            .get(channel as usize)
            .copied()
            .flatten()
    }

    /// Injects a failure (see [`Fault`]).
    pub fn inject(&self, fault: Fault) {
        let errno = |e: i32| if e > 0 { e } else { libc::EIO };
        let mut st = self.state();
        match fault {
            Fault::ReadError(e) => st.read_error = Some(errno(e)),
            Fault::WriteError(e) => st.write_error = Some(errno(e)),
            Fault::Busy => st.busy = true,
            Fault::Gone => st.gone = true,
        }
    }

    /// Clears every injected failure, pending or lasting.
    pub fn clear_faults(&self) {
        let mut st = self.state();
        st.read_error = None;
        st.write_error = None;
        st.busy = false;
        st.gone = false;
    }

    /// Activity so far.
    pub fn counters(&self) -> Counters {
        self.state().counters
    }

    fn state(&self) -> MutexGuard<'_, State> {
        lock(&self.shared.state)
    }
}

impl Drop for EmulatedDevice {
    fn drop(&mut self) {
        self.shared.detached.store(true, Ordering::SeqCst);
        interpose::unregister(&self.path);
    }
}

impl std::fmt::Debug for EmulatedDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatedDevice")
            .field("path", &self.path)
            .field("board", &self.shared.board.board_name)
            .finish_non_exhaustive()
    }
}

/// Whether `open`, `close` and `ioctl` resolve to this crate's definitions in this
/// process (what `EmulatedDevice::new` asserts).
pub fn interposition_active() -> bool {
    interpose::ensure_interposed()
}
