//! The recording's figures (issue 14), on the default configuration's 200 Hz
//! stream (`config/default.toml`: the simulated card, 16-bit converter, 6 V):
//!
//! - **size**: bytes per sample over HOURS of recorded ticks, against the
//!   physical floor (the order-0 entropy of the converter's codes, what one
//!   reading carries) and against one SQLite row a tick (schema 1) in the same run;
//! - **throughput**: ticks per second the recorder takes and commits with the loop
//!   running free (the samples are made beforehand: an hour, recorded HOURS times
//!   over, so only the recorder is measured), against schema 1's rows per second;
//! - **reads**: HOURS decimated to 2,000 points (ms, median of 5), one hour as CSV
//!   (rows per second, formatted, as the API streams it);
//! - **CPU at 200 Hz**: the recorder thread's share of a core over 30 s of ticks
//!   handed over at the loop's pace;
//! - **crash loss**: a child process records at 200 Hz and is killed with SIGKILL
//!   at random moments; how much loop time before the kill the recording lacks.
//!
//! `cargo run --release -p motorlab-server --example record_bench -- [HOURS]`
//! (HOURS defaults to 24)

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use motorlab_rt::Sample;
use motorlab_server::model::TickRow;
use motorlab_server::store::{NewSegment, Recorder, Retention, Store, decimate, each_tick};

const PERIOD_S: f64 = 0.005;
const HOUR: usize = 720_000;

fn setup() -> motorlab_config::Setup {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text = std::fs::read_to_string(&path).expect("config/default.toml");
    motorlab_config::parse(&text, &path).expect("the default configuration")
}

/// `n` ticks of the default configuration at 6 V, as the loop hands them over.
fn stream(setup: &motorlab_config::Setup, n: usize) -> Vec<Sample> {
    let motorlab_daq::CardSetup::Sim(cfg) = &setup.card else {
        panic!("the default configuration is the simulated card")
    };
    let card = motorlab_daq::SimCard::new(cfg.clone()).expect("the simulated card");
    let mut engine = motorlab_run::engine(setup, card, None);
    (0..n as u64)
        .map(|k| {
            let state = engine.detector().state();
            let out = engine
                .run_guarded(6.0, f64::INFINITY)
                .expect("the simulated card never fails");
            Sample {
                loop_tick: k,
                experiment: None,
                measured_rad_s: engine.measured_rad_s(),
                u_command_v: 6.0,
                state,
                out,
                missed_before: 0,
                latency_ns: 0,
            }
        })
        .collect()
}

fn segment(setup: &motorlab_config::Setup, origin_unix_ms: f64) -> NewSegment {
    NewSegment {
        origin_unix_ms,
        first_tick: 0,
        design: setup.design.observer.clone(),
        provenance: serde_json::json!({"bench": "record_bench"}),
    }
}

/// Hands `hours` copies of `hour` to the recorder as fast as it takes them (the
/// hub's own bound on what waits: 20,000 ticks), loop ticks running on.
fn feed(recorder: &Recorder, hour: &[Sample], hours: usize) {
    let mut tick = 0u64;
    for _ in 0..hours {
        for batch in hour.chunks(4096) {
            while recorder.queued_rows() > 20_000 {
                std::thread::sleep(Duration::from_micros(200));
            }
            let mut v = batch.to_vec();
            for s in &mut v {
                s.loop_tick = tick;
                tick += 1;
            }
            recorder.ticks(v);
        }
    }
}

/// The order-0 entropy of the converter's codes (bits a reading).
fn code_entropy_bits(hour: &[Sample], tach_v_per_rad_s: f64) -> f64 {
    let mut counts = std::collections::HashMap::<i64, u64>::new();
    for s in hour {
        let code = ((s.measured_rad_s * tach_v_per_rad_s + 10.0) / 20.0 * 65535.0).round() as i64;
        *counts.entry(code).or_default() += 1;
    }
    let n = hour.len() as f64;
    counts
        .values()
        .map(|&c| {
            let p = c as f64 / n;
            -p * p.log2()
        })
        .sum()
}

