//! Fixtures shared by the loop's tests: the repository's configurations, the
//! simulated card, and a card that fails or panics on cue.
#![allow(dead_code)]

use std::path::Path;

use motorlab_config::{CardSetup, Setup};
use motorlab_daq::{
    AnalogInput, AnalogOutput, CardInfo, Daq, DaqError, ErrorKind, SimCard, VoltRange,
};
use motorlab_fdd::Detector;
use motorlab_rt::{Channels, Engine};

/// A configuration from `config/`.
pub fn setup(name: &str) -> Setup {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(name);
    motorlab_config::load(&path).unwrap()
}

/// The configuration's simulated card.
pub fn sim(setup: &Setup) -> SimCard {
    let CardSetup::Sim(cfg) = &setup.card else {
        panic!("not a simulated card")
    };
    SimCard::new(cfg.clone()).unwrap()
}

/// The configuration's simulated card without noise or quantization, so that two
/// runs can be compared value for value.
pub fn quiet_sim_config(setup: &Setup) -> motorlab_daq::SimConfig {
    let CardSetup::Sim(cfg) = &setup.card else {
        panic!("not a simulated card")
    };
    let mut cfg = cfg.clone();
    cfg.noise_std_rad_s = 0.0;
    cfg.quantize = false;
    cfg
}

/// An engine on `card` with the configuration's observer, band and detectors (as
/// the daemon builds it).
pub fn engine<D: Daq>(setup: &Setup, card: D) -> Engine<D> {
    Engine::new(
        card,
        Detector::new(&setup.design.observer, setup.alarm).with_sequential(setup.sequential()),
        Channels::default(),
        setup.card.tach_v_per_rad_s(),
    )
}

/// What a [`ScriptedCard`] does at a given read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cue {
    /// Fails like a card pulled mid-run.
    Fail,
    /// Panics (a bug in a driver).
    Panic,
}

/// A card (the simulated one unless said otherwise) with a failure from the `at`-th
/// read (0-based) and a log of every voltage written.
pub struct ScriptedCard<D = SimCard> {
    pub inner: D,
    pub reads: u64,
    pub cue: Option<(u64, Cue)>,
    pub writes: Vec<f64>,
}

impl<D: Daq> ScriptedCard<D> {
    pub fn new(inner: D, cue: Option<(u64, Cue)>) -> Self {
        Self {
            inner,
            reads: 0,
            cue,
            writes: Vec::new(),
        }
    }
}

impl<D: Daq> Daq for ScriptedCard<D> {
    fn info(&self) -> CardInfo {
        self.inner.info()
    }
    fn input_range(&self, c: AnalogInput) -> Result<VoltRange, DaqError> {
        self.inner.input_range(c)
    }
    fn output_range(&self, c: AnalogOutput) -> Result<VoltRange, DaqError> {
        self.inner.output_range(c)
    }
    fn output_channels(&self) -> &[AnalogOutput] {
        self.inner.output_channels()
    }
    fn read_volts(&mut self, c: AnalogInput) -> Result<f64, DaqError> {
        let n = self.reads;
        self.reads += 1;
        match self.cue {
            Some((at, Cue::Fail)) if n >= at => Err(DaqError::new(
                ErrorKind::Io,
                "comedi_data_read: Input/output error",
            )),
            Some((at, Cue::Panic)) if n == at => panic!("driver bug at read {n}"),
            _ => self.inner.read_volts(c),
        }
    }
    fn write_volts(&mut self, c: AnalogOutput, v: f64) -> Result<(), DaqError> {
        self.writes.push(v);
        self.inner.write_volts(c, v)
    }
    fn missed_periods(&mut self, periods: u64) {
        self.inner.missed_periods(periods);
    }
    fn restart_at_rest(&mut self) -> bool {
        self.inner.restart_at_rest()
    }
}
