//! `florarch run`: decide which files are new, ingest them in one commit, report.

use super::config::{FromPath, Pipeline, ReaderSpec, SourceSpec};
use crate::archive::lineage;
use crate::archive::{self, Archive, AsOf, Txn, TxnOptions};
use crate::ingest::driver;
use crate::ingest::markers::MarkerReader;
use crate::ingest::pointcloud::{PointCloudOptions, PointCloudReader};
use crate::ingest::sources::{self, Checks};
use crate::ingest::stems::{StemOptions, StemReader};
use crate::ingest::{self, sensors, AnyReader, IngestError, Input, SourceReport, SourceStatus};
use crate::schema::{tables, SchemaSet};
use crate::util::sha256_file;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tracing::Instrument;

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub dry_run: bool,
    /// Overrides the pipeline's `settle_seconds`.
    pub settle_seconds: Option<f64>,
    pub txn: TxnOptions,
    /// Draw a progress bar (on a terminal); plain log lines otherwise.
    pub progress_bar: bool,
}

/// What a run did (or, with `--dry-run`, would do).
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    pub pipeline: String,
    pub archive: String,
    pub dry_run: bool,
    /// The archive version committed; none when nothing was new.
    pub archive_version: Option<u64>,
    pub sources: Vec<SourceReport>,
    /// Derivations run because their inputs changed.
    pub derived: Vec<crate::derive::DeriveReport>,
    /// Derivations with nothing to read yet (a site the pipeline names, not scanned yet).
    pub skipped_derivations: Vec<String>,
    pub repaired: Vec<String>,
    /// What left the drop folder once committed (`move_archived_to`), and what could not.
    pub moves: super::MoveReport,
    /// The morning report written after the run (`report`), or why it could not be.
    pub page: Option<PageReport>,
    pub seconds: f64,
}

/// The morning report a run wrote.
#[derive(Debug, Clone, Serialize)]
pub struct PageReport {
    pub path: String,
    /// Its size; none when it could not be written.
    pub bytes: Option<u64>,
    pub error: Option<String>,
}

impl RunReport {
    /// 1 when some file was rejected, some record quarantined, some archived file could
    /// not be moved or the report could not be written, else 0.
    pub fn has_rejections(&self) -> bool {
        ingest::has_rejections(&self.sources)
            || !self.moves.not_moved.is_empty()
            || self.page.as_ref().is_some_and(|p| p.error.is_some())
    }
}

/// Every input the pipeline's globs match (files, or sequence folders for frame readers),
/// with the index of its source; sorted per source, each path once (under the first source
/// that matches it). A path the walk cannot read (a folder without permission) is an input
/// of its own, rejected with the reason.
pub fn plan_files(p: &Pipeline) -> Vec<(usize, Result<PlannedFile, glob::GlobError>)> {
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    for (i, s) in p.sources.iter().enumerate() {
        // The pattern was checked when the pipeline was loaded.
        let Ok(entries) = glob::glob(&s.pattern.glob) else {
            continue;
        };
        let mut files = Vec::new();
        for e in entries {
            match e {
                Ok(path) => {
                    // One stat a file: a drop folder keeps every night's files, and the
                    // run decides most of them by this alone (see `sources::precheck_with`).
                    let Ok(meta) = std::fs::metadata(&path) else {
                        continue;
                    };
                    let kind_ok = if s.pattern.folders {
                        meta.is_dir()
                    } else {
                        meta.is_file()
                    };
                    if kind_ok && seen.insert(path.clone()) {
                        files.push(Ok(PlannedFile { path, meta }));
                    }
                }
                Err(e) => files.push(Err(e)),
            }
        }
        files.sort_by(|a, b| match (a, b) {
            (Ok(a), Ok(b)) => a.path.cmp(&b.path),
            (Ok(_), Err(_)) => std::cmp::Ordering::Less,
            (Err(_), Ok(_)) => std::cmp::Ordering::Greater,
            (Err(a), Err(b)) => a.path().cmp(b.path()),
        });
        out.extend(files.into_iter().map(|f| (i, f)));
    }
    out
}

/// A path a source's glob matched, and its metadata when it was matched.
#[derive(Debug)]
pub struct PlannedFile {
    pub path: PathBuf,
    pub meta: std::fs::Metadata,
}

