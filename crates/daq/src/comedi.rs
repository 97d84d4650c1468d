//! The Comedi card: a [`Daq`] over one analog input (the tachogenerator) and one
//! analog output (the motor amplifier) of a Comedi device, for the NI PCI-6229 under
//! `ni_pcimio`.
//!
//! Opening it is the start-up self-check: the device opens, it is the expected board,
//! the subdevices, channels and ranges of the configuration exist, and the calibration
//! loads; the report says where the conversion comes from. Every failure is one
//! [`DaqError`] naming the device and the configuration key and value that are wrong.
//! A failure after the board was recognised drives its analog outputs to 0 V before
//! returning, because Comedi keeps whatever an earlier process left on them.
//!
//! Per tick only `comedi_data_read` and `comedi_data_write` reach libcomedi; the
//! conversions are polynomials cached at start and evaluated in Rust (no allocation).
//! A raw reading at either end of the ADC's scale is `Saturated`, never a number.
//! Dropping the card writes 0 V.
//!
//! Errors come in two sorts. Those of opening and checking the card are words
//! ([`Detail::Text`]): start-up may allocate. Those of a tick (reading, writing,
//! driving the output to 0 V) are a [`ComediFailure`]: the channel, the volts, the
//! range, libcomedi's own allocation-free [`comedi::Error`] of a failed transfer, and
//! the device path shared with the card, so the loop's error path allocates nothing.

use std::fmt;
use std::path::Path;
use std::sync::Arc;

use comedi::{
    Calibration, CalibrationSource, Device, InputConverter, OutputConverter, SubdeviceType,
};

use crate::card::{Aref, CalibrationChoice, ComediConfig};
use crate::{AnalogInput, AnalogOutput, CardInfo, Daq, DaqError, Detail, ErrorKind, VoltRange};

/// What failed on the Comedi card at a tick: the fields of its error.
#[derive(Debug, Clone, PartialEq)]
pub struct ComediFailure {
    /// The device's path (shared with the card: cloning it allocates nothing).
    pub device: Arc<Path>,
    /// What failed.
    pub what: Failed,
}

/// What a tick's failure on the Comedi card was.
#[derive(Debug, Clone, PartialEq)]
pub enum Failed {
    /// An input other than the configured one was read or asked about.
    UnconfiguredInput {
        /// The channel asked for.
        channel: u32,
        /// `card.comedi.ai_channel`.
        configured: u32,
    },
    /// An output other than the configured one was written or asked about.
    UnconfiguredOutput {
        /// The channel asked for.
        channel: u32,
        /// `card.comedi.ao_channel`.
        configured: u32,
    },
    /// The raw input sample sat at an end of the ADC's scale.
    Saturated {
        /// The input channel.
        channel: u32,
        /// The raw sample.
        sample: comedi::Saturated,
        /// The channel's range.
        range: VoltRange,
    },
    /// An output command outside the channel's range, or NaN: nothing was written.
    OutOfRange {
        /// The output channel.
        channel: u32,
        /// The command (V).
        volts: f64,
        /// The channel's range.
        range: VoltRange,
    },
    /// libcomedi's read or write failed.
    Transfer(comedi::Error),
}

impl ComediFailure {
    fn kind(&self) -> ErrorKind {
        match &self.what {
            Failed::UnconfiguredInput { .. } | Failed::UnconfiguredOutput { .. } => {
                ErrorKind::InvalidChannel
            }
            Failed::Saturated { .. } => ErrorKind::Saturated,
            Failed::OutOfRange { .. } => ErrorKind::OutOfRange,
            Failed::Transfer(e) => kind_of(e),
        }
    }
}

impl fmt::Display for ComediFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "comedi card {}: ", self.device.display())?;
        match &self.what {
            Failed::UnconfiguredInput {
                channel,
                configured,
            } => write!(
                f,
                "analog input {channel} is not configured (card.comedi.ai_channel = {configured})"
            ),
            Failed::UnconfiguredOutput {
                channel,
                configured,
            } => write!(
                f,
                "analog output {channel} is not configured (card.comedi.ao_channel = {configured})"
            ),
            Failed::Saturated {
                channel,
                sample,
                range,
            } => write!(
                f,
                "analog input {channel}: {sample} (range [{}, {}] V)",
                range.min_v, range.max_v
            ),
            Failed::OutOfRange {
                channel,
                volts,
                range,
            } => write!(
                f,
                "output {volts} V on analog output {channel} is outside {range}"
            ),
            Failed::Transfer(e) => e.fmt(f),
        }
    }
}

