//! The Parquet export read by an independent implementation: files written with
//! `motorlab_server::export::ParquetStream` (several row groups, NaNs of several
//! payloads, nulls, u64 values above `i64::MAX`), read back by pyarrow (Apache
//! Arrow's C++ reader, not the Rust crate that wrote them), which must see the
//! same values bit for bit, the same types, and the `motorlab.*` metadata.
//!
//! Needs pyarrow (`crates/motorlab/tests/requirements.txt`): `cargo xtask setup`
//! installs it into `target/xtask/venv`, whose python3 is used first
//! (`motorlab_testkit::tools`); without it the test fails and says so.

use std::path::Path;

use motorlab_server::export::{COLUMNS_KEY, Field, Kind, ParquetStream, UNITS_KEY, Values};
use serde_json::{Value, json};

/// One column of each kind, the contract's own where it has one.
const FIELDS: &[Field] = &[
    Field {
        name: "unix_ms",
        kind: Kind::F64,
        unit: Some("ms since 1970 UTC"),
        doc: "the tick's nominal instant",
    },
    Field {
        name: "loop_tick",
        kind: Kind::U64,
        unit: Some("tick"),
        doc: "the loop's own tick since this loop started",
    },
    Field {
        name: "segment",
        kind: Kind::I64,
        unit: None,
        doc: "which run of the loop",
    },
    Field {
        name: "experiment_id",
        kind: Kind::OptI64,
        unit: None,
        doc: "the experiment the tick belongs to, null in monitoring/idle",
    },
    Field {
        name: "y",
        kind: Kind::F64,
        unit: Some("rad/s"),
        doc: "measurement the observer saw; NaN when invalid",
    },
    Field {
        name: "alarm",
        kind: Kind::Bool,
        unit: None,
        doc: "any alarm raised after this tick",
    },
];

const ROWS: usize = 5000;
/// Rows per row group: 5,000 rows make five groups, the last one short.
const BATCH: usize = 1100;

/// NaNs of both signs and several payloads (a signalling one too), infinities and
/// a negative zero: pyarrow must hand back these very bits.
const SPECIAL_BITS: [u64; 7] = [
    0x7ff8_0000_0000_0000,
    0xfff8_0000_0000_0000,
    0x7ff8_dead_beef_0001,
    0x7ff0_0000_0000_0001,
    0x7ff0_0000_0000_0000,
    0xfff0_0000_0000_0000,
    0x8000_0000_0000_0000,
];

/// The whole table, one vector per column.
struct Table {
    unix_ms: Vec<f64>,
    loop_tick: Vec<u64>,
    segment: Vec<i64>,
    experiment_id: Vec<Option<i64>>,
    y: Vec<f64>,
    alarm: Vec<bool>,
}

fn table() -> Table {
    let rows = 0..ROWS;
    Table {
        unix_ms: rows
            .clone()
            .map(|i| 1_766_188_800_000.0 + i as f64 * 5.0 + 0.125)
            .collect(),
        loop_tick: rows
            .clone()
            .map(|i| match i % 5 {
                0 => u64::MAX - i as u64,
                1 => i64::MAX as u64 + 1 + i as u64,
                _ => i as u64,
            })
            .collect(),
        segment: rows.clone().map(|i| (i / 700) as i64 - 3).collect(),
        experiment_id: rows
            .clone()
            .map(|i| match i % 3 {
                0 => None,
                1 => Some(i64::MIN + i as i64),
                _ => Some((i / 100) as i64),
            })
            .collect(),
        y: rows
            .clone()
            .map(|i| match SPECIAL_BITS.get(i % 41) {
                Some(&bits) => f64::from_bits(bits),
                None => (i as f64 * 0.01).sin() * 120.0,
            })
            .collect(),
        alarm: rows.map(|i| i % 11 == 0).collect(),
    }
}

/// Writes `t` through `ParquetStream` in batches of [`BATCH`], the bytes of each
/// call appended in order, as an HTTP body would send them.
fn write(t: &Table, path: &Path) {
    let mut s = ParquetStream::new(FIELDS, &[("period_s", "0.005".into())]).unwrap();
    let mut bytes = Vec::new();
    for start in (0..ROWS).step_by(BATCH) {
        let r = start..(start + BATCH).min(ROWS);
        bytes.extend(
            s.write(&[
                Values::F64(t.unix_ms[r.clone()].to_vec()),
                Values::U64(t.loop_tick[r.clone()].to_vec()),
                Values::I64(t.segment[r.clone()].to_vec()),
                Values::OptI64(t.experiment_id[r.clone()].to_vec()),
                Values::F64(t.y[r.clone()].to_vec()),
                Values::Bool(t.alarm[r].to_vec()),
            ])
            .unwrap(),
        );
    }
    bytes.extend(s.finish().unwrap());
    std::fs::write(path, bytes).unwrap();
}

