//! Growth-event logs (JSONL): one growth event per line, a JSON object as
//! `models::vmc::history::GrowthEvent` reads it, into `growth_events` (one row per node per
//! event). Every event is checked as the history's replay needs it (events in order, nodes
//! that exist, new nodes only under the leaf that grew); a file that fails is rejected whole,
//! naming the line, since one missing event breaks every later one.

use crate::archive;
use crate::ingest::lines::Lines;
use crate::ingest::{Chunk, Chunks, IngestError, Reader, SourceContext};
use crate::models::vmc::history::{GrowthEvent, HistoryCheck};
use crate::schema::{tables, SchemaSet};
use arrow::array::{
    ArrayRef, BooleanBuilder, Float64Builder, Int32Builder, Int64Builder, RecordBatch,
    StringBuilder,
};
use std::collections::HashMap;
use std::sync::Arc;

/// The format name of a growth-event log.
pub const FORMAT: &str = "growth-events-jsonl";

/// Rows per batch the reader yields.
const BATCH_ROWS: usize = 1 << 16;

/// The reader of growth-event logs.
pub struct GrowthLogReader {
    schema: arrow::datatypes::SchemaRef,
}

impl GrowthLogReader {
    pub fn new(schemas: &SchemaSet) -> Result<GrowthLogReader, archive::ArchiveError> {
        Ok(GrowthLogReader {
            schema: schemas.get(tables::GROWTH_EVENTS)?.arrow_schema(),
        })
    }
}

impl Reader for GrowthLogReader {
    fn kind(&self) -> &str {
        "growth"
    }

    fn table(&self) -> &'static str {
        tables::GROWTH_EVENTS
    }

    fn detect(&self, ctx: &SourceContext) -> Result<String, IngestError> {
        let mut lines = Lines::open(ctx)?;
        while let Some((no, off, text, _)) = lines.next_line(ctx)? {
            if text.trim().is_empty() {
                continue;
            }
            if !text.trim_start().starts_with('{') {
                return Err(IngestError::new(
                    &ctx.path,
                    format!("line {no}, byte {off}"),
                    "not a growth-event log: each line is one JSON object (see README, VMC)",
                ));
            }
            return Ok(FORMAT.into());
        }
        Err(IngestError::new(
            &ctx.path,
            "file",
            "holds no growth events",
        ))
    }

    fn read<'a>(&'a self, ctx: &'a SourceContext) -> Result<Chunks<'a>, IngestError> {
        Ok(Box::new(Events {
            reader: self,
            ctx,
            lines: Lines::open(ctx)?,
            checks: HashMap::new(),
            rows: None,
            sha256: None,
            done: false,
        }))
    }
}

struct Events<'a> {
    reader: &'a GrowthLogReader,
    ctx: &'a SourceContext,
    lines: Lines,
    /// Per structure: the file may hold several, each checked on its own.
    checks: HashMap<String, HistoryCheck>,
    rows: Option<Rows>,
    sha256: Option<String>,
    done: bool,
}

impl Events<'_> {
    fn next_batch(&mut self) -> Result<Option<RecordBatch>, IngestError> {
        let ctx = self.ctx;
        let sha = match &self.sha256 {
            Some(s) => s.clone(),
            None => self.sha256.insert(ctx.sha256()?).clone(),
        };
        let rows = self.rows.get_or_insert_with(Rows::default);
        let mut text = String::new();
        while rows.len < BATCH_ROWS {
            let Some((no, off, _)) = self.lines.read_line(ctx, &mut text)? else {
                self.done = true;
                break;
            };
            if text.trim().is_empty() {
                continue;
            }
            let place = || format!("line {no}, byte {off}");
            let event: GrowthEvent = serde_json::from_str(&text).map_err(|e| {
                IngestError::new(&ctx.path, place(), format!("not a growth event: {e}"))
            })?;
            crate::util::check_partition_name(&event.structure)
                .map_err(|e| IngestError::new(&ctx.path, place(), format!("structure {e}")))?;
            let leaves = self
                .checks
                .entry(event.structure.clone())
                .or_default()
                .push(&event)
                .map_err(|e| IngestError::new(&ctx.path, place(), e.to_string()))?;
            rows.push(&event, &leaves, &sha, no as i64);
        }
        let rows = self.rows.take().expect("set above");
        if rows.len == 0 {
            return Ok(None);
        }
        rows.finish(self.reader.schema.clone())
            .map(Some)
            .map_err(|e| IngestError::new(&ctx.path, "rows", e.to_string()))
    }
}

impl Iterator for Events<'_> {
    type Item = Result<Chunk, IngestError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.next_batch() {
            Ok(Some(batch)) => Some(Ok(Chunk::Rows {
                table: tables::GROWTH_EVENTS,
                batch,
            })),
            Ok(None) => None,
            Err(e) => {
                self.done = true;
                Some(Err(e))
            }
        }
    }
}

/// The columns of `growth_events`, in schema order.
#[derive(Default)]
struct Rows {
    len: usize,
    structure: StringBuilder,
    event: Int32Builder,
    ts_ns: Int64Builder,
    step: Int64Builder,
    node: Int32Builder,
    parent: Int32Builder,
    is_leaf: BooleanBuilder,
    acc: Float64Builder,
    light: Float64Builder,
    chosen: BooleanBuilder,
    outcome: StringBuilder,
    source_sha256: StringBuilder,
    source_line: Int64Builder,
}

impl Rows {
    fn push(
        &mut self,
        e: &GrowthEvent,
        leaves: &std::collections::HashSet<u32>,
        sha: &str,
        line: i64,
    ) {
        for n in &e.nodes {
            self.structure.append_value(&e.structure);
            self.event.append_value(e.event as i32);
            self.ts_ns.append_option(e.ts_ns);
            self.step.append_option(e.step);
            self.node.append_value(n.node as i32);
            self.parent.append_option(n.parent.map(|p| p as i32));
            let leaf = leaves.contains(&n.node);
            self.is_leaf.append_value(leaf);
            self.acc.append_option(if leaf { n.acc } else { None });
            self.light.append_value(n.light);
            self.chosen.append_value(n.node == e.leaf);
            self.outcome.append_value(e.outcome.name());
            self.source_sha256.append_value(sha);
            self.source_line.append_value(line);
        }
        self.len += e.nodes.len();
    }

    fn finish(
        mut self,
        schema: arrow::datatypes::SchemaRef,
    ) -> Result<RecordBatch, arrow::error::ArrowError> {
        let columns: Vec<ArrayRef> = vec![
            Arc::new(self.structure.finish()),
            Arc::new(self.event.finish()),
            Arc::new(self.ts_ns.finish()),
            Arc::new(self.step.finish()),
            Arc::new(self.node.finish()),
            Arc::new(self.parent.finish()),
            Arc::new(self.is_leaf.finish()),
            Arc::new(self.acc.finish()),
            Arc::new(self.light.finish()),
            Arc::new(self.chosen.finish()),
            Arc::new(self.outcome.finish()),
            Arc::new(self.source_sha256.finish()),
            Arc::new(self.source_line.finish()),
        ];
        RecordBatch::try_new(schema, columns)
    }
}
