//! `florarch m3c2`: M3C2 between two Parquet point files (x, y, z float64), core points from
//! the earlier one, one row per core point written to a Parquet file, and the summary.

use super::{m3c2, subsample, CoreChange, Epoch, M3c2Params};
use crate::derive::growth::cloud::{Cloud, CloudError, Rigid};
use crate::derive::growth::params::positive;
use crate::derive::growth::ParamError;
use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int32Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Why `florarch m3c2` could not run.
#[derive(Debug, thiserror::Error)]
pub enum M3c2Error {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error(transparent)]
    Cloud(#[from] CloudError),
    #[error("{}: cannot write: {message}", path.display())]
    Write { path: PathBuf, message: String },
}

impl M3c2Params {
    /// Every length above 0 (the depth and the registration error at least 0), finite.
    pub fn check(&self) -> Result<(), ParamError> {
        if self.normal_radii_m.is_empty() {
            return Err(ParamError {
                option: "normal-radius",
                message: "needs at least one radius".into(),
            });
        }
        for &r in &self.normal_radii_m {
            positive("normal-radius", r)?;
        }
        positive("cyl-radius", self.cyl_radius_m)?;
        for (option, v) in [
            ("max-depth", self.max_depth_m),
            ("registration-error", self.registration_error_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ParamError {
                    option,
                    message: format!("must be a length of 0 m or more, not {v}"),
                });
            }
        }
        Ok(())
    }
}

/// The change over all core points, as `growth_metrics` and the command report it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChangeSummary {
    pub core_points: u64,
    /// Core points with a normal.
    pub with_normal: u64,
    /// Core points with a distance (a normal, and points in both cylinders).
    pub with_distance: u64,
    /// Core points with a level of detection (at least 2 points in each cylinder).
    pub with_lod: u64,
    pub significant: u64,
    /// Significant among those with a level of detection.
    pub significant_share: Option<f64>,
    /// The mean signed distance of the significant core points (m).
    pub mean_significant_m: Option<f64>,
    pub lod_median_m: Option<f64>,
    /// Significant core points moving along / against their normal.
    pub grown: u64,
    pub receded: u64,
}

impl ChangeSummary {
    pub fn of(changes: &[CoreChange]) -> ChangeSummary {
        let count =
            |f: &dyn Fn(&CoreChange) -> bool| changes.iter().filter(|c| f(c)).count() as u64;
        let significant: Vec<f64> = changes
            .iter()
            .filter(|c| c.significant())
            .map(|c| c.distance_m)
            .collect();
        let mut lods: Vec<f64> = changes
            .iter()
            .filter(|c| c.distance_m.is_finite() && c.lod_m.is_finite())
            .map(|c| c.lod_m)
            .collect();
        let with_lod = lods.len() as u64;
        let lod_median_m = crate::derive::growth::c2c::summarize(&mut lods).map(|s| s.median_m);
        ChangeSummary {
            core_points: changes.len() as u64,
            with_normal: count(&|c| c.normal[0].is_finite()),
            with_distance: count(&|c| c.distance_m.is_finite()),
            with_lod,
            significant: significant.len() as u64,
            significant_share: (with_lod > 0).then(|| significant.len() as f64 / with_lod as f64),
            mean_significant_m: (!significant.is_empty())
                .then(|| significant.iter().sum::<f64>() / significant.len() as f64),
            lod_median_m,
            grown: significant.iter().filter(|d| **d > 0.0).count() as u64,
            receded: significant.iter().filter(|d| **d < 0.0).count() as u64,
        }
    }
}

/// What `florarch m3c2` did.
#[derive(Debug, Clone, Serialize)]
pub struct FilesReport {
    pub params: M3c2Params,
    pub core_spacing_m: Option<f64>,
    pub points_earlier: u64,
    pub points_later: u64,
    pub summary: ChangeSummary,
    pub out: Option<PathBuf>,
    pub load_seconds: f64,
    pub build_seconds: f64,
    /// Normals and cylinders of every core point.
    pub compute_seconds: f64,
    pub threads: usize,
}

fn read(path: &Path, threads: usize) -> Result<Vec<[f64; 3]>, CloudError> {
    Cloud {
        site: String::new(),
        timestep: 0,
        files: vec![path.to_path_buf()],
        transform: Rigid::identity(),
        crop: None,
    }
    .collect(None, threads)
}

/// M3C2 from `earlier` to `later`; the core points are every point of `earlier` (in its
/// order) or one per voxel of `core_spacing_m`. A run in which no core point has a normal is
/// a parameter error: the normal radius holds too few points.
pub fn between_files(
    earlier: &Path,
    later: &Path,
    p: &M3c2Params,
    core_spacing_m: Option<f64>,
    out: Option<&Path>,
    threads: usize,
) -> Result<FilesReport, M3c2Error> {
    crate::util::in_pool(threads, || {
        files_on_pool(earlier, later, p, core_spacing_m, out, threads)
    })
}

