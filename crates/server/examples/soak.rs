//! The soak run: a daemon on the simulated card with experiments accelerated
//! (`[loop] pace = "free"`) records HOURS of simulated time at 200 Hz in one-hour
//! experiments carrying every fault kind, with a WebSocket client following the
//! stream. Every few seconds it prints the process's memory, the loop's drop
//! counters and the recording's progress; at the end it checks
//!
//! - memory: the resident set in the last quarter of the run is no larger than in
//!   the second quarter plus a small allowance (nothing grows with the run);
//! - the recording path: no sample or event dropped by the loop, every tick of every
//!   experiment in the database (rows = duration ÷ Ts);
//! - the database: it grows by the same number of bytes per sample in the second
//!   half of the run as in the first (no bloat), it has no free pages to speak of
//!   once closed, its chunks hold exactly the experiment ticks reported (and every
//!   monitoring tick besides), and its integrity check passes.
//!
//! It exits non-zero when a check fails.
//!
//! `cargo run --release -p motorlab-server --example soak -- [HOURS] [--keep DIR]`
//! (HOURS defaults to 24: 17.28 M ticks)

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::{Value, json};

const HOUR_S: f64 = 3600.0;
const PERIOD_S: f64 = 0.005;
/// What the resident set may grow by between the second and the last quarter: the
/// allocator's and SQLite's caches settle early; a leak of a few bytes per sample
/// would be hundreds of MiB over 17 M samples.
const RSS_ALLOWANCE_KIB: u64 = 16 * 1024;

/// One hour of the bench: each fault kind once, all of them ended before the hour
/// is (so that every experiment also ends fault-free).
fn hour_schedule(n: usize) -> Value {
    let pulses: Vec<Value> = (0..6)
        .map(|k| json!({"start_s": 1200.0 + 30.0 * k as f64, "duration_s": 0.25, "magnitude": 1.0}))
        .collect();
    json!({
        "name": format!("soak hour {n}"),
        "duration_s": HOUR_S,
        "faults": [
            {"kind": "abrupt", "target": "sensor", "start_s": 600.0, "end_s": 900.0, "magnitude": 0.5},
            {"kind": "intermittent", "target": "sensor", "pulses": pulses},
            {"kind": "incipient", "target": "sensor", "start_s": 2000.0, "end_s": 2400.0, "slope_per_s": 0.01},
            {"kind": "disconnect", "target": "sensor", "start_s": 3000.0, "duration_s": 1.0},
            {"kind": "abrupt", "target": "actuator", "start_s": 3300.0, "end_s": 3310.0, "magnitude": -1.0}
        ]
    })
}

/// A frame's type: its first key (frames.rs writes it first).
fn frame_type(frame: &str) -> &str {
    frame
        .strip_prefix("{\"type\":\"")
        .and_then(|rest| rest.split('"').next())
        .unwrap_or("")
}

/// How many samples a samples frame holds: the numbers of its `t_s` array.
fn samples_in(frame: &str) -> u64 {
    let Some(at) = frame.find("\"t_s\":[") else {
        return 0;
    };
    let rest = &frame[at + 7..];
    let list = &rest[..rest.find(']').unwrap_or(0)];
    if list.is_empty() {
        0
    } else {
        list.bytes().filter(|&b| b == b',').count() as u64 + 1
    }
}

/// How many samples a gap frame says are missing.
#[derive(Debug, Default, serde::Deserialize)]
struct GapCount {
    #[serde(default)]
    missed: u64,
}

/// VmRSS and VmHWM of this process, in KiB.
fn memory_kib() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

/// The database's size as SQLite counts it (pages in use, including those still in
/// the WAL), from a read-only connection: files on disk lag behind checkpoints.
fn db_bytes(path: &Path) -> u64 {
    let conn =
        rusqlite::Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .expect("the database opens read-only");
    let pragma = |name: &str| {
        conn.query_row(&format!("PRAGMA {name}"), [], |r| r.get::<_, i64>(0))
            .unwrap_or(0) as u64
    };
    (pragma("page_count") - pragma("freelist_count")) * pragma("page_size")
}

struct Client {
    http: reqwest::Client,
    base: String,
}

impl Client {
    async fn get(&self, path: &str) -> Value {
        self.http
            .get(format!("{}{path}", self.base))
            .send()
            .await
            .unwrap_or_else(|e| panic!("GET {path}: {e}"))
            .json()
            .await
            .unwrap_or_else(|e| panic!("GET {path}: {e}"))
    }

