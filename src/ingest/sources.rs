//! What every source shares, whatever its shape (a file, a sequence folder's frames): the
//! checks that decide it without reading it (the path, size and mtime of an archived one;
//! still being written), its acceptance into the commit, and the archived rows its reader
//! asks for to resume. The driver's file path and the frames' path both build on this.

use super::report::{SourceReport, SourceStatus};
use super::{file_state, PriorQuery};
use crate::archive::{self, SourceOutcome, SourceRecord, Txn};
use std::path::Path;
use std::time::SystemTime;

/// How the driver decides a source without reading it.
#[derive(Debug, Clone, Copy, Default)]
pub struct Checks {
    /// Files modified less than this many seconds ago are left for the next run, and files
    /// with the path, size and mtime of an archived one are not read (`florarch run`).
    pub settle_seconds: Option<f64>,
}

pub(crate) fn mtime_ns(m: &std::fs::Metadata) -> Option<i64> {
    file_state(m).1
}

/// Seconds since the file was last modified (infinite when unknown).
pub(crate) fn age_seconds(m: &std::fs::Metadata) -> f64 {
    m.modified()
        .ok()
        .and_then(|t| SystemTime::now().duration_since(t).ok())
        .map(|d| d.as_secs_f64())
        .unwrap_or(f64::INFINITY)
}

/// The cheap checks that decide a file without reading it: `unchanged` (same path, size and
/// mtime as a source in the archive) or `unsettled` (modified less than `settle` seconds ago).
pub fn precheck(
    path: &Path,
    known: &archive::lineage::KnownSources,
    settle_seconds: f64,
    report: &mut SourceReport,
) -> bool {
    let Ok(meta) = std::fs::metadata(path) else {
        return false;
    };
    precheck_with(&meta, known, settle_seconds, report)
}

/// [`precheck`] in a transaction: true when the file `report.path` names is decided without
/// reading it (an unchanged one counted as skipped). `meta` is its metadata if known (the
/// run's planning stat), else it is stat-ed here.
pub async fn skip_by_stat(
    txn: &mut Txn<'_>,
    report: &mut SourceReport,
    meta: Option<&std::fs::Metadata>,
    settle_seconds: f64,
) -> archive::Result<bool> {
    let stat;
    let meta = match meta {
        Some(m) => m,
        None => match std::fs::metadata(&report.path) {
            Ok(m) => {
                stat = m;
                &stat
            }
            Err(_) => return Ok(false),
        },
    };
    let decided = precheck_with(meta, txn.known_sources().await?, settle_seconds, report);
    if decided && report.status == SourceStatus::Unchanged {
        txn.note_skipped();
    }
    Ok(decided)
}

/// [`precheck`] of a file whose metadata is known (`report.path` names it).
pub fn precheck_with(
    meta: &std::fs::Metadata,
    known: &archive::lineage::KnownSources,
    settle_seconds: f64,
    report: &mut SourceReport,
) -> bool {
    if let Some(k) = known.by_path.get(&report.path) {
        if k.bytes == meta.len() as i64 && k.mtime_ns.is_some() && k.mtime_ns == mtime_ns(meta) {
            report.status = SourceStatus::Unchanged;
            report.sha256 = Some(k.sha256.clone());
            report.already_in = Some(format!(
                "archive version {} ({}; same size and mtime)",
                k.archive_version, k.status
            ));
            return true;
        }
    }
    let age = age_seconds(meta);
    if age < settle_seconds {
        report.status = SourceStatus::Unsettled;
        report.error = Some(format!(
            "modified {age:.0} s ago, less than the settle time of {settle_seconds} s; left for the next run"
        ));
        return true;
    }
    false
}

/// Accepts a source read through `stage` (empty when it wrote no rows) and reports it.
pub(crate) async fn accept(
    txn: &mut Txn<'_>,
    stage: archive::Stage,
    mut record: SourceRecord,
    report: &mut SourceReport,
) -> archive::Result<()> {
    if stage.total_rows() == 0 {
        record.outcome = SourceOutcome::Empty;
    }
    txn.accept(stage, record).await?;
    let accepted = txn.last_source().expect("accept pushed a source");
    report.status = accepted.outcome.into();
    report.rows = accepted.rows;
    report.quarantined = accepted.quarantined;
    report.format = Some(accepted.format.clone());
    Ok(())
}

/// The rows of `plan`'s files a reader asked for.
pub(crate) async fn query_prior(
    plan: archive::snapshot::TableFiles,
    q: PriorQuery,
) -> archive::Result<polars::prelude::DataFrame> {
    use polars::prelude::*;
    let what = format!("reading archived rows of {}", q.table);
    let read = |message: String| archive::ArchiveError::Read {
        what: what.clone(),
        message,
    };
    crate::query::off_runtime(&what, || {
        crate::query::lazy_table(&plan)
            .map_err(|e| read(e.to_string()))?
            .filter(q.filter)
            .select(q.columns.iter().map(|c| col(*c)).collect::<Vec<_>>())
            .collect()
            .map_err(|e| read(e.to_string()))
    })
}

/// The archived rows a reader asked for, as this transaction sees them; None when its table
/// has no files yet.
pub(crate) async fn prior_rows(
    txn: &mut Txn<'_>,
    q: PriorQuery,
) -> archive::Result<Option<polars::prelude::DataFrame>> {
    let plan = txn.files_seen(q.table, None).await?.plan;
    if plan.files.is_empty() {
        return Ok(None);
    }
    query_prior(plan, q).await.map(Some)
}
