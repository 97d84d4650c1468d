//! The recording keeps everything (issue 14), against the real daemon and a real
//! SQLite file: every loop tick is recorded once, across experiment boundaries,
//! with the right experiment ids; a range downloads as JSON, CSV and Parquet with
//! the loop's values bit for bit (the Parquet read by pyarrow equals the CSV); a
//! decimated range holds every tick once with the true extremes; retention deletes
//! old monitoring and keeps experiments and the context of every alarm.
//!
//! Every wait polls a condition with a bounded deadline.

use motorlab_fdd::{
    AlarmConfig, Band, Detector, MotorDesign, MotorParams, Pole, PoleSpec, Scenario,
};
use motorlab_rt::Sample;
use motorlab_server::model::TickRow;
use motorlab_server::store::{NewSegment, Retention, Store};
use serde_json::{Value, json};

mod common;
use common::{Api, WAIT, daemon, num, setup};

/// One row's values as bit patterns, in [`TickRow::CSV_HEADER`]'s order (null and
/// booleans as numbers), however it was read.
type Bits = Vec<u64>;

fn json_bits(r: &Value) -> Bits {
    let b = |k: &str| u64::from(r[k].as_bool().unwrap());
    let u = |k: &str| r[k].as_u64().unwrap();
    vec![
        num(&r["unix_ms"]).to_bits(),
        u("loop_tick"),
        u("segment"),
        r["experiment_id"].as_u64().unwrap_or(u64::MAX),
        u("tick"),
        num(&r["t_s"]).to_bits(),
        num(&r["u_v"]).to_bits(),
        num(&r["y"]).to_bits(),
        num(&r["y_hat"]).to_bits(),
        num(&r["r"]).to_bits(),
        b("alarm"),
        b("late"),
        u("missed_before"),
        b("fault_active"),
        num(&r["sensor_offset"]).to_bits(),
        b("sensor_disconnected"),
        num(&r["actuator_offset"]).to_bits(),
        b("actuator_disconnected"),
    ]
}

/// The same from a CSV line: floats parse back to the bits they were printed
/// from (Rust prints the shortest text that does).
fn csv_bits(line: &str) -> Bits {
    let f: Vec<&str> = line.split(',').collect();
    assert_eq!(f.len(), 18, "{line}");
    let float = |i: usize| f[i].parse::<f64>().unwrap().to_bits();
    let int = |i: usize| f[i].parse::<u64>().unwrap();
    vec![
        float(0),
        int(1),
        int(2),
        if f[3].is_empty() { u64::MAX } else { int(3) },
        int(4),
        float(5),
        float(6),
        float(7),
        float(8),
        float(9),
        int(10),
        int(11),
        int(12),
        int(13),
        float(14),
        int(15),
        float(16),
        int(17),
    ]
}

/// The same from what pyarrow read: doubles as hex bits, the rest as JSON.
fn pyarrow_bits(columns: &Value, i: usize) -> Bits {
    let hex = |k: &str| u64::from_str_radix(columns[k][i].as_str().unwrap(), 16).unwrap();
    let int = |k: &str| columns[k][i].as_u64().unwrap();
    let flag = |k: &str| u64::from(columns[k][i].as_bool().unwrap());
    vec![
        hex("unix_ms"),
        int("loop_tick"),
        int("segment"),
        columns["experiment_id"][i].as_u64().unwrap_or(u64::MAX),
        int("tick"),
        hex("t_s"),
        hex("u_v"),
        hex("y"),
        hex("y_hat"),
        hex("r"),
        flag("alarm"),
        flag("late"),
        int("missed_before"),
        flag("fault_active"),
        hex("sensor_offset"),
        flag("sensor_disconnected"),
        hex("actuator_offset"),
        flag("actuator_disconnected"),
    ]
}

async fn bytes(api: &Api, path: &str) -> Vec<u8> {
    let r = api
        .http
        .get(format!("{}{path}", api.base))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200, "{path}");
    r.bytes().await.unwrap().to_vec()
}

