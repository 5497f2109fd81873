//! The report's sections, each from queries of the pinned version: a section is left out
//! when the archive holds no record of its kind.

use super::page::{escape, table, Section};
use super::plots::{svg, Chart, Series};
use super::ReportError;
use crate::archive::Snapshot;
use crate::query::{self, float_values, int_values, sql};
use polars::prelude::DataFrame;
use std::collections::BTreeMap;
use std::fmt::Write;

const DAY_NS: i64 = 86_400_000_000_000;
/// Buckets a sensor chart's window is cut into (half-hours over a week).
const BUCKETS: i64 = 336;

fn polars_err(e: polars::prelude::PolarsError) -> ReportError {
    ReportError::Query(query::QueryError::Sql {
        message: e.to_string(),
        hint: String::new(),
    })
}

fn strings(df: &DataFrame, name: &str) -> Result<Vec<Option<String>>, ReportError> {
    let c = df
        .column(name)
        .and_then(|c| c.cast(&polars::prelude::DataType::String))
        .map_err(polars_err)?;
    Ok(c.str()
        .map_err(polars_err)?
        .iter()
        .map(|s| s.map(String::from))
        .collect())
}

fn utc(ts_ns: i64) -> String {
    chrono::DateTime::from_timestamp_nanos(ts_ns)
        .format("%Y-%m-%d %H:%M UTC")
        .to_string()
}

fn figure(c: &Chart<'_>) -> Result<String, ReportError> {
    Ok(format!(
        "<figure>{}</figure>",
        svg(c).map_err(ReportError::Chart)?
    ))
}

