//! Fitting the VMC to a recorded growth: the parameters (and a softmax temperature) under
//! which the controller's resources best predict the leaves that were chosen, by the GA or
//! CMA-ES, scored on events held out of the fit.

use super::evolve::{derive_seed, param_gene, params_at};
use super::history::{Choice, Replay};
use super::params::{Params, Settings, VesselLaw};
use super::search::{search, Gene, Search};
use serde::{Deserialize, Serialize};

/// The temperature's gene is log10 of it, within these bounds.
const LOG10_TEMPERATURE: (f64, f64) = (-4.0, 0.0);

/// A calibration's setup.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub search: Search,
    pub runs: usize,
    pub seed: u64,
    /// Share of the events held out of the fit (drawn by the seed).
    pub holdout_share: f64,
    pub settings: Settings,
    pub steps_per_module: usize,
    pub threads: usize,
}

/// How a parameter set predicts a history's choices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Assessment {
    pub events: usize,
    /// Share of events whose richest leaf is the one chosen.
    pub accuracy: f64,
    /// Mean log-likelihood of the chosen leaves.
    pub log_likelihood: f64,
    /// The accuracy of a uniform guess among the growable leaves.
    pub chance_accuracy: f64,
    /// (event, observed leaf, predicted leaf).
    pub predictions: Vec<(u32, u32, u32)>,
}

/// One calibration run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fitted {
    pub run: usize,
    pub seed: u64,
    pub params: Params,
    pub temperature: f64,
    pub train: Assessment,
    pub held_out: Assessment,
    pub best_by_generation: Vec<f64>,
    pub mean_by_generation: Vec<f64>,
    pub replays: usize,
}

/// Whether event `event` is held out of the fit under `seed`.
pub fn held_out(seed: u64, event: u32, share: f64) -> bool {
    let u = (derive_seed(&[seed, event as u64]) >> 11) as f64 / (1u64 << 53) as f64;
    u < share
}

/// Scores `choices` (those `keep` accepts) at `temperature`.
pub fn assess(choices: &[Choice], temperature: f64, keep: impl Fn(u32) -> bool) -> Assessment {
    let kept: Vec<&Choice> = choices.iter().filter(|c| keep(c.event)).collect();
    let n = kept.len().max(1) as f64;
    Assessment {
        events: kept.len(),
        accuracy: kept.iter().filter(|c| c.observed == c.predicted).count() as f64 / n,
        log_likelihood: kept
            .iter()
            .map(|c| c.log_likelihood(temperature))
            .sum::<f64>()
            / n,
        chance_accuracy: kept
            .iter()
            .map(|c| 1.0 / c.resources.len() as f64)
            .sum::<f64>()
            / n,
        predictions: kept
            .iter()
            .map(|c| (c.event, c.observed_leaf, c.predicted_leaf))
            .collect(),
    }
}

/// The genes of a calibration: every parameter the settings use, then log10 of the
/// temperature.
fn genes(settings: Settings) -> (Vec<usize>, Vec<Gene>) {
    let mut idx: Vec<usize> = (0..8).collect();
    if settings.vessel_law == VesselLaw::A {
        idx.push(8);
    }
    let mut genes: Vec<Gene> = idx.iter().map(|&i| param_gene(i)).collect();
    let (lo, hi) = LOG10_TEMPERATURE;
    genes.push(Gene {
        min: lo,
        max: hi,
        init: (lo, hi),
    });
    (idx, genes)
}

fn decode(idx: &[usize], genome: &[f64]) -> (Params, f64) {
    let t = genome[idx.len()].clamp(LOG10_TEMPERATURE.0, LOG10_TEMPERATURE.1);
    (params_at(idx, genome), 10f64.powf(t))
}

/// Fits `c.runs` runs to `replay`, on `c.threads` threads; the fitness is the mean
/// log-likelihood of the chosen leaves of the events not held out.
pub fn calibrate(replay: &Replay, c: &Calibration) -> Vec<Fitted> {
    let (idx, genes) = genes(c.settings);
    let train = |e: u32| !held_out(c.seed, e, c.holdout_share);
    crate::pool::parallel(c.runs, c.threads, |r| {
        let seed = derive_seed(&[c.seed, r as u64]);
        let found = search(&c.search, &genes, seed, |_, _, genome| {
            let (p, t) = decode(&idx, genome);
            let choices = replay.replay(p, c.settings, c.steps_per_module);
            assess(&choices, t, train).log_likelihood
        });
        let (params, temperature) = decode(&idx, &found.best_genome);
        let choices = replay.replay(params, c.settings, c.steps_per_module);
        Fitted {
            run: r,
            seed,
            params,
            temperature,
            train: assess(&choices, temperature, train),
            held_out: assess(&choices, temperature, |e| !train(e)),
            best_by_generation: found.best_by_generation,
            mean_by_generation: found.mean_by_generation,
            replays: found.evaluated,
        }
    })
}
