//! Records a reader rejects, batched into `quarantine` rows with their source and reason.

use super::SourceContext;
use crate::archive::{ArchiveError, Result};
use crate::schema::SchemaSet;
use arrow::array::{ArrayRef, Int64Array, RecordBatch, StringArray};
use std::sync::Arc;

/// Longest raw text kept for one record.
const MAX_RAW_BYTES: usize = 4096;
const BATCH_ROWS: usize = 4096;

/// One rejected record and where it was in its source.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejected {
    pub line: Option<i64>,
    pub byte_offset: Option<i64>,
    pub locator: Option<String>,
    pub reason: String,
    pub raw: Option<String>,
    pub table: &'static str,
}

impl Rejected {
    /// A rejected line of a text source; `raw` is cut to 4096 bytes at a char boundary.
    pub fn line(
        table: &'static str,
        line: u64,
        byte_offset: u64,
        raw: &str,
        reason: impl Into<String>,
    ) -> Self {
        let mut end = raw.len().min(MAX_RAW_BYTES);
        while !raw.is_char_boundary(end) {
            end -= 1;
        }
        Rejected {
            line: Some(line as i64),
            byte_offset: Some(byte_offset as i64),
            locator: None,
            reason: reason.into(),
            raw: Some(raw[..end].to_string()),
            table,
        }
    }
}

pub(super) struct Buffer<'a> {
    ctx: &'a SourceContext,
    run_id: String,
    rows: Vec<Rejected>,
}

impl<'a> Buffer<'a> {
    pub fn new(ctx: &'a SourceContext, run_id: &str) -> Self {
        Buffer {
            ctx,
            run_id: run_id.to_string(),
            rows: Vec::new(),
        }
    }

    /// Adds a record; returns a full batch to write when one is ready.
    pub fn push(&mut self, r: Rejected) -> Result<Option<RecordBatch>> {
        self.rows.push(r);
        if self.rows.len() >= BATCH_ROWS {
            return self.finish();
        }
        Ok(None)
    }

    pub fn finish(&mut self) -> Result<Option<RecordBatch>> {
        if self.rows.is_empty() {
            return Ok(None);
        }
        let rows = std::mem::take(&mut self.rows);
        let path = self.ctx.path.display().to_string();
        // Readers hashing alongside know the sha256 only when the hash is done.
        let sha256 = self
            .ctx
            .sha256()
            .map_err(|e| crate::archive::ArchiveError::Rows {
                table: crate::schema::tables::QUARANTINE.into(),
                message: e.to_string(),
            })?;
        let s = |v: Vec<Option<&str>>| -> ArrayRef { Arc::new(StringArray::from(v)) };
        let n = rows.len();
        let columns: Vec<ArrayRef> = vec![
            s(vec![Some(sha256.as_str()); n]),
            s(vec![Some(path.as_str()); n]),
            Arc::new(Int64Array::from(
                rows.iter().map(|r| r.line).collect::<Vec<_>>(),
            )),
            Arc::new(Int64Array::from(
                rows.iter().map(|r| r.byte_offset).collect::<Vec<_>>(),
            )),
            s(rows.iter().map(|r| r.locator.as_deref()).collect()),
            s(rows.iter().map(|r| Some(r.reason.as_str())).collect()),
            s(rows.iter().map(|r| r.raw.as_deref()).collect()),
            s(rows.iter().map(|r| Some(r.table)).collect()),
            s(vec![Some(self.run_id.as_str()); n]),
        ];
        let schema = SchemaSet::embedded()
            .get(crate::schema::tables::QUARANTINE)?
            .arrow_schema();
        RecordBatch::try_new(schema, columns)
            .map(Some)
            .map_err(|e| ArchiveError::delta(crate::schema::tables::QUARANTINE, e))
    }
}
