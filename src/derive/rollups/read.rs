//! The rollups' reads, straight from the Parquet files the Delta log names: the columns they
//! sum of `sensor_readings` files, and the buckets of `sensor_rollups` files. A night reads a
//! day's file or two, and a query engine's plan cost more than the read (polars took 3.5 ms
//! for a day's 15,840 readings of the soak; this reads them in well under one).

use super::super::{DeriveError, Result};
use arrow::array::{ArrayRef, RecordBatch};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;
use parquet::file::statistics::Statistics;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn read_err(path: &Path, e: impl std::fmt::Display) -> DeriveError {
    DeriveError::Read {
        derivation: "rollups",
        message: format!("{}: {e}", path.display()),
    }
}

/// The columns `columns` (name and the type they are read as: strings as plain strings or
/// as a dictionary of them, which keeps a file's dictionary pages undecoded) of `files`, in
/// that order; with `within` (an Int64 column
/// and its bounds), only the row groups whose statistics reach the bounds (rows outside them
/// may remain: the caller filters).
pub(super) fn columns(
    files: &[PathBuf],
    columns: &[(&str, DataType)],
    within: Option<(&str, i64, i64)>,
) -> Result<Vec<RecordBatch>> {
    crate::archive::remote::fetch_missing(files)?;
    let schema = Arc::new(Schema::new(
        columns
            .iter()
            .map(|(n, t)| Field::new(*n, t.clone(), true))
            .collect::<Vec<_>>(),
    ));
    let mut out = Vec::new();
    for path in files {
        let file = std::fs::File::open(path).map_err(|e| read_err(path, e))?;
        let builder = reader(file, columns).map_err(|e| read_err(path, e))?;
        let descr = builder.parquet_schema();
        let index = |name: &str| (0..descr.num_columns()).find(|&i| descr.column(i).name() == name);
        let leaves: Vec<usize> = columns
            .iter()
            .map(|(n, _)| index(n).ok_or_else(|| read_err(path, format!("no column {n}"))))
            .collect::<Result<_>>()?;
        let mask = ProjectionMask::leaves(descr, leaves);
        let groups: Vec<usize> = match within.and_then(|(c, lo, hi)| Some((index(c)?, lo, hi))) {
            None => (0..builder.metadata().num_row_groups()).collect(),
            Some((c, lo, hi)) => builder
                .metadata()
                .row_groups()
                .iter()
                .enumerate()
                .filter(|(_, rg)| match rg.column(c).statistics() {
                    Some(Statistics::Int64(s)) => match (s.min_opt(), s.max_opt()) {
                        (Some(&min), Some(&max)) => max >= lo && min <= hi,
                        _ => true,
                    },
                    _ => true,
                })
                .map(|(i, _)| i)
                .collect(),
        };
        if groups.is_empty() {
            continue;
        }
        let reader = builder
            .with_projection(mask)
            .with_row_groups(groups)
            .with_batch_size(64 << 10)
            .build()
            .map_err(|e| read_err(path, e))?;
        for batch in reader {
            let batch = batch.map_err(|e| read_err(path, e))?;
            let arrays: Vec<ArrayRef> = columns
                .iter()
                .map(|(n, t)| {
                    let a = batch
                        .column_by_name(n)
                        .ok_or_else(|| read_err(path, format!("no column {n}")))?;
                    match a.data_type() == t {
                        true => Ok(a.clone()),
                        false => arrow::compute::cast(a, t).map_err(|e| read_err(path, e)),
                    }
                })
                .collect::<Result<_>>()?;
            out.push(RecordBatch::try_new(schema.clone(), arrays).map_err(|e| read_err(path, e))?);
        }
    }
    Ok(out)
}

/// A reader of `file` whose string columns that `columns` wants as dictionaries are read as
/// such: the Parquet dictionary is kept, each row a key, no string made per row.
fn reader(
    file: std::fs::File,
    columns: &[(&str, DataType)],
) -> parquet::errors::Result<ParquetRecordBatchReaderBuilder<std::fs::File>> {
    let wanted = |name: &str, t: &DataType| {
        columns.iter().any(|(n, w)| {
            *n == name && t == &DataType::Utf8 && matches!(w, DataType::Dictionary(..))
        })
    };
    crate::util::parquet_reader_as(file, |f| wanted(f.name(), f.data_type()).then(dictionary))
}

/// Strings as a dictionary with 32-bit keys.
pub(super) fn dictionary() -> DataType {
    DataType::Dictionary(Box::new(DataType::Int32), Box::new(DataType::Utf8))
}
