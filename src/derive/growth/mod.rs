//! Growth histories from scan timesteps (`derive growth`): per site and timestep, voxel
//! occupancy, convex hull and height, a height map, exact cloud-to-cloud change and M3C2 change
//! with its level of detection against the previous timestep, plant traits, all in the frame
//! an optional ICP alignment gives — one `growth_metrics` row per site and timestep, one
//! `height_maps` row per cell, one `growth_change` row per M3C2 core point.
//!
//! Points are read by row group (see [`cloud`]), each timestep once: a pair of timesteps up
//! to `--tile-points` is held whole (`pair`), a larger one tile by tile.

pub mod c2c;
pub mod cloud;
mod compute;
mod hierarchy;
pub mod icp;
pub mod m3c2;
pub mod morphology;
mod pair;
mod params;
mod rows;
pub mod shoots;
pub mod skeleton;
pub mod traits;
pub mod voxels;

pub use compute::{GrowthError, SiteGrowth, TimestepMetrics};
pub use params::{
    Align, Change, GrowthParams, ParamError, DEFAULT_ALIGN_POINTS, DEFAULT_TILE_POINTS,
};

use super::{DeriveError, DeriveReport, Result};
use crate::archive::Txn;
use crate::schema::tables;
use polars::prelude::*;

/// The sites of the scans table and the timesteps of `site` (with or without points).
fn scan_timesteps(
    scans: &crate::archive::snapshot::TableFiles,
    site: &str,
) -> Result<(Vec<String>, Vec<i32>)> {
    let read = |e: &dyn std::fmt::Display| DeriveError::Read {
        derivation: "growth",
        message: e.to_string(),
    };
    let df = crate::query::lazy_table(scans)
        .map_err(|e| read(&e))?
        .select([col("site"), col("timestep")])
        .unique(None, UniqueKeepStrategy::Any)
        .collect()
        .map_err(|e| read(&e))?;
    let sites: Vec<Option<String>> = df
        .column("site")
        .and_then(|c| {
            c.str()
                .map(|s| s.iter().map(|v| v.map(String::from)).collect())
        })
        .map_err(|e| read(&e))?;
    let ts = crate::query::int_values(&df, "timestep").map_err(|e| read(&e))?;
    let mut known: Vec<String> = sites.iter().flatten().cloned().collect();
    known.sort();
    known.dedup();
    let mut mine: Vec<i32> = sites
        .iter()
        .zip(ts)
        .filter(|(s, _)| s.as_deref() == Some(site))
        .filter_map(|(_, t)| t.map(|t| t as i32))
        .collect();
    mine.sort_unstable();
    mine.dedup();
    Ok((known, mine))
}

