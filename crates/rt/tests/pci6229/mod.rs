//! The emulated NI PCI-6229 with the paper's simulated motor behind it, shared by the
//! loop's tests that run on the Comedi card (`comedi.rs`, `no_alloc.rs`).
#![allow(dead_code)]

use std::path::PathBuf;

use comedi_emu::{Board, EmulatedDevice, Plant};
use motorlab_daq::{
    AnalogInput, AnalogOutput, Aref, CalibrationChoice, Card, CardSetup, ComediConfig, Daq, SimCard,
};

use crate::util::setup;

/// Raw 0 V on the ±10 V output (nominal conversion).
pub const ZERO_RAW: u32 = 32768;

/// The simulated motor and tachogenerator, wired to AO0 and AI0 of the emulated card.
pub struct Motor(pub SimCard);

impl Plant for Motor {
    fn write(&mut self, channel: u32, volts: f64) {
        if channel == 0 {
            // The emulated card only produces volts inside its range.
            let _ = self.0.write_volts(AnalogOutput(0), volts);
        }
    }

    fn read(&mut self, channel: u32, _aref: u32) -> f64 {
        if channel != 0 {
            return 0.0;
        }
        // The simulated tachogenerator reports saturation as an error; at the pins
        // that is a voltage beyond the range.
        self.0.read_volts(AnalogInput(0)).unwrap_or(10.5)
    }
}

/// An emulated PCI-6229 with the paper's simulated bench behind it (unquantized: the
/// emulated ADC quantizes).
pub fn bench() -> EmulatedDevice {
    let s = setup("paper.toml");
    let motorlab_daq::CardSetup::Sim(mut cfg) = s.card.clone() else {
        unreachable!("paper.toml has a simulated card")
    };
    cfg.quantize = false;
    let dev = EmulatedDevice::new(Board::pci6229());
    dev.set_plant(Motor(SimCard::new(cfg).unwrap()));
    dev
}

/// The Comedi card on `dev`: AI0 (differential) and AO0, ±10 V, nominal conversion.
pub fn comedi_card(dev: &EmulatedDevice) -> Card {
    Card::open(&CardSetup::Comedi(ComediConfig {
        device: PathBuf::from(dev.path()),
        board: "pci-6229".to_string(),
        ai_subdevice: None,
        ai_channel: 0,
        ai_range: 0,
        ai_aref: Aref::Diff,
        ao_subdevice: None,
        ao_channel: 0,
        ao_range: 0,
        calibration: CalibrationChoice::Nominal,
        tach_v_per_rad_s: 1.0,
    }))
    .unwrap()
}
