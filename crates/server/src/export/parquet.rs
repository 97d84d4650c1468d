//! A Parquet file written as a stream: each batch of columns is one row group whose
//! bytes are handed back at once, so a download of any length holds one batch in
//! memory, never the file.
//!
//! Key decision: the `parquet` crate's low-level writer (a schema, typed column
//! writers), without its `arrow` feature and with no codec but zstd. The columns
//! are plain vectors already; Arrow arrays would be one more copy of each batch, and
//! the feature alone adds eight crates to the daemon's build (six arrow-*,
//! flatbuffers, num-complex) and nearly doubles what the dependency costs to build:
//! measured from clean on this project's 2-core machine, parquet and what it pulls
//! in take 22 s of CPU (13 crates new to the daemon) without `arrow`, 39 s with it.
//! The price is this file's few lines of schema and definition levels.
//!
//! The columns are the caller's ([`Field`]), so the full-resolution ticks and the
//! decimated buckets share one writer. What each [`Kind`] becomes:
//! - [`Kind::F64`]: a required DOUBLE, NaN kept bit for bit (never a null).
//! - [`Kind::I64`]: a required INT64.
//! - [`Kind::U64`]: a required INT64 with the logical type
//!   `Integer { bit_width: 64, is_signed: false }` (and the converted type UINT_64
//!   for older readers), which pyarrow reads as uint64. Parquet has no unsigned physical type: the value is stored as
//!   its bit pattern (`v as i64`), so one above `i64::MAX` reads back negative from
//!   a reader that ignores the logical type.
//! - [`Kind::OptI64`]: an optional INT64 (a definition level per row; a `None` is
//!   a null).
//! - [`Kind::Bool`]: a required BOOLEAN.
//!
//! The file's key-value metadata holds `motorlab.units` (a JSON object, column →
//! unit, for the columns that have one), `motorlab.columns` (column → what it
//! means) and then the caller's own pairs, so a file explains itself without this
//! project's documentation.

use std::collections::BTreeSet;
use std::sync::Arc;

use ::parquet::basic::{Compression, LogicalType, Repetition, Type as PhysicalType, ZstdLevel};
use ::parquet::data_type::{BoolType, DoubleType, Int64Type};
use ::parquet::errors::ParquetError;
use ::parquet::file::metadata::KeyValue;
use ::parquet::file::properties::WriterProperties;
use ::parquet::file::writer::SerializedFileWriter;
use ::parquet::schema::types::{ColumnPath, Type};

/// The file metadata key of the units (a JSON object, column → unit).
pub const UNITS_KEY: &str = "motorlab.units";
/// The file metadata key of the columns' meanings (a JSON object, column → doc).
pub const COLUMNS_KEY: &str = "motorlab.columns";

/// The crate's default, level 1: on tick-like data (noisy doubles, 64k rows a group)
/// level 3 made files no smaller (33.3 bytes a row either way), so the cheapest.
const ZSTD_LEVEL: i32 = 1;

/// A column's physical kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A number, NaN allowed (DOUBLE).
    F64,
    /// A signed integer (INT64).
    I64,
    /// An unsigned integer (INT64, logical type unsigned 64-bit).
    U64,
    /// A signed integer or null (optional INT64).
    OptI64,
    /// A flag (BOOLEAN).
    Bool,
}

impl Kind {
    /// The kind's name in errors.
    fn name(self) -> &'static str {
        match self {
            Kind::F64 => "f64",
            Kind::I64 => "i64",
            Kind::U64 => "u64",
            Kind::OptI64 => "optional i64",
            Kind::Bool => "bool",
        }
    }
}

/// One column of the file: its name, kind, unit (`None` for unitless) and what it
/// means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// The column's name in the schema.
    pub name: &'static str,
    /// Its physical kind.
    pub kind: Kind,
    /// Its unit (`"rad/s"`), `None` for a unitless column.
    pub unit: Option<&'static str>,
    /// What it means (written to `motorlab.columns`).
    pub doc: &'static str,
}

