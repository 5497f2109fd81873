//! The writes of one source (a [`Stage`]), how data files are written, and the helpers that
//! turn written files into what an archive commit records.

use super::datafile::{ColumnGroup, FileColumns, WrittenFile};
use super::groups::GroupPool;
use super::log::FileRecord;
use super::{ArchiveError, Result};
use crate::schema::TableSchema;
use crate::util::sha256_file;
use arrow::array::{Array, RecordBatch};
use deltalake::kernel::Add;
use deltalake::writer::{DeltaWriter, RecordBatchWriter};
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use std::collections::BTreeMap;

/// Rows per Parquet row group (~1 M, so row-group statistics prune well).
pub const ROW_GROUP_ROWS: usize = 1 << 20;
/// A writer rolls to a new data file past this size.
pub(super) const TARGET_FILE_BYTES: u64 = 256 << 20;

/// Rows per row group: [`ROW_GROUP_ROWS`], or `FLORARCH_ROW_GROUP_ROWS` (a tuning knob; the
/// tests use small groups to see pruning on small files).
pub fn row_group_rows() -> usize {
    std::env::var("FLORARCH_ROW_GROUP_ROWS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or(ROW_GROUP_ROWS)
}

pub fn writer_properties() -> WriterProperties {
    writer_properties_builder().build()
}

/// The properties of every data file (zstd level 3, row groups of [`row_group_rows`]).
pub(super) fn writer_properties_builder() -> parquet::file::properties::WriterPropertiesBuilder {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(
            ZstdLevel::try_new(3).expect("level 3 is valid"),
        ))
        .set_max_row_group_row_count(Some(row_group_rows()))
}

/// Rows a stage's writer holds before it finishes its files: an open Parquet file keeps its
/// current row group in memory, one per partition, so this bounds a stage's memory.
pub(super) const FLUSH_ROWS: u64 = 2_000_000;

/// One table's writer in a stage, with the files it has finished so far.
pub(super) struct StageWriter {
    pub(super) writer: RecordBatchWriter,
    pub(super) rows: u64,
    pub(super) unflushed: u64,
    pub(super) adds: Vec<Add>,
}

impl StageWriter {
    /// Finishes the open files and keeps their Add actions (a bound on the stage's memory).
    pub(super) async fn finish_files(&mut self, table: &str) -> Result<()> {
        let adds = self
            .writer
            .flush()
            .await
            .map_err(|e| ArchiveError::delta(table, e))?;
        self.adds.extend(adds);
        self.unflushed = 0;
        Ok(())
    }

    /// Finishes the open files; returns every file this writer wrote.
    pub(super) async fn finish(mut self, table: &str) -> Result<(Vec<Add>, u64)> {
        self.finish_files(table).await?;
        Ok((self.adds, self.rows))
    }
}

/// The writes of one source file, committed only if the source is accepted.
#[derive(Default)]
pub struct Stage {
    pub(super) writers: BTreeMap<String, StageWriter>,
    /// Files readers wrote themselves (see `datafile`), and files of groups, per table.
    pub(super) files: BTreeMap<String, Vec<WrittenFile>>,
    /// The writers of each table's column groups.
    groups: BTreeMap<String, GroupPool>,
}

impl Stage {
    /// Rows written to `table` through this stage so far.
    pub fn rows(&self, table: &str) -> u64 {
        self.writers.get(table).map(|w| w.rows).unwrap_or(0)
            + self
                .files
                .get(table)
                .map_or(0, |f| f.iter().map(|f| f.rows).sum())
            + self.groups.get(table).map_or(0, GroupPool::rows)
    }

    /// Rows written to all tables (quarantine included) through this stage so far.
    pub fn total_rows(&self) -> u64 {
        self.writers.values().map(|w| w.rows).sum::<u64>()
            + self.files.values().flatten().map(|f| f.rows).sum::<u64>()
            + self.groups.values().map(GroupPool::rows).sum::<u64>()
    }

    /// Hands a row group to the table's data-file writers (see `groups`).
    pub(super) fn write_group(
        &mut self,
        table_dir: &std::path::Path,
        schema: &TableSchema,
        group: ColumnGroup,
        columns: FileColumns<'static>,
        threads: usize,
    ) -> Result<()> {
        let pool = self.groups.entry(schema.name.clone()).or_insert_with(|| {
            GroupPool::new(table_dir.to_path_buf(), schema.clone(), columns, threads)
        });
        pool.write(group)
    }

    /// Waits for the data files of column groups (before the stage is accepted).
    pub(super) fn finish_groups(&mut self) -> Result<()> {
        for (table, pool) in std::mem::take(&mut self.groups) {
            let files = pool.finish()?;
            self.files.entry(table).or_default().extend(files);
        }
        Ok(())
    }
}

/// The partition values of a batch whose partition columns are constant (none if they vary,
/// or the table is not partitioned).
pub(super) fn single_partition<S: deltalake::kernel::scalars::ScalarExt>(
    batch: &RecordBatch,
    partition_by: &[String],
) -> Option<indexmap::IndexMap<String, S>> {
    if partition_by.is_empty() || batch.num_rows() == 0 {
        return None;
    }
    let mut values = indexmap::IndexMap::new();
    for p in partition_by {
        let a = batch.column_by_name(p)?;
        if a.null_count() > 0 {
            return None;
        }
        let first = arrow::array::Scalar::new(a.slice(0, 1));
        let same = arrow::compute::kernels::cmp::eq(a, &first).ok()?;
        if same.true_count() != a.len() {
            return None;
        }
        values.insert(p.clone(), S::from_array(a.as_ref(), 0)?);
    }
    Some(values)
}

pub(super) fn record_file(table_dir: &std::path::Path, relative: &str) -> Result<FileRecord> {
    let path = table_dir.join(relative);
    let (sha256, bytes) = sha256_file(&path).map_err(|e| ArchiveError::io(&path, e))?;
    Ok(FileRecord {
        path: relative.to_string(),
        bytes,
        sha256,
    })
}