/// Schema 1 (one row a tick, 2,000 rows a transaction), the peer: bytes a row
/// and rows a second over `hour`.
fn schema1(dir: &Path, hour: &[Sample]) -> (f64, f64) {
    let path = dir.join("schema1.sqlite3");
    let conn = rusqlite::Connection::open(&path).expect("a database");
    conn.execute_batch(
        "PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL;
         CREATE TABLE samples (
             experiment_id INTEGER NOT NULL, tick INTEGER NOT NULL, loop_tick INTEGER NOT NULL,
             t_s REAL NOT NULL, u_v REAL, y REAL, y_hat REAL, r REAL, alarm INTEGER NOT NULL,
             late INTEGER NOT NULL, fault_active INTEGER NOT NULL, sensor_offset REAL NOT NULL,
             sensor_disconnected INTEGER NOT NULL, actuator_offset REAL NOT NULL,
             actuator_disconnected INTEGER NOT NULL,
             PRIMARY KEY (experiment_id, tick)) WITHOUT ROWID;",
    )
    .expect("schema 1");
    let since = Instant::now();
    for batch in hour.chunks(2000) {
        let tx = conn.unchecked_transaction().expect("a transaction");
        {
            let mut stmt = tx
                .prepare_cached(
                    "INSERT INTO samples VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)",
                )
                .expect("the insert");
            for s in batch {
                let o = &s.out;
                stmt.execute(rusqlite::params![
                    1,
                    s.loop_tick as i64,
                    s.loop_tick as i64,
                    o.t_s,
                    o.u_applied,
                    o.y,
                    o.y_hat,
                    o.r,
                    o.alarm(),
                    false,
                    o.truth.active,
                    o.truth.sensor_offset,
                    o.truth.sensor_disconnected,
                    o.truth.actuator_offset,
                    o.truth.actuator_disconnected
                ])
                .expect("a row");
            }
        }
        tx.commit().expect("a commit");
    }
    let rate = hour.len() as f64 / since.elapsed().as_secs_f64();
    let pragma = |p: &str| -> f64 {
        conn.query_row(&format!("PRAGMA {p}"), [], |r| r.get::<_, i64>(0))
            .expect("a pragma") as f64
    };
    let bytes = (pragma("page_count") - pragma("freelist_count")) * pragma("page_size");
    (bytes / hour.len() as f64, rate)
}

/// The recorder thread's CPU time (s), from /proc; it names itself once it runs,
/// so a store just opened is waited for (up to a second).
fn recorder_cpu_s() -> f64 {
    for _ in 0..100 {
        let s = recorder_cpu_once();
        if !s.is_nan() {
            return s;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    f64::NAN
}

fn recorder_cpu_once() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return f64::NAN;
    };
    // The newest recorder (the highest thread id): a store just dropped may still
    // be finishing its own.
    let mut newest: Option<(u64, f64)> = None;
    for t in tasks.flatten() {
        let tid: u64 = t.file_name().to_string_lossy().parse().unwrap_or(0);
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        // The kernel keeps 15 bytes of a thread's name: "motorlab-record".
        if comm.trim() == &"motorlab-recorder"[..15] && newest.is_none_or(|(n, _)| tid > n) {
            let stat = std::fs::read_to_string(t.path().join("stat")).unwrap_or_default();
            // Fields after the parenthesised name: utime is the 14th field, stime
            // the 15th (clock ticks, 100 a second here).
            let rest = stat.rsplit(')').next().unwrap_or("");
            let f: Vec<&str> = rest.split_whitespace().collect();
            let ticks: f64 = f.get(11).and_then(|v| v.parse().ok()).unwrap_or(0.0)
                + f.get(12).and_then(|v| v.parse().ok()).unwrap_or(0.0);
            newest = Some((tid, ticks / 100.0));
        }
    }
    newest.map_or(f64::NAN, |(_, s)| s)
}