/// One batch's values of one column. All the columns of a batch have the same
/// length.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    /// For a [`Kind::F64`] column.
    F64(Vec<f64>),
    /// For a [`Kind::I64`] column.
    I64(Vec<i64>),
    /// For a [`Kind::U64`] column.
    U64(Vec<u64>),
    /// For a [`Kind::OptI64`] column.
    OptI64(Vec<Option<i64>>),
    /// For a [`Kind::Bool`] column.
    Bool(Vec<bool>),
}

impl Values {
    /// The kind of column these values are for.
    pub fn kind(&self) -> Kind {
        match self {
            Values::F64(_) => Kind::F64,
            Values::I64(_) => Kind::I64,
            Values::U64(_) => Kind::U64,
            Values::OptI64(_) => Kind::OptI64,
            Values::Bool(_) => Kind::Bool,
        }
    }

    /// How many rows.
    pub fn len(&self) -> usize {
        match self {
            Values::F64(v) => v.len(),
            Values::I64(v) => v.len(),
            Values::U64(v) => v.len(),
            Values::OptI64(v) => v.len(),
            Values::Bool(v) => v.len(),
        }
    }

    /// No rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Why a file could not be started or a batch written. Nothing is half-written by
/// a refused batch: it is checked whole before any of it is encoded.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// Two columns with one name, or a name the schema cannot hold.
    #[error("parquet column {name:?}: {why}")]
    BadField {
        /// The column.
        name: &'static str,
        /// What is wrong with it.
        why: &'static str,
    },
    /// A metadata key the caller may not set (the file's own, or given twice).
    #[error("parquet metadata key {key:?}: {why}")]
    BadMetadata {
        /// The key.
        key: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// A batch without one value vector per column.
    #[error("a batch of {got} columns for a parquet file of {want}")]
    ColumnCount {
        /// The file's columns.
        want: usize,
        /// The batch's.
        got: usize,
    },
    /// Values of the wrong kind for their column.
    #[error("parquet column {column:?} is {want}, the batch gives it {got} values")]
    WrongKind {
        /// The column.
        column: &'static str,
        /// The column's kind.
        want: &'static str,
        /// The values' kind.
        got: &'static str,
    },
    /// Columns of different lengths in one batch.
    #[error("parquet column {column:?} has {got} rows in a batch of {want}")]
    Length {
        /// The column.
        column: &'static str,
        /// The batch's first column's length.
        want: usize,
        /// This column's.
        got: usize,
    },
    /// The parquet crate refused (an internal error, or a file of more than 32,767
    /// row groups).
    #[error("parquet: {what}: {source}")]
    Parquet {
        /// The step.
        what: &'static str,
        /// Why.
        source: ParquetError,
    },
    /// The units or columns metadata did not encode (cannot happen with string
    /// maps; kept an error rather than a panic).
    #[error("parquet metadata {key}: {source}")]
    Json {
        /// The key.
        key: &'static str,
        /// Why.
        source: serde_json::Error,
    },
}

fn pq(what: &'static str) -> impl FnOnce(ParquetError) -> ExportError {
    move |source| ExportError::Parquet { what, source }
}

/// A Parquet file written as a stream: each [`ParquetStream::write`] is one row
/// group and returns the file's bytes ready so far (the first call includes the
/// leading magic); [`ParquetStream::finish`] returns the rest (the footer, which
/// holds the schema and the metadata). The bytes concatenated in order are the
/// file.
///
/// Memory is one batch: the column writers encode and compress a row group and
/// hand it to an in-memory buffer that each call drains. What the footer needs (a
/// little metadata per row group and page) is kept until `finish`.
pub struct ParquetStream {
    fields: &'static [Field],
    /// Writes into a `Vec` that [`ParquetStream::write`] takes after each row
    /// group. Taking it is safe: the writer counts offsets itself (its
    /// `TrackedWrite`), not from the `Vec`'s length.
    writer: SerializedFileWriter<Vec<u8>>,
}

impl std::fmt::Debug for ParquetStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParquetStream")
            .field("fields", &self.fields.len())
            .field("bytes_written", &self.writer.bytes_written())
            .finish_non_exhaustive()
    }
}

