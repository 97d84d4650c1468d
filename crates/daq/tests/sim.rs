//! The loopback simulated card as a user of the loop sees it: volts in, volts out, a
//! motor that behaves like the physics says, and errors for what a card would refuse.

use motorlab_daq::{AnalogInput, AnalogOutput, Daq, ErrorKind, SimCard, SimConfig};
use motorlab_fdd::MotorParams;

const TACH: AnalogInput = AnalogInput(0);
const MOTOR: AnalogOutput = AnalogOutput(0);

fn config() -> SimConfig {
    SimConfig {
        plant: MotorParams::PAPER,
        period_s: 0.005,
        tach_v_per_rad_s: 1.0,
        noise_std_rad_s: 0.0,
        seed: 7,
        quantize: false,
    }
}

/// Independent reference: RK4 on the continuous motor equations with a 1 µs step.
fn rk4_speed(p: &MotorParams, voltage_v: f64, t_s: f64) -> f64 {
    let f = |ia: f64, w: f64| {
        (
            (-p.resistance_ohm * ia - p.back_emf_v_s_per_rad * w + voltage_v) / p.inductance_h,
            (p.torque_constant_nm_per_a * ia - p.damping_nm_s_per_rad * w) / p.inertia_kg_m2,
        )
    };
    let h = 1e-6;
    let (mut ia, mut w) = (0.0, 0.0);
    for _ in 0..(t_s / h).round() as usize {
        let k1 = f(ia, w);
        let k2 = f(ia + h / 2.0 * k1.0, w + h / 2.0 * k1.1);
        let k3 = f(ia + h / 2.0 * k2.0, w + h / 2.0 * k2.1);
        let k4 = f(ia + h * k3.0, w + h * k3.1);
        ia += h / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0);
        w += h / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1);
    }
    w
}

// The simulated motor follows the continuous physics exactly at the sample instants
// (ZOH), not an Euler approximation of it.
#[test]
fn plant_matches_continuous_physics_at_sample_instants() {
    let mut card = SimCard::new(config()).unwrap();
    card.write_volts(MOTOR, 6.0).unwrap();
    let mut v = 0.0;
    for _ in 0..=40 {
        v = card.read_volts(TACH).unwrap(); // read k = 40 is at t = 0.2 s
        card.write_volts(MOTOR, 6.0).unwrap();
    }
    let reference = rk4_speed(&MotorParams::PAPER, 6.0, 0.2);
    assert!((v - reference).abs() < 1e-9, "sim {v} vs rk4 {reference}");
}

// At 6 V the paper's motor settles at 4.973 rad/s (PAPER.md self-check), read as
// tach volts.
#[test]
fn steady_speed_at_six_volts_reads_as_tach_volts() {
    let mut cfg = config();
    cfg.tach_v_per_rad_s = 0.5;
    let mut card = SimCard::new(cfg).unwrap();
    card.write_volts(MOTOR, 6.0).unwrap();
    let mut v = 0.0;
    for _ in 0..2000 {
        v = card.read_volts(TACH).unwrap();
    }
    assert!((card.speed_rad_s() - 4.9728).abs() < 1e-3);
    assert!((v - 0.5 * card.speed_rad_s()).abs() < 1e-12);
}

// The plant parameters are the card's own: a mismatched plant runs slower.
#[test]
fn plant_parameters_may_differ_from_the_model() {
    let mut cfg = config();
    cfg.plant.damping_nm_s_per_rad = 0.0932;
    let mut card = SimCard::new(cfg).unwrap();
    card.write_volts(MOTOR, 6.0).unwrap();
    for _ in 0..2000 {
        card.read_volts(TACH).unwrap();
    }
    let expected = 1.04 * 6.0 / (2.4021 * 0.0932 + 1.04 * 1.0452);
    assert!((card.speed_rad_s() - expected).abs() < 1e-3);
}

fn noise_samples(seed: u64, n: usize, quantize: bool) -> Vec<f64> {
    let mut cfg = config();
    cfg.noise_std_rad_s = 0.01;
    cfg.seed = seed;
    cfg.quantize = quantize;
    let mut card = SimCard::new(cfg).unwrap();
    (0..n).map(|_| card.read_volts(TACH).unwrap()).collect()
}

// Noise is Gaussian with the configured deviation, and a seed reproduces a run.
#[test]
fn noise_is_seeded_and_has_the_configured_deviation() {
    let a = noise_samples(1, 20_000, false);
    assert_eq!(a, noise_samples(1, 20_000, false));
    assert_ne!(a, noise_samples(2, 20_000, false));
    let mean = a.iter().sum::<f64>() / a.len() as f64;
    let std = (a.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / a.len() as f64).sqrt();
    assert!(mean.abs() < 0.0005, "mean {mean}");
    assert!((std - 0.01).abs() < 0.0005, "std {std}");
}

