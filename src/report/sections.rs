//! The report's sections, each from queries of the pinned version: a section is left out
//! when the archive holds no record of its kind.

use super::page::{escape, row, table, Section};
use super::plots::{svg, Chart, Series};
use super::ReportError;
use crate::archive::Snapshot;
use crate::query::{self, float_values, int_values, sql};
use polars::prelude::DataFrame;
use std::collections::BTreeMap;
use std::fmt::Write;

pub(super) const DAY_NS: i64 = 86_400_000_000_000;

pub(super) fn polars_err(e: polars::prelude::PolarsError) -> ReportError {
    ReportError::Query(query::QueryError::Sql {
        message: e.to_string(),
        hint: String::new(),
    })
}

pub(super) fn strings(df: &DataFrame, name: &str) -> Result<Vec<Option<String>>, ReportError> {
    query::string_values(df, name).map_err(polars_err)
}

pub(super) fn utc(ts_ns: i64) -> String {
    chrono::DateTime::from_timestamp_nanos(ts_ns)
        .format("%Y-%m-%d %H:%M UTC")
        .to_string()
}

pub(super) fn figure(c: &Chart<'_>) -> Result<String, ReportError> {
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
    use crate::render::growth as render;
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
    let chart = |e: crate::render::RenderError| ReportError::Chart(e.to_string());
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

/// The newest compactions up to the version: per commit, the tables whose small files were
/// merged, and how many into how many.
fn compactions(upto: &[&crate::archive::LogEntry]) -> String {
    let merged: Vec<_> = upto.iter().filter(|e| !e.compacted.is_empty()).collect();
    if merged.is_empty() {
        return "<p class=\"note\">No compaction up to this version (small files are merged as they add up, or by <code>florarch compact</code>).</p>".into();
    }
    let mut body = format!(
        "<h3>Compactions: {} up to this version (the newest five)</h3><table><thead><tr><th>version</th><th>time</th><th>command</th><th>files merged</th></tr></thead><tbody>",
        merged.len()
    );
    for e in merged.iter().rev().take(5) {
        let tables: Vec<String> = e
            .compacted
            .iter()
            .map(|(t, [from, to])| format!("{t}: {from} into {to}"))
            .collect();
        body.push_str(&row(&[
            e.version.to_string(),
            e.time.clone(),
            e.command.clone(),
            tables.join("; "),
        ]));
    }
    body.push_str("</tbody></table>");
    body
}

/// The newest `verify` this machine kept: when, of which version, what it found.
fn last_verify(s: &Snapshot) -> Result<String, ReportError> {
    let Some(v) = crate::archive::verify::last_verified(s.archive())? else {
        return Ok("<p class=\"bad\">Never verified on this machine (<code>florarch verify</code> rehashes every data file against the log).</p>".into());
    };
    let (class, found) = match v.problems {
        0 => ("note", "every file intact".to_string()),
        n => (
            "bad",
            format!("{n} problem(s): run <code>florarch verify</code> for them"),
        ),
    };
    let since = match s.version().cmp(&v.archive_version) {
        std::cmp::Ordering::Equal => String::new(),
        std::cmp::Ordering::Greater => format!(
            " ({} version(s) before this one)",
            s.version() - v.archive_version
        ),
        std::cmp::Ordering::Less => " (a later version than this one)".into(),
    };
    Ok(format!(
        "<h3>The last verify</h3><p class=\"{class}\">{}: version {}{since}, {} tables, {} files, {:.1} MB rehashed in {:.2} s: {found}.</p>",
        escape(&v.time),
        v.archive_version,
        v.tables,
        v.files,
        v.bytes as f64 / 1e6,
        v.seconds
    ))
}

/// The archive's versions, and per table its schema version, rows, files and bytes at this
/// version (from the archive's own log: the files each commit added and removed), its
/// compactions and the last verify.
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
    let pins = &s.entry().tables;
    for (t, rows) in query::summary::table_rows(s).await? {
        let f = files.get(t);
        let _ = write!(
            body,
            "<tr><td>{}</td><td>{}</td><td>{rows}</td><td>{}</td><td>{}</td></tr>",
            escape(t),
            pins.get(t).map_or(0, |p| p.schema_version),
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
        body.push_str(&row(&[
            e.version.to_string(),
            e.time.clone(),
            e.operation.clone(),
            e.command.clone(),
            e.rows.values().sum::<u64>().to_string(),
        ]));
    }
    body.push_str("</tbody></table>");
    body.push_str(&compactions(&upto));
    body.push_str(&last_verify(s)?);
    Ok(Section {
        id: "archive",
        title: "The archive",
        body,
    })
}
