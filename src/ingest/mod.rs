//! Ingest: readers (one module per format) and the driver that runs them into one archive
//! commit with lineage, idempotence and quarantine.
//!
//! A reader knows one file format and nothing about storage: it streams [`Chunk`]s — Arrow
//! batches for a table, or records it rejects — in bounded memory. The driver hashes each
//! file, skips files already in the archive, writes each file through its own stage so that a
//! file that fails is committed not at all, and commits once for the whole command.

pub mod frames;
pub mod markers;
pub mod pointcloud;
pub mod quarantine;
pub mod sensors;
pub mod stems;

use crate::archive::{self, Archive, SourceOutcome, SourceRecord, Txn, TxnOptions};
use crate::util::sha256_file;
use arrow::array::RecordBatch;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub use quarantine::Rejected;

/// A reader's error: the file and the place in it (line, byte offset, scan, frame).
#[derive(Debug, thiserror::Error)]
#[error("{path}: {place}: {message}")]
pub struct IngestError {
    pub path: String,
    pub place: String,
    pub message: String,
}

impl IngestError {
    pub fn new(path: &Path, place: impl Into<String>, message: impl Into<String>) -> Self {
        IngestError {
            path: path.display().to_string(),
            place: place.into(),
            message: message.into(),
        }
    }
}

/// What a reader yields.
pub enum Chunk {
    /// Rows for a table, matching its schema.
    Rows {
        table: &'static str,
        batch: RecordBatch,
    },
    /// A record the reader could not use; it goes to quarantine with its reason.
    Rejected(Rejected),
    /// A whole row group the reader ordered and encoded itself (string columns as codes; see
    /// `archive::datafile::ColumnGroup`), written into the table's file of its partition.
    Group {
        table: &'static str,
        group: crate::archive::datafile::ColumnGroup,
        columns: crate::archive::datafile::FileColumns<'static>,
    },
    /// A data file the reader wrote itself into the table's folder (readers that choose
    /// their row groups; see `archive::datafile`).
    File {
        table: &'static str,
        file: crate::archive::datafile::WrittenFile,
    },
}

/// What a reader knows about the file it reads.
#[derive(Debug, Clone, Default)]
pub struct SourceContext {
    pub path: PathBuf,
    pub sha256: String,
    /// Records the archive already holds in the file's span (see [`Reader::span`]), as
    /// (sensor, time ns, raw value bits): the overlap of files split at midnight or noon.
    pub prior: std::sync::Arc<std::collections::HashSet<(String, i64, u64)>>,
    /// A folder for a reader's temporary files (on the archive's file system), if any.
    pub scratch: Option<PathBuf>,
    /// The folder holding the archive's table folders, for readers that write data files
    /// themselves ([`Chunk::File`]).
    pub tables_dir: Option<PathBuf>,
    /// The sha256 being computed alongside the read (then `sha256` is empty until the read
    /// ends): see [`SourceContext::sha256`].
    pub pending_sha256: Option<std::sync::Arc<PendingHash>>,
}

/// The records a file may repeat from earlier files: a device's readings in a time span.
#[derive(Debug, Clone, PartialEq)]
pub struct Span {
    pub device_id: String,
    pub kind: String,
    pub from_ns: i64,
    pub to_ns: i64,
}

/// One file format.
/// A reader is shared with the thread that runs it, so it is `Sync` and its chunks `Send`.
pub trait Reader: Sync {
    /// The kind of record (ultrasonic, e57, ...), as given to `ingest`.
    fn kind(&self) -> &str;
    /// The data table the reader writes (named in quarantine rows of rejected files).
    fn table(&self) -> &'static str;
    /// The format recognised in the file, e.g. `hcsr04-wide-csv`. Called before `read`.
    fn detect(&self, ctx: &SourceContext) -> Result<String, IngestError>;
    /// The span of records this file may share with files already archived; the driver then
    /// looks them up and passes them in [`SourceContext::prior`]. None: no such overlap.
    fn span(&self, _ctx: &SourceContext) -> Result<Option<Span>, IngestError> {
        Ok(None)
    }
    /// Streams the file's chunks. An `Err` item rejects the whole file.
    fn read<'a>(&'a self, ctx: &'a SourceContext) -> Result<Chunks<'a>, IngestError>;
    /// True for readers that decode for long before they need the file's sha256 (through
    /// [`SourceContext::sha256`]): the file is then hashed on another thread meanwhile.
    fn hashes_alongside(&self) -> bool {
        false
    }
}

