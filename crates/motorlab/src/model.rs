//! `motorlab model` and `motorlab check-config`: show the design a configuration makes.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use motorlab_config::{CardSetup, Setup};
use motorlab_fdd::{Complex, MotorDesign};
use motorlab_run::report::{design_json, rows};

fn fmt_matrix(name: &str, m: &[Vec<f64>], out: &mut String) {
    for (i, row) in m.iter().enumerate() {
        let label = if i == 0 { name } else { "" };
        let cells: Vec<String> = row.iter().map(|v| format!("{v:>14.8}")).collect();
        let _ = writeln!(out, "  {label:<3} [{} ]", cells.join(""));
    }
}

fn fmt_poles(poles: &[Complex<f64>]) -> String {
    poles
        .iter()
        .map(|p| {
            if p.im == 0.0 {
                format!("{:.6}", p.re)
            } else {
                format!("{:.6}{:+.6}i", p.re, p.im)
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The design as text.
pub fn design_text(d: &MotorDesign) -> String {
    let m = d.discrete();
    let mut out = String::new();
    let _ = writeln!(
        out,
        "continuous model (states [Ia A, ω rad/s], input V, output ω):"
    );
    fmt_matrix("A", &rows(&d.continuous.A), &mut out);
    fmt_matrix("B", &rows(&d.continuous.B), &mut out);
    fmt_matrix("C", &rows(&d.continuous.C), &mut out);
    let _ = writeln!(out, "zero-order hold at Ts = {} s:", d.period_s());
    fmt_matrix("Ad", &rows(&m.Ad), &mut out);
    fmt_matrix("Bd", &rows(&m.Bd), &mut out);
    let _ = writeln!(out, "observer gain:");
    fmt_matrix("L", &rows(&d.observer.gain), &mut out);
    let _ = writeln!(
        out,
        "plant poles (s):     {}",
        fmt_poles(&d.plant_poles_s())
    );
    let _ = writeln!(
        out,
        "observer poles (z):  {}",
        fmt_poles(&d.observer.poles_z)
    );

    let _ = writeln!(
        out,
        "observer poles (s):  {}",
        fmt_poles(&d.observer_poles_s())
    );
    let _ = writeln!(
        out,
        "sensor-bias gain g:  {:.6}  (a constant sensor bias f settles in the residual as g·f;\n                     a faster observer hides sensor faults more: g → 0)",
        d.sensor_bias_gain()
    );
    out
}

/// `motorlab model`.
pub fn run(config: &Path, json: bool) -> Result<()> {
    let setup = crate::setup::load(config)?;
    if json {
        println!("{}", design_json(&setup.design));
    } else {
        print!("{}", design_text(&setup.design));
    }
    Ok(())
}

/// `motorlab check-config`: validates, then explains what the file sets up.
pub fn check_config(file: &Path) -> Result<()> {
    let setup = crate::setup::load(file)?;
    print!("{}", explain(&setup));
    Ok(())
}

fn explain(s: &Setup) -> String {
    let c = &s.config;
    let d = &s.design;
    let mut out = String::new();
    let _ = writeln!(out, "{}: valid", s.source.display());
    let _ = writeln!(
        out,
        "loop: every {} s ({} Hz), {} V on the motor",
        c.loop_.period_s,
        1.0 / c.loop_.period_s,
        c.loop_.voltage_v
    );
    let model_ss = d.continuous.steady_state(c.loop_.voltage_v);
    if let Some(x) = model_ss {
        let _ = writeln!(
            out,
            "model: steady state at {} V: Ia = {:.4} A, ω = {:.4} rad/s; plant poles {} s⁻¹",
            c.loop_.voltage_v,
            x[0],
            x[1],
            fmt_poles(&d.plant_poles_s())
        );
    }
    let _ = writeln!(
        out,
        "observer: poles z = {}; sensor-bias gain g = {:.4}",
        fmt_poles(&d.observer.poles_z),
        d.sensor_bias_gain()
    );
    let a = &s.alarm;
    let _ = writeln!(
        out,
        "residual: band [{}, {}] rad/s; raise after {} tick(s) outside, clear after {} inside; armed from {} s",
        a.band.lower, a.band.upper, a.raise_after, a.clear_after, a.arm_after_s
    );
    for det in &s.detectors {
        let line = match det.config {
            motorlab_fdd::SequentialConfig::Cusum(c) => format!(
                "two-sided CUSUM on (r - {}) / {} rad/s, drift {} σ, threshold {:.3} σ{}",
                c.mean_rad_s,
                c.sigma_rad_s,
                c.drift_k,
                c.threshold_h,
                det.calibration
                    .as_ref()
                    .map_or(String::new(), |(target, _)| format!(
                        " (calibrated for a false alarm every {target} h on average)"
                    ))
            ),
            motorlab_fdd::SequentialConfig::GlrRamp(g) => format!(
                "ramp GLR on (r - {}) / {} rad/s over the last {} ticks, threshold {}, clear after {} tick(s)",
                g.mean_rad_s, g.sigma_rad_s, g.window, g.threshold, g.clear_after
            ),
        };
        let _ = writeln!(out, "detector {:?}: {line}", det.name);
    }
    let _ = writeln!(
        out,
        "scoring: settling allowance {} s after each fault",
        c.scoring.settle_s
    );
    match &s.card {
        CardSetup::Sim(sim) => {
            let _ = writeln!(
                out,
                "card: loopback simulated motor; tach {} V per rad/s, noise σ = {} rad/s (seed {}), {}",
                sim.tach_v_per_rad_s,
                sim.noise_std_rad_s,
                sim.seed,
                if sim.quantize {
                    "16-bit quantized over ±10 V"
                } else {
                    "not quantized"
                }
            );
            let keys = c
                .card
                .sim
                .as_ref()
                .map(|p| p.plant.keys())
                .unwrap_or_default();
            if keys.is_empty() {
                let _ = writeln!(out, "plant: identical to the model (no mismatch)");
            } else {
                let _ = writeln!(out, "plant: differs from the model in {}", keys.join(", "));
            }
            if let (Some(m), Ok(p)) = (model_ss, sim.plant.state_space())
                && let Some(px) = p.steady_state(c.loop_.voltage_v)
            {
                let offset = d.sensor_bias_gain() * (px[1] - m[1]);
                let _ = writeln!(
                    out,
                    "expected fault-free residual: about {offset:.4} rad/s in steady state (g × plant-model speed difference {:.4}), {} the band",
                    px[1] - m[1],
                    if a.band.lower <= offset && offset <= a.band.upper {
                        "inside"
                    } else {
                        "OUTSIDE"
                    }
                );
            }
        }
        CardSetup::Comedi(cc) => {
            let _ = writeln!(
                out,
                "card: Comedi device {} (expects board {}); tachogenerator on analog input {} (range {}, aref {}), {} V per rad/s; motor on analog output {} (range {})",
                cc.device.display(),
                cc.board,
                cc.ai_channel,
                cc.ai_range,
                cc.ai_aref.name(),
                cc.tach_v_per_rad_s,
                cc.ao_channel,
                cc.ao_range
            );
            let _ = writeln!(
                out,
                "calibration: {}",
                match &cc.calibration {
                    motorlab_daq::CalibrationChoice::Default =>
                        "the device's default file from comedi_soft_calibrate, if present"
                            .to_string(),
                    motorlab_daq::CalibrationChoice::File(p) => format!("{}", p.display()),
                    motorlab_daq::CalibrationChoice::Nominal =>
                        "none: the nominal conversion, on purpose".to_string(),
                }
            );
            if !motorlab_daq::COMEDI_SUPPORT {
                let _ = writeln!(
                    out,
                    "note: this motorlab was built without Comedi support: rebuild with --features comedi to run it"
                );
            }
        }
    }
    let l = &c.loop_;
    let _ = writeln!(
        out,
        "real-time loop: {}; SCHED_FIFO {}; memory {}; {}; deadman after {} missed periods; over-speed trip {}",
        match l.pace {
            motorlab_config::PaceSetting::Periodic => "periodic",
            motorlab_config::PaceSetting::Free =>
                "periodic, experiments as fast as they are recorded",
        },
        l.priority
            .map_or("off".to_string(), |p| format!("priority {p}")),
        if l.lock_memory {
            "locked"
        } else {
            "not locked"
        },
        l.cpu
            .map_or("not pinned".to_string(), |c| format!("pinned to CPU {c}")),
        l.deadman_misses,
        l.max_speed_rad_s
            .map_or("off".to_string(), |v| format!("above {v} rad/s"))
    );
    let srv = &c.server;
    let _ = writeln!(
        out,
        "daemon: listens on {} ({}); records in {}; {}",
        srv.listen,
        if s.from_environment
            .contains(&motorlab_config::environment::TOKEN_VAR)
        {
            "changes need the bearer token (from MOTORLAB_TOKEN)"
        } else if srv.token.is_some() {
            "changes need the bearer token"
        } else {
            "no token: anyone who can reach it may change things"
        },
        c.storage.dir.display(),
        if c.monitor.autostart {
            format!("applies {} V and monitors from start-up", l.voltage_v)
        } else {
            "stays at 0 V until an experiment runs".to_string()
        }
    );
    for w in &c.webhooks {
        let _ = writeln!(
            out,
            "webhook: {} gets {} (timeout {} s)",
            // Its secrets hidden: this text ends up in terminals, CI logs, tickets.
            motorlab_config::redact::url(&w.url),
            w.events.join(", "),
            w.timeout_s
        );
    }
    out
}
