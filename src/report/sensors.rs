//! The report's sensor section: the last days of each device as charts (buckets aggregated
//! by the query), the quiet devices, the year from the rollups, readings per day.

use super::page::{escape, table, Section};
use super::plots::{Chart, Marks, Series};
use super::sections::{figure, polars_err, strings, utc, DAY_NS};
use super::ReportError;
use crate::archive::Snapshot;
use crate::ingest::sensors::quality;
use crate::query::{float_values, int_values, sql};
use std::collections::BTreeMap;
use std::fmt::Write;

/// Buckets a sensor chart's window is cut into (half-hours over a week).
const BUCKETS: i64 = 336;

/// A time axis's unit, by the span it covers: its name and length (ns).
fn time_unit(span_ns: i64) -> (&'static str, f64) {
    if span_ns < 120_000_000_000 {
        ("seconds", 1e9)
    } else if span_ns < 2 * 3_600_000_000_000 {
        ("minutes", 6e10)
    } else if span_ns < 2 * DAY_NS {
        ("hours", 3.6e12)
    } else {
        ("days", DAY_NS as f64)
    }
}

/// A chart per device and quantity of the last `days` days, up to the newest reading; the
/// devices quiet over that window; readings and flagged readings per device and day.
pub async fn sensors(
    s: &Snapshot,
    days: u32,
) -> Result<Option<(Section, usize, Vec<(String, String)>)>, ReportError> {
    let rolled = s.table_names().any(|t| t == "sensor_rollups");
    let Some(w) = window(s, days, rolled).await? else {
        return Ok(None);
    };
    let (end, start) = (w.end, w.start);
    let quiet: Vec<(String, String)> = w.quiet.iter().map(|(n, l)| (n.clone(), utc(*l))).collect();
    let mut body = format!(
        "<p class=\"note\">The {days} days up to the newest reading ({}). A chart per device and quantity over its readings in that window, cut into at most {BUCKETS} buckets (two readings of a sensor a bucket or more): each line a sensor's mean per bucket, a symbol per quality flag where a bucket holds a reading with that flag (named in the legend), grey where no sensor of the chart read.</p>",
        utc(end),
    );
    if !quiet.is_empty() {
        let list: Vec<String> = quiet
            .iter()
            .map(|(d, t)| format!("{} ({t})", escape(d)))
            .collect();
        let _ = write!(
            body,
            "<p class=\"bad\">Quiet over the window (last reading): {}</p>",
            list.join(", ")
        );
    }
    let mut n = 0;
    for d in &w.devices {
        // Two readings of a sensor a bucket at least, so that a line is a line and a gap a
        // gap, not every other bucket.
        let per_sensor = d.readings / d.sensors.max(1);
        let buckets = (per_sensor / 2).clamp(1, BUCKETS);
        n += device_charts(s, &d.name, (d.first_ns, d.last_ns), buckets, &mut body).await?;
    }
    if rolled {
        n += year_overview(s, end, &mut body).await?;
    }
    let per_day = sql(
        s,
        &format!(
            "SELECT device_id, date, count(*) AS readings, sum(CASE WHEN quality = 0 THEN 0 ELSE 1 END) AS flagged \
             FROM sensor_readings WHERE ts_ns >= {start} GROUP BY device_id, date ORDER BY device_id, date"
        ),
    )
    .await?;
    body.push_str("<h3>Readings and flagged readings per device and day</h3>");
    body.push_str(&table(&per_day));
    Ok(Some((
        Section {
            id: "sensors",
            title: "Sensors",
            body,
        },
        n,
        quiet,
    )))
}

/// A device's readings in the charted window.
struct InWindow {
    name: String,
    first_ns: i64,
    last_ns: i64,
    readings: i64,
    sensors: i64,
}

/// The charted window: its end (the newest reading) and start, the devices that read in it,
/// and those quiet over it with their last reading.
struct Window {
    end: i64,
    start: i64,
    devices: Vec<InWindow>,
    quiet: Vec<(String, i64)>,
}

/// A single Int64 aggregate of a query, if any row has one.
async fn one_value(s: &Snapshot, sql_text: &str) -> Result<Option<i64>, ReportError> {
    let df = sql(s, sql_text).await?;
    Ok(int_values(&df, "v")
        .map_err(polars_err)?
        .first()
        .copied()
        .flatten())
}