/// The input of a planned file (or of a glob error, rejected alone, naming its folder).
fn planned_input(
    p: &Pipeline,
    i: usize,
    f: &Result<PlannedFile, glob::GlobError>,
    schemas: &SchemaSet,
) -> Input {
    match f {
        Ok(f) => input(&p.sources[i], &f.path, schemas),
        Err(e) => Input {
            source: Some(p.sources[i].name.clone()),
            path: e.path().to_path_buf(),
            reader: Err(IngestError::new(e.path(), "folder", e.error().to_string())),
            table: p.sources[i].reader.table(),
        },
    }
}

/// The ingest input of one matched path: its reader with the options of its source and the
/// values of the glob's placeholders (an unusable value, or a sequence's missing force log,
/// makes the input rejected alone, named by its path).
pub fn input(spec: &SourceSpec, path: &Path, schemas: &SchemaSet) -> Input {
    Input {
        source: Some(spec.name.clone()),
        path: path.to_path_buf(),
        reader: reader(spec, path, schemas),
        table: spec.reader.table(),
    }
}

/// A sequence's file (force log, frame times, baseline) that cannot be read, named with the
/// sequence folder it belongs to.
fn in_folder(dir: &Path, e: IngestError) -> IngestError {
    IngestError::new(dir, "sequence folder", e.to_string())
}

fn reader(spec: &SourceSpec, path: &Path, schemas: &SchemaSet) -> Result<AnyReader, IngestError> {
    let captures = spec.pattern.captures(path).ok_or_else(|| {
        IngestError::new(
            path,
            "path",
            format!("does not match the glob {}", spec.glob),
        )
    })?;
    let value = |key: &str, fixed: &FromPath<String>| -> Result<String, IngestError> {
        match fixed {
            FromPath::Fixed(v) => Ok(v.clone()),
            FromPath::Placeholder => {
                let v = captures.get(key).cloned().unwrap_or_default();
                crate::util::check_partition_name(&v)
                    .map_err(|e| IngestError::new(path, "path", format!("{{{key}}}: {e}")))?;
                Ok(v)
            }
        }
    };
    Ok(match &spec.reader {
        ReaderSpec::Sensors(opts) => AnyReader::File(
            sensors::reader_for(opts.clone())
                .map_err(|e| IngestError::new(path, "options", e.to_string()))?,
        ),
        ReaderSpec::PointCloud {
            format,
            site,
            timestep,
            captured_at_ns,
            threads,
        } => {
            let timestep = match timestep {
                FromPath::Fixed(t) => *t,
                FromPath::Placeholder => {
                    let text = captures.get("timestep").cloned().unwrap_or_default();
                    text.parse().map_err(|_| {
                        IngestError::new(
                            path,
                            "path",
                            format!("{{timestep}} is '{text}', not a timestep (an integer)"),
                        )
                    })?
                }
            };
            let opts = PointCloudOptions {
                site: value("site", site)?,
                timestep,
                captured_at_ns: *captured_at_ns,
                threads: *threads,
            };
            AnyReader::File(Box::new(PointCloudReader::new(*format, opts, schemas)))
        }
        ReaderSpec::Markers { sequence, opts } => {
            let mut opts = opts.clone();
            opts.sequence = value("sequence", sequence)?;
            opts.force_log = opts.force_log.map(|f| path.join(f));
            opts.frame_times = opts.frame_times.map(|f| path.join(f));
            AnyReader::Frames(Box::new(
                MarkerReader::open(opts, schemas).map_err(|e| in_folder(path, e))?,
            ))
        }
        ReaderSpec::Stems {
            plant,
            baseline,
            threads,
        } => {
            let opts = StemOptions {
                plant: value("plant", plant)?,
                baseline: path.join(baseline),
                threads: *threads,
            };
            AnyReader::Frames(Box::new(
                StemReader::open(&opts, schemas).map_err(|e| in_folder(path, e))?,
            ))
        }
        ReaderSpec::Growth => AnyReader::File(Box::new(
            crate::ingest::growth_events::GrowthLogReader::new(schemas)
                .map_err(|e| IngestError::new(path, "schemas", e.to_string()))?,
        )),
    })
}

struct Progress {
    bar: Option<indicatif::ProgressBar>,
    /// Files unchanged since an earlier run: counted, not listed (a drop folder keeps
    /// every night's files).
    unchanged: std::cell::Cell<usize>,
}