/// The chunks of one file, in order.
pub type Chunks<'a> = Box<dyn Iterator<Item = Result<Chunk, IngestError>> + Send + 'a>;

/// What became of one file of an ingest command or pipeline run.
#[derive(Debug, Clone, Serialize)]
pub struct SourceReport {
    /// The pipeline source the file belongs to (none for `florarch ingest`).
    pub source: Option<String>,
    pub path: String,
    pub sha256: Option<String>,
    /// ingested, empty, rejected; or, with nothing written: skipped (content already in the
    /// archive), unchanged (same path, size and mtime as an ingested file), unsettled (still
    /// being written; left for the next run).
    pub status: String,
    pub format: Option<String>,
    pub rows: u64,
    pub quarantined: u64,
    pub error: Option<String>,
    /// For skipped and unchanged files: the archive version that recorded them, and as what.
    pub already_in: Option<String>,
    pub seconds: f64,
}

impl SourceReport {
    pub fn new(source: Option<&str>, path: &Path) -> Self {
        SourceReport {
            source: source.map(String::from),
            path: path.display().to_string(),
            sha256: None,
            status: "rejected".into(),
            format: None,
            rows: 0,
            quarantined: 0,
            error: None,
            already_in: None,
            seconds: 0.0,
        }
    }

    /// The file was read and something of it is committed (rows, quarantine or its rejection).
    pub fn writes(&self) -> bool {
        matches!(self.status.as_str(), "ingested" | "empty" | "rejected")
    }
}

/// What an ingest command did.
#[derive(Debug, Clone, Serialize)]
pub struct IngestReport {
    /// The archive version committed (none when every file was already in the archive).
    pub archive_version: Option<u64>,
    pub sources: Vec<SourceReport>,
    pub repaired: Vec<String>,
}

/// True when some file was rejected or some record quarantined (exit status 1).
pub fn has_rejections(sources: &[SourceReport]) -> bool {
    sources
        .iter()
        .any(|s| s.status == "rejected" || s.quarantined > 0)
}

impl IngestReport {
    pub fn has_rejections(&self) -> bool {
        has_rejections(&self.sources)
    }
}

/// Ingests `files` with `reader` into one archive commit.
pub async fn ingest_files(
    archive: &Archive,
    files: &[PathBuf],
    reader: &dyn Reader,
    opts: TxnOptions,
) -> archive::Result<IngestReport> {
    let mut txn = Txn::begin(archive, opts).await?;
    let mut reports = Vec::new();
    for file in files {
        reports.push(ingest_one(&mut txn, file, reader, None).await?);
    }
    finish_ingest(txn, reports).await
}

/// Commits what the files of a command wrote (nothing if every one was skipped).
pub async fn finish_ingest(
    txn: Txn<'_>,
    reports: Vec<SourceReport>,
) -> archive::Result<IngestReport> {
    let repaired = txn.repaired().to_vec();
    let wrote = reports.iter().any(SourceReport::writes) || !repaired.is_empty();
    let archive_version = if wrote {
        Some(txn.commit().await?.version)
    } else {
        None
    };
    Ok(IngestReport {
        archive_version,
        sources: reports,
        repaired,
    })
}

fn file_state(m: &std::fs::Metadata) -> (u64, Option<i64>) {
    let mtime = m
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_nanos() as i64);
    (m.len(), mtime)
}

/// A file's sha256 computed on a thread of its own, for readers that decode for long before
/// they need it ([`Reader::hashes_alongside`]).
#[derive(Debug, Default)]
pub struct PendingHash {
    result: std::sync::Mutex<Option<Result<(String, u64), String>>>,
    ready: std::sync::Condvar,
}

impl PendingHash {
    fn start(path: &Path) -> std::sync::Arc<PendingHash> {
        let pending = std::sync::Arc::new(PendingHash::default());
        let (p, path) = (pending.clone(), path.to_path_buf());
        std::thread::spawn(move || {
            let r = sha256_file(&path).map_err(|e| e.to_string());
            *p.result.lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            p.ready.notify_all();
        });
        pending
    }