/// Per device, an Int64 aggregate of a query of (device_id, v).
async fn per_device(s: &Snapshot, sql_text: &str) -> Result<BTreeMap<String, i64>, ReportError> {
    let df = sql(s, sql_text).await?;
    let names = strings(&df, "device_id")?;
    let values = int_values(&df, "v").map_err(polars_err)?;
    Ok(names
        .into_iter()
        .zip(values)
        .filter_map(|(n, v)| Some((n?, v?)))
        .collect())
}

/// The window of the `days` days up to the newest reading. With rollups, the readings read
/// are only those of the window and after the rollups' newest hour (the rest are pruned by
/// their files' and row groups' statistics), so that a year of readings is not held: the
/// newest reading, and a quiet device's last one, are looked up from its newest hour on.
async fn window(s: &Snapshot, days: u32, rolled: bool) -> Result<Option<Window>, ReportError> {
    // The readings from the rollups' newest hour on (all of them without rollups).
    let rolled_hour =
        match rolled {
            true => one_value(
                s,
                "SELECT max(bucket_start_ns) AS v FROM sensor_rollups WHERE resolution = 'hour'",
            )
            .await?,
            false => None,
        };
    let since = rolled_hour.map_or(String::new(), |h| format!("WHERE ts_ns >= {h}"));
    let Some(end) = one_value(
        s,
        &format!("SELECT max(ts_ns) AS v FROM sensor_readings {since}"),
    )
    .await?
    else {
        return Ok(None);
    };
    let start = end - i64::from(days) * DAY_NS + 1;
    let inside = sql(
        s,
        &format!(
            "SELECT device_id, min(ts_ns) AS first_ns, max(ts_ns) AS last_ns, count(*) AS readings, \
             count(DISTINCT sensor_id) AS sensors FROM sensor_readings WHERE ts_ns >= {start} \
             GROUP BY device_id ORDER BY device_id"
        ),
    )
    .await?;
    let names = strings(&inside, "device_id")?;
    let (firsts, lasts, readings, sensors) = (
        int_values(&inside, "first_ns").map_err(polars_err)?,
        int_values(&inside, "last_ns").map_err(polars_err)?,
        int_values(&inside, "readings").map_err(polars_err)?,
        int_values(&inside, "sensors").map_err(polars_err)?,
    );
    let devices: Vec<InWindow> = (0..inside.height())
        .filter_map(|i| {
            Some(InWindow {
                name: names[i].clone()?,
                first_ns: firsts[i]?,
                last_ns: lasts[i]?,
                readings: readings[i].unwrap_or(0),
                sensors: sensors[i].unwrap_or(1),
            })
        })
        .collect();
    // Every device's last reading, or (with rollups) its newest hour, then its last reading
    // from that hour on.
    let mut last = per_device(
        s,
        &format!(
            "SELECT device_id, max(ts_ns) AS v FROM sensor_readings {since} GROUP BY device_id"
        ),
    )
    .await?;
    if rolled {
        let hours = per_device(
            s,
            "SELECT device_id, max(bucket_start_ns) AS v FROM sensor_rollups WHERE resolution = 'hour' GROUP BY device_id",
        )
        .await?;
        let older: Vec<(String, i64)> = hours
            .into_iter()
            .filter(|(d, _)| !last.contains_key(d))
            .collect();
        for (device, hour) in older {
            let at = one_value(
                s,
                &format!(
                    "SELECT max(ts_ns) AS v FROM sensor_readings WHERE device_id = '{}' AND ts_ns >= {hour}",
                    device.replace('\'', "''")
                ),
            )
            .await?;
            if let Some(at) = at {
                last.insert(device, at);
            }
        }
    }
    let quiet = last.into_iter().filter(|(_, l)| *l < start).collect();
    Ok(Some(Window {
        end,
        start,
        devices,
        quiet,
    }))
}

