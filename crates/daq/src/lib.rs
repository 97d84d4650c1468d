//! # motorlab-daq: the card
//!
//! The [`Daq`] trait is what the real-time loop sees of a DAQ card: analog channels
//! and volts, never registers or raw counts; every method is fallible, and every error
//! carries an [`ErrorKind`] that generic code can react to (a saturated input is a bad
//! *measurement*, a vanished device is a dead *card*) and, as data, what failed: an
//! error at a tick allocates nothing (see [`DaqError`]). Two cards implement it: the
//! loopback [`SimCard`] here, and the Comedi card for the NI PCI-6229 (feature
//! `comedi`), which is why ranges and conversions live behind the trait. [`Card`]
//! is whichever of the two a configuration names.

#![forbid(unsafe_code)]

mod card;
#[cfg(feature = "comedi")]
pub mod comedi;
mod error;
mod sim;

pub use card::{
    Aref, COMEDI_SUPPORT, CalibrationChoice, Card, CardSetup, ComediConfig, force_safe_state,
};
pub use error::{DaqError, Detail, ErrorKind};
pub use sim::{SimCard, SimConfig, SimFailure};

use std::fmt;

/// An analog input channel number on the card.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AnalogInput(pub u32);

/// An analog output channel number on the card.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AnalogOutput(pub u32);

/// Which channels the loop uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Channels {
    /// The tachogenerator input.
    pub tach: AnalogInput,
    /// The motor output.
    pub motor: AnalogOutput,
}

impl Default for Channels {
    /// Input 0 and output 0: the simulated card's, and the paper's bench wiring.
    fn default() -> Self {
        Self {
            tach: AnalogInput(0),
            motor: AnalogOutput(0),
        }
    }
}

/// A voltage range `[min_v, max_v]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoltRange {
    /// Lowest volts.
    pub min_v: f64,
    /// Highest volts.
    pub max_v: f64,
}

impl VoltRange {
    /// ±10 V, the PCI-6229's output range and widest input range.
    pub const BIPOLAR_10V: VoltRange = VoltRange {
        min_v: -10.0,
        max_v: 10.0,
    };

    /// Whether `v` is a number inside the range (edges included).
    pub fn contains(&self, v: f64) -> bool {
        v >= self.min_v && v <= self.max_v
    }
}

impl fmt::Display for VoltRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{}, {}] V", self.min_v, self.max_v)
    }
}

/// What the card says about itself, for the status page and provenance records.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CardInfo {
    /// `"sim"` or `"comedi"`.
    pub kind: &'static str,
    /// Board name, e.g. `"pci-6229"`.
    pub board: String,
    /// Where the volts↔counts conversion comes from, in words.
    pub calibration: String,
}

/// A DAQ card as the loop sees it: analog inputs and outputs in volts.
///
/// The loop calls [`Daq::read_volts`], [`Daq::write_volts`] and [`Daq::safe_state`]
/// on its real-time thread, so neither they nor the errors they return may allocate:
/// an error there is fields (a [`Detail`] of the card's own) or fixed words
/// ([`DaqError::fixed`]), never text formatted on the spot.
pub trait Daq {
    /// Describes the card.
    fn info(&self) -> CardInfo;

    /// The range of an input channel as configured.
    fn input_range(&self, channel: AnalogInput) -> Result<VoltRange, DaqError>;

    /// The range of an output channel.
    fn output_range(&self, channel: AnalogOutput) -> Result<VoltRange, DaqError>;

    /// The output channels, for driving all of them to a safe state.
    fn output_channels(&self) -> &[AnalogOutput];

    /// Samples an input. A reading at either end of the range is
    /// `Err(kind = Saturated)`, never a clipped number.
    fn read_volts(&mut self, channel: AnalogInput) -> Result<f64, DaqError>;

    /// Sets an output; the card holds it until the next write (zero-order hold).
    /// NaN or a value outside [`Daq::output_range`] is `Err(kind = OutOfRange)` and
    /// changes nothing.
    fn write_volts(&mut self, channel: AnalogOutput, volts: f64) -> Result<(), DaqError>;

    /// The loop missed `periods` sample instants and is about to sample again. A real
    /// card ignores this (its world runs in real time); the simulated card, whose clock
    /// is the sample count, advances its plant over them with the held voltage so that
    /// a late loop sees the motor where it really would be.
    fn missed_periods(&mut self, periods: u64) {
        let _ = periods;
    }

    /// Puts the world behind the card back where a fresh card starts it, if the card
    /// can: the simulated card's motor at rest and its noise from the seed again, so an
    /// experiment started now is exactly `motorlab simulate`'s. Returns whether it
    /// did; a real card cannot (its motor comes to rest by itself at 0 V).
    fn restart_at_rest(&mut self) -> bool {
        false
    }

    /// Drives every output to 0 V. Tries all channels and reports the first failure.
    fn safe_state(&mut self) -> Result<(), DaqError> {
        let mut first = Ok(());
        for i in 0..self.output_channels().len() {
            let ch = self.output_channels()[i];
            if let Err(e) = self.write_volts(ch, 0.0)
                && first.is_ok()
            {
                first = Err(e);
            }
        }
        first
    }
}
