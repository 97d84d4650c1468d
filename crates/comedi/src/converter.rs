//! Cached conversions between raw samples and volts for one channel and range.
//!
//! Built once at start (this is where libcomedi is asked), then evaluated in pure Rust
//! on every tick: [`InputConverter::to_volts`] and [`OutputConverter::to_raw`] allocate
//! nothing, take no lock and make no libcomedi call. Because the polynomials are
//! evaluated here, libcomedi's process-global out-of-range setting
//! (`comedi_set_global_oor_behavior`, NaN by default) never applies: saturation is
//! decided in [`InputConverter::to_volts`], and outputs are clamped in
//! [`OutputConverter::to_raw`] (`comedi_from_physical` does not clamp: −12 V came out
//! as 4294960749).

use std::fmt;
use std::path::PathBuf;

use crate::error::{Error, Result};
use crate::{Calibration, Device, Direction, Polynomial};

/// Where a conversion came from.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationSource {
    /// A software-calibration polynomial from this file.
    Softcal {
        /// The calibration file.
        path: PathBuf,
    },
    /// The nominal linear conversion of the range table (`comedi_get_hardcal_converter`):
    /// on a software-calibrated board (NI M-series) the board's gain and offset errors
    /// are not corrected.
    Hardcal {
        /// Why no software calibration was used.
        reason: HardcalReason,
    },
}

impl CalibrationSource {
    /// Whether this is a software calibration.
    pub fn is_softcal(&self) -> bool {
        matches!(self, CalibrationSource::Softcal { .. })
    }
}

/// Why a converter fell back to the nominal conversion.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HardcalReason {
    /// No calibration file was given (or the default one does not exist).
    NoCalibrationFile,
    /// The calibration file has no entry for this subdevice, channel and range.
    NoEntry {
        /// The calibration file.
        path: PathBuf,
    },
}

impl fmt::Display for CalibrationSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CalibrationSource::Softcal { path } => {
                write!(f, "software calibration from {}", path.display())
            }
            CalibrationSource::Hardcal { reason } => {
                f.write_str("nominal (hardcal) conversion: no software calibration")?;
                match reason {
                    HardcalReason::NoCalibrationFile => f.write_str(" (no calibration file)"),
                    HardcalReason::NoEntry { path } => write!(
                        f,
                        " ({} has no entry for this subdevice, channel and range)",
                        path.display()
                    ),
                }
            }
        }
    }
}

/// A raw input sample at either end of the ADC's scale: the signal is out of range,
/// and its value unknown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Saturated {
    /// The raw sample (0 or ≥ maxdata).
    pub raw: u32,
}

impl fmt::Display for Saturated {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let end = if self.raw == 0 { "low" } else { "high" };
        write!(
            f,
            "input out of range: raw sample {} is at the {end} end of the ADC's scale (saturated)",
            self.raw
        )
    }
}

impl std::error::Error for Saturated {}

/// Raw → volts for one input channel and range.
///
/// Caches one polynomial: the software calibration from `calibration` when it has an
/// entry for (subdevice, channel, range), else the nominal conversion of the device.
#[derive(Debug, Clone)]
pub struct InputConverter {
    polynomial: Polynomial,
    maxdata: u32,
    source: CalibrationSource,
}

impl InputConverter {
    /// Asks libcomedi once for the conversion of this channel and range. A calibration
    /// file written for another driver or board is an error, not a silent fallback.
    pub fn new(
        device: &Device,
        calibration: Option<&Calibration>,
        subdevice: u32,
        channel: u32,
        range: u32,
    ) -> Result<InputConverter> {
        let maxdata = device.maxdata(subdevice, channel)?;
        device.range(subdevice, channel, range)?;
        let (polynomial, source) = select(
            device,
            calibration,
            subdevice,
            channel,
            range,
            Direction::ToPhysical,
        )?;
        Ok(InputConverter::from_parts(polynomial, maxdata, source))
    }

    /// A converter from a known polynomial (tests, and callers that keep their own).
    pub(crate) fn from_parts(
        polynomial: Polynomial,
        maxdata: u32,
        source: CalibrationSource,
    ) -> InputConverter {
        InputConverter {
            polynomial,
            maxdata,
            source,
        }
    }

    /// Where the conversion came from.
    pub fn source(&self) -> &CalibrationSource {
        &self.source
    }

    /// The channel's largest raw value.
    pub fn maxdata(&self) -> u32 {
        self.maxdata
    }

    /// The cached raw → volts polynomial.
    pub fn polynomial(&self) -> &Polynomial {
        &self.polynomial
    }

    /// Volts of a raw sample. Raw 0 or raw ≥ maxdata is saturated
    /// (`Err(Saturated { raw })`), never NaN; otherwise the polynomial's value.
    /// Pure Rust: no allocation, no lock, no libcomedi call.
    #[inline]
    pub fn to_volts(&self, raw: u32) -> std::result::Result<f64, Saturated> {
        if raw == 0 || raw >= self.maxdata {
            return Err(Saturated { raw });
        }
        Ok(self.polynomial.eval(f64::from(raw)))
    }
}

