//! `motorlab loop-bench` and `motorlab safe-state`: the real loop on the configured
//! card, measured; and 0 V on the card for a service manager's stop hook.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use motorlab_daq::Card;
use motorlab_rt::{
    Command, EventKind, HistogramSummary, LoopConfig, MonotonicClock, Pace, RtLoop, SetupError,
    StatusSnapshot, StopReason,
};
use serde_json::json;

/// What `loop-bench` was asked.
pub struct Args<'a> {
    pub config: &'a Path,
    pub seconds: f64,
    pub period_s: Option<f64>,
    pub voltage_v: f64,
    pub deadman_misses: Option<u64>,
    pub json: bool,
}

/// Opens the configured card (the self-check), printing its report and warnings to
/// stderr.
pub fn open_card(setup: &motorlab_config::Setup) -> Result<Card> {
    let card = Card::open(&setup.card)?;
    for line in card.self_check() {
        eprintln!("motorlab: self-check: {line}");
    }
    for w in card.warnings() {
        eprintln!("motorlab: warning: {w}");
    }
    Ok(card)
}

/// `motorlab loop-bench`.
pub fn loop_bench(args: &Args) -> Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 86_400.0) {
        bail!(
            "--seconds {}: must be a number of seconds in (0, 86400]",
            args.seconds
        );
    }
    let mut setup = crate::setup::load(args.config)?;
    if let Some(p) = args.period_s {
        if !(10e-6..=1.0).contains(&p) {
            bail!("--period-s {p}: must be a number of seconds in [0.00001, 1]");
        }
        setup = setup.at_period(p)?;
    }
    let period_s = setup.design.period_s();
    let ticks = (args.seconds / period_s).round().max(1.0) as u64;
    let card = open_card(&setup)?;
    let engine = motorlab_run::engine(&setup, card, None);
    let mut config = LoopConfig {
        // The bench measures the real pace, whatever the configuration runs at.
        pace: Pace::Periodic,
        voltage_v: args.voltage_v,
        stop_after_ticks: Some(ticks),
        ..motorlab_run::loop_config(&setup)
    };
    if let Some(n) = args.deadman_misses {
        if n == 0 {
            bail!("--deadman-misses 0: must be at least 1");
        }
        config.deadman_misses = n;
    }
    // The loop checks its voltage against the card's output range (the one check
    // of a constant voltage); only the words are the command line's.
    let (lp, mut control) = RtLoop::new(engine, config, MonotonicClock).map_err(|e| match e {
        SetupError::Voltage { voltage_v, range } => {
            anyhow!("--voltage {voltage_v}: outside the card's output range {range}")
        }
        e => e.into(),
    })?;

    // Ctrl-C ends the run through the loop's own stop path (0 V), not by killing the
    // process with the output wherever it was.
    let interrupted = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&interrupted))
            .context("installing the signal handler")?;
    }

    let running = lp.spawn().context("starting the loop thread")?;
    for w in running.realtime.warnings() {
        eprintln!("motorlab: warning: {w}");
    }
    let mut shutdown_sent = false;
    while !running.is_finished() {
        std::thread::sleep(Duration::from_millis(20));
        // Keep the rings empty, as the daemon would, so drops mean a slow consumer.
        while control.samples.pop().is_ok() {}
        while control.events.pop().is_ok() {}
        if interrupted.load(Ordering::Relaxed) && !shutdown_sent {
            shutdown_sent = control.commands.send(Command::Shutdown).is_ok();
        }
    }
    let exit = running.join();
    while let Ok(e) = control.events.pop() {
        if let EventKind::Stopped {
            safe_state: Some(e),
            ..
        } = e.kind
        {
            eprintln!("motorlab: error: driving the output to 0 V failed: {e}");
        }
    }
    let st = control.status.snapshot();
    if args.json {
        println!("{}", report_json(&st, period_s, ticks, &exit.reason));
    } else {
        print!("{}", report_text(&st, period_s, &exit.reason));
    }
    match exit.reason {
        StopReason::TickLimit => Ok(()),
        StopReason::Shutdown => bail!("interrupted after {} ticks; output at 0 V", st.ticks),
        other => bail!("the loop stopped early: {other}"),
    }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn summary_text(h: &HistogramSummary) -> String {
    format!(
        "p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.1} µs (mean {:.1} µs)",
        us(h.p50_ns),
        us(h.p99_ns),
        us(h.p999_ns),
        us(h.max_ns),
        us(h.mean_ns)
    )
}

fn report_text(st: &StatusSnapshot, period_s: f64, reason: &StopReason) -> String {
    let rt = st.realtime.as_ref();
    let expected = st.ticks + st.missed_periods;
    format!(
        "loop-bench: {} ticks at {} s ({:.0} Hz), {}\n\
         real-time: {}\n\
         wake-up latency: {}\n\
         compute per tick (card I/O included): {}\n\
         overruns: {} late ticks, {} missed periods ({:.4} % of {} periods)\n\
         drops: {} samples, {} events\n",
        st.ticks,
        period_s,
        1.0 / period_s,
        reason,
        rt.map_or("unknown".to_string(), |r| if r.is_realtime() {
            "SCHED_FIFO and locked memory".to_string()
        } else {
            format!(
                "NOT real-time (SCHED_FIFO: {:?}; mlockall: {:?}; CPU pinning: {:?})",
                r.fifo, r.memory_locked, r.pinned
            )
        }),
        summary_text(&st.latency),
        summary_text(&st.compute),
        st.late_ticks,
        st.missed_periods,
        if expected == 0 {
            0.0
        } else {
            100.0 * st.missed_periods as f64 / expected as f64
        },
        expected,
        st.sample_drops,
        st.event_drops,
    )
}

fn report_json(
    st: &StatusSnapshot,
    period_s: f64,
    ticks: u64,
    reason: &StopReason,
) -> serde_json::Value {
    json!({
        "period_s": period_s,
        "ticks_planned": ticks,
        "ticks": st.ticks,
        "stop": reason.to_string(),
        "realtime": st.realtime,
        "latency_ns": st.latency,
        "compute_ns": st.compute,
        "late_ticks": st.late_ticks,
        "missed_periods": st.missed_periods,
        "sample_drops": st.sample_drops,
        "event_drops": st.event_drops,
    })
}

/// `motorlab safe-state`.
pub fn safe_state(config: &Path) -> Result<()> {
    let setup = crate::setup::load(config)?;
    let done = motorlab_daq::force_safe_state(&setup.card)?;
    println!("{done}");
    Ok(())
}
