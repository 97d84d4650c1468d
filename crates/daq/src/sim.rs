//! The loopback simulated card: its analog output drives a simulated motor, whose speed
//! drives a simulated tachogenerator into its analog input.
//!
//! - Analog output 0 is the motor's armature voltage, held between writes (ZOH).
//! - Analog input 0 is the tachogenerator: `tach_v_per_rad_s · ω` plus seeded Gaussian
//!   noise, optionally quantized to 16 bits over ±10 V like a PCI-6229 input.
//! - Time is the sample clock: every read of input 0 after the first is one loop
//!   period after the previous one, so the plant advances one exact ZOH period with
//!   the voltage that was held over it (`x[k+1] = Adp·x[k] + Bdp·u[k]`). Offline runs
//!   are therefore deterministic and run as fast as the CPU allows.
//! - When the loop misses sample instants it says so ([`Daq::missed_periods`]), and
//!   the plant advances over them too.
//! - The plant's parameters may differ from the observer's model (model mismatch).
//! - A disconnected sensor reads 0 V plus noise.
//! - Its errors are [`SimFailure`]s: numbers and channels, worded only when displayed,
//!   so that a saturated reading at every tick allocates nothing.

use std::fmt;

use motorlab_fdd::{DesignError, MotorParams, zoh};
use nalgebra::{Matrix2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::{AnalogInput, AnalogOutput, CardInfo, Daq, DaqError, Detail, ErrorKind, VoltRange};

/// Full scale of the 16-bit converter: 65536 codes over ±10 V.
const MAX_CODE: f64 = 65535.0;

/// Settings of the simulated card.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// The simulated motor (may differ from the model to emulate mismatch).
    pub plant: MotorParams,
    /// Sample period (s): how far the plant advances between two readings.
    pub period_s: f64,
    /// Tachogenerator gain (V per rad/s).
    pub tach_v_per_rad_s: f64,
    /// Standard deviation of the speed noise (rad/s); 0 for none.
    pub noise_std_rad_s: f64,
    /// Seed of the noise generator: equal seeds give equal runs.
    pub seed: u64,
    /// Quantize the input to 16 bits over ±10 V.
    pub quantize: bool,
}

/// The loopback simulated card.
#[derive(Debug, Clone)]
pub struct SimCard {
    config: SimConfig,
    adp: Matrix2<f64>,
    bdp: Vector2<f64>,
    x: Vector2<f64>,
    held_v: f64,
    sampled: bool,
    sensor_connected: bool,
    rng: ChaCha8Rng,
    noise: Option<Normal<f64>>,
}

const INPUTS: [AnalogInput; 1] = [AnalogInput(0)];
const OUTPUTS: [AnalogOutput; 1] = [AnalogOutput(0)];

impl SimCard {
    /// A card with the motor at rest and 0 V on the output.
    pub fn new(config: SimConfig) -> Result<Self, DesignError> {
        let cont = config.plant.state_space()?;
        let plant = zoh(&cont.A, &cont.B, &cont.C, config.period_s)?;
        let noise = if config.noise_std_rad_s > 0.0 {
            let volts = config.noise_std_rad_s * config.tach_v_per_rad_s;
            Some(Normal::new(0.0, volts).map_err(|_| DesignError::Parameter {
                name: "noise_std_rad_s",
                value: config.noise_std_rad_s,
                reason: "must be a finite number of at least 0",
            })?)
        } else {
            None
        };
        Ok(Self {
            adp: plant.Ad,
            bdp: plant.Bd,
            x: Vector2::zeros(),
            held_v: 0.0,
            sampled: false,
            sensor_connected: true,
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            noise,
            config,
        })
    }

    /// The settings.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The simulated shaft speed ω (rad/s), without noise.
    pub fn speed_rad_s(&self) -> f64 {
        self.x[1]
    }

    /// The simulated armature current (A).
    pub fn current_a(&self) -> f64 {
        self.x[0]
    }

    /// The voltage the output holds now (V).
    pub fn output_v(&self) -> f64 {
        self.held_v
    }

    /// Unplugs (`false`) or reconnects (`true`) the tachogenerator wire.
    pub fn set_sensor_connected(&mut self, connected: bool) {
        self.sensor_connected = connected;
    }

    fn check_input(channel: AnalogInput) -> Result<(), DaqError> {
        if INPUTS.contains(&channel) {
            Ok(())
        } else {
            Err(SimFailure::NoInput { channel: channel.0 }.error())
        }
    }

    fn check_output(channel: AnalogOutput) -> Result<(), DaqError> {
        if OUTPUTS.contains(&channel) {
            Ok(())
        } else {
            Err(SimFailure::NoOutput { channel: channel.0 }.error())
        }
    }
}

