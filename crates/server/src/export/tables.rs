//! The recording's three tables as files: an experiment's samples, a range of
//! recorded ticks, and a decimated range; their columns, units and meanings in one
//! place, for Parquet and CSV alike.
//!
//! Key decision: the columns come in the CSV's order with the CSV's names, so a
//! Parquet file and the CSV of the same request hold the same table; a row type
//! says how it fills its table's columns ([`Table`]), rows are gathered into
//! column batches here ([`Batch`]) and written by
//! [`crate::export::ParquetStream`], a row group a batch.

use std::fmt::Write as _;

use super::parquet::{Field, Kind, Values};
use crate::model::{SampleRow, TickRow};
use crate::store::Buckets;

const fn f(name: &'static str, kind: Kind, unit: Option<&'static str>, doc: &'static str) -> Field {
    Field {
        name,
        kind,
        unit,
        doc,
    }
}

const RAD_S: Option<&str> = Some("rad/s");
const VOLT: Option<&str> = Some("V");

/// The per-tick values every table of ticks has, in order.
const TICK_VALUES: [Field; 14] = [
    f(
        "tick",
        Kind::U64,
        Some("tick"),
        "the detector's tick since its last restart (an experiment's start)",
    ),
    f("loop_tick", Kind::U64, Some("tick"), "the loop's own tick"),
    f("t_s", Kind::F64, Some("s"), "tick x period"),
    f(
        "u_v",
        Kind::F64,
        VOLT,
        "the voltage written to the card, actuator fault included",
    ),
    f(
        "y",
        Kind::F64,
        RAD_S,
        "the measurement the observer saw, sensor fault included; NaN when invalid",
    ),
    f("y_hat", Kind::F64, RAD_S, "the observer's estimate"),
    f(
        "r",
        Kind::F64,
        RAD_S,
        "the residual y - y_hat; NaN when the measurement was invalid",
    ),
    f(
        "alarm",
        Kind::Bool,
        None,
        "an alarm was raised after this tick",
    ),
    f(
        "late",
        Kind::Bool,
        None,
        "the loop missed periods just before this tick",
    ),
    f("fault_active", Kind::Bool, None, "a fault window was open"),
    f(
        "sensor_offset",
        Kind::F64,
        RAD_S,
        "the injected sensor offset",
    ),
    f(
        "sensor_disconnected",
        Kind::Bool,
        None,
        "the injected sensor disconnection",
    ),
    f(
        "actuator_offset",
        Kind::F64,
        VOLT,
        "the injected actuator offset",
    ),
    f(
        "actuator_disconnected",
        Kind::Bool,
        None,
        "the injected actuator disconnection",
    ),
];

/// An experiment's samples (`GET /api/experiments/{id}/samples`): the columns of
/// [`SampleRow::CSV_HEADER`].
pub static SAMPLE_FIELDS: [Field; 14] = TICK_VALUES;

/// A range of recorded ticks (`GET /api/samples`): the columns of
/// [`TickRow::CSV_HEADER`].
pub static TICK_FIELDS: [Field; 18] = [
    f(
        "unix_ms",
        Kind::F64,
        Some("ms"),
        "the tick's nominal instant: its loop's start plus loop_tick periods, ms since 1970-01-01 UTC",
    ),
    TICK_VALUES[1],
    f(
        "segment",
        Kind::I64,
        None,
        "the run of the loop (a daemon start or a re-arm)",
    ),
    f(
        "experiment_id",
        Kind::OptI64,
        None,
        "the experiment of the tick; null in monitoring",
    ),
    TICK_VALUES[0],
    TICK_VALUES[2],
    TICK_VALUES[3],
    TICK_VALUES[4],
    TICK_VALUES[5],
    TICK_VALUES[6],
    TICK_VALUES[7],
    TICK_VALUES[8],
    f(
        "missed_before",
        Kind::U64,
        Some("periods"),
        "periods the loop missed just before this tick",
    ),
    TICK_VALUES[9],
    TICK_VALUES[10],
    TICK_VALUES[11],
    TICK_VALUES[12],
    TICK_VALUES[13],
];