    async fn post(&self, path: &str, body: &Value) -> Value {
        let r = self
            .http
            .post(format!("{}{path}", self.base))
            .json(body)
            .send()
            .await
            .unwrap_or_else(|e| panic!("POST {path}: {e}"));
        let status = r.status();
        let v: Value = r.json().await.unwrap_or(Value::Null);
        assert!(status.is_success(), "POST {path}: {status} {v}");
        v
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let mut args = std::env::args().skip(1);
    let mut hours = 24usize;
    let mut keep: Option<PathBuf> = None;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--keep" => keep = args.next().map(PathBuf::from),
            h => {
                hours = h
                    .parse()
                    .expect("HOURS is a whole number of simulated hours")
            }
        }
    }
    assert!(hours >= 2, "a soak needs at least 2 hours to compare");

    let tmp = tempfile::tempdir().unwrap();
    let dir = keep.clone().unwrap_or_else(|| tmp.path().to_path_buf());
    std::fs::create_dir_all(&dir).unwrap();
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text =
        std::fs::read_to_string(&config)
            .unwrap()
            .replacen("[loop]", "[loop]\npace = \"free\"", 1);
    let setup = motorlab_config::parse(&text, &config).unwrap();
    let server = motorlab_server::start(
        setup,
        motorlab_server::RunOptions {
            listen: Some("127.0.0.1:0".parse().unwrap()),
            storage_dir: Some(dir.clone()),
            web_dir: None,
        },
    )
    .await
    .unwrap();
    let c = Client {
        http: reqwest::Client::new(),
        base: format!("http://{}", server.addr),
    };
    let db = dir.join("motorlab.sqlite3");

    // A WebSocket client that reads everything: the stream must keep up or say so
    // (gap frames), and never slow the loop.
    let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", server.addr))
        .await
        .unwrap();
    let ws_counts = std::sync::Arc::new(std::sync::Mutex::new((0u64, 0u64, 0u64)));
    let wc = std::sync::Arc::clone(&ws_counts);
    tokio::spawn(async move {
        let (_, mut read) = ws.split();
        while let Some(Ok(m)) = read.next().await {
            if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
                // Only what is counted. A samples frame's samples are counted by the
                // commas of its t_s array, not parsed: parsing (even skipping) every
                // number took a quarter to a third of the run's CPU, in this
                // process, beside the daemon on a 2-core machine; a browser parses
                // in a process (and often on a machine) of its own.
                let mut c = wc.lock().unwrap();
                match frame_type(&t) {
                    "samples" => c.0 += samples_in(&t),
                    "gap" => {
                        let v: GapCount = serde_json::from_str(&t).unwrap_or_default();
                        c.1 += v.missed;
                    }
                    "alarm" => c.2 += 1,
                    _ => {}
                }
            }
        }
    });

    let start = Instant::now();
    let (rss0, _) = memory_kib();
    println!(
        "soak: {hours} simulated hours at 200 Hz ({} ticks) in one-hour experiments; database {}",
        hours as u64 * 720_000,
        db.display()
    );
    println!(
        "    wall s   sim h   RSS MiB   DB MiB   bytes/sample   loop drops (samples, events)   recorder backlog"
    );
    let mut rss_by_hour: Vec<u64> = Vec::new();
    let mut size_by_hour: Vec<u64> = Vec::new();
    let mut ids = Vec::new();
    for n in 1..=hours {
        let e = c.post("/api/experiments", &hour_schedule(n)).await;
        let id = e["id"].as_i64().unwrap();
        ids.push(id);
        // Wait for it to end; print progress meanwhile.
        let mut last_print = Instant::now();
        loop {
            tokio::time::sleep(Duration::from_millis(250)).await;
            let e = c.get(&format!("/api/experiments/{id}")).await;
            let state = e["state"].as_str().unwrap_or("").to_string();
            if !["queued", "running"].contains(&state.as_str()) {
                assert_eq!(state, "finished", "experiment {id}: {e}");
                break;
            }
            assert!(
                start.elapsed() < Duration::from_secs(6 * 3600),
                "the soak took longer than 6 h of wall time"
            );
            if last_print.elapsed() > Duration::from_secs(10) {
                last_print = Instant::now();
                let (rss, _) = memory_kib();
                println!(
                    "  {:>8.0}   {:>5}   {:>7.1}   (experiment {id} running)",
                    start.elapsed().as_secs_f64(),
                    n - 1,
                    rss as f64 / 1024.0
                );
            }
        }
        server.daemon.recorder.flush(Duration::from_secs(60));
        let st = c.get("/api/status").await;
        let (rss, _) = memory_kib();
        rss_by_hour.push(rss);
        let size = db_bytes(&db);
        size_by_hour.push(size);
        // Every tick is recorded, the monitoring between the runs too.
        let ticks = st["storage"]["samples"].as_u64().unwrap_or(1).max(1);
        let bps = size as f64 / ticks as f64;
        println!(
            "  {:>8.0}   {:>5}   {:>7.1}   {:>6.0}   {:>12.1}   {}, {}   {}",
            start.elapsed().as_secs_f64(),
            n,
            rss as f64 / 1024.0,
            size as f64 / 1048576.0,
            bps,
            st["loop"]["sample_drops"],
            st["loop"]["event_drops"],
            st["recorder"]["backlog_rows"]
        );
    }
    let wall = start.elapsed().as_secs_f64();

    // The checks.
    let st = c.get("/api/status").await;
    let mut failures = Vec::new();
    for key in ["sample_drops", "event_drops"] {
        if st["loop"][key] != 0 {
            failures.push(format!("the loop dropped {key}: {}", st["loop"][key]));
        }
    }
    let mut recorded = 0u64;
    for &id in &ids {
        let e = c.get(&format!("/api/experiments/{id}")).await;
        let n = e["samples"].as_u64().unwrap_or(0);
        recorded += n;
        if n != (HOUR_S / PERIOD_S).round() as u64 {
            failures.push(format!(
                "experiment {id}: {n} samples recorded, 720000 expected"
            ));
        }
    }
    let q = rss_by_hour.len() / 4;
    let second_quarter = rss_by_hour[q.max(1)..(2 * q).max(2)]
        .iter()
        .copied()
        .max()
        .unwrap();
    let last_quarter = rss_by_hour[rss_by_hour.len() - q.max(1)..]
        .iter()
        .copied()
        .max()
        .unwrap();
    if last_quarter > second_quarter + RSS_ALLOWANCE_KIB {
        failures.push(format!(
            "memory grew: {} MiB in the second quarter, {} MiB in the last",
            second_quarter / 1024,
            last_quarter / 1024
        ));
    }
    // Growth per sample, from hour 1 to the middle and from the middle to the end.
    let mid = (hours / 2).max(2);
    let per_sample = |a: usize, b: usize| {
        (size_by_hour[b - 1] as f64 - size_by_hour[a - 1] as f64) / ((b - a) as f64 * 720_000.0)
    };
    let (first_half, second_half) = (per_sample(1, mid), per_sample(mid, hours));
    if (second_half / first_half - 1.0).abs() > 0.1 {
        failures.push(format!(
            "the database grew {second_half:.1} B per sample in the second half, {first_half:.1} in the first"
        ));
    }
    if let Err(e) = server.shutdown().await {
        failures.push(format!("shutdown: {e}"));
    }
    let conn =
        rusqlite::Connection::open_with_flags(&db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .expect("the database opens");
    let check: String = conn
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .unwrap_or_else(|e| e.to_string());
    if check != "ok" {
        failures.push(format!("integrity check: {check}"));
    }
    let rows = conn
        .query_row(
            "SELECT IFNULL(sum(ticks), 0) FROM chunks WHERE experiment_id IS NOT NULL",
            [],
            |r| r.get::<_, i64>(0),
        )
        .unwrap_or(0) as u64;
    if rows != recorded {
        failures.push(format!(
            "{rows} experiment ticks in the chunks, {recorded} reported"
        ));
    }
    let all_ticks = conn
        .query_row("SELECT IFNULL(sum(ticks), 0) FROM chunks", [], |r| {
            r.get::<_, i64>(0)
        })
        .unwrap_or(0) as u64;
    let pragma = |name: &str| {
        conn.query_row(&format!("PRAGMA {name}"), [], |r| r.get::<_, i64>(0))
            .unwrap_or(-1) as u64
    };
    let (pages, free, page_size) = (
        pragma("page_count"),
        pragma("freelist_count"),
        pragma("page_size"),
    );
    let size = pages * page_size;
    if free * 100 > pages {
        failures.push(format!("{free} of {pages} pages are free"));
    }
    let (_, hwm) = memory_kib();
    let (ws_samples, ws_missed, ws_alarms) = *ws_counts.lock().unwrap();
    println!(
        "\n{recorded} samples recorded in {wall:.0} s ({:.0} samples/s, {:.0}× real time)",
        recorded as f64 / wall,
        recorded as f64 * PERIOD_S / wall
    );
    println!(
        "memory: RSS {} MiB at start, max {} MiB in the second quarter, max {} MiB in the last, peak {} MiB",
        rss0 / 1024,
        second_quarter / 1024,
        last_quarter / 1024,
        hwm / 1024
    );
    println!(
        "database (closed): {:.1} MiB, {all_ticks} ticks ({rows} in experiments, the rest monitoring), {:.2} B per sample, {free} free pages of {pages}; \
         growth {first_half:.2} B/sample in the first half, {second_half:.2} in the second",
        size as f64 / 1048576.0,
        size as f64 / all_ticks.max(1) as f64
    );
    println!(
        "WebSocket client: {ws_samples} samples, {ws_missed} announced missing (gap frames), {ws_alarms} alarm frames"
    );
    println!(
        "loop: {} ticks, sample drops {}, event drops {}; alarms raised {}",
        st["loop"]["ticks"],
        st["loop"]["sample_drops"],
        st["loop"]["event_drops"],
        st["alarms_raised"]
    );
    if failures.is_empty() {
        println!("soak: PASS");
    } else {
        for f in &failures {
            println!("soak: FAIL: {f}");
        }
        std::process::exit(1);
    }
}
