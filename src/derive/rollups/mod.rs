//! Sensor rollups (`sensor_rollups`): per device, sensor and quantity, the readings of each
//! UTC hour and day summed up (count, flagged, min, mean, max, the longest gap), the
//! continuous aggregate the morning report's year-long charts read.
//!
//! Incremental: the `sensor_readings` data files added since the rollups were last written
//! (the archive log's record of each commit's files says which: new files, a late log for
//! last Tuesday, a compaction's output) have their (device, sensor, quantity, hour) keys
//! found, and only those hours and their days are recomputed, from the files whose
//! statistics reach them. Every other bucket is kept as it was, with the archive version it
//! was computed from.
//!
//! A night's new day costs its own readings and one small file: when only the new files
//! reach their days and the rollups hold no bucket from those days on (each rollups commit
//! notes its newest bucket, [`NEWEST_NOTE`]), the day's buckets are appended without loading
//! `sensor_rollups` at all (see `archive::unloaded`). Otherwise only the rollup files holding
//! buckets of the touched days are read and rewritten.

mod read;
mod sums;

use super::{DeriveError, DeriveReport, Result};
use crate::archive::Txn;
use crate::schema::tables::{SENSOR_READINGS, SENSOR_ROLLUPS};
use arrow::array::RecordBatch;
use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::path::{Path, PathBuf};
use sums::{Bucket, Touched, DAY_NS, HOUR_NS};
use tracing::Instrument;

/// The note of every rollups commit (see [`Txn::note`]): no bucket of the table starts
/// after it (ns since the epoch).
pub const NEWEST_NOTE: &str = "florarch.note.rollupsNewestBucketStartNs";

/// A data file's path below its table's folder (as the archive log and the Delta log name it).
fn relative(file: &Path, table: &str) -> String {
    let parts: Vec<String> = file
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    match parts.iter().rposition(|p| p == table) {
        Some(i) => parts[i + 1..].join("/"),
        None => file.display().to_string(),
    }
}

fn read_err(e: impl std::fmt::Display) -> DeriveError {
    DeriveError::Read {
        derivation: "rollups",
        message: e.to_string(),
    }
}

/// The whole days (ns, inclusive) from the day of `lo` to the day of `hi`.
fn days(lo: i64, hi: i64) -> (i64, i64) {
    (
        lo.div_euclid(DAY_NS) * DAY_NS,
        (hi.div_euclid(DAY_NS) + 1) * DAY_NS - 1,
    )
}