/// A decimated range (`GET /api/samples?max_points=N`).
pub static BUCKET_FIELDS: [Field; 20] = [
    f(
        "unix_ms",
        Kind::F64,
        Some("ms"),
        "the bucket's start, ms since 1970-01-01 UTC",
    ),
    f(
        "ticks",
        Kind::U64,
        Some("tick"),
        "recorded ticks in the bucket",
    ),
    f(
        "alarm",
        Kind::Bool,
        None,
        "an alarm was raised at some tick of the bucket",
    ),
    f(
        "experiment_id",
        Kind::OptI64,
        None,
        "the experiment of the bucket's first tick",
    ),
    f("y_first", Kind::F64, RAD_S, "y at the bucket's first tick"),
    f("y_min", Kind::F64, RAD_S, "the smallest y (NaN skipped)"),
    f("y_max", Kind::F64, RAD_S, "the largest y (NaN skipped)"),
    f("y_last", Kind::F64, RAD_S, "y at the bucket's last tick"),
    f(
        "y_hat_first",
        Kind::F64,
        RAD_S,
        "y_hat at the bucket's first tick",
    ),
    f("y_hat_min", Kind::F64, RAD_S, "the smallest y_hat"),
    f("y_hat_max", Kind::F64, RAD_S, "the largest y_hat"),
    f(
        "y_hat_last",
        Kind::F64,
        RAD_S,
        "y_hat at the bucket's last tick",
    ),
    f("r_first", Kind::F64, RAD_S, "r at the bucket's first tick"),
    f("r_min", Kind::F64, RAD_S, "the smallest r (NaN skipped)"),
    f("r_max", Kind::F64, RAD_S, "the largest r (NaN skipped)"),
    f("r_last", Kind::F64, RAD_S, "r at the bucket's last tick"),
    f(
        "u_v_first",
        Kind::F64,
        VOLT,
        "u_v at the bucket's first tick",
    ),
    f("u_v_min", Kind::F64, VOLT, "the smallest u_v"),
    f("u_v_max", Kind::F64, VOLT, "the largest u_v"),
    f("u_v_last", Kind::F64, VOLT, "u_v at the bucket's last tick"),
];

/// Columns of a batch under construction, one [`Values`] a field (what a
/// [`Table`] row pushes onto).
#[derive(Debug)]
pub struct Columns(Vec<Values>);

impl Columns {
    fn new(fields: &[Field]) -> Self {
        Self(
            fields
                .iter()
                .map(|f| match f.kind {
                    Kind::F64 => Values::F64(Vec::new()),
                    Kind::I64 => Values::I64(Vec::new()),
                    Kind::U64 => Values::U64(Vec::new()),
                    Kind::OptI64 => Values::OptI64(Vec::new()),
                    Kind::Bool => Values::Bool(Vec::new()),
                })
                .collect(),
        )
    }

    // Each pushes onto column `i`; a column of another kind is a bug in the
    // field list, caught by the tests (every table is written there).
    fn f64(&mut self, i: usize, v: f64) {
        if let Values::F64(c) = &mut self.0[i] {
            c.push(v);
        }
    }

    fn u64(&mut self, i: usize, v: u64) {
        if let Values::U64(c) = &mut self.0[i] {
            c.push(v);
        }
    }

    fn i64(&mut self, i: usize, v: i64) {
        if let Values::I64(c) = &mut self.0[i] {
            c.push(v);
        }
    }

    fn opt_i64(&mut self, i: usize, v: Option<i64>) {
        if let Values::OptI64(c) = &mut self.0[i] {
            c.push(v);
        }
    }

    fn bool(&mut self, i: usize, v: bool) {
        if let Values::Bool(c) = &mut self.0[i] {
            c.push(v);
        }
    }

    /// Pushes a sample's `tick` … `late` (`loop_tick` left out) from column `at` on.
    fn sample(&mut self, at: usize, s: &SampleRow) {
        self.u64(at, s.tick);
        self.f64(at + 1, s.t_s);
        self.f64(at + 2, s.u_v);
        self.f64(at + 3, s.y);
        self.f64(at + 4, s.y_hat);
        self.f64(at + 5, s.r);
        self.bool(at + 6, s.alarm);
        self.bool(at + 7, s.late);
    }

    /// Pushes a sample's fault truth from column `at` on.
    fn truth(&mut self, at: usize, s: &SampleRow) {
        self.bool(at, s.fault_active);
        self.f64(at + 1, s.sensor_offset);
        self.bool(at + 2, s.sensor_disconnected);
        self.f64(at + 3, s.actuator_offset);
        self.bool(at + 4, s.actuator_disconnected);
    }

    fn len(&self) -> usize {
        self.0.first().map_or(0, Values::len)
    }
}

/// A table's row: its columns, how it fills a batch of them, and its CSV line.
pub trait Table {
    /// The table's columns, in the CSV's order.
    const FIELDS: &'static [Field];
    /// Its CSV header: the fields' names.
    const CSV_HEADER: &'static str;
    /// Appends this row's values to `batch`'s columns.
    fn push(&self, batch: &mut Columns);
    /// Appends its CSV line (with its newline).
    fn write_csv(&self, out: &mut String);
}

impl Table for SampleRow {
    const FIELDS: &'static [Field] = &SAMPLE_FIELDS;
    const CSV_HEADER: &'static str = SampleRow::CSV_HEADER;

    fn push(&self, c: &mut Columns) {
        c.u64(0, self.tick);
        c.u64(1, self.loop_tick);
        c.f64(2, self.t_s);
        c.f64(3, self.u_v);
        c.f64(4, self.y);
        c.f64(5, self.y_hat);
        c.f64(6, self.r);
        c.bool(7, self.alarm);
        c.bool(8, self.late);
        c.truth(9, self);
    }

