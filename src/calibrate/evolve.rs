//! `florarch vmc evolve`: VMC parameters evolved against an objective (§3.2.4), one
//! `calibration_runs` row per run in one archive commit naming the version it ran against.

use super::{commit_calibration_runs, quantile, serde_name, VmcError};
use crate::archive::{Archive, AsOf, TxnOptions};
use crate::models::vmc::evolve::{self, Evolution, Run};
use crate::models::vmc::Params;
use arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array, RecordBatch, StringArray};
use serde::Serialize;
use std::sync::Arc;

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

impl Evolved {
    /// The median, least and greatest of the runs' best fitness.
    pub fn best_fitness_spread(&self) -> (f64, f64, f64) {
        let mut best = self.best_fitness.clone();
        let median = quantile(&mut best, 0.5);
        let (min, max) = (best.first(), best.last());
        (median, *min.unwrap_or(&f64::NAN), *max.unwrap_or(&f64::NAN))
    }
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
