//! A table whose files no longer fit its schema is rewritten by the next writer in the same
//! archive commit, its rows file by file into the new form: a schema version that changed
//! its partition columns (`sensor_readings` 3 partitions by month, not day) or stores a
//! column in a new type (`points` 3 stores coordinates as decimals, not float64). Earlier
//! archive versions keep reading the old files (nothing is deleted); a writer killed half-way
//! leaves table versions ahead of the head's pin, which the next writer restores as any other.

use super::*;
use crate::archive::datafile::WrittenFile;
use arrow::array::{Array, ArrayRef};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::collections::HashMap;
use std::sync::Arc;

/// Rows read from an old file at a time (bounded memory; the stage flushes on its own).
const BATCH_ROWS: usize = 64 * 1024;

/// Why a table's files are rewritten.
#[derive(Debug, Clone, PartialEq)]
pub enum Rewrite {
    /// The schema partitions the table by other columns.
    Partitions,
    /// The schema stores these columns in a new type.
    Types(Vec<String>),
}

impl<'a> Txn<'a> {
    /// Rewrites `table` (loaded at its latest version) into `schema`'s form: a Delta version
    /// that gives it the schema's columns and partitions and no files, then the old rows as
    /// this commit's files. Returns the table, and what was done for the log entry.
    pub(super) async fn rewrite(
        &mut self,
        table: DeltaTable,
        schema: &crate::schema::TableSchema,
        why: Rewrite,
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
            if name == tables::POINTS {
                // Points keep their own layout: the rows in their curve order, row groups
                // of `points_group_rows`, coordinates delta-packed.
                let file = rewrite_points_file(self.archive, schema, &path, &constants)?;
                rows += file.rows;
                self.add_file(&mut stage, &name, file);
                continue;
            }
            for batch in old_rows(&path, BATCH_ROWS)? {
                let batch =
                    conform(&batch?, &constants, schema).map_err(|e| unreadable(&path, e))?;
                rows += batch.num_rows() as u64;
                self.write(&mut stage, &name, batch).await?;
            }
        }
        // The rows join the commit's files; they are not rows this commit added.
        for (t, w) in stage.writers {
            let (adds, _) = w.finish(&t).await?;
            self.pending.entry(t).or_default().extend(adds);
        }
        for (t, files) in stage.files {
            for f in files {
                let add = self.known_file(&t, f);
                self.pending.entry(t.clone()).or_default().push(add);
            }
        }
        let table = self.tables.remove(&name).expect("inserted above");
        let what = match &why {
            Rewrite::Partitions => format!(
                "partitions it by {} (was {})",
                schema.partition_by.join(", "),
                if before.is_empty() {
                    "none".to_string()
                } else {
                    before.join(", ")
                },
            ),
            Rewrite::Types(columns) => format!(
                "stores {} as {} (was float64)",
                columns.join(", "),
                crate::schema::ColumnType::Decimal18x4.name()
            ),
        };
        let message = format!(
            "table {name}: schema version {} {what}: {rows} rows of {} files rewritten; earlier archive versions read the old files",
            schema.version,
            old.len()
        );
        Ok((table, message))
    }
}

/// The batches of an old data file, `rows` at a time.
fn old_rows(
    path: &std::path::Path,
    rows: usize,
) -> Result<impl Iterator<Item = Result<RecordBatch>> + '_> {
    let file = std::fs::File::open(path).map_err(|e| ArchiveError::io(path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.with_batch_size(rows).build())
        .map_err(|e| unreadable(path, e))?;
    Ok(reader.map(move |b| b.map_err(|e| unreadable(path, e))))
}

/// One old `points` file as a new one in the same partition, row group by row group.
fn rewrite_points_file(
    archive: &Archive,
    schema: &crate::schema::TableSchema,
    path: &std::path::Path,
    constants: &HashMap<String, String>,
) -> Result<WrittenFile> {
    let partition: Vec<(String, String)> = schema
        .partition_by
        .iter()
        .filter_map(|p| Some((p.clone(), constants.get(p)?.clone())))
        .collect();
    let sink = crate::archive::layout::FileSink::new(archive.root().to_path_buf());
    let mut w = sink.create(schema, &partition)?;
    let mut sha = None;
    for batch in old_rows(path, crate::archive::points::points_group_rows())? {
        let batch = conform(&batch?, constants, schema).map_err(|e| unreadable(path, e))?;
        if sha.is_none() {
            use arrow::array::AsArray;
            let s = batch
                .column_by_name("source_sha256")
                .and_then(|c| c.as_string_opt::<i32>())
                .filter(|c| !c.is_empty() && c.is_valid(0))
                .map(|c| c.value(0).to_string())
                .ok_or_else(|| unreadable(path, "no source_sha256"))?;
            w.set_constant("source_sha256", &s)?;
            sha = Some(s);
        }
        let file_schema = w.schema().clone();
        let n = batch.num_rows();
        let columns = file_schema
            .fields()
            .iter()
            .map(|f| match batch.column_by_name(f.name()) {
                // The constant column (a dictionary in the file), written from its value.
                _ if f.name() == "source_sha256" => Ok(crate::archive::datafile::constant_string(
                    sha.as_deref().unwrap_or(""),
                    n,
                )),
                Some(c) => crate::archive::points::block::cast_exact(c, f.data_type()),
                None => Err(arrow::error::ArrowError::SchemaError(format!(
                    "no column {}",
                    f.name()
                ))),
            })
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| unreadable(path, e))?;
        let batch = RecordBatch::try_new(file_schema, columns).map_err(|e| unreadable(path, e))?;
        w.begin_group(crate::util::cores())?;
        w.write(&batch)?;
        w.end_group()?;
    }
    w.finish()
}

fn unreadable(path: &std::path::Path, e: impl std::fmt::Display) -> ArchiveError {
    ArchiveError::Invalid(format!(
        "{}: cannot be rewritten into the table's new schema version: {e}",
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
            } else if let (Some(m), arrow::datatypes::DataType::Decimal128(..)) = (
                column.as_any().downcast_ref::<arrow::array::Float64Array>(),
                f.data_type(),
            ) {
                // Exactly as a new file is written (the nearest 0.1 mm).
                crate::schema::metres::decimal_of_float(m)
            } else {
                arrow::compute::cast(&column, f.data_type())
            }
        })
        .collect::<std::result::Result<Vec<_>, _>>()?;
    RecordBatch::try_new(target, columns)
}
