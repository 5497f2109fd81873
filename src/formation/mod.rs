//! Formation-space experiments (§3.1.5): many seeded runs of the majority rule per setup,
//! their final characteristics into `formation_runs`, and per setup the attractor estimate of
//! each characteristic (mean and spread, and how the mean settles as runs are added).

pub mod runs;

pub use runs::{evaluate, simulate, Evaluation, FormationError, Simulated};

use crate::models::ca::{self, Boundary, Counting, Grid, Neighbourhood, Rule, Tie};
use crate::models::characteristics::{characteristics, Characteristics};
use arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array, RecordBatch, StringArray};
use serde::Serialize;
use std::sync::Arc;

/// What `florarch formation simulate` runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Experiment {
    pub states: Vec<u8>,
    pub radii: Vec<u32>,
    pub size: usize,
    pub steps: usize,
    pub runs: usize,
    pub seed: u64,
    pub neighbourhood: Neighbourhood,
    pub counting: Counting,
    pub boundary: Boundary,
    pub tie: Tie,
    /// Start every run from this raster instead of a seeded random grid.
    pub init: Option<Grid>,
    /// Stop a run at its steady state (else run it to `steps`).
    pub stop_at_steady: bool,
    pub threads: usize,
}

/// One run: its setup, seed, end and final characteristics.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    pub rule: Rule,
    /// Grid width and height.
    pub size: usize,
    pub height: usize,
    pub run_index: usize,
    /// The run's own seed (initial grid and random ties), derived from the experiment's.
    pub seed: u64,
    pub end: ca::RunEnd,
    pub characteristics: Characteristics,
    /// Wall time of the run's updates (not of its grid's characteristics).
    #[serde(skip)]
    pub update_seconds: f64,
}

/// The seed of one run: setups and runs get distinct, reproducible seeds.
pub fn run_seed(base: u64, states: u8, radius: u32, run: usize) -> u64 {
    base.wrapping_mul(1_000_003)
        .wrapping_add(states as u64 * 10_007)
        .wrapping_add(radius as u64 * 101)
        .wrapping_add(run as u64)
}

impl Experiment {
    pub fn rules(&self) -> Vec<Rule> {
        let mut out = Vec::new();
        for &states in &self.states {
            for &radius in &self.radii {
                out.push(Rule {
                    states,
                    radius,
                    neighbourhood: self.neighbourhood,
                    counting: self.counting,
                    boundary: self.boundary,
                    tie: self.tie,
                });
            }
        }
        out
    }

    /// Runs every setup `runs` times, on all cores (runs side by side, or a run's rows
    /// split when there are fewer runs than cores); results in setup and run order.
    pub fn run(&self) -> Vec<RunResult> {
        let jobs: Vec<(Rule, usize)> = self
            .rules()
            .into_iter()
            .flat_map(|r| (0..self.runs).map(move |k| (r, k)))
            .collect();
        let threads = self.threads.max(1);
        let inner = (threads / jobs.len().max(1)).max(1);
        crate::util::parallel(jobs.len(), threads, |i| {
            let (rule, k) = jobs[i];
            self.one_with_grid(rule, k, inner).0
        })
    }

    /// The final grid of the first run of every setup (for pictures), as `run` computes it.
    pub fn final_grids(&self) -> Vec<(Rule, Grid)> {
        self.rules()
            .into_iter()
            .map(|r| (r, self.one_with_grid(r, 0, self.threads).1))
            .collect()
    }

    fn one_with_grid(&self, rule: Rule, run_index: usize, threads: usize) -> (RunResult, Grid) {
        let seed = run_seed(self.seed, rule.states, rule.radius, run_index);
        let g = match &self.init {
            Some(g) => g.clone(),
            None => Grid::random(self.size, self.size, rule.states, seed),
        };
        let tie_seed = seed ^ 0x9E37_79B9_7F4A_7C15;
        let started = std::time::Instant::now();
        let (last, end) =
            ca::run_with(&g, rule, self.steps, tie_seed, self.stop_at_steady, threads);
        let update_seconds = started.elapsed().as_secs_f64();
        let result = RunResult {
            rule,
            size: g.width,
            height: g.height,
            run_index,
            seed,
            end,
            update_seconds,
            characteristics: characteristics(
                &last,
                rule.states,
                self.boundary == Boundary::Periodic,
            ),
        };
        (result, last)
    }
}

/// The attractor estimate of one characteristic for one setup.
#[derive(Debug, Clone, Serialize)]
pub struct Estimate {
    pub states: u8,
    pub radius: u32,
    pub characteristic: String,
    pub runs: usize,
    pub mean: f64,
    pub sd: f64,
    /// The mean after 1, 2, ... runs: how the estimate converges.
    pub running_mean: Vec<f64>,
}

fn numbers(c: &Characteristics, end: &ca::RunEnd) -> Vec<(&'static str, f64)> {
    let mut v = vec![
        ("boundary_pairs", c.boundary_pairs as f64),
        ("heterogeneity", c.heterogeneity),
        ("largest_open_area", c.largest_open_area as f64),
        ("clusters", c.clusters4.values().sum::<usize>() as f64),
        ("steps_to_steady", end.steady_at.unwrap_or(end.steps) as f64),
    ];
    if let Some(m) = c.marching_squares_length {
        v.push(("marching_squares_length", m));
    }
    v
}

