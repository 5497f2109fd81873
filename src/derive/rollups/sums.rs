//! The buckets: readings summed up per device, sensor, quantity and UTC hour or day, and the
//! rows of `sensor_rollups` they are stored as.

use arrow::array::{Array, ArrayRef, AsArray, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Float64Type, Int32Type, Int64Type};
use rustc_hash::{FxHashMap, FxHashSet};
use std::sync::Arc;

pub(super) const HOUR_NS: i64 = 3_600_000_000_000;
pub(super) const DAY_NS: i64 = 24 * HOUR_NS;

/// The columns of `sensor_readings` the buckets are summed from, as [`sum_up`] reads them.
pub(super) fn reading_columns() -> [(&'static str, DataType); 7] {
    [
        ("device_id", DataType::Utf8),
        ("sensor_id", DataType::Utf8),
        ("quantity", DataType::Utf8),
        ("unit", DataType::Utf8),
        ("ts_ns", DataType::Int64),
        ("value", DataType::Float64),
        ("quality", DataType::Int32),
    ]
}

/// One bucket of one sensor.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Bucket {
    pub device_id: String,
    pub sensor_id: String,
    pub quantity: String,
    pub unit: String,
    pub resolution: &'static str,
    pub start_ns: i64,
    pub readings: i64,
    pub flagged: i64,
    pub min: Option<f64>,
    pub mean: Option<f64>,
    pub max: Option<f64>,
    pub longest_gap_ns: Option<i64>,
    pub version: i64,
}

/// (device, sensor, quantity, hour or day number since the epoch).
pub(super) type Channel = (String, String, String, i64);

impl Bucket {
    pub fn key(&self) -> (String, String, String, &'static str, i64) {
        (
            self.device_id.clone(),
            self.sensor_id.clone(),
            self.quantity.clone(),
            self.resolution,
            self.start_ns,
        )
    }

    /// The bucket's channel and hour (an hour bucket) or day (a day bucket).
    fn channel(&self) -> Channel {
        let per = match self.resolution {
            "hour" => HOUR_NS,
            _ => DAY_NS,
        };
        (
            self.device_id.clone(),
            self.sensor_id.clone(),
            self.quantity.clone(),
            self.start_ns.div_euclid(per),
        )
    }
}

/// The hours new rows fall in, and their days: the buckets to recompute.
#[derive(Default)]
pub(super) struct Touched {
    pub hours: FxHashSet<Channel>,
    pub days: FxHashSet<Channel>,
}

impl Touched {
    /// The hours and days of every row of `batches` (read as [`reading_columns`]).
    pub fn of(batches: &[RecordBatch]) -> Touched {
        let mut t = Touched::default();
        let mut last: Option<(&str, &str, &str, i64)> = None;
        for b in batches {
            let (d, s, q) = (strings(b, 0), strings(b, 1), strings(b, 2));
            let ts = b.column(4).as_primitive::<Int64Type>();
            for i in 0..b.num_rows() {
                if d.is_null(i) || s.is_null(i) || q.is_null(i) || ts.is_null(i) {
                    continue;
                }
                let key = (
                    d.value(i),
                    s.value(i),
                    q.value(i),
                    ts.value(i).div_euclid(HOUR_NS),
                );
                if last != Some(key) {
                    let (d, s, q, h) = key;
                    t.hours.insert((d.into(), s.into(), q.into(), h));
                    t.days
                        .insert((d.into(), s.into(), q.into(), h.div_euclid(24)));
                    last = Some(key);
                }
            }
        }
        t
    }

    /// Whether a stored bucket is one of those recomputed.
    pub fn reaches(&self, b: &Bucket) -> bool {
        match b.resolution {
            "hour" => self.hours.contains(&b.channel()),
            _ => self.days.contains(&b.channel()),
        }
    }
}

