//! Times [`Detector::replay`] over a recorded run, for the side-by-side comparison with
//! `scipy.signal.lfilter` in `crates/motorlab/bench/replay_vs_lfilter.py`.
//!
//! ```text
//! cargo run --release -p motorlab-fdd --example replay_timing -- \
//!     --design design.json --record record.bin --out residual.bin --repeat 20 \
//!     [--upper -0.06] [--lower -0.15]
//! ```
//!
//! - `--design`: the output of `motorlab model --config FILE --json`; the observer is
//!   built directly from its `Ad`, `Bd`, `C`, `L` (no re-design), so the matrices are
//!   bit for bit the ones `motorlab simulate` ran with and the ones scipy reads;
//! - `--record`: little-endian `f64`s, first the `N` measurements `y[k]` (rad/s), then
//!   the `N` voltages `u[k]` (V), with `N` = file length / 16;
//! - `--out`: the residuals `r[k]` of the last repetition, little-endian `f64`;
//! - `--repeat`: how many times the whole record is replayed, each time by a fresh
//!   detector (built outside the timed region) into a preallocated buffer.
//!
//! The alarm runs with the given band, `raise_after = 1`, `clear_after = 20`,
//! `arm_after_s = 1.0` (the paper's configuration). Prints one JSON line:
//! `{"samples", "best_s", "median_s", "ns_per_sample", "alarms"}`, where
//! `ns_per_sample` is from the best repetition and `alarms` counts the ticks of the
//! last repetition after which an alarm was raised.

use std::process::ExitCode;
use std::time::Instant;

use motorlab_fdd::{AlarmConfig, Band, Complex, Detector, DiscreteModel, ObserverDesign};
use nalgebra::SMatrix;
use serde_json::{Value, json};

/// Command-line options.
struct Args {
    design: String,
    record: String,
    out: String,
    repeat: usize,
    upper: f64,
    lower: f64,
}

fn usage() -> String {
    "usage: replay_timing --design design.json --record record.bin --out residual.bin \
     [--repeat 20] [--upper -0.06] [--lower -0.15]"
        .to_string()
}

fn parse_args() -> Result<Args, String> {
    let mut design = None;
    let mut record = None;
    let mut out = None;
    let mut repeat = 20usize;
    let mut upper = -0.06;
    let mut lower = -0.15;
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        if flag == "--help" || flag == "-h" {
            return Err(usage());
        }
        let value = it
            .next()
            .ok_or_else(|| format!("{flag}: missing value\n{}", usage()))?;
        let number = |v: &str| {
            v.parse::<f64>()
                .map_err(|e| format!("{flag} = {v}: not a number ({e})"))
        };
        match flag.as_str() {
            "--design" => design = Some(value),
            "--record" => record = Some(value),
            "--out" => out = Some(value),
            "--repeat" => {
                repeat = value
                    .parse()
                    .map_err(|e| format!("--repeat = {value}: not a count ({e})"))?;
                if repeat == 0 {
                    return Err("--repeat = 0: must be at least 1".to_string());
                }
            }
            "--upper" => upper = number(&value)?,
            "--lower" => lower = number(&value)?,
            _ => return Err(format!("unknown option {flag}\n{}", usage())),
        }
    }
    let missing = |name: &str| format!("{name} is required\n{}", usage());
    Ok(Args {
        design: design.ok_or_else(|| missing("--design"))?,
        record: record.ok_or_else(|| missing("--record"))?,
        out: out.ok_or_else(|| missing("--out"))?,
        repeat,
        upper,
        lower,
    })
}

/// `json[key]` as a matrix of `R` rows of `C` numbers. The workspace enables
/// serde_json's `float_roundtrip`, so every number is read exactly as written: the
/// replay runs with the very matrices `motorlab simulate` ran with.
fn matrix<const R: usize, const C: usize>(
    json: &Value,
    key: &str,
) -> Result<SMatrix<f64, R, C>, String> {
    let rows: Vec<Vec<f64>> =
        serde_json::from_value(json[key].clone()).map_err(|e| format!("design: {key}: {e}"))?;
    if rows.len() != R || rows.iter().any(|r| r.len() != C) {
        return Err(format!("design: {key} is not {R} rows of {C} numbers"));
    }
    Ok(SMatrix::<f64, R, C>::from_fn(|i, j| rows[i][j]))
}