/// Mean, spread and running mean of every characteristic, per setup.
pub fn estimates(results: &[RunResult]) -> Vec<Estimate> {
    let mut out: Vec<Estimate> = Vec::new();
    for r in results {
        for (name, x) in numbers(&r.characteristics, &r.end) {
            let pos = out.iter().position(|e| {
                e.states == r.rule.states && e.radius == r.rule.radius && e.characteristic == name
            });
            let e = match pos {
                Some(i) => &mut out[i],
                None => {
                    out.push(Estimate {
                        states: r.rule.states,
                        radius: r.rule.radius,
                        characteristic: name.into(),
                        runs: 0,
                        mean: 0.0,
                        sd: 0.0,
                        running_mean: vec![],
                    });
                    out.last_mut().expect("pushed")
                }
            };
            e.runs += 1;
            // Welford's update, with the variance kept in sd until the end.
            let delta = x - e.mean;
            e.mean += delta / e.runs as f64;
            e.sd += delta * (x - e.mean);
            e.running_mean.push(e.mean);
        }
    }
    for e in &mut out {
        e.sd = if e.runs > 1 {
            (e.sd / (e.runs - 1) as f64).sqrt()
        } else {
            0.0
        };
    }
    out
}

fn name<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|j| j.as_str().map(String::from))
        .unwrap_or_default()
}

/// The `formation_runs` rows of an experiment.
pub fn batch(
    results: &[RunResult],
    schema: arrow::datatypes::SchemaRef,
    run_id: &str,
    archive_version_read: Option<u64>,
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let n = results.len();
    let s = |v: Vec<String>| -> ArrayRef { Arc::new(StringArray::from(v)) };
    let i32s = |v: Vec<Option<i32>>| -> ArrayRef { Arc::new(Int32Array::from(v)) };
    let setup: Vec<String> = results
        .iter()
        .map(|r| {
            serde_json::json!({"rule": r.rule, "width": r.size, "height": r.height}).to_string()
        })
        .collect();
    let chars: Vec<String> = results
        .iter()
        .map(|r| {
            serde_json::json!({"characteristics": r.characteristics, "end": r.end}).to_string()
        })
        .collect();
    let columns: Vec<ArrayRef> = vec![
        s(vec!["majority_ca".into(); n]),
        s(vec![run_id.to_string(); n]),
        s(setup),
        s(chars),
        Arc::new(Int64Array::from(
            results.iter().map(|r| r.seed as i64).collect::<Vec<_>>(),
        )),
        Arc::new(Int64Array::from(vec![
            archive_version_read.map(|v| v as i64);
            n
        ])),
        i32s(results.iter().map(|r| Some(r.rule.states as i32)).collect()),
        i32s(results.iter().map(|r| Some(r.rule.radius as i32)).collect()),
        i32s(results.iter().map(|r| Some(r.size as i32)).collect()),
        i32s(results.iter().map(|r| Some(r.height as i32)).collect()),
        s(results
            .iter()
            .map(|r| name(&r.rule.neighbourhood))
            .collect()),
        s(results.iter().map(|r| name(&r.rule.counting)).collect()),
        s(results.iter().map(|r| name(&r.rule.boundary)).collect()),
        s(results.iter().map(|r| name(&r.rule.tie)).collect()),
        i32s(results.iter().map(|r| Some(r.run_index as i32)).collect()),
        i32s(results.iter().map(|r| Some(r.end.steps as i32)).collect()),
        i32s(
            results
                .iter()
                .map(|r| r.end.steady_at.map(|t| t as i32))
                .collect(),
        ),
        i32s(
            results
                .iter()
                .map(|r| r.end.period.map(|p| p as i32))
                .collect(),
        ),
        s(results.iter().map(|r| name(&r.end.ending)).collect()),
        Arc::new(Int64Array::from(
            results
                .iter()
                .map(|r| Some(r.characteristics.boundary_pairs as i64))
                .collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            results
                .iter()
                .map(|r| r.characteristics.marching_squares_length)
                .collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            results
                .iter()
                .map(|r| Some(r.characteristics.heterogeneity))
                .collect::<Vec<_>>(),
        )),
        Arc::new(Int64Array::from(
            results
                .iter()
                .map(|r| Some(r.characteristics.largest_open_area as i64))
                .collect::<Vec<_>>(),
        )),
    ];
    RecordBatch::try_new(schema, columns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn experiments_repeat_from_their_seed_and_estimates_summarise_them() {
        let e = Experiment {
            states: vec![2, 3],
            radii: vec![1, 2],
            size: 20,
            steps: 30,
            runs: 3,
            seed: 1,
            neighbourhood: Neighbourhood::Moore,
            counting: Counting::Wrap,
            boundary: Boundary::Periodic,
            tie: Tie::Random,
            init: None,
            stop_at_steady: true,
            threads: 2,
        };
        let a = e.run();
        assert_eq!(a.len(), 12);
        let b = e.run();
        assert!(a
            .iter()
            .zip(&b)
            .all(|(x, y)| x.characteristics == y.characteristics && x.seed == y.seed));
        let est = estimates(&a);
        let bp = est
            .iter()
            .find(|x| x.states == 2 && x.radius == 1 && x.characteristic == "boundary_pairs")
            .unwrap();
        assert_eq!(bp.runs, 3);
        assert_eq!(bp.running_mean.len(), 3);
        let xs: Vec<f64> = a
            .iter()
            .filter(|r| r.rule.states == 2 && r.rule.radius == 1)
            .map(|r| r.characteristics.boundary_pairs as f64)
            .collect();
        assert!((bp.mean - xs.iter().sum::<f64>() / 3.0).abs() < 1e-9);
        // Majority smoothing: far fewer boundaries than a random grid's half of 800 pairs.
        assert!(bp.mean < 300.0, "{}", bp.mean);
    }
}