// With quantization on, every reading is a code of a 16-bit converter over ±10 V.
#[test]
fn quantized_readings_are_16_bit_codes() {
    let lsb = 20.0 / 65535.0;
    for v in noise_samples(3, 1000, true) {
        let code = (v + 10.0) / lsb;
        assert!((code - code.round()).abs() < 1e-6, "{v} is not on a code");
    }
}

// An unplugged tachogenerator reads 0 V plus noise, whatever the motor does.
#[test]
fn disconnected_sensor_reads_zero() {
    let mut card = SimCard::new(config()).unwrap();
    card.write_volts(MOTOR, 6.0).unwrap();
    for _ in 0..400 {
        card.read_volts(TACH).unwrap();
    }
    card.set_sensor_connected(false);
    assert_eq!(card.read_volts(TACH).unwrap(), 0.0);
    assert!(card.speed_rad_s() > 4.0, "the motor keeps turning");
    card.set_sensor_connected(true);
    assert!(card.read_volts(TACH).unwrap() > 4.0);
}

// Commands a PCI-6229 output could not produce are refused and change nothing.
#[test]
fn out_of_range_and_nan_commands_are_errors() {
    let mut card = SimCard::new(config()).unwrap();
    card.write_volts(MOTOR, 6.0).unwrap();
    for bad in [f64::NAN, 10.5, -11.0, f64::INFINITY] {
        let e = card.write_volts(MOTOR, bad).unwrap_err();
        assert_eq!(e.kind, ErrorKind::OutOfRange);
        assert!(e.to_string().contains("outside"), "{e}");
        assert_eq!(card.output_v(), 6.0);
    }
    card.write_volts(MOTOR, 10.0).unwrap();
    card.write_volts(MOTOR, -10.0).unwrap();
}

// Channels the card does not have are named in the error.
#[test]
fn unknown_channels_are_errors() {
    let mut card = SimCard::new(config()).unwrap();
    let e = card.read_volts(AnalogInput(3)).unwrap_err();
    assert_eq!(e.kind, ErrorKind::InvalidChannel);
    assert!(e.to_string().contains("input 3"));
    let e = card.write_volts(AnalogOutput(1), 1.0).unwrap_err();
    assert_eq!(e.kind, ErrorKind::InvalidChannel);
    assert!(card.output_range(AnalogOutput(1)).is_err());
    assert!(card.input_range(AnalogInput(1)).is_err());
}

// A tach voltage beyond the input range is a saturated reading, not a clipped number.
#[test]
fn saturated_input_is_reported() {
    for quantize in [false, true] {
        let mut cfg = config();
        cfg.tach_v_per_rad_s = 3.0; // 4.97 rad/s → 14.9 V
        cfg.quantize = quantize;
        let mut card = SimCard::new(cfg).unwrap();
        card.write_volts(MOTOR, 6.0).unwrap();
        let errors: Vec<_> = (0..2000)
            .filter_map(|_| card.read_volts(TACH).err())
            .collect();
        assert!(!errors.is_empty());
        assert!(errors.iter().all(|e| e.kind == ErrorKind::Saturated));
    }
}

// The safe state is 0 V on the motor.
#[test]
fn safe_state_is_zero_volts() {
    let mut card = SimCard::new(config()).unwrap();
    card.write_volts(MOTOR, 6.0).unwrap();
    card.safe_state().unwrap();
    assert_eq!(card.output_v(), 0.0);
}

// The errors are data (no words built at a tick), and say what they always said.
#[test]
fn errors_are_fields_worded_as_before() {
    use motorlab_daq::{Detail, SimFailure};
    let mut card = SimCard::new(config()).unwrap();
    let e = card.read_volts(AnalogInput(3)).unwrap_err();
    assert_eq!(e.detail, Detail::Sim(SimFailure::NoInput { channel: 3 }));
    assert_eq!(
        e.to_string(),
        "simulated card: no analog input 3 (it has input 0, the tachogenerator)"
    );
    let e = card.write_volts(AnalogOutput(1), 1.0).unwrap_err();
    assert_eq!(
        e.to_string(),
        "simulated card: no analog output 1 (it has output 0, the motor)"
    );
    let e = card.write_volts(MOTOR, 10.5).unwrap_err();
    assert_eq!(
        e.to_string(),
        "simulated card: output 10.5 V on analog output 0 is outside [-10, 10] V"
    );
    let mut cfg = config();
    cfg.tach_v_per_rad_s = 3.0;
    let mut card = SimCard::new(cfg).unwrap();
    card.write_volts(MOTOR, 6.0).unwrap();
    let e = (0..2000).find_map(|_| card.read_volts(TACH).err()).unwrap();
    let Detail::Sim(SimFailure::Saturated { volts }) = e.detail else {
        panic!("{e:?}")
    };
    assert_eq!(
        e.to_string(),
        format!("simulated card: analog input 0 saturated at {volts:.3} V (range ±10 V)")
    );
    assert!(volts >= 10.0, "{volts}");
}