/// Reads each file named on the command line with pyarrow and prints, per file,
/// what it saw as one JSON object. Doubles are taken from the column's raw data
/// buffer (not through Python floats) as 16 hex digits, so every NaN payload
/// compares exactly.
/// What pyarrow saw in each file, or the test fails with how to install it.
fn read_with_pyarrow(paths: &[&Path]) -> Vec<Value> {
    motorlab_testkit::pyarrow::read(paths)
}

/// Asserts two columns equal, naming the first row that differs.
fn assert_column(got: &Value, want: &[Value], name: &str) {
    let got = got
        .as_array()
        .unwrap_or_else(|| panic!("column {name}: {got}"));
    assert_eq!(got.len(), want.len(), "column {name}: row count");
    if let Some(i) = (0..want.len()).find(|&i| got[i] != want[i]) {
        panic!(
            "column {name}, row {i}: pyarrow read {}, written {}",
            got[i], want[i]
        );
    }
}

fn hex(v: &[f64]) -> Vec<Value> {
    v.iter()
        .map(|x| json!(format!("{:016x}", x.to_bits())))
        .collect()
}

#[test]
fn pyarrow_reads_back_every_value_type_and_the_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("ticks.parquet");
    let empty = dir.path().join("empty.parquet");
    let t = table();
    write(&t, &full);
    std::fs::write(
        &empty,
        ParquetStream::new(FIELDS, &[]).unwrap().finish().unwrap(),
    )
    .unwrap();

    let files = read_with_pyarrow(&[&full, &empty]);
    let (f, e) = (&files[0], &files[1]);
    let version = &f["pyarrow"];

    assert_eq!(
        f["row_groups"],
        json!([1100, 1100, 1100, 1100, 600]),
        "pyarrow {version}"
    );
    assert_eq!(f["rows"], json!(ROWS));
    assert_eq!(
        f["arrow_types"],
        json!({"unix_ms": "double", "loop_tick": "uint64", "segment": "int64",
               "experiment_id": "int64", "y": "double", "alarm": "bool"}),
        "pyarrow {version}"
    );
    assert_eq!(
        f["nullable"],
        json!({"unix_ms": false, "loop_tick": false, "segment": false,
               "experiment_id": true, "y": false, "alarm": false})
    );
    assert_eq!(
        f["physical"],
        json!({"unix_ms": "DOUBLE", "loop_tick": "INT64", "segment": "INT64",
               "experiment_id": "INT64", "y": "DOUBLE", "alarm": "BOOLEAN"})
    );
    assert_eq!(f["compression"], json!(["ZSTD"]));

    let meta = &f["metadata"];
    let parsed = |key: &str| -> Value {
        serde_json::from_str(
            meta[key]
                .as_str()
                .unwrap_or_else(|| panic!("{key}: {meta}")),
        )
        .unwrap()
    };
    assert_eq!(
        parsed(UNITS_KEY),
        json!({"unix_ms": "ms since 1970 UTC", "loop_tick": "tick", "y": "rad/s"})
    );
    let docs = parsed(COLUMNS_KEY);
    for field in FIELDS {
        assert_eq!(docs[field.name], json!(field.doc), "{}", field.name);
    }
    assert_eq!(meta["period_s"], json!("0.005"));

    let cols = &f["columns"];
    assert_column(&cols["unix_ms"], &hex(&t.unix_ms), "unix_ms");
    assert_column(&cols["y"], &hex(&t.y), "y");
    let loop_tick: Vec<Value> = t.loop_tick.iter().map(|&v| json!(v)).collect();
    assert_column(&cols["loop_tick"], &loop_tick, "loop_tick");
    let segment: Vec<Value> = t.segment.iter().map(|&v| json!(v)).collect();
    assert_column(&cols["segment"], &segment, "segment");
    let experiment_id: Vec<Value> = t.experiment_id.iter().map(|&v| json!(v)).collect();
    assert_column(&cols["experiment_id"], &experiment_id, "experiment_id");
    let alarm: Vec<Value> = t.alarm.iter().map(|&v| json!(v)).collect();
    assert_column(&cols["alarm"], &alarm, "alarm");
    // The awkward values are really in the data, not equal by luck.
    assert!(t.y.iter().filter(|v| v.is_nan()).count() > 400);
    assert!(t.loop_tick.iter().any(|&v| v > i64::MAX as u64));
    assert!(t.experiment_id.iter().any(Option::is_none));

    // A file of no batch: no rows, the same schema, the metadata still there.
    assert_eq!(e["rows"], json!(0));
    assert_eq!(e["row_groups"], json!([]));
    assert_eq!(e["arrow_types"], f["arrow_types"]);
    assert_eq!(e["metadata"][UNITS_KEY], meta[UNITS_KEY]);
    assert_eq!(e["columns"]["loop_tick"], json!([]));
}