impl Progress {
    fn new(total: usize, bar: bool) -> Progress {
        let bar = bar.then(|| {
            let b = indicatif::ProgressBar::new(total as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} files {elapsed} {wide_msg}",
                )
                .expect("template is valid"),
            );
            b
        });
        Progress {
            bar,
            unchanged: Default::default(),
        }
    }

    fn file_done(&self, r: &SourceReport) {
        let name = r.source.as_deref().unwrap_or("-");
        match &self.bar {
            Some(b) => {
                b.set_message(format!("[{name}] {}: {}", r.path, r.status));
                b.inc(1);
            }
            None if r.status == SourceStatus::Unchanged => {
                self.unchanged.set(self.unchanged.get() + 1)
            }
            None => eprintln!(
                "florarch: [{name}] {}: {} ({} rows, {} quarantined, {:.2} s)",
                r.path, r.status, r.rows, r.quarantined, r.seconds
            ),
        }
    }

    fn finish(&self) {
        match &self.bar {
            Some(b) => b.finish_and_clear(),
            None if self.unchanged.get() > 0 => {
                eprintln!("florarch: {} files unchanged", self.unchanged.get())
            }
            None => {}
        }
    }
}

/// Why a pipeline run stopped (inputs it rejected are in its report, not here).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Archive(#[from] archive::ArchiveError),
    #[error(transparent)]
    Derive(#[from] crate::derive::DeriveError),
}

/// The archive a pipeline runs into, at `dir`: opened, or created when it does not exist yet
/// (unless `dry_run`, which changes nothing).
pub async fn open_archive(
    dir: &std::path::Path,
    dry_run: bool,
    command_line: &str,
) -> Result<Archive, archive::ArchiveError> {
    match Archive::open(dir) {
        Err(archive::ArchiveError::NotAnArchive(_)) if !dir.exists() && !dry_run => {
            Ok(Archive::init(dir, command_line).await?.0)
        }
        opened => opened,
    }
}