/// The newest run or ingest that committed a version up to this one (the night's; a
/// calibration or a derivation since is not the night): its sources and what it quarantined.
pub async fn night(s: &Snapshot) -> Result<Option<Section>, ReportError> {
    if !s.table_names().any(|t| t == "runs") {
        return Ok(None);
    }
    let runs = sql(
        s,
        &format!(
            "SELECT run_id, command, operation, status, archive_version_read, archive_version_written, \
             started_ns, finished_ns, sources_ingested, sources_skipped, sources_rejected, report_json \
             FROM runs WHERE archive_version_written <= {} AND operation IN ('run', 'ingest') \
             ORDER BY archive_version_written DESC LIMIT 1",
            s.version()
        ),
    )
    .await?;
    if runs.height() == 0 {
        return Ok(None);
    }
    let run_id = strings(&runs, "run_id")?[0].clone().unwrap_or_default();
    let started = int_values(&runs, "started_ns").map_err(polars_err)?[0].unwrap_or(0);
    let finished = int_values(&runs, "finished_ns").map_err(polars_err)?[0].unwrap_or(0);
    let mut body = String::new();
    let _ = write!(
        body,
        "<p>{} <code>{}</code>: status <b>{}</b>, started {}, {:.1} s; wrote version {}.</p>",
        escape(&strings(&runs, "operation")?[0].clone().unwrap_or_default()),
        escape(&strings(&runs, "command")?[0].clone().unwrap_or_default()),
        escape(&strings(&runs, "status")?[0].clone().unwrap_or_default()),
        utc(started),
        (finished - started) as f64 / 1e9,
        int_values(&runs, "archive_version_written").map_err(polars_err)?[0].unwrap_or(0),
    );
    // Each source of the run, as its report recorded it.
    let report: Option<serde_json::Value> = strings(&runs, "report_json")?[0]
        .as_deref()
        .and_then(|j| serde_json::from_str(j).ok());
    if let Some(sources) = report
        .as_ref()
        .and_then(|r| r["sources"].as_array())
        .filter(|s| !s.is_empty())
    {
        body.push_str("<h3>Sources</h3><table><thead><tr><th>source</th><th>file</th><th>status</th><th>format</th><th>table</th><th>rows</th><th>quarantined</th><th>s</th><th>error</th></tr></thead><tbody>");
        for src in sources {
            let text = |k: &str| src[k].as_str().map(String::from).unwrap_or_default();
            let status = text("status");
            let class = if status == "rejected" || !src["error"].is_null() {
                " class=\"bad\""
            } else {
                ""
            };
            let _ = write!(
                body,
                "<tr{class}><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.3}</td><td>{}</td></tr>",
                escape(&text("source")),
                escape(text("path").rsplit('/').next().unwrap_or("")),
                escape(&status),
                escape(&text("format")),
                escape(&text("table")),
                src["rows"].as_u64().unwrap_or(0),
                src["quarantined"].as_u64().unwrap_or(0),
                src["seconds"].as_f64().unwrap_or(0.0),
                escape(&text("error")),
            );
        }
        body.push_str("</tbody></table>");
    }
    if s.table_names().any(|t| t == "quarantine") {
        let q = sql(
            s,
            &format!(
                "SELECT table_name, reason, source_path, \
                 coalesce(locator, concat('line ', cast(line AS VARCHAR)), concat('byte ', cast(byte_offset AS VARCHAR))) AS place \
                 FROM quarantine WHERE run_id = '{}' ORDER BY source_path, place LIMIT 500",
                run_id.replace('\'', "''")
            ),
        )
        .await?;
        let _ = write!(body, "<h3>Quarantined by this run: {}</h3>", q.height());
        if q.height() > 0 {
            body.push_str(&table(&q));
        }
    }
    Ok(Some(Section {
        id: "night",
        title: "The night",
        body,
    }))
}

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
    let end = sql(s, "SELECT max(ts_ns) AS end_ns FROM sensor_readings").await?;
    let Some(end) = int_values(&end, "end_ns").map_err(polars_err)?[0] else {
        return Ok(None);
    };
    let start = end - i64::from(days) * DAY_NS + 1;
    let devices = sql(
        s,
        &format!(
            "SELECT device_id, max(ts_ns) AS last_ns, \
             min(CASE WHEN ts_ns >= {start} THEN ts_ns END) AS first_in_ns, \
             sum(CASE WHEN ts_ns >= {start} THEN 1 ELSE 0 END) AS readings_in, \
             count(DISTINCT sensor_id) AS sensors \
             FROM sensor_readings GROUP BY device_id ORDER BY device_id"
        ),
    )
    .await?;
    let names = strings(&devices, "device_id")?;
    let lasts = int_values(&devices, "last_ns").map_err(polars_err)?;
    let firsts = int_values(&devices, "first_in_ns").map_err(polars_err)?;
    let readings = int_values(&devices, "readings_in").map_err(polars_err)?;
    let sensors = int_values(&devices, "sensors").map_err(polars_err)?;
    let quiet: Vec<(String, String)> = names
        .iter()
        .zip(&lasts)
        .filter(|(_, l)| l.is_some_and(|l| l < start))
        .map(|(n, l)| (n.clone().unwrap_or_default(), utc(l.unwrap_or(0))))
        .collect();
    let mut body = format!(
        "<p class=\"note\">The {days} days up to the newest reading ({}). A chart per device and quantity over its readings in that window, cut into at most {BUCKETS} buckets (two readings of a sensor a bucket or more): each line a sensor's mean per bucket, red crosses where a bucket holds a flagged reading, grey where no sensor of the chart read.</p>",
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
    for (i, device) in names.iter().enumerate() {
        let (Some(device), Some(first), Some(last)) = (device, firsts[i], lasts[i]) else {
            continue;
        };
        // Two readings of a sensor a bucket at least, so that a line is a line and a gap a
        // gap, not every other bucket.
        let per_sensor = readings[i].unwrap_or(0) / sensors[i].unwrap_or(1).max(1);
        let buckets = (per_sensor / 2).clamp(1, BUCKETS);
        n += device_charts(s, device, (first, last), buckets, &mut body).await?;
    }
    if s.table_names().any(|t| t == "sensor_rollups") {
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

/// Per device and quantity, the daily means of the year up to `end` from `sensor_rollups`
/// (no reading is read again), flagged days marked.
async fn year_overview(s: &Snapshot, end: i64, body: &mut String) -> Result<usize, ReportError> {
    let from = end - 365 * DAY_NS;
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
    let mut marks: BTreeMap<(String, String, String), Vec<(f64, f64)>> = BTreeMap::new();
    for i in 0..rows.height() {
        let key = (
            dev[i].clone().unwrap_or_default(),
            qty[i].clone().unwrap_or_default(),
            unit[i].clone().unwrap_or_default(),
        );
        let t = start[i].unwrap_or(0);
        if let (Some(m), true) = (mean[i], flagged[i].unwrap_or(0) > 0) {
            marks.entry(key.clone()).or_default().push((day(t), m));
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
            marks: marks.remove(&key).unwrap_or_default(),
            marks_name: "a flagged reading that day",
            x_range: Some((0.0, 365.0)),
            ..Chart::lines(&title, &x_label, &y, series)
        })?);
    }
    Ok(charts.len())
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
    let rows = sql(
        s,
        &format!(
            "SELECT quantity, unit, sensor_id, CAST((ts_ns - {first}) / {bucket} AS BIGINT) AS b, \
             avg(value) AS mean, sum(CASE WHEN quality = 0 THEN 0 ELSE 1 END) AS flagged \
             FROM sensor_readings WHERE device_id = '{}' AND ts_ns >= {first} \
             GROUP BY quantity, unit, sensor_id, b ORDER BY quantity, sensor_id, b",
            device.replace('\'', "''")
        ),
    )
    .await?;
    let (qty, unit, sensor) = (
        strings(&rows, "quantity")?,
        strings(&rows, "unit")?,
        strings(&rows, "sensor_id")?,
    );
    let b = int_values(&rows, "b").map_err(polars_err)?;
    let mean = float_values(&rows, "mean").map_err(polars_err)?;
    let flagged = int_values(&rows, "flagged").map_err(polars_err)?;
    // (quantity, unit) → sensor → bucket → (mean, flagged readings)
    type Buckets = BTreeMap<i64, (Option<f64>, i64)>;
    let mut charts: BTreeMap<(String, String), BTreeMap<String, Buckets>> = BTreeMap::new();
    for i in 0..rows.height() {
        let key = (
            qty[i].clone().unwrap_or_default(),
            unit[i].clone().unwrap_or_default(),
        );
        charts
            .entry(key)
            .or_default()
            .entry(sensor[i].clone().unwrap_or_default())
            .or_default()
            .insert(b[i].unwrap_or(0), (mean[i], flagged[i].unwrap_or(0)));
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
        let mut marks = Vec::new();
        for (name, buckets) in sensors {
            marks.extend(
                buckets
                    .iter()
                    .filter(|(_, v)| v.1 > 0)
                    .filter_map(|(&k, v)| v.0.map(|m| (at(k), m))),
            );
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
        let title = format!("{device}: {quantity}");
        let y = format!("{quantity} ({unit})");
        body.push_str(&figure(&Chart {
            title: &title,
            x_label: &x_label,
            y_label: &y,
            series,
            marks,
            marks_name: "flagged",
            shaded,
            x_range: None,
        })?);
    }
    Ok(charts.len())
}

/// Per site, the timeline of volume, height and change.
pub async fn growth(s: &Snapshot) -> Result<Option<(Section, usize)>, ReportError> {
    let rows = sql(
        s,
        "SELECT site, timestep, occupied_volume_m3, max_height_m, c2c_median_m, m3c2_significant_share, \
         shoots, traits_note, archive_version_read FROM growth_metrics ORDER BY site, timestep",
    )
    .await?;
    if rows.height() == 0 {
        return Ok(None);
    }
    let site = strings(&rows, "site")?;
    let t = int_values(&rows, "timestep").map_err(polars_err)?;
    let col = |n: &str| float_values(&rows, n).map_err(polars_err);
    let (volume, height, c2c, share, shoots) = (
        col("occupied_volume_m3")?,
        col("max_height_m")?,
        col("c2c_median_m")?,
        col("m3c2_significant_share")?,
        col("shoots")?,
    );
    let mut body = String::new();
    let mut n = 0;
    let sites: std::collections::BTreeSet<String> = site.iter().flatten().cloned().collect();
    for name in &sites {
        let idx: Vec<usize> = (0..rows.height())
            .filter(|&i| site[i].as_deref() == Some(name))
            .collect();
        let line = |v: &[Option<f64>], scale: f64, label: &str| Series {
            name: label.into(),
            points: idx
                .iter()
                .map(|&i| (t[i].unwrap_or(0) as f64, v[i].map(|x| x * scale)))
                .collect(),
        };
        let _ = write!(body, "<h3>{}</h3>", escape(name));
        let charts: [(&str, &str, Series); 5] = [
            (
                "occupied volume",
                "volume (m³)",
                line(&volume, 1.0, "occupied volume"),
            ),
            (
                "height above the base",
                "height (m)",
                line(&height, 1.0, "height"),
            ),
            (
                "change from the previous timestep (C2C median)",
                "distance (mm)",
                line(&c2c, 1e3, "C2C median"),
            ),
            (
                "M3C2: share of core points with a significant change",
                "share (%)",
                line(&share, 100.0, "significant"),
            ),
            (
                "shoots with an identity",
                "shoots (1)",
                line(&shoots, 1.0, "shoots"),
            ),
        ];
        for (what, y, series) in charts {
            if series.points.iter().all(|p| p.1.is_none()) {
                let _ = write!(
                    body,
                    "<p class=\"note\">{}: none recorded.</p>",
                    escape(what)
                );
                continue;
            }
            let title = format!("{name}: {what}");
            body.push_str(&figure(&Chart::lines(&title, "timestep", y, vec![series]))?);
            n += 1;
        }
        body.push_str(&newest_height_map(s, name).await?);
    }
    body.push_str("<h3>Per timestep</h3>");
    body.push_str(&table(&rows));
    Ok(Some((
        Section {
            id: "growth",
            title: "Scans and growth",
            body,
        },
        n,
    )))
}

/// Per load-test sequence, the force–deflection loop and the markers found per frame.
pub async fn load_tests(s: &Snapshot) -> Result<Option<(Section, usize)>, ReportError> {
    let rows = sql(
        s,
        "SELECT sequence, frame, force_n, displacement_mm, marker_count FROM marker_frames ORDER BY sequence, frame",
    )
    .await?;
    if rows.height() == 0 {
        return Ok(None);
    }
    let seq = strings(&rows, "sequence")?;
    let frame = int_values(&rows, "frame").map_err(polars_err)?;
    let force = float_values(&rows, "force_n").map_err(polars_err)?;
    let disp = float_values(&rows, "displacement_mm").map_err(polars_err)?;
    let markers = float_values(&rows, "marker_count").map_err(polars_err)?;
    let names: std::collections::BTreeSet<String> = seq.iter().flatten().cloned().collect();
    let (mut body, mut n) = (String::new(), 0);
    for name in &names {
        let idx: Vec<usize> = (0..rows.height())
            .filter(|&i| seq[i].as_deref() == Some(name))
            .collect();
        let loop_points: Vec<(f64, Option<f64>)> = idx
            .iter()
            .filter_map(|&i| disp[i].map(|d| (d, force[i])))
            .collect();
        let _ = write!(body, "<h3>{}</h3>", escape(name));
        if !loop_points.is_empty() {
            let title = format!("{name}: force against deflection, frame by frame");
            let load = Series {
                name: "load".into(),
                points: loop_points,
            };
            body.push_str(&figure(&Chart::lines(
                &title,
                "displacement (mm)",
                "force (N)",
                vec![load],
            ))?);
            n += 1;
        }
        let title = format!("{name}: markers found per frame");
        let found = Series {
            name: "markers".into(),
            points: idx
                .iter()
                .map(|&i| (frame[i].unwrap_or(0) as f64, markers[i]))
                .collect(),
        };
        body.push_str(&figure(&Chart::lines(
            &title,
            "frame",
            "markers (1)",
            vec![found],
        ))?);
        n += 1;
    }
    Ok(Some((
        Section {
            id: "load-tests",
            title: "Load tests",
            body,
        },
        n,
    )))
}

/// Every calibration run: what it fitted, how well, and the version (and tag) it read; and
/// per model and objective, the best fitness of each generation of each run.
pub async fn calibrations(s: &Snapshot) -> Result<Option<(Section, usize)>, ReportError> {
    let rows = sql(
        s,
        "SELECT model, objective, optimizer, run_index, fitness, simulations, seed, archive_version_read, tag_read \
         FROM calibration_runs ORDER BY model, objective, archive_version_read, run_index LIMIT 500",
    )
    .await?;
    if rows.height() == 0 {
        return Ok(None);
    }
    let runs = sql(
        s,
        "SELECT model, objective, optimizer, archive_version_read, run_index, trajectory_json \
         FROM calibration_runs ORDER BY model, objective, archive_version_read, run_index LIMIT 500",
    )
    .await?;
    let (model, objective, optimizer, json) = (
        strings(&runs, "model")?,
        strings(&runs, "objective")?,
        strings(&runs, "optimizer")?,
        strings(&runs, "trajectory_json")?,
    );
    let version = int_values(&runs, "archive_version_read").map_err(polars_err)?;
    let run = int_values(&runs, "run_index").map_err(polars_err)?;
    // (model, objective) → one line per run that recorded its generations' best.
    let mut curves: BTreeMap<(String, String), Vec<Series>> = BTreeMap::new();
    for i in 0..runs.height() {
        let best = json[i]
            .as_deref()
            .and_then(|j| serde_json::from_str::<serde_json::Value>(j).ok())
            .and_then(|v| v["best_by_generation"].as_array().cloned());
        let Some(best) = best else { continue };
        curves
            .entry((
                model[i].clone().unwrap_or_default(),
                objective[i].clone().unwrap_or_default(),
            ))
            .or_default()
            .push(Series {
                name: format!(
                    "{} run {} (v{})",
                    optimizer[i].as_deref().unwrap_or(""),
                    run[i].unwrap_or(0),
                    version[i].unwrap_or(0)
                ),
                points: best
                    .iter()
                    .enumerate()
                    .map(|(g, f)| (g as f64, f.as_f64()))
                    .collect(),
            });
    }
    let mut body = table(&rows);
    let mut n = 0;
    for ((model, objective), mut series) in curves {
        // A legend of a dozen runs is legible; more are summed up by the table.
        series.truncate(12);
        let title = format!("{model}, {objective}: best fitness by generation");
        body.push_str(&figure(&Chart::lines(
            &title,
            "generation",
            "fitness (objective's units)",
            series,
        ))?);
        n += 1;
    }
    Ok(Some((
        Section {
            id: "calibrations",
            title: "Calibrations",
            body,
        },
        n,
    )))
}

/// The site's newest height map, as the `render heightmap` picture embedded in the page.
async fn newest_height_map(s: &Snapshot, site: &str) -> Result<String, ReportError> {
    use crate::derive::growth::render;
    let newest = sql(
        s,
        &format!(
            "SELECT max(timestep) AS t FROM height_maps WHERE site = '{}'",
            site.replace('\'', "''")
        ),
    )
    .await?;
    let Some(t) = int_values(&newest, "t").map_err(polars_err)?[0] else {
        return Ok(String::new());
    };
    let chart = |e: render::RenderError| ReportError::Chart(e.to_string());
    let map = render::height_map(s, site, t as i32).await.map_err(chart)?;
    // plotters' bitmap backend writes a file: a scratch one, read back and removed.
    static SCRATCH: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let png = std::env::temp_dir().join(format!(
        "florarch-report-{}-{}.png",
        std::process::id(),
        SCRATCH.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    let drawn = render::render_height_map(site, &map, &png)
        .map_err(chart)
        .and_then(|()| {
            std::fs::read(&png).map_err(|e| ReportError::Chart(format!("{}: {e}", png.display())))
        });
    let _ = std::fs::remove_file(&png);
    let bytes = drawn?;
    use base64::Engine;
    Ok(format!(
        "<figure><img alt=\"{}: height map of timestep {t}\" src=\"data:image/png;base64,{}\"></figure>",
        escape(site),
        base64::engine::general_purpose::STANDARD.encode(bytes)
    ))
}

/// The archive's versions, and per table its schema version, rows, files and bytes at this
/// version (from the archive's own log: the files each commit added and removed).
pub async fn archive(s: &Snapshot) -> Result<Section, ReportError> {
    let log = s.archive().log()?;
    let upto: Vec<_> = log.iter().filter(|e| e.version <= s.version()).collect();
    let mut files: BTreeMap<String, BTreeMap<String, u64>> = BTreeMap::new();
    for e in &upto {
        for (t, added) in &e.files {
            let f = files.entry(t.clone()).or_default();
            for r in added {
                f.insert(r.path.clone(), r.bytes);
            }
        }
        for (t, removed) in &e.removed_files {
            if let Some(f) = files.get_mut(t) {
                for p in removed {
                    f.remove(p);
                }
            }
        }
    }
    let mut body = String::from(
        "<table><thead><tr><th>table</th><th>schema version</th><th>rows</th><th>files</th><th>bytes</th></tr></thead><tbody>",
    );
    for (t, pin) in &s.entry().tables {
        let n = sql(s, &format!("SELECT count(*) AS n FROM {t}")).await?;
        let rows = int_values(&n, "n").map_err(polars_err)?[0].unwrap_or(0);
        let f = files.get(t);
        let _ = write!(
            body,
            "<tr><td>{}</td><td>{}</td><td>{rows}</td><td>{}</td><td>{}</td></tr>",
            escape(t),
            pin.schema_version,
            f.map_or(0, |f| f.len()),
            f.map_or(0, |f| f.values().sum::<u64>()),
        );
    }
    body.push_str("</tbody></table>");
    let _ = write!(
        body,
        "<h3>Versions: {} up to this one (the newest ten)</h3><table><thead><tr><th>version</th><th>time</th><th>operation</th><th>command</th><th>rows added</th></tr></thead><tbody>",
        upto.len()
    );
    for e in upto.iter().rev().take(10) {
        let _ = write!(
            body,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            e.version,
            escape(&e.time),
            escape(&e.operation),
            escape(&e.command),
            e.rows.values().sum::<u64>()
        );
    }
    body.push_str("</tbody></table>");
    Ok(Section {
        id: "archive",
        title: "The archive",
        body,
    })
}
