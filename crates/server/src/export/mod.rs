//! Exports of the recording in file formats other programs read.
//!
//! # Layout
//! `parquet.rs` the Parquet writer ([`ParquetStream`]), generic over its columns;
//! this file only declares and re-exports.

mod parquet;

pub use self::parquet::{COLUMNS_KEY, ExportError, Field, Kind, ParquetStream, UNITS_KEY, Values};
