//! `motorlab simulate`: one experiment offline on the simulated card, through the same
//! start (`motorlab_rt::prepare`) and tick (`motorlab_rt::Engine::run_one_iteration`)
//! the daemon's real-time loop runs.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use motorlab_config::{CardSetup, Setup};
use motorlab_daq::{Daq, SimCard};
use motorlab_fdd::{
    AlarmEpisode, DiagnosedTarget, Diagnoser, Diagnosis, DiagnosisConfig, DiagnosisTick,
    DiagnosisWindow, DiagnosisWindows, EpisodeLog, Scenario, Schedule, Score, Transition, score,
};
use motorlab_rt::{card_limits, prepare, run_prepared};
use serde_json::{Value, json};

/// The command's arguments.
pub struct Args {
    pub config: PathBuf,
    pub scenario: Option<String>,
    pub schedule: Option<PathBuf>,
    pub json: bool,
    pub csv: Option<PathBuf>,
}

/// Reads a schedule file (the JSON body the REST API takes).
pub fn read_schedule(path: &Path) -> Result<Schedule> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read the schedule file", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: invalid schedule", path.display()))
}

/// What one run produced.
pub struct Outcome {
    /// The voltage applied: the schedule's, else `[loop] voltage_v`.
    pub voltage_v: f64,
    pub ticks: u64,
    /// The band's and the measurement-invalid alarm's episodes.
    pub episodes: Vec<AlarmEpisode>,
    /// The band's score.
    pub score: Score,
    /// Every detector's episodes.
    pub log: EpisodeLog,
    /// The ticks around each residual raise, by its tick, for the diagnosis.
    pub windows: Vec<DiagnosisWindow<u64>>,
}

/// Runs `schedule` on `card` with `setup`'s engine and detectors, through the start
/// the daemon makes (every instant's command within the card's range and `[loop]
/// max_voltage_v`); `sink` sees every tick and the voltage commanded. The voltage
/// and the ticks run.
pub fn run_on(
    setup: &Setup,
    card: SimCard,
    schedule: &Schedule,
    mut sink: impl FnMut(&motorlab_fdd::TickOutput, f64),
) -> Result<(f64, u64)> {
    let mut engine = motorlab_run::engine(setup, card, None);
    let range = engine.card().output_range(engine.channels().motor)?;
    let prepared = prepare(
        schedule,
        setup.config.loop_.voltage_v,
        setup.design.period_s(),
        card_limits(range, setup.config.loop_.max_voltage_v),
    )?;
    let voltage_v = prepared.voltage_v();
    let ticks = run_prepared(&mut engine, prepared, |out| sink(out, voltage_v))?;
    Ok((voltage_v, ticks))
}

/// Runs `schedule` on the simulated card of `setup`; `on_tick` sees every tick.
pub fn simulate(
    setup: &Setup,
    schedule: &Schedule,
    mut on_tick: impl FnMut(&motorlab_fdd::TickOutput),
) -> Result<Outcome> {
    let CardSetup::Sim(sim) = &setup.card else {
        bail!(
            "{}: simulate runs offline on the simulated card, but card.kind = \"{}\" (use `motorlab loop-bench` to exercise a real card)",
            setup.source.display(),
            setup.card.kind()
        );
    };
    let card = SimCard::new(sim.clone()).context("card.sim")?;
    let mut log = EpisodeLog::new();
    let mut collect = DiagnosisWindows::new(&diagnoser(setup));
    let mut windows = Vec::new();
    let (voltage_v, ticks) = run_on(setup, card, schedule, |out, voltage_v| {
        log.record(out);
        collect.keep(
            out.tick,
            0, // one run: one segment
            DiagnosisTick {
                r: out.r,
                y: out.y,
                y_hat: out.y_hat,
                // The observer was fed the command, before any actuator fault: the
                // experiment's constant voltage.
                u_command_v: voltage_v,
            },
        );
        // Every residual raise (the band's, any detector's) of this tick: one
        // window, whichever raised.
        if matches!(out.residual_event, Some(Transition::Raised(_))) || out.sequential.rose != 0 {
            collect.raised(out.tick, out.tick);
        }
        windows.extend(collect.ready(false));
        on_tick(out);
    })?;
    windows.extend(collect.ready(true));
    let period_s = setup.design.period_s();
    let score = score(
        schedule,
        period_s,
        log.episodes(),
        setup.config.scoring.settle_s,
    );
    Ok(Outcome {
        voltage_v,
        ticks,
        episodes: log.episodes().to_vec(),
        score,
        log,
        windows,
    })
}

