//! `motorlab evaluate`: a fair, seeded Monte Carlo evaluation of every detector of
//! a configuration on its simulated card, as fast as the CPU allows, on every core.
//!
//! 1. The false-alarm side: `--hours` of fault-free monitoring (split over the
//!    cores, each part its own noise seed, the first 20 s of each left out while
//!    the motor comes up to speed), counting each detector's raises, and each
//!    detector's [`ladder`] of thresholds on the same residual.
//! 2. A grid of scenarios: each fault kind on each target at several sizes,
//!    `--runs` seeds each, the fault at 3 s of a 6 s run; per detector the
//!    probability of detection, the delay (median and p90, a missed run counting as
//!    an infinite delay) and the diagnosis of the alarm that detected it against
//!    the truth. The paper's incipient scenario (0.12 rad/s per s on the sensor)
//!    also runs every ladder, for the trade-off of delay against false alarms.
//!
//! Key decision: **every run is the daemon's own tick** — the configuration's
//! card, engine and detectors ([`motorlab_run::engine`], [`motorlab_rt::prepare`],
//! [`motorlab_rt::run_prepared`]) — so what is measured here is what a daemon on
//! this configuration does; the noise seeds are `--seed + i`, so a report is
//! reproducible on any machine, whatever its number of cores.

pub mod ladder;
pub mod plot;

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};
use motorlab_config::{CardSetup, Setup};
use motorlab_daq::SimCard;
use motorlab_fdd::{
    Diagnoser, Diagnosis, DiagnosisConfig, DiagnosisTick, EpisodeLog, Fault, Pulse, Schedule,
    Target, Transition, first_tick_at_or_after, score,
};
use serde::Serialize;
use serde_json::{Value, json};

/// The command's arguments.
pub struct Args {
    pub config: PathBuf,
    pub runs: usize,
    pub seed: u64,
    pub hours: f64,
    pub json: bool,
    pub plot: Option<PathBuf>,
}

/// Seconds at the start of every fault-free part left out of the count.
const SETTLE_S: f64 = 20.0;
/// The longest fault-free part one run simulates (h).
const PART_H: f64 = 12.0;
/// The fault's onset and the scenario run's length (s).
const ONSET_S: f64 = 3.0;
const RUN_S: f64 = 6.0;

/// One cell of the scenario grid.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Scenario {
    /// `abrupt`, `incipient`, `intermittent`, `disconnect`.
    pub kind: &'static str,
    /// Sensor or actuator.
    pub target: Target,
    /// The step, pulse or slope (rad/s, V; per s for a ramp); 0 for a disconnect.
    pub size: f64,
}

impl Scenario {
    /// The grid: sizes a ±0.05 rad/s band on the default noise sees within a second
    /// (a sensor step shows at once, then settles at g·f, g ≈ 0.49; an actuator step
    /// settles at about 0.41 rad/s per V; ramps grow as about 0.49·s·t and
    /// 0.41·b·t), one of each sign.
    pub fn grid() -> Vec<Scenario> {
        let mut out = Vec::new();
        let s = Target::Sensor;
        let a = Target::Actuator;
        for (kind, target, sizes) in [
            ("abrupt", s, [0.15, 0.3, -0.5]),
            ("abrupt", a, [0.2, 0.5, -1.0]),
            ("incipient", s, [0.06, 0.12, 0.24]),
            ("incipient", a, [0.2, 0.5, -1.0]),
            ("intermittent", s, [0.15, 0.3, -0.5]),
            ("intermittent", a, [0.3, 0.6, -1.0]),
        ] {
            for size in sizes {
                out.push(Scenario { kind, target, size });
            }
        }
        for target in [s, a] {
            out.push(Scenario {
                kind: "disconnect",
                target,
                size: 0.0,
            });
        }
        out
    }

    /// The paper's incipient fault: the scenario the trade-off curve is drawn on.
    pub fn is_papers_incipient(&self) -> bool {
        self.kind == "incipient" && self.target == Target::Sensor && self.size == 0.12
    }