/// The child of the crash measurement: records at 200 Hz until killed, printing
/// each tick's instant as it hands it over.
fn crash_child(dir: &Path) {
    let setup = setup();
    let opened = Store::open(dir).expect("the store");
    let origin = motorlab_server::clock::now_ms_f64();
    opened
        .recorder
        .begin_segment(segment(&setup, origin), PERIOD_S);
    let hour = stream(&setup, 20 * 200);
    let start = Instant::now();
    for (k, s) in hour.iter().enumerate() {
        let due = start + Duration::from_secs_f64(k as f64 * PERIOD_S);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        opened.recorder.ticks(vec![*s]);
    }
    std::thread::sleep(Duration::from_secs(60));
}

/// Kills a recording child at random moments: the loop time (ms) each run's
/// recording ends before the kill.
fn crash_losses(runs: usize) -> Vec<f64> {
    let exe = std::env::current_exe().expect("this program");
    let mut losses = Vec::new();
    for i in 0..runs {
        let dir = tempfile::tempdir().expect("a directory");
        let mut child = std::process::Command::new(&exe)
            .arg("--crash-child")
            .arg(dir.path())
            .spawn()
            .expect("the child");
        // 3 to 10 s in, at a moment unrelated to the writer's interval.
        let wait = 3.0 + (i as f64 * 0.731).fract() * 7.0;
        std::thread::sleep(Duration::from_secs_f64(wait));
        let _ = child.kill();
        let killed_ms = motorlab_server::clock::now_ms_f64();
        let _ = child.wait();
        let opened = Store::open(dir.path()).expect("the store after the kill");
        assert_eq!(opened.store.integrity_check().expect("a check"), "ok");
        let newest = opened
            .store
            .stats()
            .expect("the stats")
            .newest_unix_ms
            .unwrap_or(0.0);
        losses.push(killed_ms - newest);
    }
    losses
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--crash-child") {
        crash_child(&PathBuf::from(&args[2]));
        return;
    }
    let hours: usize = args.get(1).and_then(|h| h.parse().ok()).unwrap_or(24);
    let setup = setup();
    let tach = setup.card.tach_v_per_rad_s();
    println!("making an hour of the default configuration's stream ({HOUR} ticks)");
    let hour = stream(&setup, HOUR);
    let dir = tempfile::tempdir().expect("a directory");

    // Size and throughput.
    let opened =
        Store::open_with(dir.path(), None, Retention::new(87_600.0, 30.0)).expect("the store");
    let origin = motorlab_server::clock::now_ms_f64() - (hours as f64) * 3_600_000.0;
    opened
        .recorder
        .begin_segment(segment(&setup, origin), PERIOD_S);
    let cpu0 = recorder_cpu_s();
    let since = Instant::now();
    feed(&opened.recorder, &hour, hours);
    assert!(
        opened.recorder.flush(Duration::from_secs(600)),
        "the recorder flushed"
    );
    let took = since.elapsed().as_secs_f64();
    let cpu = recorder_cpu_s() - cpu0;
    let n = (hours * HOUR) as f64;
    let stats = opened.store.stats().expect("the stats");
    assert_eq!(stats.samples as f64, n, "every tick recorded");
    assert_eq!(opened.recorder.samples_lost(), 0);
    let bytes_per = stats.bytes as f64 / n;
    let floor_bits = code_entropy_bits(&hour, tach);
    let (s1_bytes, s1_rate) = schema1(dir.path(), &hour);
    println!();
    println!("size over {hours} h ({n} ticks):");
    println!(
        "  chunks            {bytes_per:.3} bytes/sample ({:.1} MiB)",
        stats.bytes as f64 / 1048576.0
    );
    println!(
        "  physical floor    {:.3} bytes/sample (the converter's codes carry {floor_bits:.2} bits a reading; everything else is a function of them, the voltage and the schedule)",
        floor_bits / 8.0
    );
    println!(
        "  schema 1 (a row a tick, same run, 1 h)  {s1_bytes:.1} bytes/sample: {:.0}x the chunks; chunks are {:.2}x the floor",
        s1_bytes / bytes_per,
        bytes_per / (floor_bits / 8.0)
    );
    println!();
    println!("throughput, the loop free (ticks made beforehand):");
    println!(
        "  chunks            {:.0} samples/s ({took:.1} s for {n} ticks; the recorder thread used {cpu:.1} s of CPU)",
        n / took
    );
    println!(
        "  schema 1          {s1_rate:.0} rows/s: the chunks take {:.1}x as many",
        n / took / s1_rate
    );

    // Reads.
    let db = opened.store.path().to_path_buf();
    let from = origin;
    let to = origin + hours as f64 * 3_600_000.0;
    let mut times = Vec::new();
    let mut points = 0;
    for _ in 0..5 {
        let t = Instant::now();
        let d = decimate(&db, from, to, 2000, PERIOD_S * 1000.0).expect("a decimated range");
        times.push(t.elapsed().as_secs_f64() * 1000.0);
        points = d.buckets.unix_ms.len();
    }
    times.sort_by(f64::total_cmp);
    println!();
    println!("reads:");
    println!(
        "  {hours} h decimated to {points} points: {:.1} ms (median of 5; min {:.1}, max {:.1})",
        times[2], times[0], times[4]
    );
    let mut csv = String::with_capacity(1 << 17);
    let mut rows = 0u64;
    let mut bytes = 0usize;
    let t = Instant::now();
    each_tick(&db, from, from + 3_600_000.0, |r: &TickRow| {
        r.write_csv(&mut csv);
        rows += 1;
        if csv.len() >= 64 * 1024 {
            bytes += csv.len();
            csv.clear();
        }
        true
    })
    .expect("an hour of ticks");
    let secs = t.elapsed().as_secs_f64();
    bytes += csv.len();
    println!(
        "  one hour as CSV: {rows} rows in {:.0} ms, {:.0} rows/s ({:.0} MB/s of CSV)",
        secs * 1000.0,
        rows as f64 / secs,
        bytes as f64 / secs / 1e6
    );
    drop(opened);

    // CPU at the loop's pace.
    let dir = tempfile::tempdir().expect("a directory");
    let opened = Store::open(dir.path()).expect("the store");
    opened.recorder.begin_segment(
        segment(&setup, motorlab_server::clock::now_ms_f64()),
        PERIOD_S,
    );
    let paced_s = 30.0;
    let cpu0 = recorder_cpu_s();
    let start = Instant::now();
    // As the hub hands them over: what arrived in each 2 ms pass.
    let mut handed = 0usize;
    while start.elapsed().as_secs_f64() < paced_s {
        std::thread::sleep(Duration::from_millis(2));
        let due = ((start.elapsed().as_secs_f64() / PERIOD_S) as usize).min(hour.len());
        if due > handed {
            opened.recorder.ticks(hour[handed..due].to_vec());
            handed = due;
        }
    }
    assert!(opened.recorder.flush(Duration::from_secs(10)));
    let cpu = recorder_cpu_s() - cpu0;
    println!();
    println!(
        "CPU at 200 Hz: the recorder thread used {:.2} % of a core ({cpu:.2} s over {paced_s:.0} s, {handed} ticks)",
        cpu / start.elapsed().as_secs_f64() * 100.0
    );
    drop(opened);

    // Crash loss.
    let losses = crash_losses(8);
    let worst = losses.iter().copied().fold(0.0, f64::max);
    let mean = losses.iter().sum::<f64>() / losses.len() as f64;
    println!();
    println!(
        "kill -9 at 8 random moments: integrity_check ok every time; the recording ended {mean:.0} ms before the kill on average, {worst:.0} ms at worst (write interval {} ms)",
        motorlab_server::store::WRITE_EVERY.as_millis()
    );
}