/// The diagnoser of `setup`'s design, as the daemon makes it.
fn diagnoser(setup: &Setup) -> Diagnoser {
    Diagnoser::new(&setup.design.observer, DiagnosisConfig::default())
}

/// `motorlab simulate`.
pub fn run(args: &Args) -> Result<()> {
    let setup = crate::setup::load(&args.config)?;
    let (name, schedule) = match (&args.scenario, &args.schedule) {
        (Some(name), None) => {
            let sc: Scenario = name.parse()?;
            (Some(sc.name()), sc.schedule())
        }
        (None, Some(path)) => (None, read_schedule(path)?),
        _ => bail!("give exactly one of --scenario NAME or --schedule FILE"),
    };
    let mut csv = match &args.csv {
        Some(path) => {
            let f = File::create(path)
                .with_context(|| format!("{}: cannot create the CSV file", path.display()))?;
            let mut w = BufWriter::new(f);
            writeln!(w, "t_s,u_v,y,y_hat,r,alarm")
                .with_context(|| format!("{}: cannot write", path.display()))?;
            Some((path, w))
        }
        None => None,
    };
    let mut csv_error = None;
    let outcome = simulate(&setup, &schedule, |o| {
        if let Some((_, w)) = csv.as_mut()
            && csv_error.is_none()
            && let Err(e) = writeln!(
                w,
                "{:.6},{},{},{},{},{}",
                o.t_s,
                o.u_applied,
                o.y,
                o.y_hat,
                o.r,
                u8::from(o.alarm())
            )
        {
            csv_error = Some(e);
        }
    })?;
    if let Some((path, mut w)) = csv {
        let flushed = match csv_error {
            Some(e) => Err(e),
            None => w.flush(),
        };
        flushed.with_context(|| format!("{}: cannot write", path.display()))?;
    }
    let period_s = setup.design.period_s();
    let voltage_v = outcome.voltage_v;
    if args.json {
        println!(
            "{}",
            report_json(&setup, name, period_s, voltage_v, &schedule, &outcome)
        );
    } else {
        print!(
            "{}",
            report_text(&setup, name, period_s, voltage_v, &schedule, &outcome)
        );
    }
    Ok(())
}

/// The JSON object of `simulate --json`: the scenario's name and the run's scoring.
pub fn report_json(
    setup: &Setup,
    scenario: Option<&str>,
    period_s: f64,
    voltage_v: f64,
    schedule: &Schedule,
    o: &Outcome,
) -> Value {
    let mut v = motorlab_run::report::scoring_json(
        period_s,
        o.ticks,
        voltage_v,
        schedule,
        &o.episodes,
        &o.score,
    );
    v["scenario"] = json!(scenario);
    let names: Vec<String> = setup.detectors.iter().map(|d| d.name.clone()).collect();
    v["detectors"] = motorlab_run::report::detectors_json(
        period_s,
        schedule,
        &o.log,
        &names,
        setup.config.scoring.settle_s,
    );
    // Each residual alarm's diagnosis, from the ticks around its raise.
    let diagnoser = diagnoser(setup);
    let diagnoses: Vec<(u64, Value)> = o
        .windows
        .iter()
        .map(|w| {
            let x = diagnoser.diagnose(w.first_tick, &w.ticks, w.raise_tick, None);
            let mut v = json!(x);
            // On the run's clock, as the alarms' start_s.
            v["onset_s"] = json!(x.onset_tick as f64 * period_s);
            (w.key, v)
        })
        .collect();
    let diagnose = |alarm: &mut Value| {
        let raise = alarm["start_tick"].as_u64();
        if alarm["kind"] == "residual"
            && let Some((_, x)) = diagnoses.iter().find(|(k, _)| Some(*k) == raise)
        {
            alarm["diagnosis"] = x.clone();
        }
    };
    if let Some(alarms) = v["alarms"].as_array_mut() {
        alarms.iter_mut().for_each(diagnose);
    }
    if let Some(detectors) = v["detectors"].as_object_mut() {
        for d in detectors.values_mut() {
            if let Some(alarms) = d["alarms"].as_array_mut() {
                alarms.iter_mut().for_each(diagnose);
            }
        }
    }
    v
}

