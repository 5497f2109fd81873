//! The one ingest driver: every kind of source — a file of any [`Reader`], a sequence folder
//! of any [`FrameReader`] — is hashed, skipped when its content is archived, left when it is
//! still being written, read through a stage of its own, and accepted or rejected with a
//! quarantine row; the caller commits the transaction once.

use super::frames::{self, FrameReader};
use super::report::{IngestReport, SourceReport, SourceStatus};
use super::sources::{accept, query_prior, Checks};
use super::{
    file_state, quarantine, Chunk, IngestError, PendingHash, Reader, Rejected, SourceContext,
};
use crate::archive::datafile::SourceSha;
use crate::archive::{self, Archive, SourceRecord, Txn, TxnOptions};
use crate::schema::tables;
use crate::util::sha256_file;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tracing::Instrument;

/// A reader of either shape.
pub enum AnyReader {
    /// One file at a time.
    File(Box<dyn Reader>),
    /// A folder of frames, each frame a source.
    Frames(Box<dyn FrameReader>),
}

impl AnyReader {
    /// The data table the reader writes (named in quarantine rows and reports).
    pub fn table(&self) -> &'static str {
        match self {
            AnyReader::File(r) => r.table(),
            AnyReader::Frames(r) => r.table(),
        }
    }
}

/// One source to ingest: a file or a sequence folder, with its reader (or the reason there
/// is none: a sequence's force log missing, say — the input is then rejected alone).
pub struct Input {
    /// The pipeline source it belongs to (none for `florarch ingest`).
    pub source: Option<String>,
    pub path: PathBuf,
    pub reader: Result<AnyReader, IngestError>,
    /// The table named in the report when there is no reader.
    pub table: &'static str,
}

/// Ingests `inputs` into one archive commit (none when nothing was new). A commit that lost
/// a race to another writer is run again from the start, up to a bound (see
/// [`archive::retryable`]).
pub async fn ingest_inputs(
    archive: &Archive,
    inputs: &[Input],
    checks: Checks,
    opts: TxnOptions,
) -> archive::Result<IngestReport> {
    let mut attempt = 0;
    loop {
        match ingest_once(archive, inputs, checks, opts.clone()).await {
            Err(e) if attempt < archive::CONFLICT_RETRIES && archive::retryable(archive, &e) => {
                attempt += 1;
                tracing::warn!(
                    "{e}; running again ({attempt} of {})",
                    archive::CONFLICT_RETRIES
                );
            }
            done => return done,
        }
    }
}

async fn ingest_once(
    archive: &Archive,
    inputs: &[Input],
    checks: Checks,
    opts: TxnOptions,
) -> archive::Result<IngestReport> {
    let mut txn = Txn::begin(archive, opts).await?;
    let mut reports = Vec::new();
    for input in inputs {
        reports.extend(ingest_input(&mut txn, input, checks).await?);
    }
    finish_ingest(txn, reports).await
}

/// Ingests one input into the transaction: the reports of its sources (a file's one, or a
/// sequence's frames and companion files).
pub async fn ingest_input(
    txn: &mut Txn<'_>,
    input: &Input,
    checks: Checks,
) -> archive::Result<Vec<SourceReport>> {
    let source = input.source.as_deref();
    match &input.reader {
        Err(e) => {
            let mut r = SourceReport::new(
                source,
                &crate::util::normalize_path(&input.path),
                input.table,
            );
            r.error = Some(e.to_string());
            Ok(vec![r])
        }
        Ok(AnyReader::File(reader)) => {
            let path = crate::util::normalize_path(&input.path);
            let mut r = SourceReport::new(source, &path, reader.table());
            if let Some(settle) = checks.settle_seconds {
                if super::sources::skip_by_stat(txn, &mut r, None, settle).await? {
                    return Ok(vec![r]);
                }
            }
            Ok(vec![ingest_one(txn, &path, reader.as_ref(), source).await?])
        }
        Ok(AnyReader::Frames(reader)) => {
            frames::ingest_sequence(txn, &input.path, reader.as_ref(), source, checks).await
        }
    }
}

