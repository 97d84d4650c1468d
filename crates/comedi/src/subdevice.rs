//! Subdevice types and flags, and the analog reference of a channel.

use std::fmt;

use comedi_sys as sys;

/// The analog reference of a conversion (`AREF_*`).
///
/// On NI M-series: `Ground` = RSE, `Common` = NRSE, `Diff` = differential (channel n
/// pairs with n + 8). The kernel does not check it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Aref {
    /// `AREF_GROUND`: referenced to ground (RSE).
    Ground,
    /// `AREF_COMMON`: referenced to a common input (NRSE).
    Common,
    /// `AREF_DIFF`: differential.
    Diff,
    /// `AREF_OTHER`: board-specific.
    Other,
}

impl Aref {
    /// The `AREF_*` value passed to libcomedi.
    pub fn raw(self) -> u32 {
        match self {
            Aref::Ground => sys::AREF_GROUND,
            Aref::Common => sys::AREF_COMMON,
            Aref::Diff => sys::AREF_DIFF,
            Aref::Other => sys::AREF_OTHER,
        }
    }
}

impl fmt::Display for Aref {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Aref::Ground => "ground",
            Aref::Common => "common",
            Aref::Diff => "diff",
            Aref::Other => "other",
        })
    }
}

/// What a subdevice is (`COMEDI_SUBD_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SubdeviceType {
    /// `COMEDI_SUBD_UNUSED`.
    Unused,
    /// `COMEDI_SUBD_AI`: analog input.
    AnalogInput,
    /// `COMEDI_SUBD_AO`: analog output.
    AnalogOutput,
    /// `COMEDI_SUBD_DI`: digital input.
    DigitalInput,
    /// `COMEDI_SUBD_DO`: digital output.
    DigitalOutput,
    /// `COMEDI_SUBD_DIO`: digital input/output.
    DigitalIo,
    /// `COMEDI_SUBD_COUNTER`.
    Counter,
    /// `COMEDI_SUBD_TIMER`.
    Timer,
    /// `COMEDI_SUBD_MEMORY`: EEPROM, DPRAM.
    Memory,
    /// `COMEDI_SUBD_CALIB`: calibration DACs.
    Calibration,
    /// `COMEDI_SUBD_PROC`: processor, DSP.
    Processor,
    /// `COMEDI_SUBD_SERIAL`.
    Serial,
    /// `COMEDI_SUBD_PWM`.
    Pwm,
    /// A type this wrapper does not name.
    Other(i32),
}

impl SubdeviceType {
    /// The `COMEDI_SUBD_*` value.
    pub fn raw(self) -> i32 {
        match self {
            SubdeviceType::Unused => sys::COMEDI_SUBD_UNUSED,
            SubdeviceType::AnalogInput => sys::COMEDI_SUBD_AI,
            SubdeviceType::AnalogOutput => sys::COMEDI_SUBD_AO,
            SubdeviceType::DigitalInput => sys::COMEDI_SUBD_DI,
            SubdeviceType::DigitalOutput => sys::COMEDI_SUBD_DO,
            SubdeviceType::DigitalIo => sys::COMEDI_SUBD_DIO,
            SubdeviceType::Counter => sys::COMEDI_SUBD_COUNTER,
            SubdeviceType::Timer => sys::COMEDI_SUBD_TIMER,
            SubdeviceType::Memory => sys::COMEDI_SUBD_MEMORY,
            SubdeviceType::Calibration => sys::COMEDI_SUBD_CALIB,
            SubdeviceType::Processor => sys::COMEDI_SUBD_PROC,
            SubdeviceType::Serial => sys::COMEDI_SUBD_SERIAL,
            SubdeviceType::Pwm => sys::COMEDI_SUBD_PWM,
            SubdeviceType::Other(raw) => raw,
        }
    }

    /// The type of a `COMEDI_SUBD_*` value.
    pub fn from_raw(raw: i32) -> SubdeviceType {
        match raw {
            sys::COMEDI_SUBD_UNUSED => SubdeviceType::Unused,
            sys::COMEDI_SUBD_AI => SubdeviceType::AnalogInput,
            sys::COMEDI_SUBD_AO => SubdeviceType::AnalogOutput,
            sys::COMEDI_SUBD_DI => SubdeviceType::DigitalInput,
            sys::COMEDI_SUBD_DO => SubdeviceType::DigitalOutput,
            sys::COMEDI_SUBD_DIO => SubdeviceType::DigitalIo,
            sys::COMEDI_SUBD_COUNTER => SubdeviceType::Counter,
            sys::COMEDI_SUBD_TIMER => SubdeviceType::Timer,
            sys::COMEDI_SUBD_MEMORY => SubdeviceType::Memory,
            sys::COMEDI_SUBD_CALIB => SubdeviceType::Calibration,
            sys::COMEDI_SUBD_PROC => SubdeviceType::Processor,
            sys::COMEDI_SUBD_SERIAL => SubdeviceType::Serial,
            sys::COMEDI_SUBD_PWM => SubdeviceType::Pwm,
            other => SubdeviceType::Other(other),
        }
    }
}

/// A subdevice's `SDF_*` flags (`comedi_get_subdevice_flags`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SubdeviceFlags(u32);

impl SubdeviceFlags {
    /// Wraps raw `SDF_*` bits.
    pub fn from_raw(raw: u32) -> SubdeviceFlags {
        SubdeviceFlags(raw)
    }

    /// The raw `SDF_*` bits.
    pub fn raw(self) -> u32 {
        self.0
    }

    /// `SDF_SOFT_CALIBRATED`: the board needs software calibration (NI M-series);
    /// without a calibration file only the nominal conversion exists.
    pub fn soft_calibrated(self) -> bool {
        self.0 & sys::SDF_SOFT_CALIBRATED != 0
    }

    /// `SDF_READABLE`.
    pub fn readable(self) -> bool {
        self.0 & sys::SDF_READABLE != 0
    }

    /// `SDF_WRITABLE`.
    pub fn writable(self) -> bool {
        self.0 & sys::SDF_WRITABLE != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subdevice_types_round_trip() {
        for raw in -1..15 {
            assert_eq!(SubdeviceType::from_raw(raw).raw(), raw);
        }
        assert_eq!(SubdeviceType::from_raw(1), SubdeviceType::AnalogInput);
        assert_eq!(SubdeviceType::from_raw(13), SubdeviceType::Other(13));
    }

    #[test]
    fn arefs_match_the_header() {
        assert_eq!(Aref::Ground.raw(), 0);
        assert_eq!(Aref::Common.raw(), 1);
        assert_eq!(Aref::Diff.raw(), 2);
        assert_eq!(Aref::Other.raw(), 3);
    }

    #[test]
    fn flags() {
        let f = SubdeviceFlags::from_raw(sys::SDF_READABLE | sys::SDF_SOFT_CALIBRATED);
        assert!(f.readable() && f.soft_calibrated() && !f.writable());
        assert_eq!(f.raw(), 0x0001_2000);
    }
}
