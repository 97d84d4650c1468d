//! Which card a bench uses, and opening it.
//!
//! The configuration types are always compiled — a configuration for the PCI-6229 can
//! be checked on a machine without libcomedi — while the Comedi card itself is behind
//! the `comedi` feature. [`Card`] dispatches statically to whichever card was opened,
//! so the loop stays generic over one concrete type.

use std::path::PathBuf;

use crate::{AnalogInput, AnalogOutput, CardInfo, Daq, DaqError, ErrorKind, SimCard, SimConfig};
use crate::{Channels, VoltRange};

/// Analog reference of an input, as Comedi names them, and as `[card.comedi] ai_aref`
/// spells them (`"diff"`, `"ground"`, `"common"`, `"other"`).
///
/// The one definition above the FFI: the configuration deserializes it, the Comedi
/// card converts it to `comedi::Aref` at its boundary. That second, FFI-level type
/// stays in the `comedi` crate, which knows the `AREF_*` values and must not depend
/// on this one; this one must build without libcomedi (the `comedi` feature is
/// optional).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Aref {
    /// Differential: channel n against n + 8 on the PCI-6229.
    Diff,
    /// Referenced to analog ground (RSE).
    Ground,
    /// Referenced to AISENSE (NRSE).
    Common,
    /// Board-specific.
    Other,
}

impl Aref {
    /// The configuration spelling.
    pub fn name(self) -> &'static str {
        match self {
            Aref::Ground => "ground",
            Aref::Common => "common",
            Aref::Diff => "diff",
            Aref::Other => "other",
        }
    }
}

/// Where the counts↔volts conversion comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CalibrationChoice {
    /// The file `comedi_soft_calibrate` writes for this device, if it exists;
    /// otherwise the nominal conversion, reported loudly.
    Default,
    /// This file; it must exist and parse.
    File(PathBuf),
    /// The nominal conversion, on purpose.
    Nominal,
}

/// Settings of a Comedi card (`[card.comedi]`).
#[derive(Debug, Clone, PartialEq)]
pub struct ComediConfig {
    /// Device node, e.g. `/dev/comedi0`.
    pub device: PathBuf,
    /// The board the self-check expects, e.g. `pci-6229`.
    pub board: String,
    /// Analog-input subdevice; `None`: the first analog-input subdevice.
    pub ai_subdevice: Option<u32>,
    /// The tachogenerator's input channel.
    pub ai_channel: u32,
    /// Input range index (PCI-6229: 0 = ±10 V, 1 = ±5 V, 2 = ±1 V, 3 = ±0.2 V).
    pub ai_range: u32,
    /// Input reference.
    pub ai_aref: Aref,
    /// Analog-output subdevice; `None`: the first analog-output subdevice.
    pub ao_subdevice: Option<u32>,
    /// The motor amplifier's output channel.
    pub ao_channel: u32,
    /// Output range index (PCI-6229: 0 = ±10 V, its only one).
    pub ao_range: u32,
    /// Calibration source.
    pub calibration: CalibrationChoice,
    /// Tachogenerator gain (V per rad/s).
    pub tach_v_per_rad_s: f64,
}

/// A card, ready to be opened.
#[derive(Debug, Clone, PartialEq)]
pub enum CardSetup {
    /// The loopback simulated card.
    Sim(SimConfig),
    /// A Comedi device (the NI PCI-6229 of the paper's bench).
    Comedi(ComediConfig),
}

impl CardSetup {
    /// Tachogenerator gain (V per rad/s): the loop divides the tach volts by it.
    pub fn tach_v_per_rad_s(&self) -> f64 {
        match self {
            CardSetup::Sim(s) => s.tach_v_per_rad_s,
            CardSetup::Comedi(c) => c.tach_v_per_rad_s,
        }
    }

    /// The channels the loop reads and writes.
    pub fn channels(&self) -> Channels {
        match self {
            CardSetup::Sim(_) => Channels::default(),
            CardSetup::Comedi(c) => Channels {
                tach: AnalogInput(c.ai_channel),
                motor: AnalogOutput(c.ao_channel),
            },
        }
    }

    /// `"sim"` or `"comedi"`.
    pub fn kind(&self) -> &'static str {
        match self {
            CardSetup::Sim(_) => "sim",
            CardSetup::Comedi(_) => "comedi",
        }
    }
}