fn files_on_pool(
    earlier: &Path,
    later: &Path,
    p: &M3c2Params,
    core_spacing_m: Option<f64>,
    out: Option<&Path>,
    threads: usize,
) -> Result<FilesReport, M3c2Error> {
    p.check()?;
    if let Some(s) = core_spacing_m {
        positive("core-spacing", s)?;
    }
    let t0 = std::time::Instant::now();
    let one = read(earlier, threads)?;
    let two = read(later, threads)?;
    let load_seconds = t0.elapsed().as_secs_f64();
    let (points_earlier, points_later) = (one.len() as u64, two.len() as u64);
    let core = match core_spacing_m {
        Some(s) => subsample(&one, s),
        None => one.clone(),
    };
    let t1 = std::time::Instant::now();
    let tree_err = |path: &Path| {
        let path = path.to_path_buf();
        move |message| CloudError { path, message }
    };
    let e1 = Epoch::new(one, p).map_err(tree_err(earlier))?;
    let e2 = Epoch::new(two, p).map_err(tree_err(later))?;
    let build_seconds = t1.elapsed().as_secs_f64();
    let t2 = std::time::Instant::now();
    let changes = m3c2(&core, &e1, &e2, p, threads);
    let compute_seconds = t2.elapsed().as_secs_f64();
    let summary = ChangeSummary::of(&changes);
    if summary.core_points > 0 && summary.with_normal == 0 {
        return Err(ParamError {
            option: "normal-radius",
            message: format!(
                "no core point has a normal at {:?} m: fewer than 3 points of {} lie within it (or all on a line); try a radius of several point spacings",
                p.normal_radii_m,
                earlier.display()
            ),
        }
        .into());
    }
    if let Some(path) = out {
        write(path, &core, &changes).map_err(|message| M3c2Error::Write {
            path: path.to_path_buf(),
            message,
        })?;
    }
    Ok(FilesReport {
        params: p.clone(),
        core_spacing_m,
        points_earlier,
        points_later,
        summary,
        out: out.map(Path::to_path_buf),
        load_seconds,
        build_seconds,
        compute_seconds,
        threads,
    })
}

/// The columns of a core point's row (PDAL's `filters.m3c2` has the same seven values:
/// distance, uncertainty, significant, two spreads, two counts).
pub fn change_schema() -> Schema {
    let f = |name: &str, t: DataType, nullable: bool| Field::new(name, t, nullable);
    Schema::new(vec![
        f("x", DataType::Float64, false),
        f("y", DataType::Float64, false),
        f("z", DataType::Float64, false),
        f("normal_x", DataType::Float64, true),
        f("normal_y", DataType::Float64, true),
        f("normal_z", DataType::Float64, true),
        f("distance_m", DataType::Float64, true),
        f("lod_m", DataType::Float64, true),
        f("significant", DataType::Boolean, false),
        f("spread1_m", DataType::Float64, true),
        f("spread2_m", DataType::Float64, true),
        f("count1", DataType::Int32, false),
        f("count2", DataType::Int32, false),
    ])
}

/// The rows of `core` and its `changes` (undefined values as nulls).
pub fn change_columns(core: &[[f64; 3]], changes: &[CoreChange]) -> Vec<ArrayRef> {
    let exact = |f: &dyn Fn(usize) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values((0..core.len()).map(f)))
    };
    let maybe = |f: &dyn Fn(&CoreChange) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter(
            changes.iter().map(|c| Some(f(c)).filter(|v| v.is_finite())),
        ))
    };
    vec![
        exact(&|i| core[i][0]),
        exact(&|i| core[i][1]),
        exact(&|i| core[i][2]),
        maybe(&|c| c.normal[0]),
        maybe(&|c| c.normal[1]),
        maybe(&|c| c.normal[2]),
        maybe(&|c| c.distance_m),
        maybe(&|c| c.lod_m),
        Arc::new(BooleanArray::from_iter(
            changes.iter().map(|c| Some(c.significant())),
        )),
        maybe(&|c| c.spread1_m),
        maybe(&|c| c.spread2_m),
        Arc::new(Int32Array::from_iter_values(
            changes.iter().map(|c| c.count1 as i32),
        )),
        Arc::new(Int32Array::from_iter_values(
            changes.iter().map(|c| c.count2 as i32),
        )),
    ]
}

/// Row groups of the output file.
const ROWS_PER_BATCH: usize = 1 << 16;

fn write(path: &Path, core: &[[f64; 3]], changes: &[CoreChange]) -> Result<(), String> {
    use parquet::arrow::ArrowWriter;
    use parquet::basic::{Compression, ZstdLevel};
    use parquet::file::properties::WriterProperties;
    let schema = Arc::new(change_schema());
    let file = std::fs::File::create(path).map_err(|e| e.to_string())?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .build();
    let mut w =
        ArrowWriter::try_new(file, schema.clone(), Some(props)).map_err(|e| e.to_string())?;
    for start in (0..core.len()).step_by(ROWS_PER_BATCH) {
        let end = (start + ROWS_PER_BATCH).min(core.len());
        let batch = RecordBatch::try_new(
            schema.clone(),
            change_columns(&core[start..end], &changes[start..end]),
        )
        .map_err(|e| e.to_string())?;
        w.write(&batch).map_err(|e| e.to_string())?;
    }
    w.close().map(|_| ()).map_err(|e| e.to_string())
}