/// Volts → raw for one output channel and range: rounds, clamps to `0..=maxdata`.
///
/// Caches one polynomial, chosen as for [`InputConverter`].
#[derive(Debug, Clone)]
pub struct OutputConverter {
    polynomial: Polynomial,
    maxdata: u32,
    source: CalibrationSource,
    /// The raw value of 0 V, returned for NaN.
    zero_raw: u32,
    /// Inputs are clamped to this window (the range widened by its span on each side)
    /// before evaluation, so ±∞ cannot meet a zero coefficient and give NaN.
    volts_min: f64,
    volts_max: f64,
}

impl OutputConverter {
    /// Asks libcomedi once for the conversion of this channel and range. A calibration
    /// file written for another driver or board is an error, not a silent fallback.
    pub fn new(
        device: &Device,
        calibration: Option<&Calibration>,
        subdevice: u32,
        channel: u32,
        range: u32,
    ) -> Result<OutputConverter> {
        let maxdata = device.maxdata(subdevice, channel)?;
        let r = device.range(subdevice, channel, range)?;
        let (min, max) = (r.min(), r.max());
        let (polynomial, source) = select(
            device,
            calibration,
            subdevice,
            channel,
            range,
            Direction::FromPhysical,
        )?;
        Ok(OutputConverter::from_parts(
            polynomial, maxdata, source, min, max,
        ))
    }

    /// A converter from a known polynomial and the range it covers.
    pub(crate) fn from_parts(
        polynomial: Polynomial,
        maxdata: u32,
        source: CalibrationSource,
        range_min: f64,
        range_max: f64,
    ) -> OutputConverter {
        let span = (range_max - range_min).abs();
        let mut c = OutputConverter {
            polynomial,
            maxdata,
            source,
            zero_raw: 0,
            volts_min: range_min.min(range_max) - span,
            volts_max: range_min.max(range_max) + span,
        };
        c.zero_raw = c.clamp_raw(c.polynomial.eval(0.0_f64.clamp(c.volts_min, c.volts_max)));
        c
    }

    /// Where the conversion came from.
    pub fn source(&self) -> &CalibrationSource {
        &self.source
    }

    /// The channel's largest raw value.
    pub fn maxdata(&self) -> u32 {
        self.maxdata
    }

    /// The cached volts → raw polynomial.
    pub fn polynomial(&self) -> &Polynomial {
        &self.polynomial
    }

    /// The raw value of `volts`: rounded to nearest (ties to even, as libcomedi's
    /// `nearbyint`) and clamped to `0..=maxdata`, so the kernel never sees an
    /// out-of-range value. NaN gives the raw value of 0 V: callers should validate
    /// their setpoints first; this only keeps a NaN from driving the output to an end
    /// of its range. Pure Rust: no allocation, no lock, no libcomedi call.
    #[inline]
    pub fn to_raw(&self, volts: f64) -> u32 {
        if volts.is_nan() {
            return self.zero_raw;
        }
        let volts = volts.clamp(self.volts_min, self.volts_max);
        self.clamp_raw(self.polynomial.eval(volts))
    }

    #[inline]
    fn clamp_raw(&self, raw: f64) -> u32 {
        let raw = raw.round_ties_even();
        if raw.is_nan() {
            self.zero_raw
        } else if raw <= 0.0 {
            0
        } else if raw >= f64::from(self.maxdata) {
            self.maxdata
        } else {
            raw as u32
        }
    }
}

/// The polynomial for one channel and range: softcal when `calibration` has it, else
/// hardcal, with where it came from.
fn select(
    device: &Device,
    calibration: Option<&Calibration>,
    subdevice: u32,
    channel: u32,
    range: u32,
    direction: Direction,
) -> Result<(Polynomial, CalibrationSource)> {
    let (polynomial, source) = match calibration {
        None => (
            device.hardcal_converter(subdevice, channel, range, direction)?,
            CalibrationSource::Hardcal {
                reason: HardcalReason::NoCalibrationFile,
            },
        ),
        Some(cal) => {
            cal.check_device(device)?;
            match cal.softcal_converter(subdevice, channel, range, direction) {
                Ok(p) => (
                    p,
                    CalibrationSource::Softcal {
                        path: cal.path().to_path_buf(),
                    },
                ),
                // Its only failure is "no entry".
                Err(_) => (
                    device.hardcal_converter(subdevice, channel, range, direction)?,
                    CalibrationSource::Hardcal {
                        reason: HardcalReason::NoEntry {
                            path: cal.path().to_path_buf(),
                        },
                    },
                ),
            }
        }
    };
    if !polynomial.is_finite() {
        return Err(Error::wrapper(
            match source {
                CalibrationSource::Softcal { .. } => "comedi_get_softcal_converter",
                CalibrationSource::Hardcal { .. } => "comedi_get_hardcal_converter",
            },
            format!("{} ({source})", device.ctx_range(subdevice, channel, range)),
            libc::EINVAL,
            format!("the conversion polynomial is not finite: {polynomial:?}"),
        ));
    }
    Ok((polynomial, source))
}