/// The card that was opened.
#[derive(Debug)]
pub enum Card {
    /// The loopback simulated card.
    Sim(SimCard),
    /// A Comedi device.
    #[cfg(feature = "comedi")]
    Comedi(crate::comedi::ComediCard),
}

/// Whether this build can open Comedi cards.
pub const COMEDI_SUPPORT: bool = cfg!(feature = "comedi");

impl Card {
    /// Opens the card. A Comedi card runs its start-up self-check first (board,
    /// channels, ranges, calibration) and fails with one error naming the device and
    /// the value that is wrong.
    pub fn open(setup: &CardSetup) -> Result<Card, DaqError> {
        match setup {
            CardSetup::Sim(cfg) => SimCard::new(cfg.clone())
                .map(Card::Sim)
                .map_err(|e| DaqError::new(ErrorKind::Other, format!("simulated card: {e}"))),
            #[cfg(feature = "comedi")]
            CardSetup::Comedi(cfg) => crate::comedi::ComediCard::open(cfg).map(Card::Comedi),
            #[cfg(not(feature = "comedi"))]
            CardSetup::Comedi(cfg) => Err(no_comedi(cfg)),
        }
    }

    /// The start-up self-check's report, one line per fact (empty for the simulated
    /// card, which has nothing to check).
    pub fn self_check(&self) -> Vec<String> {
        match self {
            Card::Sim(_) => Vec::new(),
            #[cfg(feature = "comedi")]
            Card::Comedi(c) => c.self_check().to_vec(),
        }
    }

    /// Warnings from the self-check that a user must see (the nominal conversion in
    /// use on a board that needs software calibration, say).
    pub fn warnings(&self) -> Vec<String> {
        match self {
            Card::Sim(_) => Vec::new(),
            #[cfg(feature = "comedi")]
            Card::Comedi(c) => c.warnings().to_vec(),
        }
    }
}

/// Drives the configured card's outputs to 0 V without the full self-check (for a
/// service manager's stop hook after a crash: Comedi keeps the last output value).
/// Returns what was done, in words.
pub fn force_safe_state(setup: &CardSetup) -> Result<String, DaqError> {
    match setup {
        CardSetup::Sim(_) => Ok(
            "simulated card: no hardware output to drive (a simulated card starts at 0 V)"
                .to_string(),
        ),
        #[cfg(feature = "comedi")]
        CardSetup::Comedi(cfg) => crate::comedi::force_zero(cfg),
        #[cfg(not(feature = "comedi"))]
        CardSetup::Comedi(cfg) => Err(no_comedi(cfg)),
    }
}

#[cfg(not(feature = "comedi"))]
fn no_comedi(cfg: &ComediConfig) -> DaqError {
    DaqError::new(
        ErrorKind::Other,
        format!(
            "comedi card {}: this motorlab was built without Comedi support; rebuild it with \
             `cargo build --release -p motorlab --features comedi` (needs libcomedi-dev)",
            cfg.device.display()
        ),
    )
}

macro_rules! each_card {
    ($self:ident, $card:ident => $e:expr) => {
        match $self {
            Card::Sim($card) => $e,
            #[cfg(feature = "comedi")]
            Card::Comedi($card) => $e,
        }
    };
}

impl Daq for Card {
    fn info(&self) -> CardInfo {
        each_card!(self, c => c.info())
    }

    fn input_range(&self, channel: AnalogInput) -> Result<VoltRange, DaqError> {
        each_card!(self, c => c.input_range(channel))
    }

    fn output_range(&self, channel: AnalogOutput) -> Result<VoltRange, DaqError> {
        each_card!(self, c => c.output_range(channel))
    }

    fn output_channels(&self) -> &[AnalogOutput] {
        each_card!(self, c => c.output_channels())
    }

    #[inline]
    fn read_volts(&mut self, channel: AnalogInput) -> Result<f64, DaqError> {
        each_card!(self, c => c.read_volts(channel))
    }

    #[inline]
    fn write_volts(&mut self, channel: AnalogOutput, volts: f64) -> Result<(), DaqError> {
        each_card!(self, c => c.write_volts(channel, volts))
    }

    fn missed_periods(&mut self, periods: u64) {
        each_card!(self, c => c.missed_periods(periods))
    }

    fn restart_at_rest(&mut self) -> bool {
        each_card!(self, c => c.restart_at_rest())
    }

    fn safe_state(&mut self) -> Result<(), DaqError> {
        each_card!(self, c => c.safe_state())
    }
}
