//! `florarch run`: decide which files are new, ingest them in one commit, report.

use super::config::{Pipeline, ReaderSpec};
use crate::archive::lineage::{self, KnownSources};
use crate::archive::{self, Archive, AsOf, Txn, TxnOptions};
use crate::ingest::{self, sensors, Reader, SourceReport};
use crate::util::sha256_file;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime};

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
    pub repaired: Vec<String>,
    pub seconds: f64,
}

impl RunReport {
    /// 1 when some file was rejected or some record quarantined, else 0.
    pub fn has_rejections(&self) -> bool {
        ingest::has_rejections(&self.sources)
    }
}

/// Every file the pipeline's globs match, with the index of its source; sorted per source,
/// each file once (under the first source that matches it).
pub fn plan_files(p: &Pipeline) -> Result<Vec<(usize, PathBuf)>, String> {
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    for (i, s) in p.sources.iter().enumerate() {
        let entries = glob::glob(&s.glob).map_err(|e| format!("source '{}': {e}", s.name))?;
        let mut files = Vec::new();
        for e in entries {
            let path = e.map_err(|e| format!("source '{}': {e}", s.name))?;
            if path.is_file() && seen.insert(path.clone()) {
                files.push(path);
            }
        }
        files.sort();
        out.extend(files.into_iter().map(|f| (i, f)));
    }
    Ok(out)
}

fn reader_for(spec: &ReaderSpec) -> Box<dyn Reader> {
    match spec {
        ReaderSpec::Sensors(opts) => sensors::reader_for(opts.clone())
            .expect("sensor options are validated when the pipeline is loaded"),
    }
}

/// The data table the reader of a report's source writes.
fn readers_table(readers: &[Box<dyn Reader>], p: &Pipeline, r: &SourceReport) -> &'static str {
    p.sources
        .iter()
        .position(|s| Some(s.name.as_str()) == r.source.as_deref())
        .map(|i| readers[i].table())
        .unwrap_or("")
}

fn mtime_ns(m: &std::fs::Metadata) -> Option<i64> {
    m.modified()
        .ok()
        .and_then(|t| t.duration_since(SystemTime::UNIX_EPOCH).ok())
        .map(|d| d.as_nanos() as i64)
}

/// The cheap checks that decide a file without reading it: `unchanged` (same path, size and
/// mtime as a source in the archive) or `unsettled` (modified less than `settle` seconds ago).
fn precheck(
    path: &Path,
    known: &KnownSources,
    settle_seconds: f64,
    report: &mut SourceReport,
) -> bool {
    let Ok(meta) = std::fs::metadata(path) else {
        return false;
    };
    let shown = report.path.clone();
    if let Some(k) = known.by_path.get(&shown) {
        if k.bytes == meta.len() as i64 && k.mtime_ns.is_some() && k.mtime_ns == mtime_ns(&meta) {
            report.status = "unchanged".into();
            report.sha256 = Some(k.sha256.clone());
            report.already_in = Some(format!(
                "archive version {} ({}; same size and mtime)",
                k.archive_version, k.status
            ));
            return true;
        }
    }
    let age = meta
        .modified()
        .ok()
        .and_then(|t| SystemTime::now().duration_since(t).ok())
        .map(|d| d.as_secs_f64())
        .unwrap_or(f64::INFINITY);
    if age < settle_seconds {
        report.status = "unsettled".into();
        report.error = Some(format!(
            "modified {age:.0} s ago, less than the settle time of {settle_seconds} s; left for the next run"
        ));
        return true;
    }
    false
}

struct Progress {
    bar: Option<indicatif::ProgressBar>,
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
        Progress { bar }
    }

    fn file_done(&self, r: &SourceReport) {
        let name = r.source.as_deref().unwrap_or("-");
        match &self.bar {
            Some(b) => {
                b.set_message(format!("[{name}] {}: {}", r.path, r.status));
                b.inc(1);
            }
            None => eprintln!(
                "florarch: [{name}] {}: {} ({} rows, {} quarantined, {:.2} s)",
                r.path, r.status, r.rows, r.quarantined, r.seconds
            ),
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Runs the pipeline over `archive` (one archive commit), or plans it with `dry_run`.
pub async fn run(archive: &Archive, p: &Pipeline, opts: RunOptions) -> archive::Result<RunReport> {
    let start = Instant::now();
    let files = plan_files(p).map_err(archive::ArchiveError::Invalid)?;
    let settle = opts.settle_seconds.unwrap_or(p.settle_seconds);
    let readers: Vec<Box<dyn Reader>> = p.sources.iter().map(|s| reader_for(&s.reader)).collect();
    let progress = Progress::new(files.len(), opts.progress_bar);
    let mut report = RunReport {
        pipeline: p.file.display().to_string(),
        archive: archive.root().display().to_string(),
        dry_run: opts.dry_run,
        archive_version: None,
        sources: Vec::new(),
        derived: Vec::new(),
        repaired: Vec::new(),
        seconds: 0.0,
    };
    if opts.dry_run {
        let snapshot = archive.snapshot(&AsOf::Head)?;
        let sources = snapshot.table("sources").await?;
        let known = lineage::known_sources(&sources.table, &archive.table_path("sources")).await?;
        for (i, file) in &files {
            let t = Instant::now();
            let path = crate::util::normalize_path(file);
            let mut r = SourceReport::new(Some(&p.sources[*i].name), &path);
            if !precheck(&path, &known, settle, &mut r) {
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
                                "skipped".into()
                            }
                            (None, true) => "changed".into(),
                            (None, false) => "new".into(),
                        };
                        r.sha256 = Some(sha);
                    }
                }
            }
            r.seconds = t.elapsed().as_secs_f64();
            progress.file_done(&r);
            report.sources.push(r);
        }
        progress.finish();
        report.seconds = start.elapsed().as_secs_f64();
        return Ok(report);
    }

    let mut txn = Txn::begin(archive, opts.txn.clone()).await?;
    for (i, file) in &files {
        let name = &p.sources[*i].name;
        let path = crate::util::normalize_path(file);
        let mut r = SourceReport::new(Some(name), &path);
        let decided = precheck(&path, txn.known_sources().await?, settle, &mut r);
        if decided {
            if r.status == "unchanged" {
                txn.note_skipped();
            }
        } else {
            r = ingest::ingest_one(&mut txn, &path, readers[*i].as_ref(), Some(name)).await?;
        }
        progress.file_done(&r);
        report.sources.push(r);
    }
    progress.finish();
    // Derivations whose input tables this run changed, reading them as the run leaves them.
    let changed: std::collections::BTreeSet<&str> = report
        .sources
        .iter()
        .filter(|s| s.rows > 0)
        .map(|s| readers_table(&readers, p, s))
        .collect();
    for d in &p.derive {
        if d.inputs().iter().any(|t| changed.contains(t)) {
            report.derived.push(d.run(&mut txn).await?);
        }
    }
    report.repaired = txn.repaired().to_vec();
    if report.sources.iter().any(SourceReport::writes) || !report.repaired.is_empty() {
        report.archive_version = Some(txn.version());
        report.seconds = start.elapsed().as_secs_f64();
        let json = serde_json::to_string(&report).expect("reports serialise");
        txn.set_report(Some(report.pipeline.clone()), json);
        txn.commit().await?;
    }
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}