    fn schedule(&self) -> Schedule {
        let (target, start_s) = (self.target, ONSET_S);
        let fault = match self.kind {
            "abrupt" => Fault::Abrupt {
                target,
                start_s,
                end_s: None,
                magnitude: self.size,
            },
            "incipient" => Fault::Incipient {
                target,
                start_s,
                end_s: None,
                slope_per_s: self.size,
            },
            "intermittent" => Fault::Intermittent {
                target,
                pulses: vec![Pulse {
                    start_s,
                    duration_s: 0.25,
                    magnitude: self.size,
                }],
            },
            _ => Fault::Disconnect {
                target,
                start_s,
                duration_s: 1.0,
            },
        };
        Schedule {
            duration_s: RUN_S,
            voltage_v: None,
            faults: vec![fault],
        }
    }
}

/// `setup` with its simulated card's noise seed set to `seed`.
fn seeded(setup: &Setup, seed: u64) -> Result<(Setup, SimCard)> {
    let mut s = setup.clone();
    let CardSetup::Sim(sim) = &mut s.card else {
        bail!(
            "{}: evaluate runs on the simulated card, but card.kind = \"{}\"",
            setup.source.display(),
            setup.card.kind()
        );
    };
    sim.seed = seed;
    let card = SimCard::new(sim.clone()).context("card.sim")?;
    Ok((s, card))
}

/// Runs `schedule` on `setup`'s card with noise seed `seed`; `sink` sees every tick
/// with the voltage commanded.
fn run_one(
    setup: &Setup,
    seed: u64,
    schedule: &Schedule,
    sink: impl FnMut(&motorlab_fdd::TickOutput, f64),
) -> Result<()> {
    let (s, card) = seeded(setup, seed)?;
    crate::simulate::run_on(&s, card, schedule, sink)?;
    Ok(())
}

/// Every detector's name: the band first, then `[[detectors]]` in order.
fn names(setup: &Setup) -> Vec<String> {
    std::iter::once(motorlab_config::BAND.to_string())
        .chain(setup.detectors.iter().map(|d| d.name.clone()))
        .collect()
}

/// What the fault-free part measured.
#[derive(Default)]
struct FalseAlarms {
    ticks: u64,
    /// Raises per detector.
    raises: Vec<u64>,
    /// Raises per detector and ladder step.
    ladder: Vec<Vec<u64>>,
}

fn false_alarms(setup: &Setup, seed: u64, hours: f64) -> Result<FalseAlarms> {
    let period_s = setup.design.period_s();
    let settle = first_tick_at_or_after(SETTLE_S, period_s);
    let schedule = Schedule {
        duration_s: SETTLE_S + hours * 3600.0,
        voltage_v: None,
        faults: vec![],
    };
    let mut ladders = ladder::all(setup, settle);
    let n = 1 + setup.detectors.len();
    let mut fa = FalseAlarms {
        raises: vec![0; n],
        ..Default::default()
    };
    run_one(setup, seed, &schedule, |out, _| {
        if out.tick < settle {
            return;
        }
        fa.ticks += 1;
        if matches!(out.residual_event, Some(Transition::Raised(_))) {
            fa.raises[0] += 1;
        }
        for i in 0..setup.detectors.len() {
            fa.raises[i + 1] += u64::from((out.sequential.rose >> (2 * i) & 0b11).count_ones());
        }
        for l in &mut ladders {
            l.update(out.tick, out.r);
        }
    })?;
    fa.ladder = ladders.into_iter().map(|l| l.raises).collect();
    Ok(fa)
}

/// One scenario run's outcome, per detector.
struct RunOutcome {
    /// Delay (s), `None` when missed.
    delay_s: Vec<Option<f64>>,
    /// The diagnosis of the detecting alarm.
    diagnosis: Vec<Option<Diagnosis>>,
    /// For the paper's incipient scenario: each ladder step's delay.
    ladder_delay_s: Vec<Vec<Option<f64>>>,
}

