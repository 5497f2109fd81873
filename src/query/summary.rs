//! `florarch summary`: what an archive version holds, on one screen — the morning-after view
//! of a nightly run: rows per table, points per scan timestep, load and markers per load-test
//! frame, stems per frame, sensor readings per kind, growth histories, calibration runs, and
//! the quarantined records with why.

use super::QueryError;
use crate::archive::Snapshot;
use crate::schema::tables;
use polars::prelude::DataFrame;

/// One section of the summary: a heading and its rows.
#[derive(Debug)]
pub struct Section {
    pub title: &'static str,
    pub rows: DataFrame,
}

/// The summary of one archive version.
#[derive(Debug)]
pub struct Summary {
    pub archive_version: u64,
    pub sections: Vec<Section>,
}

/// Each section's query (tables with no rows give empty sections, left out of the summary).
const SECTIONS: &[(&str, &str)] = &[
    (
        "points per scan timestep",
        "SELECT site, timestep, count(*) AS scans, sum(points) AS points, sum(records) AS records, \
         min(format) AS format FROM scans GROUP BY site, timestep ORDER BY site, timestep",
    ),
    (
        "growth per site and timestep",
        "SELECT site, timestep, points, occupied_volume_m3, max_height_m, grown_volume_m3, \
         c2c_median_m, tips, archive_version_read FROM growth_metrics ORDER BY site, timestep",
    ),
    (
        "load-test frames: load and markers",
        "SELECT sequence, frame, ts_s, force_n, displacement_mm, marker_count AS markers, quality \
         FROM marker_frames ORDER BY sequence, frame",
    ),
    (
        "plant stems per frame",
        "SELECT plant, frame, points, length_px, tip_x_px, tip_y_px, inflections \
         FROM stem_frames ORDER BY plant, frame",
    ),
    (
        "sensor readings per kind and device",
        "SELECT kind, device_id, count(*) AS readings, \
         sum(CASE WHEN quality = 0 THEN 0 ELSE 1 END) AS flagged FROM sensor_readings \
         GROUP BY kind, device_id ORDER BY kind, device_id",
    ),
    (
        "growth histories per structure",
        "SELECT structure, count(DISTINCT event) AS events, count(DISTINCT node) AS nodes, \
         sum(CASE WHEN chosen AND outcome = 'blocked' THEN 1 ELSE 0 END) AS blocked \
         FROM growth_events GROUP BY structure ORDER BY structure",
    ),
    (
        "calibration runs",
        "SELECT model, objective, optimizer, archive_version_read, count(*) AS runs, \
         max(fitness) AS best_fitness FROM calibration_runs \
         GROUP BY model, objective, optimizer, archive_version_read \
         ORDER BY model, objective, optimizer, archive_version_read",
    ),
    (
        "quarantined records and why",
        "SELECT table_name, reason, count(*) AS records, min(source_path) AS first_source, \
         min(coalesce(locator, concat('line ', cast(line AS VARCHAR)))) AS first_place \
         FROM quarantine GROUP BY table_name, reason ORDER BY table_name, reason",
    ),
];

/// The rows of each table the snapshot holds, in `tables::ALL`'s order (empty ones included).
pub async fn table_rows(snapshot: &Snapshot) -> Result<Vec<(&'static str, u64)>, QueryError> {
    let mut counts = Vec::new();
    for t in tables::ALL {
        if snapshot.table_names().any(|n| n == *t) {
            let df = super::sql(snapshot, &format!("SELECT count(*) AS n FROM {t}")).await?;
            let n = df
                .column("n")
                .ok()
                .and_then(|c| c.cast(&polars::prelude::DataType::UInt64).ok())
                .and_then(|c| c.u64().ok().and_then(|c| c.get(0)))
                .unwrap_or(0);
            counts.push((*t, n));
        }
    }
    Ok(counts)
}

/// The summary of `snapshot`.
pub async fn summary(snapshot: &Snapshot) -> Result<Summary, QueryError> {
    let mut counts = table_rows(snapshot).await?;
    counts.retain(|c| c.1 > 0);
    let mut sections = vec![Section {
        title: "rows per table",
        rows: DataFrame::new_infer_height(vec![
            polars::prelude::Column::new(
                "table".into(),
                counts.iter().map(|c| c.0).collect::<Vec<_>>(),
            ),
            polars::prelude::Column::new(
                "rows".into(),
                counts.iter().map(|c| c.1).collect::<Vec<_>>(),
            ),
        ])
        .map_err(|e| QueryError::Sql {
            message: e.to_string(),
            hint: String::new(),
        })?,
    }];
    for (title, sql) in SECTIONS {
        let rows = super::sql(snapshot, sql).await?;
        if rows.height() > 0 {
            sections.push(Section { title, rows });
        }
    }
    Ok(Summary {
        archive_version: snapshot.version(),
        sections,
    })
}