fn strings(b: &RecordBatch, i: usize) -> &StringArray {
    b.column(i).as_string::<i32>()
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

/// (device, sensor, quantity, unit) of a row.
type Row<'a> = (&'a str, &'a str, &'a str, &'a str);
type Key<'a> = (Row<'a>, &'static str, i64);

/// The hour and day buckets of the rows of `batches` (read as [`reading_columns`]) within
/// `span` (ns, inclusive): of every hour and day when `touched` is None, else of its hours and
/// days only. Summed here rather than by a group-by: a night's buckets are a few hundred
/// groups of a day's readings, and a polars group-by's setup was most of a night's rollups.
pub(super) fn sum_up(
    batches: &[RecordBatch],
    span: (i64, i64),
    touched: Option<&Touched>,
    version: i64,
) -> Vec<Bucket> {
    let mut index: FxHashMap<Key<'_>, usize> = FxHashMap::default();
    let mut sums: Vec<(Key<'_>, Sums)> = Vec::new();
    // A log's rows come sensor by sensor in time order: a row's channel is most often the
    // last row's, and its bucket of each resolution too (kept with whether it is wanted).
    let mut channel: Option<Row<'_>> = None;
    let mut last: [Option<(i64, Option<usize>)>; 2] = [None, None];
    for b in batches {
        let (device, sensor, quantity, unit) =
            (strings(b, 0), strings(b, 1), strings(b, 2), strings(b, 3));
        let ts_ns = b.column(4).as_primitive::<Int64Type>();
        let value = b.column(5).as_primitive::<Float64Type>();
        let quality = b.column(6).as_primitive::<Int32Type>();
        for i in 0..b.num_rows() {
            if device.is_null(i) || sensor.is_null(i) || quantity.is_null(i) || ts_ns.is_null(i) {
                continue;
            }
            let t = ts_ns.value(i);
            if t < span.0 || t > span.1 {
                continue;
            }
            let u = if unit.is_null(i) { "" } else { unit.value(i) };
            let row = (device.value(i), sensor.value(i), quantity.value(i), u);
            if channel != Some(row) {
                channel = Some(row);
                last = [None, None];
            }
            let hour = t.div_euclid(HOUR_NS);
            for (r, resolution, bucket) in [(0, "hour", hour), (1, "day", hour.div_euclid(24))] {
                let at = match last[r] {
                    Some((k, at)) if k == bucket => at,
                    _ => {
                        let (d, s, q, _) = row;
                        let channel = || (d.to_string(), s.to_string(), q.to_string(), bucket);
                        let wanted = touched.is_none_or(|t| match r {
                            0 => t.hours.contains(&channel()),
                            _ => t.days.contains(&channel()),
                        });
                        let key = (row, resolution, bucket);
                        let at = wanted.then(|| {
                            *index.entry(key).or_insert_with(|| {
                                sums.push((key, Sums::default()));
                                sums.len() - 1
                            })
                        });
                        last[r] = Some((bucket, at));
                        at
                    }
                };
                let Some(at) = at else { continue };
                let b = &mut sums[at].1;
                b.readings += 1;
                b.flagged += i64::from(!quality.is_null(i) && quality.value(i) != 0);
                if !value.is_null(i) {
                    let v = value.value(i);
                    b.values += 1;
                    b.sum += v;
                    b.min = Some(b.min.map_or(v, |m| m.min(v)));
                    b.max = Some(b.max.map_or(v, |m| m.max(v)));
                }
                b.ts_ns.push(t);
            }
        }
    }
    sums.into_iter()
        .map(|(((d, s, q, u), resolution, bucket), mut b)| {
            b.ts_ns.sort_unstable();
            let per = if resolution == "hour" {
                HOUR_NS
            } else {
                DAY_NS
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
        .collect()
}

/// The columns of `sensor_rollups` in the schema's order, as [`buckets_of`] reads them.
pub(super) fn rollup_columns() -> [(&'static str, DataType); 13] {
    [
        ("device_id", DataType::Utf8),
        ("sensor_id", DataType::Utf8),
        ("quantity", DataType::Utf8),
        ("unit", DataType::Utf8),
        ("resolution", DataType::Utf8),
        ("bucket_start_ns", DataType::Int64),
        ("readings", DataType::Int64),
        ("flagged", DataType::Int64),
        ("min_value", DataType::Float64),
        ("mean_value", DataType::Float64),
        ("max_value", DataType::Float64),
        ("longest_gap_ns", DataType::Int64),
        ("archive_version_read", DataType::Int64),
    ]
}

/// The buckets of `sensor_rollups` rows as stored (read as [`rollup_columns`]).
pub(super) fn buckets_of(batches: &[RecordBatch]) -> Vec<Bucket> {
    let mut out = Vec::new();
    for b in batches {
        let s = |i: usize, k: usize| {
            let a = strings(b, i);
            (!a.is_null(k)).then(|| a.value(k).to_string())
        };
        let n = |i: usize, k: usize| {
            let a = b.column(i).as_primitive::<Int64Type>();
            (!a.is_null(k)).then(|| a.value(k))
        };
        let f = |i: usize, k: usize| {
            let a = b.column(i).as_primitive::<Float64Type>();
            (!a.is_null(k)).then(|| a.value(k))
        };
        for k in 0..b.num_rows() {
            out.push(Bucket {
                device_id: s(0, k).unwrap_or_default(),
                sensor_id: s(1, k).unwrap_or_default(),
                quantity: s(2, k).unwrap_or_default(),
                unit: s(3, k).unwrap_or_default(),
                resolution: match s(4, k).as_deref() {
                    Some("day") => "day",
                    _ => "hour",
                },
                start_ns: n(5, k).unwrap_or(0),
                readings: n(6, k).unwrap_or(0),
                flagged: n(7, k).unwrap_or(0),
                min: f(8, k),
                mean: f(9, k),
                max: f(10, k),
                longest_gap_ns: n(11, k),
                version: n(12, k).unwrap_or(0),
            });
        }
    }
    out
}

/// The `sensor_rollups` columns of `buckets`, in the schema's order.
pub(super) fn columns(buckets: &[Bucket]) -> Vec<ArrayRef> {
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
