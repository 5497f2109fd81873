//! Sensor rollups (`sensor_rollups`): per device, sensor and quantity, the readings of each
//! UTC hour and day summed up (count, flagged, min, mean, max, the longest gap), the
//! continuous aggregate the morning report's year-long charts read.
//!
//! Incremental: the `sensor_readings` data files added since the rollups were last written
//! (the archive log's record of each commit's files says which: new files, a late log for
//! last Tuesday, a compaction's output) have their (device, sensor, quantity, hour) keys
//! found, and only those hours and their days are recomputed, from the files whose
//! statistics reach them. Only the rollup files holding buckets of those days are rewritten
//! (a night's new day is an append); every other bucket is kept as it was, with the archive
//! version it was computed from.

use super::{DeriveError, DeriveReport, Result};
use crate::archive::Txn;
use crate::query;
use crate::schema::tables::{SENSOR_READINGS, SENSOR_ROLLUPS};
use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use polars::prelude::*;
use rustc_hash::{FxHashMap, FxHashSet};
use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tracing::Instrument;

const HOUR_NS: i64 = 3_600_000_000_000;
const KEYS: [&str; 3] = ["device_id", "sensor_id", "quantity"];

/// One bucket of one sensor.
#[derive(Debug, Clone, PartialEq)]
struct Bucket {
    device_id: String,
    sensor_id: String,
    quantity: String,
    unit: String,
    resolution: &'static str,
    start_ns: i64,
    readings: i64,
    flagged: i64,
    min: Option<f64>,
    mean: Option<f64>,
    max: Option<f64>,
    longest_gap_ns: Option<i64>,
    version: i64,
}

impl Bucket {
    fn key(&self) -> (String, String, String, &'static str, i64) {
        (
            self.device_id.clone(),
            self.sensor_id.clone(),
            self.quantity.clone(),
            self.resolution,
            self.start_ns,
        )
    }
}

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

/// A table as a lazy frame, its errors as polars'.
fn lazy(plan: &crate::archive::snapshot::TableFiles) -> PolarsResult<LazyFrame> {
    query::lazy_table(plan).map_err(|e| polars_err!(ComputeError: "{e}"))
}