/// Runs the pipeline over `archive` (one archive commit), or plans it with `dry_run`.
pub async fn run(archive: &Archive, p: &Pipeline, opts: RunOptions) -> Result<RunReport, RunError> {
    let start = Instant::now();
    // The globs are walked (a stat a file) on a thread of their own while the transaction
    // starts and loads what the archive knows of its sources: a drop folder that keeps every
    // night's files then adds little to a run's time.
    let pipeline = p.clone();
    let mut plan = Plan {
        walking: Some(tokio::task::spawn_blocking(move || {
            tracing::debug_span!("plan_files").in_scope(|| plan_files(&pipeline))
        })),
        files: Vec::new(),
    };
    let settle = opts.settle_seconds.unwrap_or(p.settle_seconds);
    let mut report = RunReport {
        pipeline: p.file.display().to_string(),
        archive: archive.name(),
        dry_run: opts.dry_run,
        archive_version: None,
        sources: Vec::new(),
        derived: Vec::new(),
        skipped_derivations: Vec::new(),
        repaired: Vec::new(),
        moves: Default::default(),
        page: None,
        seconds: 0.0,
    };
    if opts.dry_run {
        let files = plan.files().await;
        let progress = Progress::new(files.len(), opts.progress_bar);
        let snapshot = archive.snapshot(&AsOf::Head)?;
        let sources = snapshot.table(tables::SOURCES).await?;
        let known =
            lineage::known_sources(&sources.table, &archive.table_path(tables::SOURCES)).await?;
        for (i, f) in files {
            for r in plan_input(&planned_input(p, *i, f, archive.schemas()), &known, settle) {
                progress.file_done(&r);
                report.sources.push(r);
            }
        }
        progress.finish();
        report.seconds = start.elapsed().as_secs_f64();
        return Ok(report);
    }

    // A commit that lost a race to another writer is run again from the start, up to a bound
    // (see `archive::retryable`); the globs are not walked again.
    let mut attempt = 0;
    loop {
        let done = commit_run(archive, p, &opts, &mut plan, report.clone(), start).await;
        match done {
            Err(RunError::Archive(e))
                if attempt < archive::CONFLICT_RETRIES && archive::retryable(archive, &e) =>
            {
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

type Planned = Vec<(usize, Result<PlannedFile, glob::GlobError>)>;

/// A run's planned files: walked on a thread of their own, awaited when first needed.
struct Plan {
    walking: Option<tokio::task::JoinHandle<Planned>>,
    files: Planned,
}

impl Plan {
    /// The files, once the walk is done (its panic, if it panicked).
    async fn files(&mut self) -> &Planned {
        if let Some(walking) = self.walking.take() {
            self.files = match walking.await {
                Ok(files) => files,
                Err(e) => std::panic::resume_unwind(e.into_panic()),
            };
        }
        &self.files
    }
}

/// One attempt of a run's commit: the files planned (awaited once the transaction has
/// started and loaded `sources`), decided and ingested, the derivations, the commit.
async fn commit_run(
    archive: &Archive,
    p: &Pipeline,
    opts: &RunOptions,
    plan: &mut Plan,
    mut report: RunReport,
    start: Instant,
) -> Result<RunReport, RunError> {
    let settle = opts.settle_seconds.unwrap_or(p.settle_seconds);
    let mut txn = Txn::begin(archive, opts.txn.clone())
        .instrument(tracing::debug_span!("begin"))
        .await?;
    txn.known_sources().await?;
    let files = plan.files().await;
    let progress = Progress::new(files.len(), opts.progress_bar);
    let checks = Checks {
        settle_seconds: Some(settle),
    };
    // What may leave the drop folder once this commit is in (`move_archived_to`).
    let mut to_move = Vec::new();
    let mut movable = |path: &Path, folder: bool, reports: &[SourceReport]| {
        if p.move_archived_to.is_some() {
            to_move.extend(super::moving::candidate(path, folder, reports));
        }
    };
    for (i, f) in files {
        // A file the archive has with the same size and mtime, or one still being written:
        // decided by its planned stat, without a reader or a span.
        if let (Ok(planned), false) = (f, p.sources[*i].pattern.folders) {
            let path = crate::util::normalize_path(&planned.path);
            let spec = &p.sources[*i];
            let mut r = SourceReport::new(Some(&spec.name), &path, spec.reader.table());
            if sources::skip_by_stat(&mut txn, &mut r, Some(&planned.meta), settle).await? {
                progress.file_done(&r);
                movable(&path, false, std::slice::from_ref(&r));
                report.sources.push(r);
                continue;
            }
        }
        if let (Ok(planned), true) = (f, p.sources[*i].pattern.folders) {
            if let Some(frames) =
                unchanged_sequence(&mut txn, &p.sources[*i], &planned.path, settle).await?
            {
                movable(&planned.path, true, &frames);
                for r in frames {
                    progress.file_done(&r);
                    report.sources.push(r);
                }
                continue;
            }
        }
        let input = planned_input(p, *i, f, archive.schemas());
        let span = tracing::debug_span!("input", path = %input.path.display());
        let reports = driver::ingest_input(&mut txn, &input, checks)
            .instrument(span)
            .await?;
        if f.is_ok() {
            movable(&input.path, p.sources[*i].pattern.folders, &reports);
        }
        for r in reports {
            progress.file_done(&r);
            report.sources.push(r);
        }
    }
    progress.finish();
    // Derivations whose input tables this run changed, reading them as the run leaves them.
    let changed: std::collections::BTreeSet<&str> = report
        .sources
        .iter()
        .filter(|s| s.rows > 0)
        .map(|s| s.table)
        .collect();
    for d in &p.derive {
        if d.inputs().iter().any(|t| changed.contains(t)) {
            match d.run(&mut txn).await {
                Ok(r) => report.derived.push(r),
                // The first nights of a recording: the other sources still commit.
                Err(crate::derive::DeriveError::Growth(
                    crate::derive::growth::GrowthError::UnknownSite { site, .. },
                )) => report
                    .skipped_derivations
                    .push(format!("growth of site {site}: no scans of it yet")),
                Err(e) => return Err(e.into()),
            }
        }
    }
    report.repaired = txn.repaired().to_vec();
    if txn.has_writes() {
        report.archive_version = Some(txn.version());
        report.seconds = start.elapsed().as_secs_f64();
        // Stored without the files that were unchanged (a count instead): a drop folder
        // keeps every night's files, and the runs table should not grow with it (nor the
        // time spent serialising them).
        let all = std::mem::take(&mut report.sources);
        report.sources = all
            .iter()
            .filter(|s| s.status != SourceStatus::Unchanged)
            .cloned()
            .collect();
        let mut stored = serde_json::to_value(&report).expect("reports serialise");
        stored["unchanged_files"] = serde_json::json!(all.len() - report.sources.len());
        report.sources = all;
        let json = stored.to_string();
        txn.set_report(Some(report.pipeline.clone()), json);
        txn.commit()
            .instrument(tracing::debug_span!("txn_commit"))
            .await?;
    } else {
        drop(txn);
    }
    // Only once the commit is in: a run killed before leaves every file in place.
    report.moves = super::moving::move_archived(p, &to_move);
    // After the commit: a page that cannot be written is reported, and undoes nothing.
    if let Some(pattern) = &p.report {
        report.page = Some(write_page(archive, pattern).await);
    }
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}

/// The morning report of the archive's newest version, at `pattern` with `{date}` today's
/// UTC date.
async fn write_page(archive: &Archive, pattern: &Path) -> PageReport {
    let date = chrono::Utc::now().format("%Y-%m-%d").to_string();
    let path = PathBuf::from(pattern.to_string_lossy().replace("{date}", &date));
    let written = match archive.snapshot(&AsOf::Head) {
        Ok(snapshot) => {
            let opts = crate::report::ReportOptions { days: 7 };
            crate::report::report(&snapshot, &archive.name(), &opts, &path)
                .await
                .map_err(|e| e.to_string())
        }
        Err(e) => Err(e.to_string()),
    };
    PageReport {
        path: path.display().to_string(),
        bytes: written.as_ref().ok().map(|m| m.bytes),
        error: written.err(),
    }
}

/// The frames of sequence folder `dir`, reported unchanged, when they and the companion files
/// its reader reads (force log, frame times, baseline) all have the path, size and mtime of
/// archived sources: decided without opening the reader, which reads and hashes the force log
/// (a drop folder keeps every load test). None when anything in it is new, changed, unsettled
/// or unreadable: the reader then decides and reports as always.
async fn unchanged_sequence(
    txn: &mut Txn<'_>,
    spec: &SourceSpec,
    dir: &Path,
    settle: f64,
) -> archive::Result<Option<Vec<SourceReport>>> {
    let companions = spec.reader.companion_paths(dir);
    let Ok(listing) = ingest::frames::frame_files(dir, &companions) else {
        return Ok(None);
    };
    if listing.frames.is_empty() || !listing.not_frames.is_empty() {
        return Ok(None);
    }
    let known = txn.known_sources().await?;
    let archived = |path: &Path| {
        let path = crate::util::normalize_path(path);
        let mut r = SourceReport::new(Some(&spec.name), &path, spec.reader.table());
        let meta = std::fs::metadata(&path).ok()?;
        (sources::precheck_with(&meta, known, settle, &mut r)
            && r.status == SourceStatus::Unchanged)
            .then_some(r)
    };
    if !companions.iter().all(|c| archived(c).is_some()) {
        return Ok(None);
    }
    let Some(frames) = listing
        .frames
        .iter()
        .map(|(_, path)| archived(path))
        .collect::<Option<Vec<_>>>()
    else {
        return Ok(None);
    };
    for _ in &frames {
        txn.note_skipped();
    }
    Ok(Some(frames))
}

/// What a run would do with one input (`--dry-run`): per file, or per frame of a sequence.
fn plan_input(input: &Input, known: &lineage::KnownSources, settle: f64) -> Vec<SourceReport> {
    let source = input.source.as_deref();
    let paths: Vec<PathBuf> = match &input.reader {
        Err(e) => {
            let mut r = SourceReport::new(source, &input.path, input.table);
            r.error = Some(e.to_string());
            return vec![r];
        }
        Ok(AnyReader::File(_)) => vec![input.path.clone()],
        Ok(AnyReader::Frames(reader)) => {
            let companions: Vec<PathBuf> =
                reader.companions().iter().map(|c| c.path.clone()).collect();
            match ingest::frames::frame_files(&input.path, &companions) {
                Ok(l) => l.frames.into_iter().map(|f| f.1).collect(),
                Err(e) => {
                    let mut r = SourceReport::new(source, &input.path, input.table);
                    r.error = Some(e.to_string());
                    return vec![r];
                }
            }
        }
    };
    paths
        .iter()
        .map(|file| {
            let t = Instant::now();
            let path = crate::util::normalize_path(file);
            let mut r = SourceReport::new(source, &path, input.table);
            if !sources::precheck(&path, known, settle, &mut r) {
                match sha256_file(&path) {
                    Err(e) => r.error = Some(format!("cannot read: {e}")),
                    Ok((sha, _)) => {
                        r.status = match (
                            known.by_sha256.get(&sha),
                            known.by_path.contains_key(&r.path),
                        ) {
                            (Some(k), _) => {
                                r.already_in = Some(format!(
                                    "archive version {} as {}",
                                    k.archive_version, k.path
                                ));
                                SourceStatus::Skipped
                            }
                            (None, true) => SourceStatus::Changed,
                            (None, false) => SourceStatus::New,
                        };
                        r.sha256 = Some(sha);
                    }
                }
            }
            r.seconds = t.elapsed().as_secs_f64();
            r
        })
        .collect()
}