    fn write_csv(&self, out: &mut String) {
        SampleRow::write_csv(self, out);
    }
}

impl Table for TickRow {
    const FIELDS: &'static [Field] = &TICK_FIELDS;
    const CSV_HEADER: &'static str = TickRow::CSV_HEADER;

    fn push(&self, c: &mut Columns) {
        let s = &self.sample;
        c.f64(0, self.unix_ms);
        c.u64(1, s.loop_tick);
        c.i64(2, self.segment);
        c.opt_i64(3, self.experiment_id);
        c.sample(4, s);
        c.u64(12, self.missed_before);
        c.truth(13, s);
    }

    fn write_csv(&self, out: &mut String) {
        TickRow::write_csv(self, out);
    }
}

/// Rows of table `R` gathered into a batch of its columns: a Parquet row group.
#[derive(Debug)]
pub struct Batch<R: Table> {
    columns: Columns,
    rows: std::marker::PhantomData<fn(&R)>,
}

impl<R: Table> Default for Batch<R> {
    fn default() -> Self {
        Self {
            columns: Columns::new(R::FIELDS),
            rows: std::marker::PhantomData,
        }
    }
}

impl<R: Table> Batch<R> {
    /// Adds a row.
    pub fn push(&mut self, row: &R) {
        row.push(&mut self.columns);
    }

    /// Rows gathered.
    pub fn len(&self) -> usize {
        self.columns.len()
    }

    /// None gathered.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The batch, leaving this empty.
    pub fn take(&mut self) -> Vec<Values> {
        std::mem::replace(&mut self.columns, Columns::new(R::FIELDS)).0
    }
}

/// A decimated range's buckets as one batch, in [`BUCKET_FIELDS`].
pub fn bucket_columns(b: &Buckets) -> Vec<Values> {
    let mut out = vec![
        Values::F64(b.unix_ms.clone()),
        Values::U64(b.ticks.clone()),
        Values::Bool(b.alarm.iter().map(|a| *a != 0).collect()),
        Values::OptI64(b.experiment_id.clone()),
    ];
    for s in [&b.y, &b.y_hat, &b.r, &b.u_v] {
        for v in [&s.first, &s.min, &s.max, &s.last] {
            out.push(Values::F64(v.clone()));
        }
    }
    out
}

/// The CSV header of a decimated range: [`BUCKET_FIELDS`]' names.
pub fn bucket_csv_header() -> String {
    BUCKET_FIELDS
        .iter()
        .map(|f| f.name)
        .collect::<Vec<_>>()
        .join(",")
}

/// Appends bucket `i`'s CSV line (with its newline): NaN as `NaN`, no experiment
/// as an empty field.
pub fn write_bucket_csv(b: &Buckets, i: usize, out: &mut String) {
    let _ = write!(out, "{},{},{},", b.unix_ms[i], b.ticks[i], b.alarm[i]);
    if let Some(id) = b.experiment_id[i] {
        let _ = write!(out, "{id}");
    }
    for s in [&b.y, &b.y_hat, &b.r, &b.u_v] {
        let _ = write!(
            out,
            ",{},{},{},{}",
            s.first[i], s.min[i], s.max[i], s.last[i]
        );
    }
    out.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_field_lists_are_the_csv_headers() {
        let names = |f: &[Field]| f.iter().map(|f| f.name).collect::<Vec<_>>().join(",");
        assert_eq!(names(&SAMPLE_FIELDS), SampleRow::CSV_HEADER);
        assert_eq!(names(&TICK_FIELDS), TickRow::CSV_HEADER);
        assert_eq!(bucket_csv_header().split(',').count(), BUCKET_FIELDS.len());
    }

    #[test]
    fn every_column_of_a_batch_gets_every_row() {
        let s = SampleRow {
            tick: 1,
            loop_tick: 2,
            t_s: 0.005,
            u_v: 6.0,
            y: f64::NAN,
            y_hat: 4.9,
            r: f64::NAN,
            alarm: true,
            late: false,
            fault_active: true,
            sensor_offset: 0.5,
            sensor_disconnected: false,
            actuator_offset: 0.0,
            actuator_disconnected: true,
        };
        let mut a = Batch::<SampleRow>::default();
        let mut t = Batch::<TickRow>::default();
        for _ in 0..3 {
            a.push(&s);
            t.push(&TickRow {
                unix_ms: 1.5,
                segment: 1,
                experiment_id: None,
                missed_before: 0,
                sample: s,
            });
        }
        for (batch, fields) in [(a.take(), &SAMPLE_FIELDS[..]), (t.take(), &TICK_FIELDS[..])] {
            assert_eq!(batch.len(), fields.len());
            for (v, f) in batch.iter().zip(fields) {
                assert_eq!((v.kind(), v.len()), (f.kind, 3), "{}", f.name);
            }
        }
        assert_eq!(a.len(), 0, "taken");
        assert_eq!(
            bucket_columns(&Buckets::default()).len(),
            BUCKET_FIELDS.len()
        );
    }
}