impl ParquetStream {
    /// Starts a file of these columns, with the caller's metadata pairs after
    /// `motorlab.units` and `motorlab.columns` (which the caller may not set).
    pub fn new(fields: &'static [Field], metadata: &[(&str, String)]) -> Result<Self, ExportError> {
        let schema = schema(fields)?;
        let mut kv = vec![
            KeyValue::new(UNITS_KEY.to_string(), units_json(fields)?),
            KeyValue::new(COLUMNS_KEY.to_string(), columns_json(fields)?),
        ];
        let mut keys: BTreeSet<&str> = [UNITS_KEY, COLUMNS_KEY].into();
        for (key, value) in metadata {
            if !keys.insert(key) {
                let why = if *key == UNITS_KEY || *key == COLUMNS_KEY {
                    "the file's own, written from the columns"
                } else {
                    "given twice"
                };
                return Err(ExportError::BadMetadata {
                    key: key.to_string(),
                    why,
                });
            }
            kv.push(KeyValue::new(key.to_string(), value.clone()));
        }
        let level = ZstdLevel::try_new(ZSTD_LEVEL).map_err(pq("the zstd level"))?;
        let mut props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(level))
            .set_key_value_metadata(Some(kv));
        for f in fields.iter().filter(|f| f.kind == Kind::F64) {
            // Measured values are nearly all distinct: on tick-like data a
            // dictionary made files 29 % larger and writing 2.8 times slower. Plain,
            // not BYTE_STREAM_SPLIT (18 % smaller there): every reader reads plain.
            props = props.set_column_dictionary_enabled(ColumnPath::from(f.name), false);
        }
        let writer = SerializedFileWriter::new(Vec::new(), schema, Arc::new(props.build()))
            .map_err(pq("starting the file"))?;
        Ok(ParquetStream { fields, writer })
    }

    /// The file's columns.
    pub fn fields(&self) -> &'static [Field] {
        self.fields
    }

    /// Writes one batch (one value vector per column, in the fields' order, all of
    /// one length) as one row group, and returns the bytes ready since the last
    /// call. A batch of zero rows writes nothing (and returns what is pending).
    /// A batch of the wrong shape is refused before anything is written, and the
    /// file can go on. After an [`ExportError::Parquet`] (the crate's own failure,
    /// mid-row-group) the file cannot: every later call fails too.
    pub fn write(&mut self, columns: &[Values]) -> Result<Vec<u8>, ExportError> {
        let rows = self.check(columns)?;
        if rows > 0 {
            let mut group = self
                .writer
                .next_row_group()
                .map_err(pq("starting a row group"))?;
            for values in columns {
                // The batch was checked against the schema: a missing column
                // writer is the crate's fault, still an error, not a panic.
                let Some(mut column) = group.next_column().map_err(pq("starting a column"))? else {
                    return Err(ExportError::Parquet {
                        what: "starting a column",
                        source: ParquetError::General("the schema has fewer columns".into()),
                    });
                };
                let written = match values {
                    Values::F64(v) => column.typed::<DoubleType>().write_batch(v, None, None),
                    Values::I64(v) => column.typed::<Int64Type>().write_batch(v, None, None),
                    Values::U64(v) => {
                        // The bit pattern, as the logical type says to read it.
                        let bits: Vec<i64> = v.iter().map(|&u| u as i64).collect();
                        column.typed::<Int64Type>().write_batch(&bits, None, None)
                    }
                    Values::OptI64(v) => {
                        let present: Vec<i64> = v.iter().flatten().copied().collect();
                        let levels: Vec<i16> = v.iter().map(|x| i16::from(x.is_some())).collect();
                        column
                            .typed::<Int64Type>()
                            .write_batch(&present, Some(&levels), None)
                    }
                    Values::Bool(v) => column.typed::<BoolType>().write_batch(v, None, None),
                };
                written.map_err(pq("writing a column"))?;
                column.close().map_err(pq("closing a column"))?;
            }
            group.close().map_err(pq("closing a row group"))?;
        }
        // The writer buffers (a BufWriter inside): flush it into the Vec first.
        self.writer
            .flush()
            .map_err(|e| pq("flushing a row group")(e.into()))?;
        Ok(std::mem::take(self.writer.inner_mut()))
    }

    /// Ends the file: returns the bytes not yet returned, the footer last. A file of
    /// no batch is a valid file of no rows.
    pub fn finish(self) -> Result<Vec<u8>, ExportError> {
        self.writer.into_inner().map_err(pq("writing the footer"))
    }

    /// The batch's row count, or why it does not fit the columns.
    fn check(&self, columns: &[Values]) -> Result<usize, ExportError> {
        if columns.len() != self.fields.len() {
            return Err(ExportError::ColumnCount {
                want: self.fields.len(),
                got: columns.len(),
            });
        }
        let rows = columns.first().map_or(0, Values::len);
        for (field, values) in self.fields.iter().zip(columns) {
            if values.kind() != field.kind {
                return Err(ExportError::WrongKind {
                    column: field.name,
                    want: field.kind.name(),
                    got: values.kind().name(),
                });
            }
            if values.len() != rows {
                return Err(ExportError::Length {
                    column: field.name,
                    want: rows,
                    got: values.len(),
                });
            }
        }
        Ok(rows)
    }
}

