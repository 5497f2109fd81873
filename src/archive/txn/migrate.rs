//! A table whose Delta partition columns are not its schema's (a schema version that changed
//! them: `sensor_readings` 3 partitions by month, not day) is rewritten by the next writer in
//! the same archive commit: its rows, file by file, into the new layout. Earlier archive
//! versions keep reading the old files (nothing is deleted); a writer killed half-way leaves
//! table versions ahead of the head's pin, which the next writer restores as any other.

use super::*;
use arrow::array::{Array, ArrayRef};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::collections::HashMap;
use std::sync::Arc;

/// Rows read from an old file at a time (bounded memory; the stage flushes on its own).
const BATCH_ROWS: usize = 64 * 1024;

impl<'a> Txn<'a> {
    /// Rewrites `table` (loaded at its latest version) into `schema`'s partitioning: a Delta
    /// version that gives it the schema's columns and partitions and no files, then the old
    /// rows as this commit's files. Returns the table, and what was done for the log entry.
    pub(super) async fn repartition(
        &mut self,
        table: DeltaTable,
        schema: &crate::schema::TableSchema,
    ) -> Result<(DeltaTable, String)> {
        let name = schema.name.clone();
        let before = delta::partition_columns(&name, &table)?;
        let old = delta::active_adds(&name, &table).await?;
        let table = delta::reset_schema(table, schema, self.version, &self.run_id).await?;
        self.tables.insert(name.clone(), table);
        let dir = self.archive.table_path(&name);
        let mut stage = self.stage();
        let mut rows = 0u64;
        for (rel, add) in &old {
            let mut constants: HashMap<String, String> = add
                .partition_values
                .iter()
                .filter_map(|(k, v)| Some((k.clone(), v.clone()?)))
                .collect();
            derive_constants(&name, &mut constants);
            let path = dir.join(rel);
            crate::archive::remote::fetch_one(&path)?;
            let file = std::fs::File::open(&path).map_err(|e| ArchiveError::io(&path, e))?;
            let reader = ParquetRecordBatchReaderBuilder::try_new(file)
                .and_then(|b| b.with_batch_size(BATCH_ROWS).build())
                .map_err(|e| unreadable(&path, e))?;
            for batch in reader {
                let batch = batch.map_err(|e| unreadable(&path, e))?;
                let batch =
                    conform(&batch, &constants, schema).map_err(|e| unreadable(&path, e))?;
                rows += batch.num_rows() as u64;
                self.write(&mut stage, &name, batch).await?;
            }
        }
        // The rows join the commit's files; they are not rows this commit added.
        for (t, w) in stage.writers {
            let (adds, _) = w.finish(&t).await?;
            self.pending.entry(t).or_default().extend(adds);
        }
        let table = self.tables.remove(&name).expect("inserted above");
        let message = format!(
            "table {name}: schema version {} partitions it by {} (was {}): {rows} rows of {} files rewritten; earlier archive versions read the old files",
            schema.version,
            schema.partition_by.join(", "),
            if before.is_empty() { "none".to_string() } else { before.join(", ") },
            old.len()
        );
        Ok((table, message))
    }
}

fn unreadable(path: &std::path::Path, e: impl std::fmt::Display) -> ArchiveError {
    ArchiveError::Invalid(format!(
        "{}: cannot be rewritten into the new partitioning: {e}",
        path.display()
    ))
}

/// Columns a new layout partitions by that the old one did not have, from the old partition
/// values (constant in each old file).
fn derive_constants(table: &str, constants: &mut HashMap<String, String>) {
    if table == crate::schema::tables::SENSOR_READINGS && !constants.contains_key("month") {
        if let Some(month) = constants.get("date").and_then(|d| d.get(..7)) {
            constants.insert("month".into(), month.to_string());
        }
    }
}

/// A batch of an old data file as a batch of `schema`: the file's columns cast to the
/// schema's types, the old partition columns (and derived ones) as constants, and columns
/// newer than the file as nulls.
fn conform(
    batch: &RecordBatch,
    constants: &HashMap<String, String>,
    schema: &crate::schema::TableSchema,
) -> std::result::Result<RecordBatch, arrow::error::ArrowError> {
    let target = schema.arrow_schema();
    let n = batch.num_rows();
    let columns = target
        .fields()
        .iter()
        .map(|f| {
            let column: ArrayRef = if let Some(c) = batch.column_by_name(f.name()) {
                c.clone()
            } else if let Some(v) = constants.get(f.name()) {
                Arc::new(arrow::array::StringArray::from_iter_values(
                    std::iter::repeat_n(v, n),
                ))
            } else if f.is_nullable() {
                arrow::array::new_null_array(f.data_type(), n)
            } else {
                return Err(arrow::error::ArrowError::SchemaError(format!(
                    "no column {} and no partition value for it",
                    f.name()
                )));
            };
            if column.data_type() == f.data_type() {
                Ok(column)
            } else {
                arrow::compute::cast(&column, f.data_type())
            }
        })
        .collect::<std::result::Result<Vec<_>, _>>()?;
    RecordBatch::try_new(target, columns)
}