/// Commits what the sources of a command wrote (nothing if every one was skipped).
pub async fn finish_ingest(
    txn: Txn<'_>,
    reports: Vec<SourceReport>,
) -> archive::Result<IngestReport> {
    let repaired = txn.repaired().to_vec();
    let archive_version = if txn.has_writes() {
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
    let mut report = SourceReport::new(source, &path, reader.table());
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
        ..Default::default()
    };
    let mut hashed = None;
    if alongside {
        if let Some(b) = before {
            let same = txn.known_sources().await?.by_path.get(&shown).cloned();
            if let Some(k) = same {
                if k.bytes == b.0 as i64 && k.mtime_ns.is_some() && k.mtime_ns == b.1 {
                    txn.note_skipped();
                    report.skipped(&k, "; same path, size and mtime");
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
        report.skipped(known, "");
        report.seconds = start.elapsed().as_secs_f64();
    };
    // A copy is recorded under its own path, so that it is not read again.
    let copy = |sha256: &str, bytes: u64| {
        SourceRecord::ingesting(
            sha256,
            shown.clone(),
            bytes,
            before.and_then(|b| b.1),
            "copy",
            reader.kind(),
        )
    };
    if let Some((sha256, bytes)) = &hashed {
        report.sha256 = Some(sha256.clone());
        if let Some(known) = txn.known_source(sha256).await? {
            txn.note_copy(copy(sha256, *bytes)).await?;
            skip(&mut report, &known);
            return Ok(report);
        }
        ctx.sha256 = sha256.clone();
    }
    // Only where the archive holds records of this kind can the file repeat some: the
    // reader's query (a pass over the file for its time span) is worked out only then.
    if let Some(partition) = reader.overlap() {
        let (column, value) = partition;
        let seen = txn
            .files_seen(reader.table(), Some((column, &value)))
            .instrument(tracing::debug_span!("files_seen"))
            .await?;
        if !seen.plan.files.is_empty() {
            match reader.prior(&ctx) {
                Ok(Some(q)) => {
                    let plan = match q.within {
                        Some(within) => seen.within(within),
                        None => seen.plan,
                    };
                    if !plan.files.is_empty() {
                        let rows = query_prior(plan, q)
                            .instrument(tracing::debug_span!("prior_rows"))
                            .await?;
                        ctx.prior_rows = Some(std::sync::Arc::new(rows))
                    }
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
    let result = run_reader(txn, &mut stage, reader, &ctx, &mut record)
        .instrument(tracing::debug_span!("read"))
        .await;
    report.format = Some(record.format.clone());
    if let Some(pending) = &ctx.pending_sha256 {
        match pending.wait() {
            Ok((sha256, bytes)) => {
                report.sha256 = Some(sha256.clone());
                if let Some(known) = txn.known_source(&sha256).await? {
                    txn.discard(stage);
                    txn.note_copy(copy(&sha256, bytes)).await?;
                    skip(&mut report, &known);
                    return Ok(report);
                }
                ctx.sha256 = sha256.clone();
                record.sha256 = sha256;
                record.bytes = bytes;
            }
            Err(e) => {
                txn.discard(stage);
                unreadable(&mut report, e.to_string());
                return Ok(report);
            }
        }
    }
    let bytes = hashed.as_ref().map_or(record.bytes, |h| h.1);
    record.bytes = bytes;
    let after = std::fs::metadata(&path).ok().map(|m| file_state(&m));
    if after != before || after.map(|a| a.0) != Some(bytes) {
        txn.discard(stage);
        report.status = SourceStatus::Unsettled;
        report.error = Some(
            "the file changed while it was read (still being written?); left for the next run"
                .into(),
        );
        report.seconds = start.elapsed().as_secs_f64();
        return Ok(report);
    }
    match result {
        Ok(()) => accept(txn, stage, record, &mut report).await?,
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
            report.quarantined = 1;
        }
        Err(ReadFailure::Archive(e)) => return Err(e),
    }
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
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
    // Lineage of the rows handed over as groups: the source's hash, known or being computed.
    let source = match &ctx.pending_sha256 {
        Some(p) if ctx.sha256.is_empty() => SourceSha::Pending(p.clone().late()),
        _ => SourceSha::Known(ctx.sha256.clone()),
    };
    for chunk in chunks {
        match chunk.map_err(ReadFailure::Input)? {
            Chunk::Rows { table, batch } => txn
                .write(stage, table, batch)
                .await
                .map_err(ReadFailure::Archive)?,
            Chunk::Points {
                table,
                partition,
                points,
            } => {
                // Rows name their source: a hash computed alongside the decode is needed now.
                let sha = ctx.sha256().map_err(ReadFailure::Input)?;
                txn.write_points(stage, table, &partition, &sha, points)
                    .map_err(ReadFailure::Archive)?
            }
            Chunk::Group { table, group } => txn
                .write_group(stage, table, group.with_source(&source))
                .map_err(ReadFailure::Archive)?,
            Chunk::Rejected(r) => {
                if let Some(batch) = rejected.push(r).map_err(ReadFailure::Archive)? {
                    txn.write(stage, tables::QUARANTINE, batch)
                        .await
                        .map_err(ReadFailure::Archive)?;
                }
            }
        }
    }
    if let Some(batch) = rejected.finish().map_err(ReadFailure::Archive)? {
        txn.write(stage, tables::QUARANTINE, batch)
            .await
            .map_err(ReadFailure::Archive)?;
    }
    Ok(())
}
