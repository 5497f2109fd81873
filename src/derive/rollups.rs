//! Sensor rollups (`sensor_rollups`): per device, sensor and quantity, the readings of each
//! UTC hour and day summed up (count, flagged, min, mean, max, the longest gap), the
//! continuous aggregate the morning report's year-long charts read.
//!
//! Incremental: `sensor_rollup_inputs` lists the `sensor_readings` data files the rollups
//! hold. A file not in it (new, a late log for last Tuesday, or a compaction's output) has
//! its (device, sensor, quantity, hour) keys found, and only those hours and their days are
//! recomputed, from the files whose statistics reach them; every other bucket is kept as it
//! was, with the archive version it was computed from.

use super::{DeriveError, DeriveReport, Result};
use crate::archive::Txn;
use crate::query;
use crate::schema::tables::{SENSOR_READINGS, SENSOR_ROLLUPS, SENSOR_ROLLUP_INPUTS};
use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use polars::prelude::*;
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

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

/// A data file's path below its table's folder (the same on every machine and in a bucket's
/// mirror).
fn relative(file: &Path) -> String {
    let parts: Vec<String> = file
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    match parts.iter().rposition(|p| p == SENSOR_READINGS) {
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
    // What the rollups hold: their files and buckets.
    let (mut covered, held) = if txn.version_read(SENSOR_ROLLUP_INPUTS).is_some() {
        let inputs = txn.scan_plan(SENSOR_ROLLUP_INPUTS).await?;
        let buckets = txn.scan_plan(SENSOR_ROLLUPS).await?;
        query::off_runtime("rollups", || {
            let inputs = lazy(&inputs)?.collect()?;
            let paths = query::string_values(&inputs, "path")?;
            let versions = query::int_values(&inputs, "archive_version_read")?;
            let covered: BTreeMap<String, i64> = paths
                .into_iter()
                .zip(versions)
                .filter_map(|(p, v)| Some((p?, v.unwrap_or(0))))
                .collect();
            let held = buckets_of(&lazy(&buckets)?.collect()?, None)?;
            Ok::<_, PolarsError>((covered, held))
        })?
    } else {
        (BTreeMap::new(), Vec::new())
    };
    let seen = txn.files_seen(SENSOR_READINGS, None).await?;
    let now: Vec<(String, PathBuf)> = seen
        .plan
        .files
        .iter()
        .map(|f| (relative(f), f.clone()))
        .collect();
    let fresh: Vec<PathBuf> = now
        .iter()
        .filter(|(rel, _)| !covered.contains_key(rel))
        .map(|(_, f)| f.clone())
        .collect();
    let names: HashSet<&str> = now.iter().map(|(rel, _)| rel.as_str()).collect();
    let gone = covered.keys().any(|p| !names.contains(p.as_str()));
    let mut report = DeriveReport {
        derivation: "rollups".into(),
        archive_version_read: version_read,
        rows: BTreeMap::new(),
        seconds: 0.0,
        timesteps_computed: None,
        timesteps_kept: None,
        buckets_computed: None,
    };
    if fresh.is_empty() && !gone {
        report.seconds = started.elapsed().as_secs_f64();
        return Ok(report);
    }
    let mut fresh_plan = seen.plan.clone();
    fresh_plan.files = fresh;
    // The hours the fresh files touch, and the span of their days.
    let touched = query::off_runtime("rollups", || {
        let lf = lazy(&fresh_plan)?;
        let mut select: Vec<Expr> = KEYS.iter().map(|k| col(*k)).collect();
        select.push(col("ts_ns").floor_div(lit(HOUR_NS)).alias("hour"));
        Ok::<_, PolarsError>(
            lf.select(select)
                .unique(None, UniqueKeepStrategy::Any)
                .collect()?,
        )
    })?;
    let hours = query::int_values(&touched, "hour").map_err(read_err)?;
    let (lo, hi) = hours
        .iter()
        .flatten()
        .fold((i64::MAX, i64::MIN), |(a, b), &h| (a.min(h), b.max(h)));
    let mut buckets: Vec<Bucket> = Vec::new();
    if lo <= hi {
        let day = 24 * HOUR_NS;
        let span = (lo.div_euclid(24) * day, (hi.div_euclid(24) + 1) * day - 1);
        let reach = seen.within(("ts_ns", span.0, span.1));
        let version = version_read as i64;
        buckets = query::off_runtime("rollups", || {
            let mut out = Vec::new();
            for (resolution, per) in [("hour", 1i64), ("day", 24)] {
                let bucket = col("hour").floor_div(lit(per));
                let wanted = touched
                    .clone()
                    .lazy()
                    .with_column(bucket.clone().alias("bucket"))
                    .select([
                        col("device_id"),
                        col("sensor_id"),
                        col("quantity"),
                        col("bucket"),
                    ])
                    .unique(None, UniqueKeepStrategy::Any);
                let keys: Vec<Expr> = ["device_id", "sensor_id", "quantity", "bucket"]
                    .iter()
                    .map(|k| col(*k))
                    .collect();
                let sorted = || col("ts_ns").sort(SortOptions::default());
                let df = lazy(&reach)?
                    .select([
                        col("device_id"),
                        col("sensor_id"),
                        col("quantity"),
                        col("unit"),
                        col("ts_ns"),
                        col("value"),
                        col("quality"),
                    ])
                    .with_column(col("ts_ns").floor_div(lit(HOUR_NS)).alias("hour"))
                    .with_column(bucket.alias("bucket"))
                    .join(wanted, keys.clone(), keys, JoinArgs::new(JoinType::Inner))
                    .group_by([
                        col("device_id"),
                        col("sensor_id"),
                        col("quantity"),
                        col("unit"),
                        col("bucket"),
                    ])
                    .agg([
                        len().cast(DataType::Int64).alias("readings"),
                        col("quality")
                            .neq(lit(0))
                            .cast(DataType::Int64)
                            .sum()
                            .alias("flagged"),
                        col("value").min().alias("min_value"),
                        col("value").mean().alias("mean_value"),
                        col("value").max().alias("max_value"),
                        (sorted() - sorted().shift(lit(1)))
                            .max()
                            .alias("longest_gap_ns"),
                    ])
                    .with_column((col("bucket") * lit(per * HOUR_NS)).alias("bucket_start_ns"))
                    .collect()?;
                out.extend(buckets_of(&df, Some((resolution, version)))?);
            }
            Ok::<_, PolarsError>(out)
        })?;
    }
    // Every bucket held that no fresh file touched is kept as it was.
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
    // The files held now: those held before (their version kept) and the fresh ones.
    covered.retain(|p, _| names.contains(p.as_str()));
    for (rel, _) in &now {
        covered.entry(rel.clone()).or_insert(version_read as i64);
    }
    let rollups = batch(txn, SENSOR_ROLLUPS, columns(&buckets))?;
    let inputs = batch(
        txn,
        SENSOR_ROLLUP_INPUTS,
        vec![
            Arc::new(StringArray::from_iter_values(covered.keys())) as ArrayRef,
            Arc::new(Int64Array::from_iter_values(covered.values().copied())),
        ],
    )?;
    report.rows.insert(
        SENSOR_ROLLUPS.into(),
        txn.replace(SENSOR_ROLLUPS, vec![rollups]).await?,
    );
    report.rows.insert(
        SENSOR_ROLLUP_INPUTS.into(),
        txn.replace(SENSOR_ROLLUP_INPUTS, vec![inputs]).await?,
    );
    report.buckets_computed = Some(computed);
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

fn batch(txn: &Txn<'_>, table: &str, columns: Vec<ArrayRef>) -> Result<RecordBatch> {
    let schema = txn.schemas().get(table)?.arrow_schema();
    RecordBatch::try_new(schema, columns).map_err(read_err)
}

/// The buckets of a frame of rollup rows: `sensor_rollups` rows as stored, or fresh ones of
/// `(resolution, version)`.
fn buckets_of(df: &DataFrame, fresh: Option<(&'static str, i64)>) -> PolarsResult<Vec<Bucket>> {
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
    let stored = match fresh {
        Some(_) => None,
        None => Some((s("resolution")?, i("archive_version_read")?)),
    };
    Ok((0..df.height())
        .map(|k| {
            let (resolution, version) = match (&stored, fresh) {
                (_, Some(f)) => f,
                (Some((r, v)), None) => (
                    if r[k].as_deref() == Some("day") {
                        "day"
                    } else {
                        "hour"
                    },
                    v[k].unwrap_or(0),
                ),
                (None, None) => ("hour", 0),
            };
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
