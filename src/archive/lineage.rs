//! Lineage: the `sources` and `runs` rows an archive commit writes, and the lookup of
//! sources already in the archive (what makes re-ingest a no-op).

use super::{delta, ArchiveError, Result};
use arrow::array::{Array, ArrayRef, Int64Array, RecordBatch, StringArray};
use deltalake::DeltaTable;
use std::collections::HashMap;
use std::sync::Arc;

/// What became of a source file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceOutcome {
    /// Rows committed.
    Ingested,
    /// Nothing to commit (0-byte or header-only file); recorded so it is not read again.
    Empty,
    /// Nothing committed; the error says why.
    Rejected,
    /// The content of a source already archived, under another path (or the same path with
    /// another mtime): recorded so that the path is `unchanged` next time, not read again.
    Copy,
}

impl SourceOutcome {
    pub fn as_str(self) -> &'static str {
        match self {
            SourceOutcome::Ingested => "ingested",
            SourceOutcome::Empty => "empty",
            SourceOutcome::Rejected => "rejected",
            SourceOutcome::Copy => "copy",
        }
    }
}

/// One source file as a commit records it.
#[derive(Debug, Clone)]
pub struct SourceRecord {
    pub sha256: String,
    pub path: String,
    pub bytes: u64,
    pub mtime_ns: Option<i64>,
    pub format: String,
    pub kind: String,
    pub outcome: SourceOutcome,
    pub error: Option<String>,
    pub rows: u64,
    pub quarantined: u64,
    pub tables: Vec<String>,
    pub ingested_ns: i64,
}

impl SourceRecord {
    /// A source about to be ingested: no rows yet, no error, stamped now.
    pub fn ingesting(
        sha256: &str,
        path: String,
        bytes: u64,
        mtime_ns: Option<i64>,
        format: &str,
        kind: &str,
    ) -> Self {
        SourceRecord {
            sha256: sha256.to_string(),
            path,
            bytes,
            mtime_ns,
            format: format.to_string(),
            kind: kind.to_string(),
            outcome: SourceOutcome::Ingested,
            error: None,
            rows: 0,
            quarantined: 0,
            tables: vec![],
            ingested_ns: crate::util::now_ns(),
        }
    }
}

/// A source already in the archive.
#[derive(Debug, Clone, PartialEq)]
pub struct KnownSource {
    pub sha256: String,
    pub path: String,
    pub status: String,
    pub archive_version: i64,
    pub bytes: i64,
    pub mtime_ns: Option<i64>,
}

/// The sources of an archive version that were ingested (or empty), by content and by path
/// (the newest one per path).
#[derive(Debug, Clone, Default)]
pub struct KnownSources {
    pub by_sha256: HashMap<String, KnownSource>,
    pub by_path: HashMap<String, KnownSource>,
}

fn strings<'a>(v: impl IntoIterator<Item = Option<&'a str>>) -> ArrayRef {
    Arc::new(StringArray::from_iter(v))
}

fn ints(v: impl IntoIterator<Item = Option<i64>>) -> ArrayRef {
    Arc::new(Int64Array::from_iter(v))
}

/// The `sources` rows of a commit.
pub fn sources_batch(
    schema: arrow::datatypes::SchemaRef,
    records: &[SourceRecord],
    run_id: &str,
    archive_version: u64,
) -> Result<RecordBatch> {
    let tables: Vec<String> = records.iter().map(|r| r.tables.join(",")).collect();
    let columns: Vec<ArrayRef> = vec![
        strings(records.iter().map(|r| Some(r.sha256.as_str()))),
        strings(records.iter().map(|r| Some(r.path.as_str()))),
        ints(records.iter().map(|r| Some(r.bytes as i64))),
        ints(records.iter().map(|r| r.mtime_ns)),
        strings(records.iter().map(|r| Some(r.format.as_str()))),
        strings(records.iter().map(|r| Some(r.kind.as_str()))),
        strings(records.iter().map(|r| Some(r.outcome.as_str()))),
        strings(records.iter().map(|r| r.error.as_deref())),
        ints(records.iter().map(|r| Some(r.rows as i64))),
        ints(records.iter().map(|r| Some(r.quarantined as i64))),
        strings(tables.iter().map(|t| Some(t.as_str()))),
        strings(records.iter().map(|_| Some(run_id))),
        ints(records.iter().map(|_| Some(archive_version as i64))),
        ints(records.iter().map(|r| Some(r.ingested_ns))),
    ];
    RecordBatch::try_new(schema, columns)
        .map_err(|e| ArchiveError::delta(crate::schema::tables::SOURCES, e))
}

/// What a run row says about its run.
#[derive(Debug, Clone)]
pub struct RunRecord<'a> {
    pub run_id: &'a str,
    pub command: &'a str,
    pub operation: &'a str,
    pub version_read: Option<u64>,
    pub version_written: u64,
    pub started_ns: i64,
    pub finished_ns: i64,
    pub status: &'a str,
    pub ingested: u64,
    pub skipped: u64,
    pub rejected: u64,
    pub rows_json: String,
    pub pipeline: Option<String>,
    pub report_json: Option<String>,
}