#[cfg(test)]
mod tests {
    use super::*;

    const HARDCAL: CalibrationSource = CalibrationSource::Hardcal {
        reason: HardcalReason::NoCalibrationFile,
    };

    /// PCI-6229 AO, ±10 V, nominal: origin −10 V, 65535 / 20 V.
    fn nominal_ao() -> OutputConverter {
        let p = Polynomial {
            coefficients: [0.0, 65535.0 / 20.0, 0.0, 0.0],
            expansion_origin: -10.0,
            order: 1,
        };
        OutputConverter::from_parts(p, 65535, HARDCAL, -10.0, 10.0)
    }

    /// PCI-6229 AI, ±10 V, nominal: −10 V + raw · 20 V / 65535.
    fn nominal_ai() -> InputConverter {
        let p = Polynomial {
            coefficients: [-10.0, 20.0 / 65535.0, 0.0, 0.0],
            expansion_origin: 0.0,
            order: 1,
        };
        InputConverter::from_parts(p, 65535, HARDCAL)
    }

    #[test]
    fn to_raw_rounds_to_nearest() {
        let ao = nominal_ao();
        assert_eq!(ao.to_raw(6.0), 52428);
        assert_eq!(ao.to_raw(0.0), 32768); // 32767.5 → ties to even
        assert_eq!(ao.to_raw(-10.0), 0);
        assert_eq!(ao.to_raw(10.0), 65535);
        let lsb = 20.0 / 65535.0;
        assert_eq!(ao.to_raw(-10.0 + 99.4 * lsb), 99);
        assert_eq!(ao.to_raw(-10.0 + 99.6 * lsb), 100);
    }

    #[test]
    fn to_raw_clamps_instead_of_wrapping() {
        let ao = nominal_ao();
        assert_eq!(ao.to_raw(-12.0), 0);
        assert_eq!(ao.to_raw(12.0), 65535);
        assert_eq!(ao.to_raw(f64::NEG_INFINITY), 0);
        assert_eq!(ao.to_raw(f64::INFINITY), 65535);
        assert_eq!(ao.to_raw(1e300), 65535);
    }

    #[test]
    fn nan_gives_the_raw_value_of_zero_volts() {
        let ao = nominal_ao();
        assert_eq!(ao.to_raw(f64::NAN), ao.to_raw(0.0));
        // Calibrated with an offset: still the calibrated 0 V, not raw 0.
        let p = Polynomial {
            coefficients: [32770.4, 3277.4, 0.0, 0.0],
            expansion_origin: 0.0,
            order: 1,
        };
        let cal = OutputConverter::from_parts(p, 65535, HARDCAL, -10.0, 10.0);
        assert_eq!(cal.to_raw(f64::NAN), 32770);
    }

    #[test]
    fn infinities_with_zero_high_coefficients_stay_finite() {
        let p = Polynomial {
            coefficients: [32767.5, 3276.75, 0.0, 0.0],
            expansion_origin: 0.0,
            order: 3,
        };
        let ao = OutputConverter::from_parts(p, 65535, HARDCAL, -10.0, 10.0);
        assert_eq!(ao.to_raw(f64::INFINITY), 65535);
        assert_eq!(ao.to_raw(f64::NEG_INFINITY), 0);
    }

    #[test]
    fn to_volts_flags_both_ends_as_saturated() {
        let ai = nominal_ai();
        assert_eq!(ai.to_volts(0), Err(Saturated { raw: 0 }));
        assert_eq!(ai.to_volts(65535), Err(Saturated { raw: 65535 }));
        assert_eq!(ai.to_volts(70000), Err(Saturated { raw: 70000 }));
        let lo = ai.to_volts(1).unwrap();
        let hi = ai.to_volts(65534).unwrap();
        assert!((lo - (-10.0 + 20.0 / 65535.0)).abs() < 1e-12);
        assert!((hi - (10.0 - 20.0 / 65535.0)).abs() < 1e-12);
        assert!((ai.to_volts(52428).unwrap() - 6.0).abs() < 20.0 / 65535.0);
    }

    #[test]
    fn saturated_says_which_end() {
        assert!(Saturated { raw: 0 }.to_string().contains("low end"));
        assert!(Saturated { raw: 65535 }.to_string().contains("high end"));
    }

    #[test]
    fn sources_say_where_the_conversion_came_from() {
        let soft = CalibrationSource::Softcal {
            path: "/var/lib/comedi/calibrations/x".into(),
        };
        assert_eq!(
            soft.to_string(),
            "software calibration from /var/lib/comedi/calibrations/x"
        );
        assert!(soft.is_softcal());
        assert_eq!(
            HARDCAL.to_string(),
            "nominal (hardcal) conversion: no software calibration (no calibration file)"
        );
        let no_entry = CalibrationSource::Hardcal {
            reason: HardcalReason::NoEntry { path: "cal".into() },
        };
        assert!(no_entry.to_string().contains("cal has no entry"));
        assert!(!no_entry.is_softcal());
    }
}