/// The observer design of `motorlab model --json`, taken as is (no re-design).
#[allow(non_snake_case)]
fn read_design(path: &str) -> Result<ObserverDesign<2, 1>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let json: Value = serde_json::from_str(&text).map_err(|e| format!("{path}: {e}"))?;
    let number = |key: &str| {
        json[key]
            .as_f64()
            .ok_or_else(|| format!("design: {key} is not a number"))
    };
    let poles = matrix::<2, 2>(&json, "observer_poles_z")?;
    Ok(ObserverDesign {
        model: DiscreteModel {
            period_s: number("period_s")?,
            Ad: matrix::<2, 2>(&json, "Ad")?,
            Bd: matrix::<2, 1>(&json, "Bd")?,
            C: matrix::<1, 2>(&json, "C")?,
        },
        gain: matrix::<2, 1>(&json, "L")?,
        poles_z: [
            Complex::new(poles[(0, 0)], poles[(0, 1)]),
            Complex::new(poles[(1, 0)], poles[(1, 1)]),
        ],
        sensor_bias_gain: SMatrix::<f64, 1, 1>::new(number("sensor_bias_gain")?),
    })
}

/// `(y, u)` from the record file.
fn read_record(path: &str) -> Result<(Vec<f64>, Vec<f64>), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{path}: {e}"))?;
    if bytes.is_empty() || bytes.len() % 16 != 0 {
        return Err(format!(
            "{path}: {} bytes is not a positive multiple of 16 (N values of y, then N of u)",
            bytes.len()
        ));
    }
    let values: Vec<f64> = bytes
        .chunks_exact(8)
        .map(|c| {
            let mut b = [0u8; 8];
            b.copy_from_slice(c);
            f64::from_le_bytes(b)
        })
        .collect();
    let n = values.len() / 2;
    Ok((values[..n].to_vec(), values[n..].to_vec()))
}

fn run() -> Result<(), String> {
    let args = parse_args()?;
    let design = read_design(&args.design)?;
    let alarm = AlarmConfig {
        band: Band {
            lower: args.lower,
            upper: args.upper,
        },
        raise_after: 1,
        clear_after: 20,
        arm_after_s: 1.0,
    };
    alarm.validate().map_err(|e| format!("alarm: {e}"))?;
    let (y, u) = read_record(&args.record)?;
    let n = y.len();

    let mut residual = vec![0.0f64; n];
    let mut times = Vec::with_capacity(args.repeat);
    let mut alarms = 0u64;
    for _ in 0..args.repeat {
        let mut detector = Detector::new(&design, alarm);
        let mut count = 0u64;
        // A plain index, not an iterator or black_box on the inputs: those cost ~2 ns a
        // sample here and would measure the harness, not the step.
        let mut i = 0;
        let start = Instant::now();
        detector.replay(&y, &u, |out| {
            residual[i] = out.r;
            i += 1;
            count += u64::from(out.alarm());
        });
        times.push(start.elapsed().as_secs_f64());
        std::hint::black_box(&mut residual);
        alarms = count;
    }

    let mut bytes = Vec::with_capacity(n * 8);
    for r in &residual {
        bytes.extend_from_slice(&r.to_le_bytes());
    }
    std::fs::write(&args.out, bytes).map_err(|e| format!("{}: {e}", args.out))?;

    times.sort_by(f64::total_cmp);
    let best_s = times[0];
    let mid = times.len() / 2;
    let median_s = if times.len() % 2 == 1 {
        times[mid]
    } else {
        0.5 * (times[mid - 1] + times[mid])
    };
    println!(
        "{}",
        json!({
            "samples": n,
            "best_s": best_s,
            "median_s": median_s,
            "ns_per_sample": best_s / n as f64 * 1e9,
            "alarms": alarms,
        })
    );
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("replay_timing: {e}");
            ExitCode::FAILURE
        }
    }
}