impl Daq for SimCard {
    fn info(&self) -> CardInfo {
        CardInfo {
            kind: "sim",
            board: "loopback simulated motor".to_string(),
            calibration: if self.config.quantize {
                "ideal 16-bit converter over ±10 V".to_string()
            } else {
                "ideal, unquantized".to_string()
            },
        }
    }

    fn input_range(&self, channel: AnalogInput) -> Result<VoltRange, DaqError> {
        Self::check_input(channel)?;
        Ok(VoltRange::BIPOLAR_10V)
    }

    fn output_range(&self, channel: AnalogOutput) -> Result<VoltRange, DaqError> {
        Self::check_output(channel)?;
        Ok(VoltRange::BIPOLAR_10V)
    }

    fn output_channels(&self) -> &[AnalogOutput] {
        &OUTPUTS
    }

    fn read_volts(&mut self, channel: AnalogInput) -> Result<f64, DaqError> {
        Self::check_input(channel)?;
        if self.sampled {
            self.x = self.adp * self.x + self.bdp * self.held_v;
        }
        self.sampled = true;
        let speed = if self.sensor_connected {
            self.x[1]
        } else {
            0.0
        };
        let mut v = speed * self.config.tach_v_per_rad_s;
        if let Some(n) = &self.noise {
            v += n.sample(&mut self.rng);
        }
        let range = VoltRange::BIPOLAR_10V;
        if self.config.quantize {
            let code = ((v - range.min_v) / (range.max_v - range.min_v) * MAX_CODE)
                .round()
                .clamp(0.0, MAX_CODE);
            if code == 0.0 || code == MAX_CODE {
                return Err(SimFailure::Saturated { volts: v }.error());
            }
            v = range.min_v + code * (range.max_v - range.min_v) / MAX_CODE;
        } else if !(v > range.min_v && v < range.max_v) {
            return Err(SimFailure::Saturated { volts: v }.error());
        }
        Ok(v)
    }

    fn restart_at_rest(&mut self) -> bool {
        self.x = Vector2::zeros();
        self.held_v = 0.0;
        self.sampled = false;
        // Reseeding in place: ChaCha8Rng is plain data, nothing is allocated.
        self.rng = ChaCha8Rng::seed_from_u64(self.config.seed);
        true
    }

    fn missed_periods(&mut self, periods: u64) {
        // Only after the first sample: before it, time has not started.
        if self.sampled {
            for _ in 0..periods {
                self.x = self.adp * self.x + self.bdp * self.held_v;
            }
        }
    }

    fn write_volts(&mut self, channel: AnalogOutput, volts: f64) -> Result<(), DaqError> {
        Self::check_output(channel)?;
        let range = VoltRange::BIPOLAR_10V;
        if !range.contains(volts) {
            return Err(SimFailure::OutOfRange {
                channel: channel.0,
                volts,
            }
            .error());
        }
        self.held_v = volts;
        Ok(())
    }
}

/// What failed on the simulated card: the fields of its error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SimFailure {
    /// An input other than 0 was read.
    NoInput {
        /// The channel asked for.
        channel: u32,
    },
    /// An output other than 0 was written or asked about.
    NoOutput {
        /// The channel asked for.
        channel: u32,
    },
    /// An output command outside ±10 V, or NaN.
    OutOfRange {
        /// The output channel.
        channel: u32,
        /// The command (V).
        volts: f64,
    },
    /// The tachogenerator input at either end of ±10 V.
    Saturated {
        /// The voltage at the input (V), beyond the converter's last code.
        volts: f64,
    },
}

impl SimFailure {
    /// The card's error for this failure: its kind and these fields.
    #[cold]
    fn error(self) -> DaqError {
        let kind = match self {
            SimFailure::NoInput { .. } | SimFailure::NoOutput { .. } => ErrorKind::InvalidChannel,
            SimFailure::OutOfRange { .. } => ErrorKind::OutOfRange,
            SimFailure::Saturated { .. } => ErrorKind::Saturated,
        };
        DaqError {
            kind,
            detail: Detail::Sim(self),
        }
    }
}

impl fmt::Display for SimFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            SimFailure::NoInput { channel } => write!(
                f,
                "simulated card: no analog input {channel} (it has input 0, the tachogenerator)"
            ),
            SimFailure::NoOutput { channel } => write!(
                f,
                "simulated card: no analog output {channel} (it has output 0, the motor)"
            ),
            SimFailure::OutOfRange { channel, volts } => write!(
                f,
                "simulated card: output {volts} V on analog output {channel} is outside {}",
                VoltRange::BIPOLAR_10V
            ),
            SimFailure::Saturated { volts } => write!(
                f,
                "simulated card: analog input 0 saturated at {volts:.3} V (range ±10 V)"
            ),
        }
    }
}