/// Per device and quantity, the daily means of the year up to `end` from `sensor_rollups`
/// (no reading is read again), flagged days marked.
async fn year_overview(s: &Snapshot, end: i64, body: &mut String) -> Result<usize, ReportError> {
    // The 365 UTC days up to the newest reading's, from a midnight (a day bucket's start).
    let from = (end.div_euclid(DAY_NS) - 364) * DAY_NS;
    let rows = sql(
        s,
        &format!(
            "SELECT device_id, quantity, unit, sensor_id, bucket_start_ns, mean_value, flagged \
             FROM sensor_rollups WHERE resolution = 'day' AND bucket_start_ns >= {from} \
             ORDER BY device_id, quantity, sensor_id, bucket_start_ns"
        ),
    )
    .await?;
    if rows.height() == 0 {
        return Ok(0);
    }
    let (dev, qty, unit, sensor) = (
        strings(&rows, "device_id")?,
        strings(&rows, "quantity")?,
        strings(&rows, "unit")?,
        strings(&rows, "sensor_id")?,
    );
    let start = int_values(&rows, "bucket_start_ns").map_err(polars_err)?;
    let mean = float_values(&rows, "mean_value").map_err(polars_err)?;
    let flagged = int_values(&rows, "flagged").map_err(polars_err)?;
    let day = |t: i64| ((t - from) / DAY_NS) as f64;
    let mut charts: BTreeMap<
        (String, String, String),
        BTreeMap<String, BTreeMap<i64, Option<f64>>>,
    > = BTreeMap::new();
    let mut marks: BTreeMap<(String, String, String), Marks> = BTreeMap::new();
    for i in 0..rows.height() {
        let key = (
            dev[i].clone().unwrap_or_default(),
            qty[i].clone().unwrap_or_default(),
            unit[i].clone().unwrap_or_default(),
        );
        let t = start[i].unwrap_or(0);
        if let (Some(m), true) = (mean[i], flagged[i].unwrap_or(0) > 0) {
            marks
                .entry(key.clone())
                .or_insert_with(|| Marks {
                    name: "a flagged reading that day".into(),
                    points: vec![],
                })
                .points
                .push((day(t), m));
        }
        charts
            .entry(key)
            .or_default()
            .entry(sensor[i].clone().unwrap_or_default())
            .or_default()
            .insert(t, mean[i]);
    }
    let _ = write!(
        body,
        "<h3>The year up to {}, daily (from sensor_rollups)</h3>",
        utc(end)
    );
    let x_label = format!("days since {}", utc(from));
    for ((device, quantity, unit), sensors) in &charts {
        // A day without a reading breaks the line.
        let series = sensors
            .iter()
            .map(|(name, days)| {
                let (lo, hi) = (
                    *days.keys().next().unwrap_or(&0),
                    *days.keys().last().unwrap_or(&0),
                );
                Series {
                    name: name.clone(),
                    points: (0..=(hi - lo) / DAY_NS)
                        .map(|k| {
                            let t = lo + k * DAY_NS;
                            (day(t), days.get(&t).copied().flatten())
                        })
                        .collect(),
                }
            })
            .collect();
        let title = format!("{device}: {quantity}, daily mean over the year");
        let y = format!("{quantity} ({unit})");
        let key = (device.clone(), quantity.clone(), unit.clone());
        body.push_str(&figure(&Chart {
            marks: marks.remove(&key).into_iter().collect(),
            x_range: Some((0.0, 365.0)),
            ..Chart::lines(&title, &x_label, &y, series)
        })?);
    }
    Ok(charts.len())
}

/// A chart bucket's (quantity, unit, sensor, bucket).
type BucketKey = (String, String, String, i64);

/// Each row's key of a frame of per-bucket rows (columns quantity, unit, sensor_id, b).
fn bucket_keys(df: &polars::prelude::DataFrame) -> Result<Vec<BucketKey>, ReportError> {
    let (qty, unit, sensor) = (
        strings(df, "quantity")?,
        strings(df, "unit")?,
        strings(df, "sensor_id")?,
    );
    let b = int_values(df, "b").map_err(polars_err)?;
    Ok((0..df.height())
        .map(|i| {
            (
                qty[i].clone().unwrap_or_default(),
                unit[i].clone().unwrap_or_default(),
                sensor[i].clone().unwrap_or_default(),
                b[i].unwrap_or(0),
            )
        })
        .collect())
}