pub fn runs_batch(schema: arrow::datatypes::SchemaRef, run: &RunRecord<'_>) -> Result<RecordBatch> {
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty());
    let columns: Vec<ArrayRef> = vec![
        strings([Some(run.run_id)]),
        strings([Some(run.command)]),
        strings([Some(run.operation)]),
        ints([run.version_read.map(|v| v as i64)]),
        ints([Some(run.version_written as i64)]),
        ints([Some(run.started_ns)]),
        ints([Some(run.finished_ns)]),
        strings([Some(run.status)]),
        ints([Some(run.ingested as i64)]),
        ints([Some(run.skipped as i64)]),
        ints([Some(run.rejected as i64)]),
        strings([Some(run.rows_json.as_str())]),
        strings([Some(env!("CARGO_PKG_VERSION"))]),
        strings([host.as_deref()]),
        strings([run.pipeline.as_deref()]),
        strings([run.report_json.as_deref()]),
    ];
    RecordBatch::try_new(schema, columns)
        .map_err(|e| ArchiveError::delta(crate::schema::tables::RUNS, e))
}

/// Sources with status ingested or empty in a loaded `sources` table, by sha256.
pub async fn known_sources(
    table: &DeltaTable,
    table_dir: &std::path::Path,
) -> Result<KnownSources> {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    use parquet::arrow::ProjectionMask;
    let mut out = KnownSources::default();
    let files = delta::active_files(crate::schema::tables::SOURCES, table).await?;
    let paths: Vec<_> = files.iter().map(|f| table_dir.join(&f.path)).collect();
    super::remote::fetch_missing(&paths)?;
    for path in paths {
        let f = std::fs::File::open(&path).map_err(|e| ArchiveError::io(&path, e))?;
        let builder = ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| {
            ArchiveError::delta(
                crate::schema::tables::SOURCES,
                format!("{}: {e}", path.display()),
            )
        })?;
        let wanted = [
            "sha256",
            "path",
            "status",
            "archive_version",
            "bytes",
            "mtime_ns",
        ];
        let descr = builder.parquet_schema();
        let indices: Vec<usize> = (0..descr.num_columns())
            .filter(|&i| wanted.contains(&descr.column(i).name()))
            .collect();
        let mask = ProjectionMask::leaves(descr, indices);
        let reader = builder
            .with_projection(mask)
            .build()
            .map_err(|e| ArchiveError::delta(crate::schema::tables::SOURCES, e))?;
        for batch in reader {
            let batch = batch.map_err(|e| {
                ArchiveError::delta(
                    crate::schema::tables::SOURCES,
                    format!("{}: {e}", path.display()),
                )
            })?;
            let col = |n: &str| -> Result<ArrayRef> {
                batch.column_by_name(n).cloned().ok_or_else(|| {
                    ArchiveError::delta(
                        crate::schema::tables::SOURCES,
                        format!("{}: no column {n}", path.display()),
                    )
                })
            };
            let sha = string_array(&col("sha256")?)?;
            let p = string_array(&col("path")?)?;
            let st = string_array(&col("status")?)?;
            let int = |n: &str| -> Result<Int64Array> {
                col(n)?
                    .as_any()
                    .downcast_ref::<Int64Array>()
                    .cloned()
                    .ok_or_else(|| {
                        ArchiveError::delta(
                            crate::schema::tables::SOURCES,
                            format!("{n} is not int64"),
                        )
                    })
            };
            let (av, bytes, mtime) = (int("archive_version")?, int("bytes")?, int("mtime_ns")?);
            for i in 0..batch.num_rows() {
                let status = st.value(i);
                let copy = status == "copy";
                if status == "ingested" || status == "empty" || copy {
                    let known = KnownSource {
                        sha256: sha.value(i).to_string(),
                        path: p.value(i).to_string(),
                        status: status.to_string(),
                        archive_version: av.value(i),
                        bytes: bytes.value(i),
                        mtime_ns: mtime.is_valid(i).then(|| mtime.value(i)),
                    };
                    let newer = out
                        .by_path
                        .get(&known.path)
                        .is_none_or(|k| k.archive_version <= known.archive_version);
                    if newer {
                        out.by_path.insert(known.path.clone(), known.clone());
                    }
                    // A copy names a path, not content: the archived original stays the
                    // content's identity.
                    if !copy {
                        out.by_sha256.insert(known.sha256.clone(), known);
                    }
                }
            }
        }
    }
    Ok(out)
}

fn string_array(a: &ArrayRef) -> Result<StringArray> {
    let casted = arrow::compute::cast(a, &arrow::datatypes::DataType::Utf8)
        .map_err(|e| ArchiveError::delta(crate::schema::tables::SOURCES, e))?;
    Ok(casted
        .as_any()
        .downcast_ref::<StringArray>()
        .expect("cast to Utf8 gives a StringArray")
        .clone())
}