/// An open, checked Comedi card.
#[derive(Debug)]
pub struct ComediCard {
    device: Device,
    /// The device's path, shared with every tick's error.
    path: Arc<Path>,
    ai_subdevice: u32,
    ai_channel: u32,
    ai_range: u32,
    ai_aref: comedi::Aref,
    ao_subdevice: u32,
    ao_channel: u32,
    ao_range: u32,
    input: InputConverter,
    output: OutputConverter,
    input_range: VoltRange,
    output_range: VoltRange,
    outputs: [AnalogOutput; 1],
    info: CardInfo,
    report: Vec<String>,
    warnings: Vec<String>,
}

fn comedi_aref(a: Aref) -> comedi::Aref {
    match a {
        Aref::Ground => comedi::Aref::Ground,
        Aref::Common => comedi::Aref::Common,
        Aref::Diff => comedi::Aref::Diff,
        Aref::Other => comedi::Aref::Other,
    }
}

/// The kind of a libcomedi failure, from its errno.
fn kind_of(e: &comedi::Error) -> ErrorKind {
    match e.errno() {
        libc::ENOENT | libc::ENODEV | libc::ENXIO => ErrorKind::NotFound,
        libc::EBUSY => ErrorKind::Busy,
        libc::EIO => ErrorKind::Io,
        libc::EINVAL => ErrorKind::InvalidChannel,
        _ => ErrorKind::Other,
    }
}

/// A start-up failure of libcomedi, in words (opening may allocate).
fn card_error(device: &Path, e: &comedi::Error) -> DaqError {
    open_error(device, e, "")
}

/// [`card_error`] followed by `hint`.
fn open_error(device: &Path, e: &comedi::Error, hint: &str) -> DaqError {
    DaqError::new(
        kind_of(e),
        format!("comedi card {}: {e}{hint}", device.display()),
    )
}

/// The subdevice of `kind` to use: the configured one (checked to be of that type) or
/// the first of its type.
fn pick_subdevice(
    dev: &Device,
    configured: Option<u32>,
    kind: SubdeviceType,
    key: &str,
    what: &str,
) -> Result<u32, String> {
    let name = dev.path().display();
    match configured {
        Some(s) => {
            let n = dev.n_subdevices().map_err(|e| e.to_string())?;
            if s >= n {
                return Err(format!(
                    "card.comedi.{key} = {s}: {name} has {n} subdevices (0..={})",
                    n.saturating_sub(1)
                ));
            }
            let t = dev.subdevice_type(s).map_err(|e| e.to_string())?;
            if t != kind {
                return Err(format!(
                    "card.comedi.{key} = {s}: subdevice {s} of {name} is {t:?}, not {what}"
                ));
            }
            Ok(s)
        }
        None => dev
            .find_subdevice(kind)
            .map_err(|e| e.to_string())?
            .ok_or_else(|| format!("{name} has no {what} subdevice")),
    }
}

fn check_channel(dev: &Device, subdevice: u32, channel: u32, key: &str) -> Result<(), String> {
    let n = dev.n_channels(subdevice).map_err(|e| e.to_string())?;
    if channel >= n {
        return Err(format!(
            "card.comedi.{key} = {channel}: subdevice {subdevice} of {} has {n} channels (0..={})",
            dev.path().display(),
            n.saturating_sub(1)
        ));
    }
    Ok(())
}

