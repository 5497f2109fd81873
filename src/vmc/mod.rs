//! The VMC as commands: grow one structure (`simulate`, no archive), and evolve parameters
//! into `calibration_runs` (`evolve`, one archive commit naming the version it ran against).

pub mod calibrate;
pub mod render;

use crate::archive::{Archive, ArchiveError, AsOf, Txn, TxnOptions};
use crate::models::vmc::evolve::{self, Evolution, Run};
use crate::models::vmc::params::ParamError;
use crate::models::vmc::{grow_with, Choice, Environment, Grown, Outcome, Params, Setup};
use crate::schema::tables;
use arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array, RecordBatch, StringArray};
use serde::Serialize;
use std::path::Path;
use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
pub enum VmcError {
    #[error(transparent)]
    Params(#[from] ParamError),
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    /// The command cannot run as given.
    #[error("{0}")]
    Invalid(String),
    #[error("{path}: {message}")]
    Output { path: String, message: String },
}

/// What `vmc simulate` grew.
#[derive(Debug, Clone, Serialize)]
pub struct Simulated {
    #[serde(flatten)]
    pub outcome: Outcome,
    pub environment: Environment,
    pub params: Params,
    pub setup: Setup,
}

/// Where `vmc simulate` writes what it grew, besides its outcome.
#[derive(Debug, Clone, Copy, Default)]
pub struct SimulateOutputs<'a> {
    /// A picture of the structure.
    pub render: Option<&'a Path>,
    /// Its history as a growth-event log, and the structure's name in it.
    pub history: Option<(&'a Path, &'a str)>,
}

/// Grows one structure, choosing leaves by `choice`; writes `out`.
pub fn simulate(
    params: Params,
    setup: &Setup,
    seed: u64,
    choice: Choice,
    out: SimulateOutputs,
) -> Result<(Simulated, Grown), VmcError> {
    if setup.modules < 1 {
        return Err(VmcError::Invalid("--modules must be 1 or more".into()));
    }
    if let Some((_, name)) = out.history {
        crate::util::check_partition_name(name)
            .map_err(|e| VmcError::Invalid(format!("--structure {e}")))?;
    }
    let grown = grow_with(params, setup, seed, choice, out.history.is_some());
    if let Some(path) = out.render {
        save_png(&render::structure(&grown, setup.environment), path)?;
    }
    if let Some((path, name)) = out.history {
        write_history(path, name, &grown)?;
    }
    let simulated = Simulated {
        outcome: grown.outcome.clone(),
        environment: setup.environment,
        params,
        setup: *setup,
    };
    Ok((simulated, grown))
}

/// A grown structure's events as a growth-event log (one JSON object per line).
fn write_history(path: &Path, structure: &str, grown: &Grown) -> Result<(), VmcError> {
    use std::io::Write;
    let fail = |e: std::io::Error| VmcError::Output {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(fail)?);
    for e in crate::models::vmc::history::events_of(structure, grown) {
        serde_json::to_writer(&mut w, &e).map_err(|e| fail(e.into()))?;
        w.write_all(b"\n").map_err(fail)?;
    }
    w.flush().map_err(fail)
}

pub(crate) fn save_png(img: &image::RgbImage, path: &Path) -> Result<(), VmcError> {
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| VmcError::Output {
            path: path.display().to_string(),
            message: e.to_string(),
        })
}

/// What `vmc evolve` found and committed.
#[derive(Debug, Clone, Serialize)]
pub struct Evolved {
    pub version: u64,
    pub archive_version_read: u64,
    pub evolution: Evolution,
    pub simulations: usize,
    pub seconds: f64,
    /// Per run.
    pub best_fitness: Vec<f64>,
    pub best_params: Vec<Params>,
    /// Over the runs, per generation: mean, median and quartiles of the generation's best.
    pub mean_best_by_generation: Vec<f64>,
    pub median_best_by_generation: Vec<f64>,
    pub q1_best_by_generation: Vec<f64>,
    pub q3_best_by_generation: Vec<f64>,
    #[serde(skip)]
    pub runs: Vec<Run>,
}