fn scenario_run(
    setup: &Setup,
    diagnoser: &Diagnoser,
    sc: &Scenario,
    seed: u64,
) -> Result<RunOutcome> {
    let period_s = setup.design.period_s();
    let schedule = sc.schedule();
    let onset = first_tick_at_or_after(ONSET_S, period_s);
    let mut log = EpisodeLog::new();
    let mut ticks: Vec<DiagnosisTick> = Vec::new();
    let with_ladders = sc.is_papers_incipient();
    let mut ladders = if with_ladders {
        ladder::all(setup, 0)
    } else {
        Vec::new()
    };
    let mut ladder_first: Vec<Vec<Option<u64>>> = ladders
        .iter()
        .map(|l| vec![None; l.thresholds.len()])
        .collect();
    run_one(setup, seed, &schedule, |out, u| {
        log.record(out);
        ticks.push(DiagnosisTick {
            r: out.r,
            y: out.y,
            y_hat: out.y_hat,
            u_command_v: u,
        });
        for (l, first) in ladders.iter_mut().zip(&mut ladder_first) {
            l.update(out.tick, out.r);
            if out.tick >= onset {
                for (f, raised) in first.iter_mut().zip(&l.raised) {
                    if f.is_none() && *raised {
                        *f = Some(out.tick);
                    }
                }
            }
        }
    })?;
    let settle_s = setup.config.scoring.settle_s;
    let n = 1 + setup.detectors.len();
    let mut delay_s = Vec::with_capacity(n);
    let mut diagnosis = Vec::with_capacity(n);
    for d in 0..n {
        let episodes = log.episodes_of(if d == 0 { None } else { Some(d as u8 - 1) });
        let s = score(&schedule, period_s, &episodes, settle_s);
        let f = &s.faults[0];
        delay_s.push(f.delay_s);
        diagnosis.push(f.detected_at_s.map(|t| {
            let raise = first_tick_at_or_after(t, period_s);
            let first = raise.saturating_sub(diagnoser.ticks_before() as u64);
            let last = (raise + diagnoser.ticks_after() as u64 + 1).min(ticks.len() as u64);
            diagnoser.diagnose(first, &ticks[first as usize..last as usize], raise, None)
        }));
    }
    let ladder_delay_s = ladder_first
        .iter()
        .map(|steps| {
            steps
                .iter()
                .map(|k| k.map(|k| (k - onset) as f64 * period_s))
                .collect()
        })
        .collect();
    Ok(RunOutcome {
        delay_s,
        diagnosis,
        ladder_delay_s,
    })
}

/// The median and p90 of delays, a missed run counting as infinite: `None` where
/// the quantile falls on a miss.
fn quantiles(delays: &[Option<f64>]) -> (Option<f64>, Option<f64>) {
    let mut v: Vec<f64> = delays.iter().map(|d| d.unwrap_or(f64::INFINITY)).collect();
    v.sort_by(f64::total_cmp);
    let at = |q: f64| {
        if v.is_empty() {
            return None;
        }
        let i = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
        Some(v[i]).filter(|x| x.is_finite())
    };
    (at(0.5), at(0.9))
}

/// Runs `f` on every item, on every core; results in item order.
fn parallel<T: Sync, R: Send>(
    items: &[T],
    f: impl Fn(usize, &T) -> Result<R> + Sync,
) -> Result<Vec<R>> {
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(items.len().max(1));
    let next = AtomicUsize::new(0);
    let out: Mutex<Vec<Option<Result<R>>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= items.len() {
                        break;
                    }
                    let r = f(i, &items[i]);
                    out.lock().unwrap_or_else(|p| p.into_inner())[i] = Some(r);
                }
            });
        }
    });
    out.into_inner()
        .unwrap_or_else(|p| p.into_inner())
        .into_iter()
        .map(|r| r.unwrap_or_else(|| bail!("a worker stopped before its run")))
        .collect()
}

