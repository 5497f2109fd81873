//! The buckets: readings summed up per device, sensor, quantity and UTC hour or day, and the
//! rows of `sensor_rollups` they are stored as.

use arrow::array::{Array, ArrayRef, AsArray, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Float64Type, Int32Type, Int64Type};
use rustc_hash::{FxHashMap, FxHashSet};
use std::sync::Arc;

pub(super) const HOUR_NS: i64 = 3_600_000_000_000;
pub(super) const DAY_NS: i64 = 24 * HOUR_NS;

/// The columns of `sensor_readings` the buckets are summed from, as [`sum_up`] reads them
/// (the names as dictionaries: a file's are a few values, compared by key row by row).
pub(super) fn reading_columns() -> [(&'static str, DataType); 7] {
    let names = super::read::dictionary();
    [
        ("device_id", names.clone()),
        ("sensor_id", names.clone()),
        ("quantity", names.clone()),
        ("unit", names),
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
    pub fn key(&self) -> (&str, &str, &str, &'static str, i64) {
        (
            &self.device_id,
            &self.sensor_id,
            &self.quantity,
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
        for b in batches {
            let mut last: Option<(i32, i32, i32, i64)> = None;
            let (d, s, q) = (Names::of(b, 0), Names::of(b, 1), Names::of(b, 2));
            let ts = b.column(4).as_primitive::<Int64Type>();
            for i in 0..b.num_rows() {
                let (Some(kd), Some(ks), Some(kq)) = (d.key(i), s.key(i), q.key(i)) else {
                    continue;
                };
                if ts.is_null(i) {
                    continue;
                }
                let key = (kd, ks, kq, ts.value(i).div_euclid(HOUR_NS));
                if last != Some(key) {
                    let (d, s, q, h) = (d.name(kd), s.name(ks), q.name(kq), key.3);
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

/// A column of names read as a dictionary ([`reading_columns`]): a key per row, and the
/// names the keys stand for.
struct Names<'a> {
    keys: &'a arrow::array::Int32Array,
    names: &'a StringArray,
}

impl<'a> Names<'a> {
    fn of(b: &'a RecordBatch, i: usize) -> Names<'a> {
        let d = b.column(i).as_dictionary::<Int32Type>();
        Names {
            keys: d.keys(),
            names: d.values().as_string::<i32>(),
        }
    }

    /// Row `i`'s key; None for a missing name.
    fn key(&self, i: usize) -> Option<i32> {
        (!self.keys.is_null(i)).then(|| self.keys.value(i))
    }

    fn name(&self, key: i32) -> &'a str {
        self.names.value(key as usize)
    }
}

/// One hour's running sums of one channel.
struct Hour {
    readings: i64,
    flagged: i64,
    values: usize,
    sum: f64,
    min: f64,
    max: f64,
    /// Every reading's time (sorted at the end: a log's are in order already).
    ts_ns: Vec<i64>,
}

impl Default for Hour {
    fn default() -> Hour {
        Hour {
            readings: 0,
            flagged: 0,
            values: 0,
            sum: 0.0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            ts_ns: Vec::new(),
        }
    }
}

impl Hour {
    fn add(&mut self, o: &Hour) {
        self.readings += o.readings;
        self.flagged += o.flagged;
        self.values += o.values;
        self.sum += o.sum;
        self.min = self.min.min(o.min);
        self.max = self.max.max(o.max);
    }

    /// The bucket these sums make, starting at `start_ns`.
    fn bucket(
        &self,
        (d, s, q, u): Row<'_>,
        (resolution, start_ns): (&'static str, i64),
        longest_gap_ns: Option<i64>,
        version: i64,
    ) -> Bucket {
        let some = self.values > 0;
        Bucket {
            device_id: d.to_string(),
            sensor_id: s.to_string(),
            quantity: q.to_string(),
            unit: u.to_string(),
            resolution,
            start_ns,
            readings: self.readings,
            flagged: self.flagged,
            min: some.then_some(self.min),
            mean: some.then(|| self.sum / self.values as f64),
            max: some.then_some(self.max),
            longest_gap_ns,
            version,
        }
    }
}

/// (device, sensor, quantity, unit) of a row.
type Row<'a> = (&'a str, &'a str, &'a str, &'a str);

/// The hour and day buckets of the rows of `batches` (read as [`reading_columns`]) within
/// `span` (ns, inclusive): of every hour and day when `touched` is None, else of its hours and
/// days only. Summed here rather than by a group-by: a night's buckets are a few hundred
/// groups of a day's readings, and a polars group-by's setup was most of a night's rollups.
/// Rows are summed per hour, a run of rows of one channel and hour at a time (a log's rows
/// come channel by channel in time order), and a day is the sum of its hours.
pub(super) fn sum_up(
    batches: &[RecordBatch],
    span: (i64, i64),
    touched: Option<&Touched>,
    version: i64,
) -> Vec<Bucket> {
    let mut index: FxHashMap<(Row<'_>, i64), usize> = FxHashMap::default();
    let mut hours: Vec<((Row<'_>, i64), Hour)> = Vec::new();
    for b in batches {
        let (device, sensor, quantity, unit) = (
            Names::of(b, 0),
            Names::of(b, 1),
            Names::of(b, 2),
            Names::of(b, 3),
        );
        let ts_ns = b.column(4).as_primitive::<Int64Type>();
        let value = b.column(5).as_primitive::<Float64Type>();
        let quality = b.column(6).as_primitive::<Int32Type>();
        let keys = |i: usize| {
            let k = (
                device.key(i)?,
                sensor.key(i)?,
                quantity.key(i)?,
                unit.key(i),
            );
            (!ts_ns.is_null(i)).then_some(k)
        };
        let (n, mut i) = (b.num_rows(), 0);
        while i < n {
            let Some(run) = keys(i) else {
                i += 1;
                continue;
            };
            let hour = ts_ns.value(i).div_euclid(HOUR_NS);
            let row = (
                device.name(run.0),
                sensor.name(run.1),
                quantity.name(run.2),
                run.3.map_or("", |k| unit.name(k)),
            );
            // A day is wanted whole when one of its hours is (see `Touched`).
            let day = hour.div_euclid(24);
            let wanted = touched.is_none_or(|t| {
                t.days
                    .contains(&(row.0.to_string(), row.1.to_string(), row.2.to_string(), day))
            });
            let at = *index.entry((row, hour)).or_insert_with(|| {
                hours.push(((row, hour), Hour::default()));
                hours.len() - 1
            });
            let h = &mut hours[at].1;
            let mut sums = Hour::default();
            while i < n && keys(i) == Some(run) {
                let t = ts_ns.value(i);
                if t.div_euclid(HOUR_NS) != hour {
                    break;
                }
                let k = i;
                i += 1;
                if !wanted || t < span.0 || t > span.1 {
                    continue;
                }
                sums.readings += 1;
                sums.flagged += i64::from(!quality.is_null(k) && quality.value(k) != 0);
                if !value.is_null(k) {
                    let v = value.value(k);
                    sums.values += 1;
                    sums.sum += v;
                    sums.min = sums.min.min(v);
                    sums.max = sums.max.max(v);
                }
                h.ts_ns.push(t);
            }
            h.add(&sums);
        }
    }
    hours.retain(|(_, h)| h.readings > 0);
    hours.sort_by(|a, b| a.0.cmp(&b.0));
    let mut out = Vec::new();
    let mut day: Option<Day<'_>> = None;
    let gap = |ts: &[i64]| ts.windows(2).map(|w| w[1] - w[0]).max();
    for ((row, hour), mut h) in hours {
        h.ts_ns.sort_unstable();
        let (first, last) = (h.ts_ns[0], h.ts_ns[h.ts_ns.len() - 1]);
        let hour_gap = gap(&h.ts_ns);
        let channel = || {
            (
                row.0.to_string(),
                row.1.to_string(),
                row.2.to_string(),
                hour,
            )
        };
        if touched.is_none_or(|t| t.hours.contains(&channel())) {
            out.push(h.bucket(row, ("hour", hour * HOUR_NS), hour_gap, version));
        }
        let this_day = hour.div_euclid(24);
        match &mut day {
            Some(d) if d.row == row && d.day == this_day => {
                d.sums.add(&h);
                let across = first - d.last_ns;
                d.longest = [d.longest, hour_gap, Some(across)]
                    .into_iter()
                    .flatten()
                    .max();
                d.last_ns = last;
            }
            _ => {
                if let Some(d) = day.take() {
                    out.push(d.bucket(version));
                }
                let mut sums = Hour::default();
                sums.add(&h);
                day = Some(Day {
                    row,
                    day: this_day,
                    sums,
                    longest: hour_gap,
                    last_ns: last,
                });
            }
        }
    }
    out.extend(day.map(|d| d.bucket(version)));
    out
}

/// A day being summed from its hours: its sums, its longest gap so far, and the time of its
/// last reading so far.
struct Day<'a> {
    row: Row<'a>,
    day: i64,
    sums: Hour,
    longest: Option<i64>,
    last_ns: i64,
}

impl Day<'_> {
    fn bucket(&self, version: i64) -> Bucket {
        let start = ("day", self.day * DAY_NS);
        self.sums.bucket(self.row, start, self.longest, version)
    }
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
