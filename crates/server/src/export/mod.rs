//! Exports of the recording in file formats other programs read.
//!
//! # Layout
//! `parquet.rs` the Parquet writer ([`ParquetStream`]), generic over its columns;
//! `tables.rs` the recording's tables (their columns, units and batches); this
//! file only declares and re-exports.

mod parquet;
mod tables;

pub use self::parquet::{COLUMNS_KEY, ExportError, Field, Kind, ParquetStream, UNITS_KEY, Values};
pub use self::tables::{
    BUCKET_FIELDS, Batch, Columns, SAMPLE_FIELDS, TICK_FIELDS, Table, bucket_columns,
    bucket_csv_header, write_bucket_csv,
};