/// The whole evaluation as one JSON object.
pub fn evaluate(setup: &Setup, runs: usize, seed: u64, hours: f64) -> Result<Value> {
    if runs == 0 {
        bail!("--runs 0: at least one seed per scenario is needed");
    }
    if !(hours.is_finite() && hours > 0.0) {
        bail!("--hours {hours}: must be a positive number of hours");
    }
    let started = std::time::Instant::now();
    let names = names(setup);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let parts = cores.max((hours / PART_H).ceil() as usize);
    let part_h = hours / parts as f64;
    let part_ids: Vec<usize> = (0..parts).collect();
    let fa_parts = parallel(&part_ids, |i, _| {
        false_alarms(setup, seed.wrapping_add(1_000_000 + i as u64), part_h)
    })?;
    let period_s = setup.design.period_s();
    let fa_ticks: u64 = fa_parts.iter().map(|p| p.ticks).sum();
    let fa_hours = fa_ticks as f64 * period_s / 3600.0;
    let raises: Vec<u64> = (0..names.len())
        .map(|d| fa_parts.iter().map(|p| p.raises[d]).sum())
        .collect();
    let ladder_raises: Vec<Vec<u64>> = (0..names.len())
        .map(|d| {
            (0..ladder::FACTORS.len())
                .map(|s| fa_parts.iter().map(|p| p.ladder[d][s]).sum())
                .collect()
        })
        .collect();

    let grid = Scenario::grid();
    let diagnoser = Diagnoser::new(&setup.design.observer, DiagnosisConfig::default());
    let cells: Vec<(usize, u64)> = (0..grid.len())
        .flat_map(|g| (0..runs as u64).map(move |r| (g, r)))
        .collect();
    let outcomes = parallel(&cells, |_, &(g, r)| {
        scenario_run(setup, &diagnoser, &grid[g], seed.wrapping_add(r))
    })?;

    // The false-alarm side.
    let thresholds: Vec<Vec<f64>> = ladder::all(setup, 0)
        .into_iter()
        .map(|l| l.thresholds)
        .collect();
    let per_h = |n: u64| n as f64 / fa_hours;
    let mut detectors = serde_json::Map::new();
    for (d, name) in names.iter().enumerate() {
        let calibration = (d > 0)
            .then(|| setup.detectors[d - 1].calibration.as_ref())
            .flatten()
            .map(|(target, c)| json!({"arl0_h": target, "threshold_h": c.threshold_h}));
        detectors.insert(
            name.clone(),
            json!({
                "kind": if d == 0 { "band" } else { setup.detectors[d - 1].config.kind() },
                "false_alarms": raises[d],
                "false_alarms_per_h": per_h(raises[d]),
                "calibration": calibration,
            }),
        );
    }

    // The scenarios, per detector.
    let mut scenarios = Vec::new();
    for (g, sc) in grid.iter().enumerate() {
        let mine: Vec<&RunOutcome> = cells
            .iter()
            .zip(&outcomes)
            .filter(|((cg, _), _)| *cg == g)
            .map(|(_, o)| o)
            .collect();
        let mut per = serde_json::Map::new();
        for (d, name) in names.iter().enumerate() {
            let delays: Vec<Option<f64>> = mine.iter().map(|o| o.delay_s[d]).collect();
            let (median, p90) = quantiles(&delays);
            let diags: Vec<&Diagnosis> = mine
                .iter()
                .filter_map(|o| o.diagnosis[d].as_ref())
                .collect();
            let kind_right = diags.iter().filter(|x| x.kind.as_str() == sc.kind).count();
            let ambiguous = diags
                .iter()
                .filter(|x| x.target == motorlab_fdd::DiagnosedTarget::Ambiguous)
                .count();
            let decided = diags.len() - ambiguous;
            let target_right = diags
                .iter()
                .filter(|x| x.target.as_str() == sc.target.as_str())
                .count();
            let pct = |a: usize, b: usize| (b > 0).then(|| 100.0 * a as f64 / b as f64);
            per.insert(
                name.clone(),
                json!({
                    "detected": delays.iter().filter(|x| x.is_some()).count(),
                    "p_detect": delays.iter().filter(|x| x.is_some()).count() as f64 / delays.len() as f64,
                    "delay_median_s": median,
                    "delay_p90_s": p90,
                    "diagnosis": {
                        "alarms": diags.len(),
                        "kind_right_pct": pct(kind_right, diags.len()),
                        "target_right_pct_of_decided": pct(target_right, decided),
                        "ambiguous_pct": pct(ambiguous, diags.len()),
                    },
                }),
            );
        }
        scenarios.push(json!({
            "kind": sc.kind, "target": sc.target, "size": sc.size, "runs": mine.len(),
            "detectors": per,
        }));
    }

    // The diagnosis over the grid: confusion matrices, per detector.
    const KINDS: [&str; 5] = [
        "abrupt",
        "incipient",
        "intermittent",
        "disconnect",
        "unknown",
    ];
    const TARGETS: [&str; 3] = ["sensor", "actuator", "ambiguous"];
    let mut diagnosis = serde_json::Map::new();
    for (d, name) in names.iter().enumerate() {
        let mut kinds = vec![vec![0_u64; KINDS.len()]; 4];
        let mut targets = vec![vec![0_u64; TARGETS.len()]; 2];
        for ((g, _), o) in cells.iter().zip(&outcomes) {
            let Some(x) = &o.diagnosis[d] else { continue };
            let sc = &grid[*g];
            let tk = KINDS.iter().position(|k| *k == sc.kind).unwrap_or(0);
            let dk = KINDS
                .iter()
                .position(|k| *k == x.kind.as_str())
                .unwrap_or(4);
            kinds[tk][dk] += 1;
            let tt = usize::from(sc.target == Target::Actuator);
            let dt = TARGETS
                .iter()
                .position(|t| *t == x.target.as_str())
                .unwrap_or(2);
            targets[tt][dt] += 1;
        }
        let total: u64 = kinds.iter().flatten().sum();
        let right: u64 = (0..4).map(|i| kinds[i][i]).sum();
        let ambiguous: u64 = targets.iter().map(|r| r[2]).sum();
        let decided = total - ambiguous;
        let target_right = targets[0][0] + targets[1][1];
        let pct = |a: u64, b: u64| (b > 0).then(|| 100.0 * a as f64 / b as f64);
        diagnosis.insert(
            name.clone(),
            json!({
                "alarms": total,
                "kind_right_pct": pct(right, total),
                "target_right_pct_of_decided": pct(target_right, decided),
                "ambiguous_pct": pct(ambiguous, total),
                "kind_confusion": {"true": &KINDS[..4], "diagnosed": KINDS, "counts": kinds},
                "target_confusion": {"true": &TARGETS[..2], "diagnosed": TARGETS, "counts": targets},
            }),
        );
    }

    // The trade-off: each ladder step's false alarms per hour and its median delay
    // on the paper's incipient fault.
    let papers: Vec<&RunOutcome> = cells
        .iter()
        .zip(&outcomes)
        .filter(|((g, _), _)| grid[*g].is_papers_incipient())
        .map(|(_, o)| o)
        .collect();
    let mut tradeoff = serde_json::Map::new();
    for (d, name) in names.iter().enumerate() {
        let steps: Vec<Value> = (0..ladder::FACTORS.len())
            .map(|s| {
                let delays: Vec<Option<f64>> =
                    papers.iter().map(|o| o.ladder_delay_s[d][s]).collect();
                let (median, p90) = quantiles(&delays);
                json!({
                    "factor": ladder::FACTORS[s],
                    "threshold": thresholds[d][s],
                    "false_alarms": ladder_raises[d][s],
                    "false_alarms_per_h": per_h(ladder_raises[d][s]),
                    "delay_median_s": median,
                    "delay_p90_s": p90,
                })
            })
            .collect();
        tradeoff.insert(name.clone(), Value::Array(steps));
    }

    // The targets: the best detector on the paper's incipient fault among those at
    // most 1 false alarm per 10 h, and the band at the same measured rate.
    const MAX_FAR_PER_H: f64 = 0.1;
    let incipient = scenarios
        .iter()
        .find(|s| s["kind"] == "incipient" && s["target"] == "sensor" && s["size"] == 0.12)
        .cloned()
        .unwrap_or(Value::Null);
    let best = names
        .iter()
        .filter(|n| {
            detectors[n.as_str()]["false_alarms_per_h"]
                .as_f64()
                .unwrap_or(f64::MAX)
                <= MAX_FAR_PER_H
        })
        .filter_map(|n| {
            incipient["detectors"][n.as_str()]["delay_median_s"]
                .as_f64()
                .map(|d| (n.clone(), d))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1));
    let band_same = best.as_ref().and_then(|(n, _)| {
        let far = detectors[n.as_str()]["false_alarms_per_h"].as_f64()?;
        tradeoff[motorlab_config::BAND]
            .as_array()?
            .iter()
            .filter(|s| {
                s["false_alarms_per_h"]
                    .as_f64()
                    .is_some_and(|f| f <= far.max(MAX_FAR_PER_H))
            })
            .filter(|s| s["delay_median_s"].is_number())
            .min_by(|a, b| {
                a["delay_median_s"]
                    .as_f64()
                    .unwrap_or(f64::MAX)
                    .total_cmp(&b["delay_median_s"].as_f64().unwrap_or(f64::MAX))
            })
            .cloned()
    });
    let targets = json!({
        "max_false_alarms_per_h": MAX_FAR_PER_H,
        "incipient_best": best.as_ref().map(|(n, d)| json!({
            "detector": n,
            "delay_median_s": d,
            "false_alarms_per_h": detectors[n.as_str()]["false_alarms_per_h"],
            "met": *d <= 0.25,
        })),
        "band_at_the_same_rate": band_same,
    });

    Ok(json!({
        "config": setup.source.display().to_string(),
        "runs": runs,
        "seed": seed,
        "hours": fa_hours,
        "cores": cores,
        "elapsed_s": started.elapsed().as_secs_f64(),
        "detectors": detectors,
        "targets": targets,
        "scenarios": scenarios,
        "diagnosis": diagnosis,
        "tradeoff": tradeoff,
    }))
}

