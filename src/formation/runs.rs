//! The formation experiments as archive commands: `simulate` commits its runs into
//! `formation_runs`; `evaluate` places a raster against the runs of one setup that a pinned
//! archive version holds.

use super::{batch, estimates, Estimate, Experiment};
use crate::archive::{Archive, ArchiveError, Snapshot, Txn, TxnOptions};
use crate::models::ca::Grid;
use crate::models::characteristics::{characteristics, Characteristics};
use crate::models::formation::evaluate::{place, Placement, RunPoint};
use crate::schema::tables;
use serde::Serialize;

/// Errors of the formation commands.
#[derive(Debug, thiserror::Error)]
pub enum FormationError {
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    #[error(transparent)]
    Query(#[from] crate::query::QueryError),
    #[error(transparent)]
    Render(#[from] crate::render::RenderError),
    /// The experiment or raster cannot be run as given.
    #[error("{0}")]
    Invalid(String),
    /// The archive version read holds no runs of the setup.
    #[error("formation_runs holds no runs with {states} states and radius {radius} at archive version {version}; run `florarch formation simulate` first")]
    NoRuns {
        states: u8,
        radius: u32,
        version: u64,
    },
    /// The recorded growth cannot be read (no height map of that site and timestep).
    #[error("{0}")]
    Recorded(String),
}

/// What `simulate` committed.
#[derive(Debug, Clone, Serialize)]
pub struct Simulated {
    pub version: u64,
    pub runs: usize,
    pub seed: u64,
    /// Updates computed over all runs, the wall time of the runs (commit apart), and the
    /// time in updates summed over the runs (grids' characteristics apart).
    pub steps_computed: usize,
    pub simulate_seconds: f64,
    pub update_seconds: f64,
    pub estimates: Vec<Estimate>,
}

/// Windows wider than this are not useful and would only take long.
pub const MAX_RADIUS: u32 = 64;

impl Experiment {
    /// An error unless the experiment can run.
    pub fn check(&self) -> Result<(), FormationError> {
        if self.states.iter().any(|&s| !(2..=32).contains(&s))
            || self.radii.iter().any(|&r| r > MAX_RADIUS)
            || self.size == 0
            || self.runs == 0
        {
            return Err(FormationError::Invalid(format!(
                "states must be 2 to 32, radius at most {MAX_RADIUS}, size and runs 1 or more"
            )));
        }
        Ok(())
    }
}

/// Runs every setup of `e` and commits the runs into `formation_runs` (one archive version).
pub async fn simulate(
    archive: &Archive,
    e: &Experiment,
    opts: TxnOptions,
) -> Result<Simulated, FormationError> {
    e.check()?;
    let started = std::time::Instant::now();
    let results = e.run();
    let simulate_seconds = started.elapsed().as_secs_f64();
    let mut txn = Txn::begin(archive, opts).await?;
    let schema = txn
        .schemas()
        .get(tables::FORMATION_RUNS)
        .map_err(ArchiveError::from)?
        .arrow_schema();
    let rows = batch(&results, schema, txn.run_id(), None)
        .map_err(|err| ArchiveError::delta(tables::FORMATION_RUNS, err))?;
    txn.append_derived(tables::FORMATION_RUNS, rows).await?;
    let version = txn.commit().await?.version;
    Ok(Simulated {
        version,
        runs: results.len(),
        seed: e.seed,
        steps_computed: results.iter().map(|r| r.end.steps).sum(),
        simulate_seconds,
        update_seconds: results.iter().map(|r| r.update_seconds).sum(),
        estimates: estimates(&results),
    })
}

/// A raster placed against the runs of one setup.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    pub width: usize,
    pub height: usize,
    pub states: u8,
    pub radius: u32,
    pub archive_version_read: u64,
    /// The tag of that version, when it was asked for by tag.
    pub tag_read: Option<String>,
    pub runs: usize,
    pub characteristics: Characteristics,
    pub placements: Vec<Placement>,
    /// For a site's recorded growth: the §3.3 morphology of that timestep's voxels in 3-D
    /// (growth_metrics' morph_* columns, by name without the prefix), which the raster's
    /// 2-D characteristics flatten.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub morphology: Option<std::collections::BTreeMap<String, Option<f64>>>,
}

/// Places `raster` against the runs with `states` and `radius` that `snapshot` holds.
pub async fn evaluate(
    snapshot: &Snapshot,
    raster: &Grid,
    states: u8,
    radius: u32,
) -> Result<Evaluation, FormationError> {
    let c = characteristics(raster, states, true);
    let sql = format!(
        "SELECT heterogeneity, largest_open_area, marching_squares_length, width, height \
         FROM formation_runs WHERE states = {states} AND radius = {radius}"
    );
    let df = crate::query::sql(snapshot, &sql).await?;
    let col_f = |n: &str| -> Vec<Option<f64>> {
        df.column(n)
            .ok()
            .and_then(|c| c.cast(&polars::prelude::DataType::Float64).ok())
            .map(|c| c.f64().map(|ca| ca.iter().collect()).unwrap_or_default())
            .unwrap_or_default()
    };
    let (het, open, ms, w, h) = (
        col_f("heterogeneity"),
        col_f("largest_open_area"),
        col_f("marching_squares_length"),
        col_f("width"),
        col_f("height"),
    );
    let runs: Vec<RunPoint> = (0..het.len())
        .filter_map(|i| {
            let cells = w[i]? * h[i]?;
            Some((het[i]?, open[i]? / cells, ms[i].map(|m| m / cells)))
        })
        .collect();
    if runs.is_empty() {
        return Err(FormationError::NoRuns {
            states,
            radius,
            version: snapshot.version(),
        });
    }
    Ok(Evaluation {
        width: raster.width,
        height: raster.height,
        states,
        radius,
        archive_version_read: snapshot.version(),
        tag_read: snapshot.tag().map(String::from),
        runs: runs.len(),
        placements: place(&c, raster.cells.len(), &runs),
        characteristics: c,
        morphology: None,
    })
}

/// A site's recorded growth at one timestep placed among the runs of one setup: the binary
/// occupancy raster of its height map (`height_maps.occupied`, cells without points empty).
pub async fn evaluate_recorded(
    snapshot: &Snapshot,
    site: &str,
    timestep: i32,
    radius: u32,
) -> Result<(Grid, Evaluation), FormationError> {
    let map = crate::render::growth::height_map(snapshot, site, timestep)
        .await
        .map_err(|e| FormationError::Recorded(e.to_string()))?;
    let grid = occupancy_raster(&map);
    let mut ev = evaluate(snapshot, &grid, 2, radius).await?;
    ev.morphology = recorded_morphology(snapshot, site, timestep).await?;
    Ok((grid, ev))
}

/// A site's recorded growth at one timestep placed among the runs of one setup
/// ([`evaluate_recorded`]) and committed into `growth_placements`: the evaluation and the
/// archive version written.
pub async fn place_recorded(
    archive: &Archive,
    snapshot: &Snapshot,
    site: &str,
    timestep: i32,
    radius: u32,
    opts: TxnOptions,
) -> Result<(Evaluation, u64), FormationError> {
    let (_, ev) = evaluate_recorded(snapshot, site, timestep, radius).await?;
    let version = Txn::commit_derived_rows(
        archive,
        opts,
        tables::GROWTH_PLACEMENTS,
        |schema, run_id| placement_rows(schema, run_id, site, timestep, &ev),
    )
    .await?;
    Ok((ev, version))
}

/// The morph_* columns of a site's growth_metrics row at `timestep`; None without the row.
async fn recorded_morphology(
    snapshot: &Snapshot,
    site: &str,
    timestep: i32,
) -> Result<Option<std::collections::BTreeMap<String, Option<f64>>>, FormationError> {
    // Every column: an archive derived before the morphology has none of them.
    let sql = format!(
        "SELECT * FROM growth_metrics WHERE site = '{}' AND timestep = {timestep}",
        site.replace('\'', "''")
    );
    let df = crate::query::sql(snapshot, &sql).await?;
    if df.height() == 0 {
        return Ok(None);
    }
    let names: Vec<String> = df
        .get_column_names()
        .iter()
        .map(|n| n.to_string())
        .filter(|n| n.starts_with("morph_"))
        .collect();
    if names.is_empty() {
        return Ok(None);
    }
    let mut out = std::collections::BTreeMap::new();
    for n in &names {
        let v = df
            .column(n)
            .ok()
            .and_then(|c| c.cast(&polars::prelude::DataType::Float64).ok())
            .and_then(|c| c.f64().ok().and_then(|ca| ca.get(0)));
        out.insert(n.trim_start_matches("morph_").to_string(), v);
    }
    Ok(Some(out))
}

/// The binary raster of a height map's occupied cells over their bounding rectangle.
pub fn occupancy_raster(map: &crate::render::growth::HeightMap) -> Grid {
    let (x0, x1) = map
        .cells
        .iter()
        .fold((i32::MAX, i32::MIN), |a, c| (a.0.min(c.x), a.1.max(c.x)));
    let (y0, y1) = map
        .cells
        .iter()
        .fold((i32::MAX, i32::MIN), |a, c| (a.0.min(c.y), a.1.max(c.y)));
    let (w, h) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    let mut cells = vec![0u8; w * h];
    for c in &map.cells {
        // Row 0 is the top (largest y), as a picture of the map.
        let row = (y1 - c.y) as usize;
        cells[row * w + (c.x - x0) as usize] = c.occupied as u8;
    }
    Grid::new(w, h, cells)
}

/// The rows of `growth_placements` for one evaluation.
fn placement_rows(
    schema: arrow::datatypes::SchemaRef,
    run_id: &str,
    site: &str,
    timestep: i32,
    ev: &Evaluation,
) -> Result<arrow::array::RecordBatch, arrow::error::ArrowError> {
    use arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array, StringArray};
    use std::sync::Arc;
    let p = &ev.placements;
    let n = p.len();
    let int = |v: i32| Arc::new(Int32Array::from(vec![v; n])) as ArrayRef;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![site; n])),
        int(timestep),
        Arc::new(StringArray::from(vec![run_id; n])),
        int(ev.states as i32),
        int(ev.radius as i32),
        int(ev.width as i32),
        int(ev.height as i32),
        Arc::new(
            p.iter()
                .map(|x| Some(x.characteristic.as_str()))
                .collect::<StringArray>(),
        ),
        Arc::new(p.iter().map(|x| Some(x.value)).collect::<Float64Array>()),
        Arc::new(p.iter().map(|x| x.runs as i64).collect::<Int64Array>()),
        Arc::new(p.iter().map(|x| Some(x.mean)).collect::<Float64Array>()),
        Arc::new(p.iter().map(|x| Some(x.sd)).collect::<Float64Array>()),
        Arc::new(p.iter().map(|x| x.z).collect::<Float64Array>()),
        Arc::new(
            p.iter()
                .map(|x| Some(x.percentile))
                .collect::<Float64Array>(),
        ),
        Arc::new(Int64Array::from(vec![ev.archive_version_read as i64; n])),
        Arc::new(StringArray::from(vec![ev.tag_read.as_deref(); n])),
    ];
    arrow::array::RecordBatch::try_new(schema, columns)
}