fn read_err(e: impl std::fmt::Display) -> DeriveError {
    DeriveError::Read {
        derivation: "rollups",
        message: e.to_string(),
    }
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
    if fresh.is_empty() {
        report.seconds = started.elapsed().as_secs_f64();
        return Ok(report);
    }
    // The days the fresh files reach, from their statistics when every one has them; the
    // readings of those days are read once.
    let day = 24 * HOUR_NS;
    let is_fresh: HashSet<&PathBuf> = fresh.iter().collect();
    let span = seen
        .bounds(|f| is_fresh.contains(f), "ts_ns")
        .map(|(lo, hi)| (lo.div_euclid(day) * day, (hi.div_euclid(day) + 1) * day - 1));
    let mut fresh_plan = seen.plan.clone();
    fresh_plan.files = fresh.clone();
    let readings = |plan: &crate::archive::snapshot::TableFiles, span: Option<(i64, i64)>| {
        let mut lf = lazy(plan)?.select([
            col("device_id"),
            col("sensor_id"),
            col("quantity"),
            col("unit"),
            col("ts_ns"),
            col("value"),
            col("quality"),
        ]);
        if let Some((lo, hi)) = span {
            lf = lf.filter(col("ts_ns").gt_eq(lit(lo)).and(col("ts_ns").lt_eq(lit(hi))));
        }
        lf.with_column(col("ts_ns").floor_div(lit(HOUR_NS)).alias("hour"))
            .collect()
    };
    let touched_keys = |df: DataFrame| {
        let mut select: Vec<Expr> = KEYS.iter().map(|k| col(*k)).collect();
        select.push(col("hour"));
        df.lazy()
            .select(select)
            .unique(None, UniqueKeepStrategy::Any)
            .collect()
    };
    let reading = tracing::debug_span!("read");
    let (span, reach, touched) = reading.in_scope(|| {
        query::off_runtime("rollups", || {
            // A night's new day: the fresh files are all that reach it, read once.
            if let Some(span) = span {
                let reach = seen.clone_within(("ts_ns", span.0, span.1));
                if reach.files.iter().all(|f| is_fresh.contains(f)) {
                    let rows = readings(&reach, Some(span))?;
                    let touched = touched_keys(rows.clone())?;
                    return Ok::<_, PolarsError>((Some(span), Some(rows), touched));
                }
            }
            // Else (a late file, a compaction's output): the hours the fresh files touch first.
            let touched = touched_keys(readings(&fresh_plan, None)?)?;
            Ok((span, None, touched))
        })
    })?;
    let hours = query::int_values(&touched, "hour").map_err(read_err)?;
    let (lo, hi) = hours
        .iter()
        .flatten()
        .fold((i64::MAX, i64::MIN), |(a, b), &h| (a.min(h), b.max(h)));
    let mut buckets: Vec<Bucket> = Vec::new();
    if lo <= hi {
        let span = span.unwrap_or((lo.div_euclid(24) * day, (hi.div_euclid(24) + 1) * day - 1));
        let version = version_read as i64;
        let _computing = tracing::debug_span!("buckets").entered();
        buckets = query::off_runtime("rollups", || {
            let rows = match reach {
                Some(rows) => rows,
                None => readings(&seen.clone_within(("ts_ns", span.0, span.1)), Some(span))?,
            };
            let _summing = tracing::debug_span!("sum_up", rows = rows.height()).entered();
            sum_up(&rows, &touched, version)
        })?;
    }
    // The rollup files holding buckets of those days are read and rewritten: every bucket
    // of theirs no fresh file touched kept as it was. Other files are left alone, so that a
    // night costs its own day, not the year's.
    let (held, replaced) = match (lo <= hi, txn.version_read(SENSOR_ROLLUPS)) {
        (true, Some(_)) => {
            let day = 24 * HOUR_NS;
            let span = (lo.div_euclid(24) * day, (hi.div_euclid(24) + 1) * day - 1);
            let plan = txn
                .files_seen(SENSOR_ROLLUPS, None)
                .instrument(tracing::debug_span!("rollups_seen"))
                .await?
                .within(("bucket_start_ns", span.0, span.1));
            let replaced: BTreeSet<String> = plan
                .files
                .iter()
                .map(|f| relative(f, SENSOR_ROLLUPS))
                .collect();
            let held = match plan.files.is_empty() {
                true => vec![],
                false => query::off_runtime("rollups", || buckets_of(&lazy(&plan)?.collect()?))?,
            };
            (held, replaced)
        }
        _ => (vec![], BTreeSet::new()),
    };
    let recomputed: HashSet<_> = buckets.iter().map(Bucket::key).collect();
    let touched_hours: HashSet<(String, String, String, i64)> = {
        let cols: Vec<Vec<Option<String>>> = KEYS
            .iter()
            .map(|k| query::string_values(&touched, k))
            .collect::<std::result::Result<_, _>>()
            .map_err(read_err)?;
        (0..touched.height())
            .filter_map(|i| {
                Some((
                    cols[0][i].clone()?,
                    cols[1][i].clone()?,
                    cols[2][i].clone()?,
                    hours[i]?,
                ))
            })
            .collect()
    };
    let is_touched = |b: &Bucket| {
        recomputed.contains(&b.key())
            || (b.resolution == "hour"
                && touched_hours.contains(&(
                    b.device_id.clone(),
                    b.sensor_id.clone(),
                    b.quantity.clone(),
                    b.start_ns.div_euclid(HOUR_NS),
                )))
    };
    let computed = buckets.len();
    buckets.extend(held.into_iter().filter(|b| !is_touched(b)));
    buckets.sort_by(|a, b| a.key().cmp(&b.key()));
    let rollups = batch(txn, SENSOR_ROLLUPS, columns(&buckets))?;
    report.rows.insert(
        SENSOR_ROLLUPS.into(),
        txn.replace_files(SENSOR_ROLLUPS, &replaced, vec![rollups])
            .instrument(tracing::debug_span!("rollups_write"))
            .await?,
    );
    report.buckets_computed = Some(computed);
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

fn batch(txn: &Txn<'_>, table: &str, columns: Vec<ArrayRef>) -> Result<RecordBatch> {
    let schema = txn.schemas().get(table)?.arrow_schema();
    RecordBatch::try_new(schema, columns).map_err(read_err)
}

/// One bucket's running sums.
#[derive(Default)]
struct Sums {
    readings: i64,
    flagged: i64,
    values: usize,
    sum: f64,
    min: Option<f64>,
    max: Option<f64>,
    ts_ns: Vec<i64>,
}

/// The hour and day buckets of `rows` (readings with their `hour`) that `touched` (device,
/// sensor, quantity, hour) reaches: an hour bucket of a touched hour, a day bucket of a day
/// with a touched hour. Summed here rather than by a polars group-by: a night's buckets are a
/// few hundred groups of a day's readings, and the group-by's setup cost was most of a
/// night's rollups (19 ms of a day of the soak against 2 ms).
fn sum_up(rows: &DataFrame, touched: &DataFrame, version: i64) -> PolarsResult<Vec<Bucket>> {
    // Borrowed strings: a day of readings is tens of thousands of rows.
    let text = |df: &DataFrame, n: &str| -> PolarsResult<Vec<Option<String>>> {
        query::string_values(df, n)
    };
    let (td, ts, tq, th) = (
        text(touched, "device_id")?,
        text(touched, "sensor_id")?,
        text(touched, "quantity")?,
        query::int_values(touched, "hour")?,
    );
    let mut hours: FxHashSet<(&str, &str, &str, i64)> = FxHashSet::default();
    let mut days: FxHashSet<(&str, &str, &str, i64)> = FxHashSet::default();
    for i in 0..touched.height() {
        if let (Some(d), Some(s), Some(q), Some(h)) = (&td[i], &ts[i], &tq[i], th[i]) {
            hours.insert((d, s, q, h));
            days.insert((d, s, q, h.div_euclid(24)));
        }
    }
    let strs = |n: &str| -> PolarsResult<Vec<Option<&str>>> {
        Ok(rows.column(n)?.str()?.iter().collect())
    };
    let (device, sensor, quantity, unit) = (
        strs("device_id")?,
        strs("sensor_id")?,
        strs("quantity")?,
        strs("unit")?,
    );
    let ts_ns = query::int_values(rows, "ts_ns")?;
    let value = query::float_values(rows, "value")?;
    let quality = query::int_values(rows, "quality")?;
    type Key<'a> = (&'a str, &'a str, &'a str, &'a str, &'static str, i64);
    let mut index: FxHashMap<Key<'_>, usize> = FxHashMap::default();
    let mut sums: Vec<(Key<'_>, Sums)> = Vec::new();
    // A log's rows come sensor by sensor in time order: the last bucket of each resolution is
    // most often the row's.
    let mut last: [Option<(Key<'_>, usize)>; 2] = [None, None];
    for i in 0..rows.height() {
        let (Some(d), Some(s), Some(q), Some(t)) = (device[i], sensor[i], quantity[i], ts_ns[i])
        else {
            continue;
        };
        let u = unit[i].unwrap_or("");
        let hour = t.div_euclid(HOUR_NS);
        for (r, resolution, bucket) in [(0, "hour", hour), (1, "day", hour.div_euclid(24))] {
            let key = (d, s, q, u, resolution, bucket);
            let at = match last[r] {
                Some((k, at)) if k == key => at,
                _ => {
                    let wanted = match r {
                        0 => hours.contains(&(d, s, q, bucket)),
                        _ => days.contains(&(d, s, q, bucket)),
                    };
                    if !wanted {
                        continue;
                    }
                    let at = *index.entry(key).or_insert_with(|| {
                        sums.push((key, Sums::default()));
                        sums.len() - 1
                    });
                    last[r] = Some((key, at));
                    at
                }
            };
            let b = &mut sums[at].1;
            b.readings += 1;
            b.flagged += i64::from(quality[i].unwrap_or(0) != 0);
            if let Some(v) = value[i] {
                b.values += 1;
                b.sum += v;
                b.min = Some(b.min.map_or(v, |m| m.min(v)));
                b.max = Some(b.max.map_or(v, |m| m.max(v)));
            }
            b.ts_ns.push(t);
        }
    }
    Ok(sums
        .into_iter()
        .map(|((d, s, q, u, resolution, bucket), mut b)| {
            b.ts_ns.sort_unstable();
            let per = if resolution == "hour" {
                HOUR_NS
            } else {
                24 * HOUR_NS
            };
            Bucket {
                device_id: d.to_string(),
                sensor_id: s.to_string(),
                quantity: q.to_string(),
                unit: u.to_string(),
                resolution,
                start_ns: bucket * per,
                readings: b.readings,
                flagged: b.flagged,
                min: b.min,
                mean: (b.values > 0).then(|| b.sum / b.values as f64),
                max: b.max,
                longest_gap_ns: b.ts_ns.windows(2).map(|w| w[1] - w[0]).max(),
                version,
            }
        })
        .collect())
}

/// The buckets of a frame of `sensor_rollups` rows as stored.
fn buckets_of(df: &DataFrame) -> PolarsResult<Vec<Bucket>> {
    if df.height() == 0 {
        return Ok(Vec::new());
    }
    let s = |n: &str| query::string_values(df, n);
    let i = |n: &str| query::int_values(df, n);
    let f = |n: &str| query::float_values(df, n);
    let (device, sensor, quantity, unit) =
        (s("device_id")?, s("sensor_id")?, s("quantity")?, s("unit")?);
    let (start, readings, flagged, gap) = (
        i("bucket_start_ns")?,
        i("readings")?,
        i("flagged")?,
        i("longest_gap_ns")?,
    );
    let (min, mean, max) = (f("min_value")?, f("mean_value")?, f("max_value")?);
    let (resolutions, versions) = (s("resolution")?, i("archive_version_read")?);
    Ok((0..df.height())
        .map(|k| {
            let resolution = match resolutions[k].as_deref() {
                Some("day") => "day",
                _ => "hour",
            };
            let version = versions[k].unwrap_or(0);
            Bucket {
                device_id: device[k].clone().unwrap_or_default(),
                sensor_id: sensor[k].clone().unwrap_or_default(),
                quantity: quantity[k].clone().unwrap_or_default(),
                unit: unit[k].clone().unwrap_or_default(),
                resolution,
                start_ns: start[k].unwrap_or(0),
                readings: readings[k].unwrap_or(0),
                flagged: flagged[k].unwrap_or(0),
                min: min[k],
                mean: mean[k],
                max: max[k],
                longest_gap_ns: gap[k],
                version,
            }
        })
        .collect())
}

/// The `sensor_rollups` columns of `buckets`, in the schema's order.
fn columns(buckets: &[Bucket]) -> Vec<ArrayRef> {
    let s = |f: fn(&Bucket) -> &str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(buckets.iter().map(f)))
    };
    let i = |f: fn(&Bucket) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(buckets.iter().map(f)))
    };
    let x = |f: fn(&Bucket) -> Option<f64>| -> ArrayRef {
        Arc::new(buckets.iter().map(f).collect::<Float64Array>())
    };
    vec![
        s(|b| &b.device_id),
        s(|b| &b.sensor_id),
        s(|b| &b.quantity),
        s(|b| &b.unit),
        s(|b| b.resolution),
        i(|b| b.start_ns),
        i(|b| b.readings),
        i(|b| b.flagged),
        x(|b| b.min),
        x(|b| b.mean),
        x(|b| b.max),
        Arc::new(
            buckets
                .iter()
                .map(|b| b.longest_gap_ns)
                .collect::<Int64Array>(),
        ),
        i(|b| b.version),
    ]
}