/// The message type: one primitive column per field, in order.
fn schema(fields: &'static [Field]) -> Result<Arc<Type>, ExportError> {
    let mut seen = BTreeSet::new();
    let mut columns = Vec::with_capacity(fields.len());
    for f in fields {
        if f.name.is_empty() {
            return Err(ExportError::BadField {
                name: f.name,
                why: "an empty name",
            });
        }
        // A dot would make the column's path two parts (the per-column settings
        // address columns by path).
        if f.name.contains('.') {
            return Err(ExportError::BadField {
                name: f.name,
                why: "a dot in the name",
            });
        }
        if !seen.insert(f.name) {
            return Err(ExportError::BadField {
                name: f.name,
                why: "two columns of this name",
            });
        }
        let (physical, repetition, logical) = match f.kind {
            Kind::F64 => (PhysicalType::DOUBLE, Repetition::REQUIRED, None),
            Kind::I64 => (PhysicalType::INT64, Repetition::REQUIRED, None),
            Kind::U64 => (
                PhysicalType::INT64,
                Repetition::REQUIRED,
                Some(LogicalType::integer(64, false)),
            ),
            Kind::OptI64 => (PhysicalType::INT64, Repetition::OPTIONAL, None),
            Kind::Bool => (PhysicalType::BOOLEAN, Repetition::REQUIRED, None),
        };
        let column = Type::primitive_type_builder(f.name, physical)
            .with_repetition(repetition)
            .with_logical_type(logical)
            .build()
            .map_err(pq("a column's type"))?;
        columns.push(Arc::new(column));
    }
    let message = Type::group_type_builder("motorlab")
        .with_fields(columns)
        .build()
        .map_err(pq("the schema"))?;
    Ok(Arc::new(message))
}

/// `motorlab.units`: column → unit, for the columns that have one.
fn units_json(fields: &[Field]) -> Result<String, ExportError> {
    let map: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .filter_map(|f| Some((f.name.to_string(), f.unit?.into())))
        .collect();
    serde_json::to_string(&map).map_err(|source| ExportError::Json {
        key: UNITS_KEY,
        source,
    })
}

