//! The engine and its detector, built from a configuration on a card.
//!
//! Key decision: one construction for every run — `motorlab simulate`,
//! `motorlab loop-bench`, the daemon's start and its re-arm — so that all of them
//! run the configuration's observer on the configuration's channels with its
//! tachogenerator gain. Only the alarm settings may differ: a re-armed loop keeps
//! the band in force (perhaps a calibrated one), not the file's.

use motorlab_config::Setup;
use motorlab_daq::Daq;
use motorlab_fdd::{AlarmConfig, Detector};
use motorlab_rt::Engine;

/// The engine of `setup` on `card`: the designed observer, the alarm settings
/// `alarm` (the configuration's when `None`), the `[[detectors]]` beside the band,
/// the configured channels and tachogenerator gain.
pub fn engine<D: Daq>(setup: &Setup, card: D, alarm: Option<AlarmConfig>) -> Engine<D> {
    Engine::new(
        card,
        Detector::new(&setup.design.observer, alarm.unwrap_or(setup.alarm))
            .with_sequential(setup.sequential()),
        setup.card.channels(),
        setup.card.tach_v_per_rad_s(),
    )
}