    /// The hash if it is ready (not waiting).
    pub fn try_get(&self) -> Option<Result<(String, u64), String>> {
        self.result
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// The sha256 as a value known later (see `archive::datafile::LateString`).
    pub fn late(self: std::sync::Arc<Self>) -> crate::archive::datafile::LateString {
        std::sync::Arc::new(move |wait| {
            let r = if wait {
                Some(self.wait())
            } else {
                self.try_get()
            };
            r.map(|r| r.map(|h| h.0))
        })
    }

    /// Waits for the hash: (sha256, bytes).
    pub fn wait(&self) -> Result<(String, u64), String> {
        let mut r = self.result.lock().unwrap_or_else(|e| e.into_inner());
        while r.is_none() {
            r = self.ready.wait(r).unwrap_or_else(|e| e.into_inner());
        }
        r.clone().expect("set above")
    }
}

impl SourceContext {
    /// The file's sha256 (waiting for it if it is being computed alongside the read).
    pub fn sha256(&self) -> Result<String, IngestError> {
        match &self.pending_sha256 {
            Some(p) if self.sha256.is_empty() => p
                .wait()
                .map(|h| h.0)
                .map_err(|e| IngestError::new(&self.path, "file", format!("cannot hash: {e}"))),
            _ => Ok(self.sha256.clone()),
        }
    }
}

/// Reads one file into the transaction: hashed, skipped if its content is in the archive,
/// else read through its own stage and accepted, or rejected (nothing of it committed but its
/// `sources` row and a quarantine row with the reason). A file whose size or mtime changed
/// while it was read is still being written: nothing is kept and it is reported unsettled.
///
/// For readers that hash alongside, the read starts at once while another thread hashes; a
/// file found in the archive afterwards is then discarded (and one with the same path, size
/// and mtime as an archived file is skipped without reading).
pub async fn ingest_one(
    txn: &mut Txn<'_>,
    file: &Path,
    reader: &dyn Reader,
    source: Option<&str>,
) -> archive::Result<SourceReport> {
    let start = Instant::now();
    let path = crate::util::normalize_path(file);
    let mut report = SourceReport::new(source, &path);
    let shown = report.path.clone();
    let meta = std::fs::metadata(&path);
    let before = meta.as_ref().ok().map(file_state);
    let unreadable = |report: &mut SourceReport, e: String| {
        // Unreadable files have no content identity, so they are reported, not recorded.
        report.error = Some(format!("{shown}: cannot read: {e}"));
        report.seconds = start.elapsed().as_secs_f64();
    };
    match &meta {
        Ok(m) if m.is_file() => {}
        Ok(_) => {
            unreadable(&mut report, "not a regular file".into());
            return Ok(report);
        }
        Err(e) => {
            unreadable(&mut report, e.to_string());
            return Ok(report);
        }
    }
    let alongside = reader.hashes_alongside();
    let mut ctx = SourceContext {
        path: path.clone(),
        scratch: Some(txn.scratch_dir()),
        tables_dir: Some(txn.tables_dir()),
        ..Default::default()
    };
    let mut hashed = None;
    if alongside {
        if let Some(b) = before {
            let same = txn.known_sources().await?.by_path.get(&shown).cloned();
            if let Some(k) = same {
                if k.bytes == b.0 as i64 && k.mtime_ns.is_some() && k.mtime_ns == b.1 {
                    txn.note_skipped();
                    report.sha256 = Some(k.sha256.clone());
                    report.status = "skipped".into();
                    report.already_in = Some(format!(
                        "archive version {} as {} ({}; same path, size and mtime)",
                        k.archive_version, k.path, k.status
                    ));
                    report.seconds = start.elapsed().as_secs_f64();
                    return Ok(report);
                }
            }
        }
        ctx.pending_sha256 = Some(PendingHash::start(&path));
    } else {
        match sha256_file(&path) {
            Ok(h) => hashed = Some(h),
            Err(e) => {
                unreadable(&mut report, e.to_string());
                return Ok(report);
            }
        }
    }
    // Known content is skipped before reading; with the hash alongside, after.
    let skip = |report: &mut SourceReport, known: &archive::KnownSource| {
        report.status = "skipped".into();
        report.already_in = Some(format!(
            "archive version {} as {} ({})",
            known.archive_version, known.path, known.status
        ));
        report.seconds = start.elapsed().as_secs_f64();
    };
    if let Some((sha256, _)) = &hashed {
        report.sha256 = Some(sha256.clone());
        if let Some(known) = txn.known_source(sha256).await? {
            txn.note_skipped();
            skip(&mut report, &known);
            return Ok(report);
        }
        ctx.sha256 = sha256.clone();
    }
    // Only where the archive holds records of this kind can the file repeat some: the span
    // (a pass over the file) is worked out only then.
    if reader.table() == "sensor_readings" {
        if let Some(plan) = earlier_files(txn, reader.kind()).await? {
            match reader.span(&ctx) {
                Ok(Some(span)) => {
                    ctx.prior = std::sync::Arc::new(prior_records(plan, &span).await?)
                }
                Ok(None) => {}
                // The read below reports the file's error with its place.
                Err(_) => {}
            }
        }
    }
    let mut record = SourceRecord::ingesting(
        &ctx.sha256,
        shown.clone(),
        before.map_or(0, |b| b.0),
        before.and_then(|b| b.1),
        "unknown",
        reader.kind(),
    );
    let mut stage = txn.stage();
    let result = run_reader(txn, &mut stage, reader, &ctx, &mut record).await;
    report.format = Some(record.format.clone());
    if let Some(pending) = &ctx.pending_sha256 {
        match pending.wait() {
            Ok((sha256, bytes)) => {
                report.sha256 = Some(sha256.clone());
                if let Some(known) = txn.known_source(&sha256).await? {
                    txn.discard(stage);
                    txn.note_skipped();
                    skip(&mut report, &known);
                    return Ok(report);
                }
                ctx.sha256 = sha256.clone();
                record.sha256 = sha256;
                record.bytes = bytes;
            }
            Err(e) => {
                txn.discard(stage);
                unreadable(&mut report, e);
                return Ok(report);
            }
        }
    }
    let bytes = hashed.as_ref().map_or(record.bytes, |h| h.1);
    record.bytes = bytes;
    let after = std::fs::metadata(&path).ok().map(|m| file_state(&m));
    if after != before || after.map(|a| a.0) != Some(bytes) {
        txn.discard(stage);
        report.status = "unsettled".into();
        report.error = Some(
            "the file changed while it was read (still being written?); left for the next run"
                .into(),
        );
        report.seconds = start.elapsed().as_secs_f64();
        return Ok(report);
    }
    match result {
        Ok(()) => {
            if stage.total_rows() == 0 {
                record.outcome = SourceOutcome::Empty;
            }
            txn.accept(stage, record).await?;
            let accepted = txn.last_source().expect("accept pushed a source");
            report.status = accepted.outcome.as_str().into();
            report.rows = accepted.rows;
            report.quarantined = accepted.quarantined;
        }
        Err(ReadFailure::Input(e)) => {
            record.error = Some(e.to_string());
            report.error = Some(e.to_string());
            let table = reader.table();
            let mut q = quarantine::Buffer::new(&ctx, txn.run_id());
            q.push(Rejected {
                line: None,
                byte_offset: None,
                locator: Some(e.place.clone()),
                reason: format!("file rejected: {}", e.message),
                raw: None,
                table,
            })?;
            let batch = q.finish()?;
            txn.reject(stage, record, batch).await?;
        }
        Err(ReadFailure::Archive(e)) => return Err(e),
    }
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}

/// The files of `sensor_readings` in the partition of `kind`, as this transaction sees them
/// (files accepted earlier in it included, so both halves of a split file in one run are
/// compared too); None if there are none.
async fn earlier_files(
    txn: &mut Txn<'_>,
    kind: &str,
) -> archive::Result<Option<archive::snapshot::TableFiles>> {
    txn.flush_tables().await?;
    let mut plan = txn.scan_plan("sensor_readings").await?;
    let partition = std::ffi::OsString::from(format!("kind={kind}"));
    plan.files.retain(|f| {
        f.components()
            .any(|c| c.as_os_str() == partition.as_os_str())
    });
    Ok((!plan.files.is_empty()).then_some(plan))
}

/// The archived readings of a span in the files of `plan`.
async fn prior_records(
    plan: archive::snapshot::TableFiles,
    span: &Span,
) -> archive::Result<std::collections::HashSet<(String, i64, u64)>> {
    use polars::prelude::*;
    let span = span.clone();
    crate::query::off_runtime("looking up earlier readings", || {
        let df = crate::query::lazy_table(&plan)
            .map_err(|e| e.to_string())?
            .filter(
                col("device_id")
                    .eq(lit(span.device_id.clone()))
                    .and(col("kind").eq(lit(span.kind.clone())))
                    .and(col("ts_ns").gt_eq(lit(span.from_ns)))
                    .and(col("ts_ns").lt_eq(lit(span.to_ns))),
            )
            .select([col("sensor_id"), col("ts_ns"), col("raw_value")])
            .collect()
            .map_err(|e| e.to_string())?;
        let ids = df
            .column("sensor_id")
            .and_then(|c| c.str().cloned())
            .map_err(|e| e.to_string())?;
        let ts = df
            .column("ts_ns")
            .and_then(|c| c.i64().cloned())
            .map_err(|e| e.to_string())?;
        let raw = df
            .column("raw_value")
            .and_then(|c| c.f64().cloned())
            .map_err(|e| e.to_string())?;
        Ok(ids
            .iter()
            .zip(ts.iter())
            .zip(raw.iter())
            .filter_map(|((i, t), r)| {
                Some((i?.to_string(), t?, r.map(f64::to_bits).unwrap_or(u64::MAX)))
            })
            .collect())
    })
}

enum ReadFailure {
    Input(IngestError),
    Archive(archive::ArchiveError),
}

async fn run_reader(
    txn: &mut Txn<'_>,
    stage: &mut archive::Stage,
    reader: &dyn Reader,
    ctx: &SourceContext,
    record: &mut SourceRecord,
) -> Result<(), ReadFailure> {
    record.format = reader.detect(ctx).map_err(ReadFailure::Input)?;
    let chunks = reader.read(ctx).map_err(ReadFailure::Input)?;
    let handle = tokio::runtime::Handle::current();
    if handle.runtime_flavor() != tokio::runtime::RuntimeFlavor::MultiThread {
        return consume(txn, stage, ctx, chunks).await;
    }
    // Parse on a thread of its own while this one encodes and writes: two cores, two stages.
    let (tx, rx) = std::sync::mpsc::sync_channel::<Result<Chunk, IngestError>>(4);
    tokio::task::block_in_place(|| {
        std::thread::scope(|s| {
            s.spawn(move || {
                for c in chunks {
                    if tx.send(c).is_err() {
                        break; // the writer stopped: nothing more is wanted
                    }
                }
            });
            let result = handle.block_on(consume(txn, stage, ctx, Box::new(rx.iter())));
            drop(rx);
            result
        })
    })
}

/// Writes a file's chunks: rows to their tables, rejected records to quarantine.
async fn consume(
    txn: &mut Txn<'_>,
    stage: &mut archive::Stage,
    ctx: &SourceContext,
    chunks: impl Iterator<Item = Result<Chunk, IngestError>>,
) -> Result<(), ReadFailure> {
    let mut rejected = quarantine::Buffer::new(ctx, txn.run_id());
    for chunk in chunks {
        match chunk.map_err(ReadFailure::Input)? {
            Chunk::Rows { table, batch } => txn
                .write(stage, table, batch)
                .await
                .map_err(ReadFailure::Archive)?,
            Chunk::File { table, file } => txn.add_file(stage, table, file),
            Chunk::Group {
                table,
                group,
                columns,
            } => txn
                .write_group(stage, table, group, columns)
                .map_err(ReadFailure::Archive)?,
            Chunk::Rejected(r) => {
                if let Some(batch) = rejected.push(r).map_err(ReadFailure::Archive)? {
                    txn.write(stage, "quarantine", batch)
                        .await
                        .map_err(ReadFailure::Archive)?;
                }
            }
        }
    }
    if let Some(batch) = rejected.finish().map_err(ReadFailure::Archive)? {
        txn.write(stage, "quarantine", batch)
            .await
            .map_err(ReadFailure::Archive)?;
    }
    Ok(())
}