/// The charts of one device's readings from `first` to `last` (ns), one per quantity, in
/// `buckets` buckets aggregated by the query.
async fn device_charts(
    s: &Snapshot,
    device: &str,
    (first, last): (i64, i64),
    buckets: i64,
    body: &mut String,
) -> Result<usize, ReportError> {
    let bucket = ((last - first) / buckets + 1).max(1);
    let device_sql = device.replace('\'', "''");
    let rows = sql(
        s,
        &format!(
            "SELECT quantity, unit, sensor_id, CAST((ts_ns - {first}) / {bucket} AS BIGINT) AS b, \
             avg(value) AS mean FROM sensor_readings WHERE device_id = '{device_sql}' AND ts_ns >= {first} \
             GROUP BY quantity, unit, sensor_id, b ORDER BY quantity, sensor_id, b"
        ),
    )
    .await?;
    // The flags of each bucket: its distinct quality values, OR-ed here (few rows: only
    // buckets that hold a flagged reading).
    let flags = sql(
        s,
        &format!(
            "SELECT quantity, unit, sensor_id, CAST((ts_ns - {first}) / {bucket} AS BIGINT) AS b, quality \
             FROM sensor_readings WHERE device_id = '{device_sql}' AND ts_ns >= {first} AND quality <> 0 \
             GROUP BY quantity, unit, sensor_id, b, quality"
        ),
    )
    .await?;
    let mut flagged: BTreeMap<BucketKey, i32> = BTreeMap::new();
    let quality = int_values(&flags, "quality").map_err(polars_err)?;
    for (key, q) in bucket_keys(&flags)?.into_iter().zip(quality) {
        *flagged.entry(key).or_default() |= q.unwrap_or(0) as i32;
    }
    let mean = float_values(&rows, "mean").map_err(polars_err)?;
    // (quantity, unit) → sensor → bucket → (mean, the flags of its readings)
    type Buckets = BTreeMap<i64, (Option<f64>, i32)>;
    let mut charts: BTreeMap<(String, String), BTreeMap<String, Buckets>> = BTreeMap::new();
    for (key, mean) in bucket_keys(&rows)?.into_iter().zip(mean) {
        let bits = flagged.get(&key).copied().unwrap_or(0);
        let (q, u, name, k) = key;
        charts
            .entry((q, u))
            .or_default()
            .entry(name)
            .or_default()
            .insert(k, (mean, bits));
    }
    let (unit_name, unit_ns) = time_unit(last - first);
    // A bucket's centre, and its width, in the axis's unit.
    let at = |k: i64| (k as f64 + 0.5) * bucket as f64 / unit_ns;
    let width = bucket as f64 / unit_ns;
    let x_label = format!("{unit_name} since {}", utc(first));
    for ((quantity, unit), sensors) in &charts {
        let occupied: std::collections::BTreeSet<i64> =
            sensors.values().flat_map(|m| m.keys().copied()).collect();
        let (lo, hi) = (
            *occupied.first().unwrap_or(&0),
            *occupied.last().unwrap_or(&0),
        );
        let mut series = Vec::new();
        // A bucket with no value (its readings missing) is marked at the chart's lowest mean.
        let floor = sensors
            .values()
            .flat_map(|m| m.values().filter_map(|v| v.0))
            .fold(f64::INFINITY, f64::min);
        let floor = if floor.is_finite() { floor } else { 0.0 };
        let mut by_flag: BTreeMap<i32, Vec<(f64, f64)>> = BTreeMap::new();
        for (name, buckets) in sensors {
            for (&k, &(m, bits)) in buckets.iter().filter(|(_, v)| v.1 != 0) {
                for (flag, _) in quality::NAMES.iter().filter(|(f, _)| bits & f != 0) {
                    by_flag
                        .entry(*flag)
                        .or_default()
                        .push((at(k), m.unwrap_or(floor)));
                }
            }
            series.push(Series {
                name: name.clone(),
                points: (lo..=hi)
                    .map(|k| (at(k), buckets.get(&k).and_then(|v| v.0)))
                    .collect(),
            });
        }
        // Runs of buckets no sensor of the chart read.
        let mut shaded = Vec::new();
        let mut k = lo;
        while k <= hi {
            if !occupied.contains(&k) {
                let from = k;
                while k <= hi && !occupied.contains(&k) {
                    k += 1;
                }
                shaded.push((at(from) - width / 2.0, at(k - 1) + width / 2.0));
            }
            k += 1;
        }
        let marks = quality::NAMES
            .iter()
            .filter_map(|(flag, name)| {
                Some(Marks {
                    name: format!("flagged: {name}"),
                    points: by_flag.remove(flag)?,
                })
            })
            .collect();
        let title = format!("{device}: {quantity}");
        let y = format!("{quantity} ({unit})");
        body.push_str(&figure(&Chart {
            title: &title,
            x_label: &x_label,
            y_label: &y,
            series,
            marks,
            shaded,
            x_range: None,
        })?);
    }
    Ok(charts.len())
}
