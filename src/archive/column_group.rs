//! Rows handed to the archive as whole row groups ([`ColumnGroup`]): columns as Arrow arrays
//! or as dictionary codes, and lineage columns the ingest driver fills in.

use super::coded::CodedStrings;
use crate::schema::TableSchema;
use arrow::array::{ArrayRef, RecordBatch};
use std::sync::Arc;

/// One column of a [`ColumnGroup`].
#[derive(Clone)]
pub enum GroupColumn {
    Array(ArrayRef),
    /// A string column as dictionary codes (see `coded`): no per-row string work at all.
    Coded(CodedStrings),
    /// `rows` copies of a string known later (a source's sha256 computed alongside the read):
    /// the group is encoded at once and joins its file when the value is known.
    Late {
        value: LateString,
        rows: usize,
    },
    /// `rows` copies of the sha256 of the source being read: lineage, which readers leave to
    /// the ingest driver ([`ColumnGroup::with_source`]).
    Source {
        rows: usize,
    },
}

/// The sha256 of the source a group comes from: known, or being computed alongside the read.
#[derive(Clone)]
pub enum SourceSha {
    Known(String),
    Pending(LateString),
}

/// A string that becomes known later: `get(false)` asks without waiting (None: not yet),
/// `get(true)` waits for it.
pub type LateString =
    Arc<dyn Fn(bool) -> Option<std::result::Result<String, Arc<std::io::Error>>> + Send + Sync>;

impl std::fmt::Debug for GroupColumn {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GroupColumn::Array(a) => write!(f, "Array({} rows)", a.len()),
            GroupColumn::Coded(c) => write!(f, "Coded({c:?})"),
            GroupColumn::Late { rows, .. } => write!(f, "Late({rows} rows)"),
            GroupColumn::Source { rows } => write!(f, "Source({rows} rows)"),
        }
    }
}

/// A whole row group of one data file: encoded by the table's layout, then appended by
/// [`DataFileWriter::append`](super::datafile::DataFileWriter::append).
#[derive(Debug, Clone)]
pub struct ColumnGroup {
    /// The partition of the rows (the table's partition columns, in order).
    pub partition_values: Vec<(String, String)>,
    /// The file's columns (the table's without its partition columns), in order.
    pub columns: Vec<GroupColumn>,
    pub rows: usize,
}

impl ColumnGroup {
    /// The group with its source columns filled: a one-value dictionary when the sha256 is
    /// known, else a late column that joins its file when the hash is done.
    pub fn with_source(mut self, sha: &SourceSha) -> ColumnGroup {
        for c in &mut self.columns {
            if let GroupColumn::Source { rows } = *c {
                *c = match sha {
                    SourceSha::Known(v) => GroupColumn::Coded(CodedStrings::constant(v, rows)),
                    SourceSha::Pending(value) => GroupColumn::Late {
                        value: value.clone(),
                        rows,
                    },
                };
            }
        }
        self
    }

    /// The group's rows as a batch of `table` (its columns in the table's order, partition
    /// columns from `extra` or else from the partition values).
    pub fn to_batch(
        &self,
        table: &TableSchema,
        extra: &[(&str, ArrayRef)],
    ) -> std::result::Result<RecordBatch, arrow::error::ArrowError> {
        let n = self.rows;
        let schema = table.arrow_schema();
        let mut file_columns = self.columns.iter();
        let mut columns: Vec<ArrayRef> = Vec::new();
        for f in schema.fields() {
            let name = f.name().as_str();
            if let Some((_, a)) = extra.iter().find(|(e, _)| *e == name) {
                columns.push(a.clone());
            } else if let Some((_, v)) = self.partition_values.iter().find(|(p, _)| p == name) {
                let text = arrow::array::StringArray::from_iter_values(std::iter::repeat_n(v, n));
                columns.push(arrow::compute::cast(&text, f.data_type())?);
            } else {
                let c = file_columns.next().ok_or_else(|| {
                    arrow::error::ArrowError::SchemaError(format!("no column {name} in the group"))
                })?;
                columns.push(match c {
                    GroupColumn::Array(a) => a.clone(),
                    GroupColumn::Coded(c) => Arc::new(c.to_array()),
                    GroupColumn::Late { value, rows } => {
                        let v = value(true)
                            .expect("waited")
                            .map_err(|e| arrow::error::ArrowError::ComputeError(e.to_string()))?;
                        Arc::new(arrow::array::StringArray::from_iter_values(
                            std::iter::repeat_n(v, *rows),
                        ))
                    }
                    GroupColumn::Source { .. } => {
                        return Err(arrow::error::ArrowError::SchemaError(format!(
                            "column {name}: the source was not filled in"
                        )))
                    }
                });
            }
        }
        RecordBatch::try_new(schema, columns)
    }
}