fn check_range(
    dev: &Device,
    subdevice: u32,
    channel: u32,
    range: u32,
    key: &str,
) -> Result<VoltRange, String> {
    let n = dev
        .n_ranges(subdevice, channel)
        .map_err(|e| e.to_string())?;
    if range >= n {
        let list: Vec<String> = (0..n)
            .filter_map(|i| {
                dev.range(subdevice, channel, i)
                    .ok()
                    .map(|r| format!("{i} = [{}, {}] V", micro(r.min()), micro(r.max())))
            })
            .collect();
        return Err(format!(
            "card.comedi.{key} = {range}: channel {channel} of subdevice {subdevice} of {} has {n} ranges ({})",
            dev.path().display(),
            list.join(", ")
        ));
    }
    let r = dev
        .range(subdevice, channel, range)
        .map_err(|e| e.to_string())?;
    if r.unit() != comedi::Unit::Volt {
        return Err(format!(
            "card.comedi.{key} = {range}: range {range} of subdevice {subdevice} is in {:?}, not volts",
            r.unit()
        ));
    }
    Ok(VoltRange {
        min_v: micro(r.min()),
        max_v: micro(r.max()),
    })
}

/// Volts rounded to the microvolt: the kernel's range tables are integers of µV, and
/// libcomedi's `min·1e-6` would otherwise print ±0.2 V as ±0.19999999999999998.
fn micro(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

fn load_calibration(
    dev: &Device,
    choice: &CalibrationChoice,
) -> Result<Option<Calibration>, String> {
    match choice {
        CalibrationChoice::Nominal => Ok(None),
        CalibrationChoice::Default => Calibration::default_for(dev).map_err(|e| {
            format!(
                "the default calibration file of {} cannot be used: {e}",
                dev.path().display()
            )
        }),
        CalibrationChoice::File(path) => Calibration::from_file(path).map(Some).map_err(|e| {
            format!(
                "card.comedi.calibration = {:?}: {e}",
                path.display().to_string()
            )
        }),
    }
}

impl ComediCard {
    /// Opens and checks the card (see the module docs).
    pub fn open(cfg: &ComediConfig) -> Result<ComediCard, DaqError> {
        let path = &cfg.device;
        let dev = Device::open(path).map_err(|e| {
            let hint = if kind_of(&e) == ErrorKind::NotFound {
                " (is the card installed and the ni_pcimio driver loaded? `ls /dev/comedi*`)"
            } else if e.errno() == libc::EACCES {
                " (add the user to the device's group, usually `iocard`)"
            } else {
                ""
            };
            open_error(path, &e, hint)
        })?;
        let board = dev
            .board_name()
            .map_err(|e| card_error(path, &e))?
            .to_string();
        let driver = dev
            .driver_name()
            .map_err(|e| card_error(path, &e))?
            .to_string();
        if board != cfg.board {
            // Not the board we know: write nothing to it.
            return Err(DaqError::new(
                ErrorKind::Other,
                format!(
                    "comedi card {}: the board is {board:?} (driver {driver}), but card.comedi.board = {:?}",
                    path.display(),
                    cfg.board
                ),
            ));
        }
        match Self::check(dev, cfg, &board, &driver) {
            Ok(card) => Ok(card),
            Err((dev, message)) => {
                // The board is ours but the configuration does not fit it: leave its
                // outputs at 0 V rather than at whatever they held.
                let zeroed = zero_all_outputs(&dev, None);
                let mut message = format!("comedi card {}: {message}", path.display());
                if let Err(e) = zeroed {
                    message.push_str(&format!("; driving its outputs to 0 V also failed: {e}"));
                }
                Err(DaqError::new(ErrorKind::InvalidChannel, message))
            }
        }
    }

    fn check(
        dev: Device,
        cfg: &ComediConfig,
        board: &str,
        driver: &str,
    ) -> Result<ComediCard, (Device, String)> {
        let checked = (|| {
            let ai = pick_subdevice(
                &dev,
                cfg.ai_subdevice,
                SubdeviceType::AnalogInput,
                "ai_subdevice",
                "analog-input",
            )?;
            let ao = pick_subdevice(
                &dev,
                cfg.ao_subdevice,
                SubdeviceType::AnalogOutput,
                "ao_subdevice",
                "analog-output",
            )?;
            check_channel(&dev, ai, cfg.ai_channel, "ai_channel")?;
            check_channel(&dev, ao, cfg.ao_channel, "ao_channel")?;
            let input_range = check_range(&dev, ai, cfg.ai_channel, cfg.ai_range, "ai_range")?;
            let output_range = check_range(&dev, ao, cfg.ao_channel, cfg.ao_range, "ao_range")?;
            let calibration = load_calibration(&dev, &cfg.calibration)?;
            let input =
                InputConverter::new(&dev, calibration.as_ref(), ai, cfg.ai_channel, cfg.ai_range)
                    .map_err(|e| format!("card.comedi.calibration: input conversion: {e}"))?;
            let output =
                OutputConverter::new(&dev, calibration.as_ref(), ao, cfg.ao_channel, cfg.ao_range)
                    .map_err(|e| format!("card.comedi.calibration: output conversion: {e}"))?;
            Ok::<_, String>((ai, ao, input_range, output_range, input, output))
        })();
        let (ai, ao, input_range, output_range, input, output) = match checked {
            Ok(v) => v,
            Err(message) => return Err((dev, message)),
        };
        let flags = dev.subdevice_flags(ai).ok();
        let mut warnings = Vec::new();
        for (what, source) in [("input", input.source()), ("output", output.source())] {
            if let CalibrationSource::Hardcal { .. } = source
                && flags.is_some_and(|f| f.soft_calibrated())
            {
                warnings.push(format!(
                    "comedi card {}: the {what} uses the NOMINAL conversion ({source}); this board \
                     needs software calibration for accurate volts: run `comedi_soft_calibrate -f {}` as root",
                    cfg.device.display(),
                    cfg.device.display()
                ));
            }
        }
        let report = vec![
            format!(
                "device {}: driver {driver}, board {board} (expected {})",
                cfg.device.display(),
                cfg.board
            ),
            format!(
                "tachogenerator: analog input subdevice {ai} channel {} range {} [{}, {}] V, aref {}",
                cfg.ai_channel,
                cfg.ai_range,
                input_range.min_v,
                input_range.max_v,
                cfg.ai_aref.name()
            ),
            format!(
                "motor: analog output subdevice {ao} channel {} range {} [{}, {}] V",
                cfg.ao_channel, cfg.ao_range, output_range.min_v, output_range.max_v
            ),
            format!("input conversion: {}", input.source()),
            format!("output conversion: {}", output.source()),
        ];
        let calibration = if input.source() == output.source() {
            input.source().to_string()
        } else {
            format!("input: {}; output: {}", input.source(), output.source())
        };
        Ok(ComediCard {
            path: Arc::from(dev.path()),
            info: CardInfo {
                kind: "comedi",
                board: board.to_string(),
                calibration,
            },
            device: dev,
            ai_subdevice: ai,
            ai_channel: cfg.ai_channel,
            ai_range: cfg.ai_range,
            ai_aref: comedi_aref(cfg.ai_aref),
            ao_subdevice: ao,
            ao_channel: cfg.ao_channel,
            ao_range: cfg.ao_range,
            input,
            output,
            input_range,
            output_range,
            outputs: [AnalogOutput(cfg.ao_channel)],
            report,
            warnings,
        })
    }

    /// The self-check's report, one fact per line.
    pub fn self_check(&self) -> &[String] {
        &self.report
    }

    /// What the self-check wants a user to see.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The raw value a voltage is written as on the motor channel.
    pub fn output_raw(&self, volts: f64) -> u32 {
        self.output.to_raw(volts)
    }

    /// The error of a tick's failure (see the module docs).
    #[cold]
    fn failure(&self, what: Failed) -> DaqError {
        let failure = ComediFailure {
            device: Arc::clone(&self.path),
            what,
        };
        DaqError {
            kind: failure.kind(),
            detail: Detail::Comedi(failure),
        }
    }

    fn wrong_input(&self, channel: AnalogInput) -> DaqError {
        self.failure(Failed::UnconfiguredInput {
            channel: channel.0,
            configured: self.ai_channel,
        })
    }

    fn wrong_output(&self, channel: AnalogOutput) -> DaqError {
        self.failure(Failed::UnconfiguredOutput {
            channel: channel.0,
            configured: self.ao_channel,
        })
    }
}

impl Daq for ComediCard {
    fn info(&self) -> CardInfo {
        self.info.clone()
    }

    fn input_range(&self, channel: AnalogInput) -> Result<VoltRange, DaqError> {
        if channel.0 != self.ai_channel {
            return Err(self.wrong_input(channel));
        }
        Ok(self.input_range)
    }

    fn output_range(&self, channel: AnalogOutput) -> Result<VoltRange, DaqError> {
        if channel.0 != self.ao_channel {
            return Err(self.wrong_output(channel));
        }
        Ok(self.output_range)
    }

    fn output_channels(&self) -> &[AnalogOutput] {
        &self.outputs
    }

    #[inline]
    fn read_volts(&mut self, channel: AnalogInput) -> Result<f64, DaqError> {
        if channel.0 != self.ai_channel {
            return Err(self.wrong_input(channel));
        }
        let raw = self
            .device
            .data_read(
                self.ai_subdevice,
                self.ai_channel,
                self.ai_range,
                self.ai_aref,
            )
            .map_err(|e| self.failure(Failed::Transfer(e)))?;
        self.input.to_volts(raw).map_err(|sample| {
            self.failure(Failed::Saturated {
                channel: self.ai_channel,
                sample,
                range: self.input_range,
            })
        })
    }

    #[inline]
    fn write_volts(&mut self, channel: AnalogOutput, volts: f64) -> Result<(), DaqError> {
        if channel.0 != self.ao_channel {
            return Err(self.wrong_output(channel));
        }
        if !self.output_range.contains(volts) {
            return Err(self.failure(Failed::OutOfRange {
                channel: self.ao_channel,
                volts,
                range: self.output_range,
            }));
        }
        let raw = self.output.to_raw(volts);
        self.device
            .data_write(
                self.ao_subdevice,
                self.ao_channel,
                self.ao_range,
                comedi::Aref::Ground,
                raw,
            )
            .map_err(|e| self.failure(Failed::Transfer(e)))
    }
}

impl Drop for ComediCard {
    /// The output keeps its last value after the device is closed: leave 0 V.
    fn drop(&mut self) {
        let _ = self.write_volts(self.outputs[0], 0.0);
    }
}

/// Writes 0 V to every channel of every analog-output subdevice of `dev`, with the
/// calibration when one is given and has an entry, else the nominal conversion.
fn zero_all_outputs(
    dev: &Device,
    calibration: Option<&Calibration>,
) -> Result<Vec<String>, String> {
    let mut done = Vec::new();
    let mut start = 0;
    let n_sub = dev.n_subdevices().map_err(|e| e.to_string())?;
    while start < n_sub {
        let Some(ao) = (start..n_sub)
            .find(|&s| dev.subdevice_type(s).ok() == Some(SubdeviceType::AnalogOutput))
        else {
            break;
        };
        let n = dev.n_channels(ao).map_err(|e| e.to_string())?;
        for ch in 0..n {
            let conv =
                OutputConverter::new(dev, calibration, ao, ch, 0).map_err(|e| e.to_string())?;
            let raw = conv.to_raw(0.0);
            dev.data_write(ao, ch, 0, comedi::Aref::Ground, raw)
                .map_err(|e| e.to_string())?;
            done.push(format!(
                "subdevice {ao} channel {ch}: 0 V (raw {raw}, {})",
                conv.source()
            ));
        }
        start = ao + 1;
    }
    if done.is_empty() {
        return Err(format!("{} has no analog output", dev.path().display()));
    }
    Ok(done)
}

/// Opens the device and writes 0 V to all its analog outputs (see
/// [`crate::force_safe_state`]). Needs no matching board or channel keys: after a
/// crash, stopping the motor matters more than the configuration's details.
pub(crate) fn force_zero(cfg: &ComediConfig) -> Result<String, DaqError> {
    let path = &cfg.device;
    let dev = Device::open(path).map_err(|e| card_error(path, &e))?;
    // A calibration that does not load is no reason to leave the motor running.
    let calibration = load_calibration(&dev, &cfg.calibration).ok().flatten();
    let done = zero_all_outputs(&dev, calibration.as_ref()).map_err(|m| {
        DaqError::new(
            ErrorKind::Io,
            format!("comedi card {}: {m}", path.display()),
        )
    })?;
    Ok(format!(
        "comedi card {} ({}): {}",
        path.display(),
        dev.board_name().unwrap_or("unknown board"),
        done.join("; ")
    ))
}