/// `motorlab evaluate`.
pub fn run(args: &Args) -> Result<()> {
    let setup = crate::setup::load(&args.config)?;
    let report = evaluate(&setup, args.runs, args.seed, args.hours)?;
    if let Some(dir) = &args.plot {
        plot::write_all(&report, dir)?;
    }
    if args.json {
        println!("{report}");
    } else {
        print!("{}", text(&report));
    }
    Ok(())
}

fn fmt_s(v: &Value) -> String {
    v.as_f64()
        .map_or("missed".to_string(), |x| format!("{x:.3} s"))
}

fn text(r: &Value) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{} fault-free hours, {} runs per scenario, seed {}, {:.1} s on {} cores",
        r["hours"]
            .as_f64()
            .map_or(0.0, |h| (h * 100.0).round() / 100.0),
        r["runs"],
        r["seed"],
        r["elapsed_s"].as_f64().unwrap_or(0.0),
        r["cores"]
    );
    let _ = writeln!(out, "\nfalse alarms:");
    if let Some(ds) = r["detectors"].as_object() {
        for (name, d) in ds {
            let _ = writeln!(
                out,
                "  {name:<12} {:>6} in {:.1} h = {:.3} per h",
                d["false_alarms"],
                r["hours"].as_f64().unwrap_or(0.0),
                d["false_alarms_per_h"].as_f64().unwrap_or(0.0)
            );
        }
    }
    let _ = writeln!(out, "\nmedian delay (p_detect) per scenario:");
    for s in r["scenarios"].as_array().into_iter().flatten() {
        let mut line = format!(
            "  {:<12} {:<8} {:>6}",
            s["kind"].as_str().unwrap_or(""),
            s["target"].as_str().unwrap_or(""),
            s["size"]
        );
        if let Some(ds) = s["detectors"].as_object() {
            for (name, d) in ds {
                let _ = write!(
                    line,
                    "  {name} {} ({:.0} %)",
                    fmt_s(&d["delay_median_s"]),
                    100.0 * d["p_detect"].as_f64().unwrap_or(0.0)
                );
            }
        }
        let _ = writeln!(out, "{line}");
    }
    let _ = writeln!(out, "\ndiagnosis over the grid:");
    if let Some(ds) = r["diagnosis"].as_object() {
        for (name, d) in ds {
            let p = |k: &str| {
                d[k].as_f64()
                    .map_or("-".to_string(), |x| format!("{x:.1} %"))
            };
            let _ = writeln!(
                out,
                "  {name:<12} {} alarms: kind right {}, target right {} of those decided, ambiguous {}",
                d["alarms"],
                p("kind_right_pct"),
                p("target_right_pct_of_decided"),
                p("ambiguous_pct")
            );
        }
    }
    let t = &r["targets"];
    let _ = writeln!(
        out,
        "\ntarget (paper's incipient fault, at most 1 false alarm per 10 h):"
    );
    match t["incipient_best"].as_object() {
        Some(b) => {
            let _ = writeln!(
                out,
                "  best: {} median {} at {:.3} false alarms per h ({})",
                b["detector"].as_str().unwrap_or(""),
                fmt_s(&b["delay_median_s"]),
                b["false_alarms_per_h"].as_f64().unwrap_or(0.0),
                if b["met"] == true {
                    "met: <= 0.25 s"
                } else {
                    "NOT met: > 0.25 s"
                }
            );
        }
        None => {
            let _ = writeln!(out, "  no detector within the rate detected it");
        }
    }
    if let Some(b) = t["band_at_the_same_rate"].as_object() {
        let _ = writeln!(
            out,
            "  the band at the same measured rate (upper {:.4}): median {} at {:.3} per h",
            b["threshold"].as_f64().unwrap_or(0.0),
            fmt_s(&b["delay_median_s"]),
            b["false_alarms_per_h"].as_f64().unwrap_or(0.0)
        );
    }
    out
}