/// Derives `p.site`'s growth in `txn`: the stale timesteps recomputed, the rest kept; both
/// tables' partition of the site replaced.
pub async fn run_growth(txn: &mut Txn<'_>, p: &GrowthParams) -> Result<DeriveReport> {
    let start = std::time::Instant::now();
    p.check().map_err(GrowthError::from)?;
    txn.flush_tables().await?;
    let version_read = txn
        .version_read(tables::POINTS)
        .ok_or(DeriveError::NothingToRead {
            derivation: "growth",
            table: tables::POINTS,
        })?;
    let scans = txn.scan_plan(tables::SCANS).await?;
    let points = txn.scan_plan(tables::POINTS).await?;
    let (known, mut timesteps) =
        crate::query::off_runtime("growth", move || scan_timesteps(&scans, &p.site))?;
    timesteps.extend(cloud::timesteps(&points, &p.site));
    timesteps.sort_unstable();
    timesteps.dedup();
    if timesteps.is_empty() {
        return Err(GrowthError::UnknownSite {
            site: p.site.clone(),
            known: if known.is_empty() {
                "none".into()
            } else {
                known.join(", ")
            },
        }
        .into());
    }
    let metrics_schema = txn.schemas().get(tables::GROWTH_METRICS)?.arrow_schema();
    let maps_schema = txn.schemas().get(tables::HEIGHT_MAPS)?.arrow_schema();
    let change_schema = txn.schemas().get(tables::GROWTH_CHANGE)?.arrow_schema();
    let skeleton_schema = txn.schemas().get(tables::SKELETONS)?.arrow_schema();
    let shoots_schema = txn.schemas().get(tables::SHOOTS)?.arrow_schema();
    let old_metrics_plan = txn.scan_plan(tables::GROWTH_METRICS).await?;
    let old_maps_plan = txn.scan_plan(tables::HEIGHT_MAPS).await?;
    let old_change_plan = txn.scan_plan(tables::GROWTH_CHANGE).await?;
    let old_skeleton_plan = txn.scan_plan(tables::SKELETONS).await?;
    let site = p.site.clone();
    let params = p.clone();
    let threads = crate::util::cores();
    let read_err = |message: String| DeriveError::Read {
        derivation: "growth",
        message,
    };
    let (tables_out, computed, kept) = tokio::task::spawn_blocking(move || {
        let old = rows::read_partition(&old_metrics_plan, metrics_schema.clone(), ("site", &site))
            .map_err(read_err)?;
        let kept_rows = rows::kept_rows(&old).map_err(|e| read_err(e.to_string()))?;
        let g = crate::util::in_pool(threads, || {
            compute::compute(&points, &timesteps, &kept_rows, &params, threads)
        })?;
        let arrow_err = |e: arrow::error::ArrowError| read_err(e.to_string());
        let mut metrics = rows::keep_timesteps(&old, &g.kept).map_err(arrow_err)?;
        // Rows of kept timesteps, read back from the partition's files.
        let kept_of = |plan: &crate::archive::snapshot::TableFiles,
                       schema: &arrow::datatypes::SchemaRef| {
            if g.kept.is_empty() {
                return Ok(vec![]);
            }
            let old =
                rows::read_partition(plan, schema.clone(), ("site", &site)).map_err(read_err)?;
            rows::keep_timesteps(&old, &g.kept).map_err(arrow_err)
        };
        let mut maps = kept_of(&old_maps_plan, &maps_schema)?;
        let mut change = kept_of(&old_change_plan, &change_schema)?;
        let mut skeletons = kept_of(&old_skeleton_plan, &skeleton_schema)?;
        let shoot_rows = site_shoots(&params, &g, &kept_rows, &skeletons).map_err(arrow_err)?;
        metrics.push(
            rows::metrics_batch(metrics_schema, &site, &params, &g.computed, version_read)
                .map_err(arrow_err)?,
        );
        maps.push(
            rows::height_map_batch(maps_schema, &site, &params, &g.computed, version_read)
                .map_err(arrow_err)?,
        );
        change.push(
            rows::change_batch(change_schema, &site, &g.computed, version_read)
                .map_err(arrow_err)?,
        );
        skeletons.push(
            rows::skeleton_batch(skeleton_schema, &site, &g.computed, version_read)
                .map_err(arrow_err)?,
        );
        let shoots = vec![
            rows::shoots_batch(shoots_schema, &site, &shoot_rows, version_read)
                .map_err(arrow_err)?,
        ];
        let tables_out = [
            (tables::GROWTH_METRICS, metrics),
            (tables::HEIGHT_MAPS, maps),
            (tables::GROWTH_CHANGE, change),
            (tables::SKELETONS, skeletons),
            (tables::SHOOTS, shoots),
        ];
        Ok::<_, DeriveError>((tables_out, g.computed.len(), g.kept.len()))
    })
    .await
    .map_err(|e| read_err(format!("the growth worker failed: {e}")))??;
    let mut report_rows = std::collections::BTreeMap::new();
    if computed > 0 {
        let part = ("site", p.site.as_str());
        for (table, batches) in tables_out {
            report_rows.insert(
                table.to_string(),
                txn.replace_partition(table, part, batches).await?,
            );
        }
    }
    Ok(DeriveReport {
        derivation: "growth".into(),
        archive_version_read: version_read,
        rows: report_rows,
        seconds: start.elapsed().as_secs_f64(),
        timesteps_computed: Some(computed),
        timesteps_kept: Some(kept),
        buckets_computed: None,
    })
}

/// The shoots of a site through all its timesteps: the skeletons computed now and those kept
/// (read back from their rows), of the timesteps whose structure defines traits.
fn site_shoots(
    p: &GrowthParams,
    g: &SiteGrowth,
    kept_rows: &std::collections::BTreeMap<i32, compute::KeptRow>,
    kept_skeletons: &[arrow::array::RecordBatch],
) -> std::result::Result<Vec<shoots::ShootRow>, arrow::error::ArrowError> {
    let level_m = f64::from(traits::LEVEL_VOXELS) * p.voxel;
    let mut steps: Vec<(i32, Vec<shoots::Shoot>)> = g
        .computed
        .iter()
        .filter(|t| t.traits.is_some())
        .map(|t| (t.timestep, t.shoots.clone()))
        .collect();
    for (t, nodes) in rows::skeleton_nodes(kept_skeletons)? {
        if g.kept.contains(&t) && kept_rows.get(&t).is_some_and(|k| k.traits_defined) {
            let sk = skeleton::Skeleton::from_nodes(nodes, level_m);
            steps.push((t, shoots::shoots(&sk)));
        }
    }
    steps.sort_by_key(|s| s.0);
    Ok(shoots::track(&steps, shoots::match_m(level_m)))
}