/// Monitoring, an abrupt-fault experiment, monitoring, a fault-free one,
/// monitoring: the loop's whole life downloaded at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_tick_is_recorded_once_and_downloads_bit_for_bit_in_every_format() {
    let d = daemon("").await;
    let api = d.api();
    let mut ids = Vec::new();
    for (scenario, duration_s) in [(Scenario::Abrupt, 6.0), (Scenario::FaultFree, 3.0)] {
        let body = json!({"duration_s": duration_s, "faults": scenario.schedule().faults});
        let id = api.post_experiment(&body.to_string()).await;
        let e = api.wait_state(id, &["finished"]).await;
        ids.push((id, scenario, duration_s, e["samples"].as_u64().unwrap()));
    }
    // A second of monitoring after the last one, written.
    let after = api.get("/api/status").await.1["loop"]["loop_tick"]
        .as_u64()
        .unwrap()
        + 200;
    api.wait_for(
        "the monitoring after the runs recorded",
        "/api/status",
        WAIT,
        |_, s| s["storage"]["samples"].as_u64() >= Some(after),
    )
    .await;

    let all: Value = serde_json::from_slice(
        &bytes(
            &api,
            "/api/samples?from_unix_ms=0&to_unix_ms=10000000000000000",
        )
        .await,
    )
    .unwrap();
    let rows = all["samples"].as_array().unwrap();
    assert!(rows.len() as u64 >= after, "{} rows", rows.len());
    // No tick lost or doubled: each row is the next loop tick, or the one after the
    // periods the loop missed (which the row says).
    assert_eq!(rows[0]["loop_tick"], 0, "from the loop's first tick");
    for w in rows.windows(2) {
        let (a, b) = (
            w[0]["loop_tick"].as_u64().unwrap(),
            w[1]["loop_tick"].as_u64().unwrap(),
        );
        let missed = w[1]["missed_before"].as_u64().unwrap();
        assert_eq!(b, a + 1 + missed, "loop tick {b} after {a}");
        assert_eq!(w[1]["late"], missed > 0);
        assert!(
            num(&w[1]["unix_ms"]) > num(&w[0]["unix_ms"]),
            "in time order"
        );
    }
    // Each experiment: one contiguous run of rows with its id, as many as it
    // recorded, equal to `simulate` bit for bit; monitoring around them.
    let mut seen_ids = Vec::new();
    for r in rows {
        let id = r["experiment_id"].as_i64();
        if seen_ids.last() != Some(&id) {
            seen_ids.push(id);
        }
    }
    assert_eq!(
        seen_ids,
        vec![None, Some(ids[0].0), None, Some(ids[1].0), None],
        "monitoring, run, monitoring, run, monitoring"
    );
    let s = setup("");
    for (id, scenario, duration_s, recorded) in &ids {
        let run: Vec<&Value> = rows
            .iter()
            .filter(|r| r["experiment_id"].as_i64() == Some(*id))
            .collect();
        assert_eq!(run.len() as u64, *recorded, "experiment {id}");
        let mut schedule = scenario.schedule();
        schedule.duration_s = *duration_s;
        let outs = common::offline(&s, &schedule);
        assert_eq!(run.len(), outs.len(), "experiment {id}: one row per tick");
        for (row, o) in run.iter().zip(&outs) {
            assert_eq!(row["tick"], o.tick);
            for (name, want) in [
                ("u_v", o.u_applied),
                ("y", o.y),
                ("y_hat", o.y_hat),
                ("r", o.r),
            ] {
                assert_eq!(
                    num(&row[name]).to_bits(),
                    want.to_bits(),
                    "experiment {id} tick {}: {name}",
                    o.tick
                );
            }
            assert_eq!(row["alarm"], o.alarm());
        }
    }

    // The same range in each format: [first, last] of what JSON returned.
    let from = num(&rows[0]["unix_ms"]);
    let to = num(&rows[rows.len() - 1]["unix_ms"]) + 0.5;
    let range = format!("/api/samples?from_unix_ms={from}&to_unix_ms={to}");
    let json_rows: Vec<Bits> = rows.iter().map(json_bits).collect();
    let csv = String::from_utf8(bytes(&api, &format!("{range}&format=csv")).await).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some(TickRow::CSV_HEADER));
    let csv_rows: Vec<Bits> = lines.map(csv_bits).collect();
    assert_eq!(csv_rows.len(), json_rows.len(), "CSV rows");
    for (i, (c, j)) in csv_rows.iter().zip(&json_rows).enumerate() {
        // JSON has no NaN (null): compare where JSON has a number.
        for (k, (a, b)) in c.iter().zip(j).enumerate() {
            if *b != f64::NAN.to_bits() {
                assert_eq!(a, b, "row {i} column {k}: CSV vs JSON");
            }
        }
    }
    let parquet = bytes(&api, &format!("{range}&format=parquet")).await;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("range.parquet");
    std::fs::write(&file, &parquet).unwrap();
    let read = motorlab_testkit::pyarrow::read(&[file.as_path()]);
    let columns = &read[0]["columns"];
    assert_eq!(read[0]["rows"].as_u64(), Some(csv_rows.len() as u64));
    for (i, c) in csv_rows.iter().enumerate() {
        assert_eq!(
            &pyarrow_bits(columns, i),
            c,
            "row {i}: Parquet (pyarrow) vs CSV"
        );
    }
    let units: Value =
        serde_json::from_str(read[0]["metadata"]["motorlab.units"].as_str().unwrap()).unwrap();
    assert_eq!(units["y"], "rad/s");
    assert_eq!(units["u_v"], "V");

    // An experiment's own download in Parquet: its rows.
    let (id, ..) = ids[0];
    let file = dir.path().join("experiment.parquet");
    std::fs::write(
        &file,
        bytes(
            &api,
            &format!("/api/experiments/{id}/samples?format=parquet"),
        )
        .await,
    )
    .unwrap();
    let read = motorlab_testkit::pyarrow::read(&[file.as_path()]);
    assert_eq!(read[0]["rows"].as_u64(), Some(ids[0].3));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_decimated_range_holds_every_tick_once_with_its_extremes() {
    let d = daemon("").await;
    let api = d.api();
    // An experiment with alarms: a sensor step, 30 s in a moment.
    let body = json!({"duration_s": 30.0, "faults": Scenario::Abrupt.schedule().faults});
    let id = api.post_experiment(&body.to_string()).await;
    api.wait_state(id, &["finished"]).await;
    let (_, e) = api.get(&format!("/api/experiments/{id}")).await;
    assert!(
        e["score"]["alarms"]
            .as_array()
            .is_some_and(|a| !a.is_empty()),
        "{e}"
    );
    let full: Value = serde_json::from_slice(
        &bytes(
            &api,
            "/api/samples?from_unix_ms=0&to_unix_ms=10000000000000000",
        )
        .await,
    )
    .unwrap();
    let rows: Vec<&Value> = full["samples"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["experiment_id"].as_i64() == Some(id))
        .collect();
    let from = num(&rows[0]["unix_ms"]);
    let to = num(&rows[rows.len() - 1]["unix_ms"]) + 1.0;
    let extremes = |key: &str| {
        let v: Vec<f64> = rows
            .iter()
            .map(|r| num(&r[key]))
            .filter(|x| !x.is_nan())
            .collect();
        (
            v.iter().copied().fold(f64::INFINITY, f64::min),
            v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        )
    };
    // Narrow buckets (decoded ticks) and wide ones (the chunks' summaries).
    for max_points in [2000u32, 5] {
        let dec: Value = serde_json::from_slice(
            &bytes(
                &api,
                &format!(
                    "/api/samples?from_unix_ms={from}&to_unix_ms={to}&max_points={max_points}"
                ),
            )
            .await,
        )
        .unwrap();
        let b = &dec["buckets"];
        let n = b["unix_ms"].as_array().unwrap().len();
        assert!(n > 0 && n <= max_points as usize, "{n} buckets");
        let ticks: u64 = b["ticks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_u64().unwrap())
            .sum();
        assert_eq!(
            ticks,
            rows.len() as u64,
            "every tick once ({max_points} points)"
        );
        for key in ["y", "y_hat", "r", "u_v"] {
            let lo = b[key]["min"]
                .as_array()
                .unwrap()
                .iter()
                .map(num)
                .fold(f64::INFINITY, f64::min);
            let hi = b[key]["max"]
                .as_array()
                .unwrap()
                .iter()
                .map(num)
                .fold(f64::NEG_INFINITY, f64::max);
            assert_eq!((lo, hi), extremes(key), "{key} ({max_points} points)");
        }
        let alarms = b["alarm"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|a| **a == 1)
            .count();
        assert!(alarms > 0, "the alarms show ({max_points} points)");
        assert!(num(&dec["bucket_ms"]) * f64::from(max_points) <= to - from + 1e-6);
        // The first bucket starts with the first tick.
        assert_eq!(
            num(&b["y"]["first"][0]).to_bits(),
            num(&rows[0]["y"]).to_bits()
        );
    }
    // Asked for more buckets than ticks, each bucket is one period holding one
    // tick: full resolution.
    let dec: Value = serde_json::from_slice(
        &bytes(
            &api,
            &format!(
                "/api/samples?from_unix_ms={from}&to_unix_ms={}&max_points=400",
                // 200 ticks and half a period: no rounding puts a 201st inside.
                from + 997.5
            ),
        )
        .await,
    )
    .unwrap();
    let b = &dec["buckets"];
    assert_eq!(
        b["ticks"].as_array().unwrap().len(),
        200,
        "one bucket a tick"
    );
    for (i, r) in rows.iter().take(200).enumerate() {
        for key in ["y", "r"] {
            for stat in ["first", "min", "max", "last"] {
                assert_eq!(
                    num(&b[key][stat][i]).to_bits(),
                    num(&r[key]).to_bits(),
                    "{key} {stat} {i}"
                );
            }
        }
    }
    // What explains the range: the loop's segment with its configuration and
    // design, the voltage changes around the run, and a band changed now.
    let (status, band) = api
        .send(
            "PUT",
            "/api/residual",
            Some(r#"{"lower": -0.07, "upper": 0.08}"#),
        )
        .await;
    assert_eq!(status, 200, "{band}");
    let tick = api.get("/api/status").await.1["loop"]["loop_tick"]
        .as_u64()
        .unwrap();
    let p = api
        .wait_for(
            "the band change recorded",
            "/api/provenance?from_unix_ms=0&to_unix_ms=10000000000000000",
            WAIT,
            |_, p| {
                p["events"]
                    .as_array()
                    .is_some_and(|e| e.iter().any(|e| e["kind"] == "band"))
            },
        )
        .await;
    let segments = p["segments"].as_array().unwrap();
    assert_eq!(segments.len(), 1, "{p}");
    assert_eq!(
        segments[0]["provenance"]["config"]["loop"]["period_s"],
        0.005
    );
    assert!(segments[0]["provenance"]["design"]["L"].is_array(), "{p}");
    let events = p["events"].as_array().unwrap();
    let band = events.iter().find(|e| e["kind"] == "band").unwrap();
    assert_eq!(
        (
            band["data"]["lower"].as_f64(),
            band["data"]["upper"].as_f64()
        ),
        (Some(-0.07), Some(0.08))
    );
    assert!(
        band["loop_tick"].as_u64().unwrap() <= tick,
        "sent before {tick}: {band}"
    );
    let volts: Vec<f64> = events
        .iter()
        .filter(|e| e["kind"] == "voltage")
        .map(|e| e["data"]["voltage_v"].as_f64().unwrap())
        .collect();
    assert_eq!(
        volts,
        vec![0.0, 6.0],
        "to rest for the run, then monitoring again: {p}"
    );

    // Deleting the ended run removes its ticks from the recording, and only those
    // (the rows before the run are the monitoring, still there).
    let (status, _) = api
        .send("DELETE", &format!("/api/experiments/{id}"), None)
        .await;
    assert_eq!(status, 204);
    let after: Value = serde_json::from_slice(
        &bytes(
            &api,
            "/api/samples?from_unix_ms=0&to_unix_ms=10000000000000000",
        )
        .await,
    )
    .unwrap();
    let after = after["samples"].as_array().unwrap();
    assert!(
        after
            .iter()
            .all(|r| r["experiment_id"].as_i64() != Some(id)),
        "its ticks are gone"
    );
    let kept = |r: &&Value| r["experiment_id"].is_null() && num(&r["unix_ms"]) < from;
    assert_eq!(
        after.iter().filter(kept).count(),
        full["samples"]
            .as_array()
            .unwrap()
            .iter()
            .filter(kept)
            .count(),
        "the monitoring before the run stays, whole"
    );

    // A bad range is one clear error naming its field.
    for query in [
        "from_unix_ms=10&to_unix_ms=5",
        "from_unix_ms=5&to_unix_ms=5&max_points=3",
    ] {
        let (status, v) = api.get(&format!("/api/samples?{query}")).await;
        assert_eq!(status, 200, "{query}: {v}");
        let empty = v["samples"].as_array().or(v["buckets"]["ticks"].as_array());
        assert_eq!(
            empty.map(Vec::len),
            Some(0),
            "an empty range holds no tick: {v}"
        );
    }
    for (query, field) in [
        ("to_unix_ms=5", "from_unix_ms"),
        ("from_unix_ms=0&to_unix_ms=5&max_points=0", "max_points"),
        ("from_unix_ms=0&to_unix_ms=5&format=xml", "format"),
        ("from_unix_ms=-1&to_unix_ms=5", "from_unix_ms"),
    ] {
        let (status, e) = api.get(&format!("/api/samples?{query}")).await;
        assert_eq!(
            (status, e["field"].as_str()),
            (422, Some(field)),
            "{query}: {e}"
        );
    }
}

// ------------------------------------------------------------------ retention

const PERIOD_S: f64 = 0.1;

fn alarm() -> AlarmConfig {
    AlarmConfig {
        band: Band {
            lower: -0.05,
            upper: 0.05,
        },
        raise_after: 2,
        clear_after: 20,
        // The estimate starts at rest: no alarm while it converges.
        arm_after_s: 5.0,
    }
}

/// The loop's samples at 10 Hz (a day of them would take minutes to build at
/// 200 Hz in a debug build): monitoring with one alarm (a disturbance at
/// `alarm_at`), and experiment 1 over `experiment`.
fn samples(
    design: &MotorDesign,
    ticks: u64,
    alarm_at: u64,
    experiment: std::ops::Range<u64>,
) -> Vec<Sample> {
    let mut det = Detector::new(&design.observer, alarm());
    let steady = design.continuous.steady_state(6.0).unwrap()[1];
    (0..ticks)
        .map(|k| {
            let measured = if (alarm_at..alarm_at + 3).contains(&k) {
                steady + 1.0
            } else {
                steady
            };
            let state = det.state();
            let out = det.step(measured, 6.0);
            Sample {
                loop_tick: k,
                experiment: experiment.contains(&k).then_some(1),
                measured_rad_s: measured,
                u_command_v: 6.0,
                state,
                out,
                missed_before: 0,
                latency_ns: 0,
            }
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn retention_deletes_old_monitoring_and_keeps_experiments_and_alarm_context() {
    let dir = tempfile::tempdir().unwrap();
    // Keep an hour of monitoring and 30 s around alarms.
    let opened = Store::open_with(dir.path(), None, Retention::new(1.0, 30.0)).unwrap();
    let design = MotorDesign::new(
        MotorParams::PAPER,
        PERIOD_S,
        &PoleSpec::S(vec![Pole::Real(-5.0), Pole::Real(-20.0)]),
    )
    .unwrap();
    // Four hours of ticks ending now: monitoring 4 h - 3 h ago with an alarm in
    // its middle, experiment 1 from 3 h to 2 h ago, monitoring since.
    let hour = (3600.0 / PERIOD_S) as u64;
    let now_ms = motorlab_server::clock::now_ms_f64();
    let origin = now_ms - 4.0 * 3_600_000.0;
    let alarm_at = hour / 2;
    opened.recorder.begin_segment(
        NewSegment {
            origin_unix_ms: origin,
            first_tick: 0,
            design: design.observer.clone(),
            provenance: json!({"test": "retention"}),
        },
        PERIOD_S,
    );
    let all = samples(&design, 4 * hour, alarm_at, hour..2 * hour);
    assert!(
        all.iter().any(|s| s.out.alarm()),
        "the disturbance raises an alarm"
    );
    for batch in all.chunks(4096) {
        opened.recorder.ticks(batch.to_vec());
    }
    assert!(opened.recorder.flush(WAIT));
    let before = opened.store.stats().unwrap();
    assert_eq!(before.samples, 4 * hour);

    // Opened again, as a daemon's next start: retention runs by itself, in the
    // background, from the first moment (no one asks it to).
    drop(opened);
    let opened = Store::open_with(dir.path(), None, Retention::new(1.0, 30.0)).unwrap();
    let stats = &opened.store;
    common::poll("retention to delete by itself", WAIT, async || {
        let n = stats.stats().map_err(|e| e.to_string())?.samples;
        if n < before.samples {
            Ok(())
        } else {
            Err(format!("{n} ticks"))
        }
    })
    .await;
    // Then passes asked for, until one deletes nothing: the end state is the same
    // however far the background got.
    while opened.recorder.retain(WAIT).expect("the writer answers") > 0 {}
    let mut kept = std::collections::BTreeMap::new();
    motorlab_server::store::each_tick(opened.store.path(), 0.0, 1e16, |t| {
        kept.insert(t.sample.loop_tick, t.experiment_id);
        true
    })
    .unwrap();
    let has = |k: u64| kept.contains_key(&k);
    let context = (30.0 / PERIOD_S) as u64;
    let chunk = (60.0 / PERIOD_S) as u64;
    // The experiment, whole.
    assert!(
        (hour..2 * hour).all(|k| kept.get(&k) == Some(&Some(1))),
        "the experiment is kept"
    );
    // The alarm and 30 s on each side.
    let raised: Vec<u64> = all
        .iter()
        .filter(|s| s.out.alarm())
        .map(|s| s.loop_tick)
        .collect();
    let (first, last) = (raised[0], raised[raised.len() - 1]);
    assert!(
        (first - context..=last + context).all(has),
        "the alarm's context is kept"
    );
    // Old monitoring farther than the context (and a chunk) from it: gone.
    assert!(
        !has(0) && !has(first - context - 2 * chunk),
        "old monitoring before the alarm"
    );
    assert!(
        !has(last + context + 2 * chunk) && !has(hour - 1),
        "old monitoring after the alarm"
    );
    assert!(
        !has(2 * hour + 10) && !has(3 * hour - 2 * chunk),
        "monitoring 2 h to 1 h ago"
    );
    // The last hour, whole.
    assert!(
        (3 * hour + chunk..4 * hour).all(has),
        "the last hour is kept"
    );
    let after = opened.store.stats().unwrap();
    assert_eq!(after.samples, kept.len() as u64);
    assert!(after.oldest_unix_ms > before.oldest_unix_ms);
    assert_eq!(opened.store.integrity_check().unwrap(), "ok");
}

// ------------------------------------------------------------------ migration

/// Schema 1 as motorlab wrote it (before issue 14): one row a tick, experiments
/// only. A fixture: what a lab's existing recording holds.
const SCHEMA_1: &str = "
    CREATE TABLE experiments (
        id INTEGER PRIMARY KEY, name TEXT, state TEXT NOT NULL, schedule TEXT NOT NULL,
        provenance TEXT NOT NULL, created_ms INTEGER NOT NULL, started_ms INTEGER,
        ended_ms INTEGER, message TEXT, score TEXT);
    CREATE TABLE samples (
        experiment_id INTEGER NOT NULL REFERENCES experiments(id) ON DELETE CASCADE,
        tick INTEGER NOT NULL, loop_tick INTEGER NOT NULL, t_s REAL NOT NULL, u_v REAL,
        y REAL, y_hat REAL, r REAL, alarm INTEGER NOT NULL, late INTEGER NOT NULL,
        fault_active INTEGER NOT NULL, sensor_offset REAL NOT NULL,
        sensor_disconnected INTEGER NOT NULL, actuator_offset REAL NOT NULL,
        actuator_disconnected INTEGER NOT NULL,
        PRIMARY KEY (experiment_id, tick)) WITHOUT ROWID;
    CREATE TABLE storage_probe (x BLOB);
    CREATE TABLE experiment_ids (last INTEGER NOT NULL);
    INSERT INTO experiment_ids (last) VALUES (2);
    PRAGMA user_version = 1;";

#[test]
fn a_schema_1_recording_migrates_into_chunks_bit_for_bit() {
    use motorlab_server::model::SampleRow;
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join(motorlab_server::store::DB_FILE);
    let started_ms: i64 = 1_765_000_000_000;
    // Experiment 1: 3000 ticks, a missed period at tick 1000 (loop ticks jump by
    // two), NaN measurements (stored as NULL), an alarm, a sensor offset.
    let rows: Vec<SampleRow> = (0..3000u64)
        .map(|k| {
            let loop_tick = 100 + k + u64::from(k >= 1000);
            let y = if (500..505).contains(&k) {
                f64::NAN
            } else {
                5.0 + (k as f64 * 0.37).sin() * 0.01
            };
            SampleRow {
                tick: k,
                loop_tick,
                t_s: k as f64 * 0.005,
                u_v: 6.0,
                y,
                y_hat: 4.99 + (k as f64 * 0.11).cos() * 0.001,
                r: if y.is_nan() { f64::NAN } else { y - 4.99 },
                alarm: (1500..1600).contains(&k),
                late: k == 1000,
                fault_active: k >= 2000,
                sensor_offset: if k >= 2000 { 0.5 } else { 0.0 },
                sensor_disconnected: false,
                actuator_offset: 0.0,
                actuator_disconnected: false,
            }
        })
        .collect();
    {
        let c = rusqlite::Connection::open(&db).unwrap();
        c.execute_batch(SCHEMA_1).unwrap();
        let provenance = json!({"config": {"loop": {"period_s": 0.005}}}).to_string();
        c.execute(
            "INSERT INTO experiments VALUES (1, 'old', 'finished', '{}', ?1, ?2, ?2, ?3, NULL, NULL)",
            rusqlite::params![provenance, started_ms, started_ms + 15_000],
        )
        .unwrap();
        c.execute(
            "INSERT INTO experiments VALUES (2, NULL, 'queued', '{}', ?1, ?2, NULL, NULL, NULL, NULL)",
            rusqlite::params![provenance, started_ms],
        )
        .unwrap();
        let finite = |v: f64| v.is_finite().then_some(v);
        for r in &rows {
            c.execute(
                "INSERT INTO samples VALUES (1, ?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
                rusqlite::params![
                    r.tick as i64, r.loop_tick as i64, r.t_s, finite(r.u_v), finite(r.y),
                    finite(r.y_hat), finite(r.r), r.alarm, r.late, r.fault_active,
                    r.sensor_offset, r.sensor_disconnected, r.actuator_offset,
                    r.actuator_disconnected
                ],
            )
            .unwrap();
        }
    }
    let bits = |r: &SampleRow| {
        vec![
            r.tick,
            r.loop_tick,
            r.t_s.to_bits(),
            r.u_v.to_bits(),
            r.y.to_bits(),
            r.y_hat.to_bits(),
            r.r.to_bits(),
            u64::from(r.alarm),
            u64::from(r.late),
            u64::from(r.fault_active),
            r.sensor_offset.to_bits(),
        ]
    };
    for open in 0..2 {
        // The first open migrates; the second finds schema 2 and changes nothing.
        let opened = Store::open(dir.path()).unwrap();
        let got = opened.store.samples(1).unwrap();
        assert_eq!(got.len(), rows.len(), "open {open}");
        for (g, r) in got.iter().zip(&rows) {
            // NaN as recorded: schema 1 kept NULL, read back as the canonical NaN.
            assert_eq!(bits(g), bits(r), "open {open}, tick {}", r.tick);
        }
        let e = opened.store.get(1).unwrap().unwrap();
        assert_eq!(e.samples, 3000);
        assert_eq!(
            opened.closed.len(),
            usize::from(open == 0),
            "experiment 2 closed once"
        );
        // In the range too, at started_ms + its ticks.
        let mut first = None;
        let mut n = 0;
        motorlab_server::store::each_tick(opened.store.path(), 0.0, 1e16, |t| {
            first.get_or_insert(t.unix_ms);
            n += 1;
            true
        })
        .unwrap();
        assert_eq!((first, n), (Some(started_ms as f64), 3000));
        assert_eq!(opened.store.integrity_check().unwrap(), "ok");
    }
    let c = rusqlite::Connection::open(&db).unwrap();
    let old: i64 = c
        .query_row(
            "SELECT count(*) FROM sqlite_master WHERE name = 'samples'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    let version: i64 = c
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap();
    assert_eq!(
        (old, version),
        (0, 2),
        "the old table is gone, the schema is 2"
    );
}