/// Updates the rollups for what `txn` sees of `sensor_readings`; writes nothing when every
/// file is already rolled up.
pub async fn run_rollups(txn: &mut Txn<'_>) -> Result<DeriveReport> {
    let started = std::time::Instant::now();
    txn.flush_tables().await?;
    let version_read = txn
        .version_read(SENSOR_READINGS)
        .ok_or(DeriveError::NothingToRead {
            derivation: "rollups",
            table: SENSOR_READINGS,
        })?;
    // The files not rolled up yet: added since the rollups were last written (the archive
    // log says which), or every file when they never were.
    let added = tracing::debug_span!("added_since")
        .in_scope(|| txn.files_added_since(SENSOR_READINGS, SENSOR_ROLLUPS))?;
    let seen = txn
        .files_seen(SENSOR_READINGS, None)
        .instrument(tracing::debug_span!("readings_seen"))
        .await?;
    let fresh: Vec<PathBuf> = seen
        .plan
        .files
        .iter()
        .filter(|f| {
            added
                .as_ref()
                .is_none_or(|a| a.contains(&relative(f, SENSOR_READINGS)))
        })
        .cloned()
        .collect();
    let mut report = DeriveReport {
        derivation: "rollups".into(),
        archive_version_read: version_read,
        rows: BTreeMap::new(),
        seconds: 0.0,
        timesteps_computed: None,
        timesteps_kept: None,
        buckets_computed: None,
    };
    if !fresh.is_empty() {
        let version = version_read as i64;
        let columns = sums::reading_columns();
        let is_fresh: HashSet<&PathBuf> = fresh.iter().collect();
        // The days the fresh files reach, from their statistics when every one has them.
        let span = seen
            .bounds(|f| is_fresh.contains(f), "ts_ns")
            .map(|(lo, hi)| days(lo, hi));
        let reach = span.map(|s| seen.clone_within(("ts_ns", s.0, s.1)));
        let (span, buckets, touched) = match (span, reach) {
            // A night's new day: the fresh files are all that reach it, read once.
            (Some(span), Some(reach)) if reach.files.iter().all(|f| is_fresh.contains(f)) => {
                let rows = tracing::debug_span!("read").in_scope(|| {
                    read::columns(&reach.files, &columns, Some(("ts_ns", span.0, span.1)))
                })?;
                let buckets = tracing::debug_span!("sum_up")
                    .in_scope(|| sums::sum_up(&rows, span, None, version));
                if let Some(newest) = newest_bucket(txn)?.filter(|n| *n < span.0) {
                    append(txn, &mut report, newest, buckets).await?;
                    report.seconds = started.elapsed().as_secs_f64();
                    return Ok(report);
                }
                (span, buckets, Touched::of(&rows))
            }
            // Else (a late file, a compaction's output): the hours the fresh files touch
            // first, then their days from every file that reaches them.
            _ => {
                let fresh_rows = read::columns(&fresh, &columns, None)?;
                let touched = Touched::of(&fresh_rows);
                let (lo, hi) = touched
                    .hours
                    .iter()
                    .fold((i64::MAX, i64::MIN), |(a, b), h| (a.min(h.3), b.max(h.3)));
                let span = days(lo.saturating_mul(HOUR_NS), hi.saturating_mul(HOUR_NS));
                let buckets = match lo <= hi {
                    true => {
                        // The other files reaching those days; the fresh ones are read.
                        let reach = seen.clone_within(("ts_ns", span.0, span.1));
                        let others: Vec<PathBuf> = reach
                            .files
                            .into_iter()
                            .filter(|f| !is_fresh.contains(f))
                            .collect();
                        let within = Some(("ts_ns", span.0, span.1));
                        let mut rows = read::columns(&others, &columns, within)?;
                        rows.extend(fresh_rows);
                        sums::sum_up(&rows, span, Some(&touched), version)
                    }
                    false => vec![],
                };
                (span, buckets, touched)
            }
        };
        replace(txn, &mut report, span, &touched, buckets).await?;
    }
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// The newest bucket start the rollups' pinned commit noted; None when it noted none (the
/// table's creation, a restore, an older florarch).
fn newest_bucket(txn: &Txn<'_>) -> Result<Option<i64>> {
    Ok(txn
        .pinned_note(SENSOR_ROLLUPS, NEWEST_NOTE)?
        .and_then(|v| v.as_i64()))
}

fn batch(txn: &Txn<'_>, buckets: &[Bucket]) -> Result<RecordBatch> {
    let schema = txn.schemas().get(SENSOR_ROLLUPS)?.arrow_schema();
    RecordBatch::try_new(schema, sums::columns(buckets)).map_err(read_err)
}

/// Appends buckets that start after every stored one (`newest`), without loading the table.
async fn append(
    txn: &mut Txn<'_>,
    report: &mut DeriveReport,
    newest: i64,
    mut buckets: Vec<Bucket>,
) -> Result<()> {
    buckets.sort_by(|a, b| a.key().cmp(&b.key()));
    let through = buckets.iter().map(|b| b.start_ns).fold(newest, i64::max);
    let rollups = batch(txn, &buckets)?;
    txn.note(SENSOR_ROLLUPS, NEWEST_NOTE, serde_json::json!(through));
    txn.append_derived_file(SENSOR_ROLLUPS, rollups)
        .instrument(tracing::debug_span!("rollups_append"))
        .await?;
    report
        .rows
        .insert(SENSOR_ROLLUPS.into(), buckets.len() as u64);
    report.buckets_computed = Some(buckets.len());
    Ok(())
}

/// Rewrites the rollup files holding buckets of the days `span`: every bucket of theirs that
/// `touched` does not reach kept as it was, beside the recomputed `buckets`. Other files are
/// left alone, so that a night costs its own days, not the year's.
async fn replace(
    txn: &mut Txn<'_>,
    report: &mut DeriveReport,
    span: (i64, i64),
    touched: &Touched,
    mut buckets: Vec<Bucket>,
) -> Result<()> {
    let computed = buckets.len();
    // An upper bound of the stored buckets' starts, for the note; None when a file has no
    // statistics.
    let mut stored_newest = Some(i64::MIN);
    let (mut held, mut replaced) = (vec![], BTreeSet::new());
    if txn.version_read(SENSOR_ROLLUPS).is_some() {
        let seen = txn
            .files_seen(SENSOR_ROLLUPS, None)
            .instrument(tracing::debug_span!("rollups_seen"))
            .await?;
        if !seen.plan.files.is_empty() {
            stored_newest = seen.bounds(|_| true, "bucket_start_ns").map(|b| b.1);
        }
        let plan = seen.within(("bucket_start_ns", span.0, span.1));
        replaced = plan
            .files
            .iter()
            .map(|f| relative(f, SENSOR_ROLLUPS))
            .collect();
        held = sums::buckets_of(&read::columns(&plan.files, &sums::rollup_columns(), None)?);
    }
    let kept: Vec<Bucket> = {
        let recomputed: HashSet<_> = buckets.iter().map(Bucket::key).collect();
        held.into_iter()
            .filter(|b| !recomputed.contains(&b.key()) && !touched.reaches(b))
            .collect()
    };
    buckets.extend(kept);
    buckets.sort_by(|a, b| a.key().cmp(&b.key()));
    if let Some(newest) = stored_newest {
        let through = buckets.iter().map(|b| b.start_ns).fold(newest, i64::max);
        txn.note(SENSOR_ROLLUPS, NEWEST_NOTE, serde_json::json!(through));
    }
    let rollups = batch(txn, &buckets)?;
    report.rows.insert(
        SENSOR_ROLLUPS.into(),
        txn.replace_files(SENSOR_ROLLUPS, &replaced, vec![rollups])
            .instrument(tracing::debug_span!("rollups_write"))
            .await?,
    );
    report.buckets_computed = Some(computed);
    Ok(())
}