/// "incipient on sensor from 3.000 s, 0.1 rad/s per s (confidence 0.98)".
fn diagnosis_text(d: &Diagnosis, period_s: f64) -> String {
    use motorlab_fdd::DiagnosedKind;
    if d.kind == DiagnosedKind::Unknown {
        return "unknown (nothing explains it much better than noise)".to_string();
    }
    let unit = match d.target {
        DiagnosedTarget::Actuator => "V",
        _ => "rad/s",
    };
    let size = match (d.magnitude, d.slope_per_s) {
        (Some(m), _) => format!(", {m:.3} {unit}"),
        (None, Some(s)) => format!(", {s:.3} {unit} per s"),
        (None, None) => String::new(),
    };
    let target = match d.target {
        DiagnosedTarget::Ambiguous => "sensor or actuator (ambiguous)",
        t => t.as_str(),
    };
    format!(
        "{} on {target} from {:.3} s{size} (confidence {:.2})",
        d.kind.as_str(),
        d.onset_tick as f64 * period_s,
        d.confidence
    )
}

fn detection(detected_at_s: Option<f64>, delay_s: Option<f64>) -> String {
    match (detected_at_s, delay_s) {
        (Some(t), Some(d)) => format!("detected at {t:.3} s, delay {d:.3} s"),
        _ => "MISSED".to_string(),
    }
}

fn report_text(
    setup: &Setup,
    scenario: Option<&str>,
    period_s: f64,
    voltage_v: f64,
    schedule: &Schedule,
    o: &Outcome,
) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{}: {} ticks at {} s ({} s), {} V, simulated card",
        scenario.unwrap_or("schedule"),
        o.ticks,
        period_s,
        schedule.duration_s,
        voltage_v
    );
    let diagnoser = diagnoser(setup);
    let diagnose = |start_tick: u64| {
        o.windows
            .iter()
            .find(|w| w.key == start_tick)
            .map(|w| diagnoser.diagnose(w.first_tick, &w.ticks, w.raise_tick, None))
    };
    write_section(&mut out, "", period_s, &o.episodes, &o.score, &diagnose);
    // Each `[[detectors]]` entry with its own alarms and scoring, as `--json` and an
    // experiment's score have them: the band's section above stays the paper's.
    for (i, d) in setup.detectors.iter().enumerate() {
        let episodes = o.log.episodes_of(Some(i as u8));
        let score = score(schedule, period_s, &episodes, setup.config.scoring.settle_s);
        let _ = writeln!(out, "detector \"{}\":", d.name);
        write_section(&mut out, "  ", period_s, &episodes, &score, &diagnose);
    }
    out
}

/// One detector's alarms (each residual one with its diagnosis), faults and false
/// alarms, each line after `indent`.
fn write_section(
    out: &mut String,
    indent: &str,
    period_s: f64,
    episodes: &[AlarmEpisode],
    score: &Score,
    diagnose: &dyn Fn(u64) -> Option<Diagnosis>,
) {
    use std::fmt::Write as _;
    let _ = writeln!(out, "{indent}alarms: {}", episodes.len());
    for e in episodes {
        let what = match e.side {
            Some(side) => format!("residual {}", side.as_str()),
            None => "measurement invalid".to_string(),
        };
        let _ = writeln!(
            out,
            "{indent}  {:>8.3} s → {:<10} {what}",
            e.start_tick as f64 * period_s,
            e.end_tick.map_or("open".to_string(), |t| format!(
                "{:.3} s",
                t as f64 * period_s
            )),
        );
        if let Some(d) = e.side.and_then(|_| diagnose(e.start_tick)) {
            let _ = writeln!(
                out,
                "{indent}    diagnosis: {}",
                diagnosis_text(&d, period_s)
            );
        }
    }
    if !score.faults.is_empty() {
        let _ = writeln!(out, "{indent}faults:");
    }
    for f in &score.faults {
        let _ = writeln!(
            out,
            "{indent}  {} on {} from {:.3} s: {}",
            f.kind,
            f.target.as_str(),
            f.start_s,
            detection(f.detected_at_s, f.delay_s)
        );
        for (i, p) in f.pulses.iter().flatten().enumerate() {
            let _ = writeln!(
                out,
                "{indent}    pulse {} from {:.3} s: {}",
                i + 1,
                p.start_s,
                detection(p.detected_at_s, p.delay_s)
            );
        }
    }
    let _ = writeln!(out, "{indent}false alarms: {}", score.false_alarms);
}