/// Checks `e`, runs it, and commits one `calibration_runs` row per run.
pub async fn evolve(
    archive: &Archive,
    e: &Evolution,
    opts: TxnOptions,
) -> Result<Evolved, VmcError> {
    if e.runs == 0 || e.generations == 0 || e.population < 2 || e.evaluations == 0 {
        return Err(VmcError::Invalid(
            "--runs, --generations and --evaluations must be 1 or more, --population 2 or more"
                .into(),
        ));
    }
    check_morphology(e)?;
    let read = archive.snapshot(&AsOf::Head)?.version();
    let started = std::time::Instant::now();
    let runs = evolve::evolve(e);
    let seconds = started.elapsed().as_secs_f64();
    let version = commit_calibration_runs(archive, opts, |schema, run_id| {
        calibration_rows(&runs, e, schema, run_id, read)
    })
    .await?;
    let by_generation = |q: f64| -> Vec<f64> {
        (0..e.generations)
            .map(|g| {
                let mut xs: Vec<f64> = runs
                    .iter()
                    .filter_map(|r| r.best_by_generation.get(g).copied())
                    .collect();
                quantile(&mut xs, q)
            })
            .collect()
    };
    Ok(Evolved {
        version,
        archive_version_read: read,
        evolution: *e,
        simulations: runs.iter().map(|r| r.simulations).sum(),
        seconds,
        best_fitness: runs.iter().map(|r| r.best_fitness).collect(),
        best_params: runs.iter().map(|r| r.best_params).collect(),
        mean_best_by_generation: (0..e.generations)
            .map(|g| {
                let xs: Vec<f64> = runs
                    .iter()
                    .filter_map(|r| r.best_by_generation.get(g).copied())
                    .collect();
                xs.iter().sum::<f64>() / xs.len().max(1) as f64
            })
            .collect(),
        median_best_by_generation: by_generation(0.5),
        q1_best_by_generation: by_generation(0.25),
        q3_best_by_generation: by_generation(0.75),
        runs,
    })
}

/// A morphology objective has a goal, a finite target and modules to grow; the others none.
fn check_morphology(e: &Evolution) -> Result<(), VmcError> {
    let invalid = |m: &str| Err(VmcError::Invalid(m.into()));
    match (e.objective, e.morphology) {
        (evolve::Objective::Morphology, None) => {
            invalid("--objective morphology needs --measure (density, boundary, heterogeneity, open-areas or largest-open-area)")
        }
        (evolve::Objective::Morphology, Some(g)) if g.target.is_some_and(|t| !t.is_finite()) => {
            invalid("--target must be a finite number (in the measure's units: module lengths, or a share)")
        }
        (evolve::Objective::Morphology, Some(g)) if g.modules < 2 => {
            invalid("--modules must be 2 or more (the base and a module)")
        }
        (evolve::Objective::Morphology, Some(_)) => Ok(()),
        (_, Some(_)) => invalid("--measure, --target and --modules are for --objective morphology"),
        (_, None) => Ok(()),
    }
}

/// Commits the `calibration_runs` rows `rows` builds (given the table's schema and the run's
/// id) as one archive version; returns it.
pub(crate) async fn commit_calibration_runs(
    archive: &Archive,
    opts: TxnOptions,
    rows: impl FnOnce(
        arrow::datatypes::SchemaRef,
        &str,
    ) -> Result<RecordBatch, arrow::error::ArrowError>,
) -> Result<u64, ArchiveError> {
    Txn::commit_derived_rows(archive, opts, tables::CALIBRATION_RUNS, rows).await
}

/// The `q` quantile with linear interpolation (numpy's default).
pub fn quantile(xs: &mut [f64], q: f64) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.sort_by(f64::total_cmp);
    let h = q * (xs.len() - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    xs[lo] + (h - lo as f64) * (xs[hi] - xs[lo])
}

fn calibration_rows(
    runs: &[Run],
    e: &Evolution,
    schema: arrow::datatypes::SchemaRef,
    run_id: &str,
    read: u64,
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let n = runs.len();
    let strings = |v: Vec<String>| -> ArrayRef { Arc::new(StringArray::from(v)) };
    let setup = serde_json::json!({
        "evolution": e,
        "setup": e.setup(),
        "genes": e.objective.genes().iter().map(|&i| crate::models::vmc::params::PARAMS[i].name).collect::<Vec<_>>(),
    })
    .to_string();
    let columns: Vec<ArrayRef> = vec![
        strings(vec!["vmc".into(); n]),
        strings(vec![run_id.to_string(); n]),
        strings(runs.iter().map(|r| serde_json::to_string(&r.best_params).expect("parameters serialise")).collect()),
        Arc::new(Float64Array::from(runs.iter().map(|r| Some(r.best_fitness)).collect::<Vec<_>>())),
        Arc::new(Int64Array::from(runs.iter().map(|r| r.seed as i64).collect::<Vec<_>>())),
        Arc::new(Int64Array::from(vec![read as i64; n])),
        strings(vec![serde_name(&e.objective); n]),
        strings(vec![serde_name(&e.optimizer); n]),
        Arc::new(Int32Array::from(runs.iter().map(|r| Some(r.run as i32)).collect::<Vec<_>>())),
        Arc::new(Int64Array::from(runs.iter().map(|r| Some(r.simulations as i64)).collect::<Vec<_>>())),
        strings(vec![setup; n]),
        strings(
            runs.iter()
                .map(|r| serde_json::json!({"best_by_generation": r.best_by_generation, "mean_by_generation": r.mean_by_generation}).to_string())
                .collect(),
        ),
        Arc::new(StringArray::from(vec![None::<String>; n])),
    ];
    RecordBatch::try_new(schema, columns)
}

/// The serde name of a unit enum value (`tall`, `cmaes`).
pub(crate) fn serde_name<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(String::from))
        .unwrap_or_default()
}