/// `motorlab.columns`: column → what it means.
fn columns_json(fields: &[Field]) -> Result<String, ExportError> {
    let map: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|f| (f.name.to_string(), f.doc.into()))
        .collect();
    serde_json::to_string(&map).map_err(|source| ExportError::Json {
        key: COLUMNS_KEY,
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    use ::parquet::basic::ConvertedType;
    use ::parquet::column::reader::ColumnReader;
    use ::parquet::file::reader::FileReader;
    use ::parquet::file::serialized_reader::SerializedFileReader;

    const FIELDS: &[Field] = &[
        Field {
            name: "x",
            kind: Kind::F64,
            unit: Some("rad/s"),
            doc: "a measurement",
        },
        Field {
            name: "segment",
            kind: Kind::I64,
            unit: None,
            doc: "a signed count",
        },
        Field {
            name: "tick",
            kind: Kind::U64,
            unit: Some("tick"),
            doc: "an unsigned count",
        },
        Field {
            name: "experiment_id",
            kind: Kind::OptI64,
            unit: None,
            doc: "an id or null",
        },
        Field {
            name: "alarm",
            kind: Kind::Bool,
            unit: None,
            doc: "a flag",
        },
    ];

    /// NaNs of several payloads and signs (a signalling one too), infinities and
    /// both zeros: all must come back bit for bit.
    const SPECIAL_BITS: [u64; 8] = [
        0x7ff8_0000_0000_0000,
        0xfff8_0000_0000_0000,
        0x7ff8_dead_beef_0001,
        0x7ff0_0000_0000_0001,
        0x7ff0_0000_0000_0000,
        0xfff0_0000_0000_0000,
        0x8000_0000_0000_0000,
        0x0000_0000_0000_0000,
    ];

    /// A batch of `n` rows starting at row `start`, with every awkward value in it.
    fn batch(start: usize, n: usize) -> Vec<Values> {
        let rows = start..start + n;
        vec![
            Values::F64(
                rows.clone()
                    .map(|i| match SPECIAL_BITS.get(i % 50) {
                        Some(&bits) => f64::from_bits(bits),
                        None => i as f64 * 0.25 - 100.0,
                    })
                    .collect(),
            ),
            Values::I64(rows.clone().map(|i| i as i64 - 1000).collect()),
            Values::U64(
                rows.clone()
                    .map(|i| match i % 3 {
                        0 => u64::MAX - i as u64,
                        1 => i64::MAX as u64 + 1 + i as u64,
                        _ => i as u64,
                    })
                    .collect(),
            ),
            Values::OptI64(
                rows.clone()
                    .map(|i| match i % 4 {
                        0 => None,
                        1 => Some(i64::MIN),
                        _ => Some(i as i64),
                    })
                    .collect(),
            ),
            Values::Bool(rows.map(|i| i % 7 == 0).collect()),
        ]
    }

    /// Writes the batches and returns the file: the bytes each call returned, in
    /// order.
    fn file(batches: &[Vec<Values>], metadata: &[(&str, String)]) -> Vec<u8> {
        let mut stream = ParquetStream::new(FIELDS, metadata).unwrap();
        let mut out = Vec::new();
        for b in batches {
            out.extend(stream.write(b).unwrap());
        }
        out.extend(stream.finish().unwrap());
        out
    }

    fn reader(bytes: &[u8]) -> SerializedFileReader<std::fs::File> {
        use std::io::{Seek, Write};
        let mut f = tempfile::tempfile().unwrap();
        f.write_all(bytes).unwrap();
        f.rewind().unwrap();
        SerializedFileReader::new(f).unwrap()
    }

    /// Reads every column of the file back through the crate's own reader, one
    /// vector per column across all row groups.
    fn read_back(bytes: &[u8]) -> Vec<Values> {
        let reader = reader(bytes);
        let mut out: Vec<Values> = FIELDS
            .iter()
            .map(|f| match f.kind {
                Kind::F64 => Values::F64(Vec::new()),
                Kind::I64 => Values::I64(Vec::new()),
                Kind::U64 => Values::U64(Vec::new()),
                Kind::OptI64 => Values::OptI64(Vec::new()),
                Kind::Bool => Values::Bool(Vec::new()),
            })
            .collect();
        for g in 0..reader.num_row_groups() {
            let group = reader.get_row_group(g).unwrap();
            let rows = usize::try_from(group.metadata().num_rows()).unwrap();
            for (c, into) in out.iter_mut().enumerate() {
                let mut defs = Vec::new();
                match (group.get_column_reader(c).unwrap(), into) {
                    (ColumnReader::DoubleColumnReader(mut r), Values::F64(v)) => {
                        let mut got = Vec::new();
                        r.read_records(rows, None, None, &mut got).unwrap();
                        assert_eq!(got.len(), rows);
                        v.extend(got);
                    }
                    (ColumnReader::Int64ColumnReader(mut r), Values::I64(v)) => {
                        let mut got = Vec::new();
                        r.read_records(rows, None, None, &mut got).unwrap();
                        assert_eq!(got.len(), rows);
                        v.extend(got);
                    }
                    (ColumnReader::Int64ColumnReader(mut r), Values::U64(v)) => {
                        let mut got = Vec::new();
                        r.read_records(rows, None, None, &mut got).unwrap();
                        assert_eq!(got.len(), rows);
                        v.extend(got.into_iter().map(|i| i as u64));
                    }
                    (ColumnReader::Int64ColumnReader(mut r), Values::OptI64(v)) => {
                        let mut got = Vec::new();
                        r.read_records(rows, Some(&mut defs), None, &mut got)
                            .unwrap();
                        assert_eq!(defs.len(), rows);
                        let mut present = got.into_iter();
                        v.extend(defs.iter().map(|&d| match d {
                            0 => None,
                            _ => Some(present.next().expect("a value per level 1")),
                        }));
                        assert_eq!(present.next(), None, "more values than levels 1");
                    }
                    (ColumnReader::BoolColumnReader(mut r), Values::Bool(v)) => {
                        let mut got = Vec::new();
                        r.read_records(rows, None, None, &mut got).unwrap();
                        assert_eq!(got.len(), rows);
                        v.extend(got);
                    }
                    (_, into) => panic!("column {c}: a reader of the wrong type for {into:?}"),
                }
            }
        }
        out
    }

    /// The batches joined column by column, as [`read_back`] returns them.
    fn joined(batches: &[Vec<Values>]) -> Vec<Values> {
        let mut out = batch(0, 0);
        for b in batches {
            for (into, from) in out.iter_mut().zip(b) {
                match (into, from) {
                    (Values::F64(a), Values::F64(b)) => a.extend(b),
                    (Values::I64(a), Values::I64(b)) => a.extend(b),
                    (Values::U64(a), Values::U64(b)) => a.extend(b),
                    (Values::OptI64(a), Values::OptI64(b)) => a.extend(b),
                    (Values::Bool(a), Values::Bool(b)) => a.extend(b),
                    _ => unreachable!("batch() gives each column its kind"),
                }
            }
        }
        out
    }

    /// Compares column by column, floats by their bits (NaN == NaN only bit for bit).
    fn assert_same(got: &[Values], want: &[Values]) {
        assert_eq!(got.len(), want.len());
        for ((g, w), f) in got.iter().zip(want).zip(FIELDS) {
            match (g, w) {
                (Values::F64(g), Values::F64(w)) => {
                    let g: Vec<u64> = g.iter().map(|x| x.to_bits()).collect();
                    let w: Vec<u64> = w.iter().map(|x| x.to_bits()).collect();
                    assert!(g == w, "column {}: the bits differ", f.name);
                }
                _ => assert!(g == w, "column {}: the values differ", f.name),
            }
        }
    }

    fn kv(bytes: &[u8]) -> Vec<(String, Option<String>)> {
        reader(bytes)
            .metadata()
            .file_metadata()
            .key_value_metadata()
            .map(|kv| {
                kv.iter()
                    .map(|p| (p.key.clone(), p.value.clone()))
                    .collect()
            })
            .unwrap_or_default()
    }

    #[test]
    fn several_row_groups_round_trip_bit_for_bit() {
        let batches = [batch(0, 1000), batch(1000, 1), batch(1001, 2500)];
        let bytes = file(&batches, &[("period_s", "0.005".into())]);
        let r = reader(&bytes);
        assert_eq!(r.num_row_groups(), 3);
        let rows: Vec<i64> = r
            .metadata()
            .row_groups()
            .iter()
            .map(|g| g.num_rows())
            .collect();
        assert_eq!(rows, [1000, 1, 2500]);
        let got = read_back(&bytes);
        let want = joined(&batches);
        assert_same(&got, &want);
        // The awkward values really are in there (not just equal by accident).
        let Values::F64(x) = &got[0] else {
            unreachable!()
        };
        assert!(x.iter().filter(|v| v.is_nan()).count() >= 4 * 70);
        let Values::U64(t) = &got[2] else {
            unreachable!()
        };
        assert!(t.iter().any(|&v| v > i64::MAX as u64) && t.contains(&u64::MAX));
        let Values::OptI64(e) = &got[3] else {
            unreachable!()
        };
        assert_eq!(
            e.iter().filter(|v| v.is_none()).count(),
            3501usize.div_ceil(4)
        );
    }

    #[test]
    fn the_schema_says_each_kind_and_the_data_is_zstd() {
        let bytes = file(&[batch(0, 10)], &[]);
        let r = reader(&bytes);
        let schema = r.metadata().file_metadata().schema_descr();
        let cols: Vec<_> = (0..schema.num_columns())
            .map(|i| schema.column(i))
            .collect();
        let names: Vec<&str> = cols.iter().map(|c| c.name()).collect();
        assert_eq!(names, ["x", "segment", "tick", "experiment_id", "alarm"]);
        let physical: Vec<PhysicalType> = cols.iter().map(|c| c.physical_type()).collect();
        assert_eq!(
            physical,
            [
                PhysicalType::DOUBLE,
                PhysicalType::INT64,
                PhysicalType::INT64,
                PhysicalType::INT64,
                PhysicalType::BOOLEAN
            ]
        );
        let required: Vec<bool> = cols.iter().map(|c| c.max_def_level() == 0).collect();
        assert_eq!(required, [true, true, true, false, true]);
        assert_eq!(
            cols[2].logical_type_ref(),
            Some(&LogicalType::integer(64, false))
        );
        // Readers that predate logical types read the converted type.
        assert_eq!(cols[2].converted_type(), ConvertedType::UINT_64);
        assert_eq!(cols[1].logical_type_ref(), None);
        let group = r.metadata().row_group(0);
        for c in 0..FIELDS.len() {
            assert!(
                matches!(group.column(c).compression(), Compression::ZSTD(_)),
                "column {c}: {:?}",
                group.column(c).compression()
            );
        }
    }

    #[test]
    fn the_metadata_has_units_docs_and_the_callers_pairs() {
        let bytes = file(
            &[batch(0, 3)],
            &[("period_s", "0.005".into()), ("version", "0.1.0".into())],
        );
        let kv = kv(&bytes);
        let keys: Vec<&str> = kv.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(keys, [UNITS_KEY, COLUMNS_KEY, "period_s", "version"]);
        let json = |i: usize| -> serde_json::Value {
            serde_json::from_str(kv[i].1.as_deref().unwrap()).unwrap()
        };
        assert_eq!(json(0), serde_json::json!({"x": "rad/s", "tick": "tick"}));
        assert_eq!(
            json(1),
            serde_json::json!({
                "x": "a measurement",
                "segment": "a signed count",
                "tick": "an unsigned count",
                "experiment_id": "an id or null",
                "alarm": "a flag",
            })
        );
        assert_eq!(kv[2].1.as_deref(), Some("0.005"));
    }

    #[test]
    fn a_file_of_no_batch_is_a_valid_file_of_no_rows() {
        let bytes = file(&[], &[("range", "empty".into())]);
        assert!(bytes.starts_with(b"PAR1") && bytes.ends_with(b"PAR1"));
        let r = reader(&bytes);
        assert_eq!(r.num_row_groups(), 0);
        assert_eq!(r.metadata().file_metadata().num_rows(), 0);
        assert_eq!(r.metadata().file_metadata().schema_descr().num_columns(), 5);
        assert_eq!(kv(&bytes).len(), 3);
        // A batch of zero rows adds no row group either.
        let bytes = file(&[batch(0, 0), batch(0, 0)], &[]);
        assert_eq!(reader(&bytes).num_row_groups(), 0);
    }

    #[test]
    fn each_write_returns_its_row_group_and_nothing_is_kept() {
        let mut s = ParquetStream::new(FIELDS, &[]).unwrap();
        let first = s.write(&batch(0, 500)).unwrap();
        assert!(
            first.starts_with(b"PAR1") && first.len() > 100,
            "{}",
            first.len()
        );
        let second = s.write(&batch(500, 500)).unwrap();
        assert!(!second.starts_with(b"PAR1") && second.len() > 100);
        // Everything ready was handed out: an empty batch has nothing to return.
        assert!(s.write(&batch(0, 0)).unwrap().is_empty());
        let footer = s.finish().unwrap();
        assert!(footer.ends_with(b"PAR1"));
        let bytes = [first, second, footer].concat();
        assert_same(
            &read_back(&bytes),
            &joined(&[batch(0, 500), batch(500, 500)]),
        );
    }

    #[test]
    fn a_batch_of_the_wrong_shape_is_refused_and_the_file_goes_on() {
        let mut s = ParquetStream::new(FIELDS, &[]).unwrap();
        let mut out = s.write(&batch(0, 10)).unwrap();

        let mut short = batch(10, 10);
        short[3] = Values::OptI64(vec![None; 9]);
        let e = s.write(&short).unwrap_err();
        assert!(
            matches!(
                e,
                ExportError::Length {
                    column: "experiment_id",
                    want: 10,
                    got: 9
                }
            ),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "parquet column \"experiment_id\" has 9 rows in a batch of 10"
        );

        let mut wrong = batch(10, 10);
        wrong[2] = Values::I64(vec![0; 10]);
        let e = s.write(&wrong).unwrap_err();
        assert!(
            matches!(
                e,
                ExportError::WrongKind {
                    column: "tick",
                    want: "u64",
                    got: "i64"
                }
            ),
            "{e:?}"
        );

        let e = s.write(&batch(10, 10)[..4]).unwrap_err();
        assert!(
            matches!(e, ExportError::ColumnCount { want: 5, got: 4 }),
            "{e:?}"
        );
        // The first column sets the length: a short first column is reported
        // on the next one.
        let mut first_short = batch(10, 10);
        first_short[0] = Values::F64(vec![0.0; 3]);
        assert!(matches!(
            s.write(&first_short).unwrap_err(),
            ExportError::Length {
                column: "segment",
                want: 3,
                got: 10
            }
        ));

        out.extend(s.write(&batch(10, 10)).unwrap());
        out.extend(s.finish().unwrap());
        assert_eq!(reader(&out).num_row_groups(), 2);
        assert_same(&read_back(&out), &joined(&[batch(0, 10), batch(10, 10)]));
    }

    #[test]
    fn bad_columns_and_metadata_keys_are_refused() {
        static TWICE: &[Field] = &[
            Field {
                name: "a",
                kind: Kind::F64,
                unit: None,
                doc: "",
            },
            Field {
                name: "a",
                kind: Kind::Bool,
                unit: None,
                doc: "",
            },
        ];
        static EMPTY: &[Field] = &[Field {
            name: "",
            kind: Kind::F64,
            unit: None,
            doc: "",
        }];
        static DOTTED: &[Field] = &[Field {
            name: "y.min",
            kind: Kind::F64,
            unit: None,
            doc: "",
        }];
        for fields in [TWICE, EMPTY, DOTTED] {
            let e = ParquetStream::new(fields, &[]).unwrap_err();
            assert!(matches!(e, ExportError::BadField { .. }), "{e:?}");
        }
        for meta in [
            vec![(UNITS_KEY, "{}".to_string())],
            vec![(COLUMNS_KEY, "{}".to_string())],
            vec![("version", "1".to_string()), ("version", "2".to_string())],
        ] {
            let e = ParquetStream::new(FIELDS, &meta).unwrap_err();
            assert!(matches!(e, ExportError::BadMetadata { .. }), "{e:?}");
        }
    }

    #[test]
    fn a_stream_can_move_to_another_thread() {
        // An HTTP body is produced on a blocking thread of tokio's.
        fn is_send<T: Send + 'static>() {}
        is_send::<ParquetStream>();
    }
}
