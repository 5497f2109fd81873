//! Evolving the VMC's parameters (§3.2.3): the text's genetic algorithm, and CMA-ES (the
//! `cmaes` crate) at the same budget of growth simulations.
//!
//! Every growth's seed is derived from the run's seed and the growth's place in the run, so
//! a run gives the same genomes whatever the number of threads, and the same seed the same
//! best genomes.

use super::occupancy::Goal;
use super::params::{Params, PARAMS};
pub use super::search::Optimizer;
use super::search::{search, Found, Gene, Search};
use super::simulate::{grow, Grown, Impulse, Setup};
use super::world::Environment;
use serde::{Deserialize, Serialize};

#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::EnumMessage,
)]
#[strum(serialize_all = "kebab-case")]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// The height of the highest module of 10 (uniform light, impulses at the base).
    Tall,
    /// Modules with no children, of 10 (uniform light).
    Bushy,
    /// Light at the leaves of 80 modules in the layered environment.
    Light,
    /// A measure of the structure's 2-D occupancy (`occupancy`), maximised or brought near
    /// a target, in uniform light.
    Morphology,
}

impl Objective {
    /// The setup the text grows each objective in.
    pub fn setup(self, impulse: Impulse) -> Setup {
        match self {
            Objective::Tall => Setup {
                impulse,
                ..Setup::new(Environment::Uniform, 10)
            },
            Objective::Bushy => Setup::new(Environment::Uniform, 10),
            Objective::Light => Setup::new(Environment::Layered, 80),
            Objective::Morphology => Setup::new(Environment::Uniform, 20),
        }
    }

    /// The parameters a genome holds (indices into `PARAMS`): the sensors each setup uses
    /// (accelerometers at the leaves; light too in the layered environment, at junctions as
    /// well), then ρ_const, α, β and c. The others stay 0 (the competition exponent 1).
    pub fn genes(self) -> &'static [usize] {
        match self {
            Objective::Tall | Objective::Bushy | Objective::Morphology => &[0, 1, 3, 5, 6, 7],
            Objective::Light => &[0, 1, 2, 3, 4, 5, 6, 7],
        }
    }
}

/// The budget and operators of an evolution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Evolution {
    pub objective: Objective,
    pub optimizer: Optimizer,
    pub impulse: Impulse,
    pub runs: usize,
    pub generations: usize,
    pub population: usize,
    /// Growths per genome; its fitness is their minimum.
    pub evaluations: usize,
    pub seed: u64,
    /// GA: genomes kept unchanged, the share of children bred by crossover, the standard
    /// deviation of the mutation of every gene of every other genome, the tournament size.
    pub elitism: usize,
    pub crossover: f64,
    pub mutation_sd: f64,
    pub tournament: usize,
    pub threads: usize,
    /// What `Objective::Morphology` asks (none for the other objectives).
    pub morphology: Option<Goal>,
}

impl Evolution {
    /// The text's experiment for `objective`.
    pub fn text(objective: Objective, optimizer: Optimizer, seed: u64) -> Evolution {
        Evolution {
            objective,
            optimizer,
            impulse: Impulse::Low,
            runs: 20,
            generations: 24,
            population: 20,
            evaluations: 3,
            seed,
            elitism: 1,
            crossover: 0.2,
            mutation_sd: 0.2,
            tournament: 2,
            threads: crate::pool::cores(),
            morphology: None,
        }
    }

    /// The setup each growth of the evolution starts from.
    pub fn setup(&self) -> Setup {
        let mut setup = self.objective.setup(self.impulse);
        if let (Objective::Morphology, Some(goal)) = (self.objective, self.morphology) {
            setup.modules = goal.modules;
        }
        setup
    }

    /// The fitness of one growth.
    pub fn fitness(&self, g: &Grown) -> f64 {
        let o = &g.outcome;
        match (self.objective, self.morphology) {
            (Objective::Tall, _) => o.height,
            (Objective::Bushy, _) => o.childless_modules as f64,
            (Objective::Light, _) => o.light,
            (Objective::Morphology, Some(goal)) => goal.fitness(&g.robot),
            // Refused before a run starts (`vmc::evolve`).
            (Objective::Morphology, None) => f64::NAN,
        }
    }
}

/// One run of an evolution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Run {
    pub run: usize,
    pub seed: u64,
    /// Best fitness in each generation.
    pub best_by_generation: Vec<f64>,
    /// Mean fitness in each generation.
    pub mean_by_generation: Vec<f64>,
    pub best_fitness: f64,
    pub best_params: Params,
    pub simulations: usize,
}

/// A run's seed, and the seed of each growth (run, generation, genome, evaluation).
pub fn derive_seed(parts: &[u64]) -> u64 {
    // SplitMix64 over the parts: well-mixed and the same on every machine.
    let mut h: u64 = 0x9e37_79b9_7f4a_7c15;
    for &p in parts {
        h = h.wrapping_add(p).wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = h;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        h = z ^ (z >> 31);
    }
    h
}

/// The parameters of a genome (genes in `PARAMS` order of `objective.genes()`).
pub fn params_of(objective: Objective, genome: &[f64]) -> Params {
    params_at(objective.genes(), genome)
}

/// The parameters a genome gives to the parameters `idx` (of `PARAMS`), each clamped to its
/// range; the others 0, the competition exponent 1.
pub fn params_at(idx: &[usize], genome: &[f64]) -> Params {
    let mut a = [0.0; 9];
    a[8] = 1.0;
    for (&i, &g) in idx.iter().zip(genome) {
        a[i] = g.clamp(PARAMS[i].min, PARAMS[i].max);
    }
    Params::from_array(a)
}

/// The minimum of `evaluations` growths of `genome`, each with its own seed.
fn evaluate(e: &Evolution, setup: &Setup, genome: &[f64], seeds: &[u64]) -> f64 {
    let p = params_of(e.objective, genome);
    seeds
        .iter()
        .map(|&s| e.fitness(&grow(p, setup, s)))
        .fold(f64::INFINITY, f64::min)
}

/// The gene of parameter `i` (of `PARAMS`): its range; §3.2.3 draws sensor weights in
/// [−1, 1), the others in [0, 1).
pub fn param_gene(i: usize) -> Gene {
    let p = PARAMS[i];
    Gene {
        min: p.min,
        max: p.max,
        init: if p.sensor { (-1.0, 1.0) } else { (0.0, 1.0) },
    }
}

/// The genes of a genome of `objective`.
pub fn genes_of(objective: Objective) -> Vec<Gene> {
    objective.genes().iter().map(|&i| param_gene(i)).collect()
}

/// Runs every run of `e`, on `e.threads` threads (one run per thread at a time).
pub fn evolve(e: &Evolution) -> Vec<Run> {
    let setup = e.setup();
    let genes = genes_of(e.objective);
    let s = Search {
        optimizer: e.optimizer,
        generations: e.generations,
        population: e.population,
        elitism: e.elitism,
        crossover: e.crossover,
        mutation_sd: e.mutation_sd,
        mutation_sd_last: e.mutation_sd,
        tournament: e.tournament,
    };
    crate::pool::parallel(e.runs, e.threads, |r| {
        let seed = derive_seed(&[e.seed, r as u64]);
        let found: Found = search(&s, &genes, seed, |g, k, genome| {
            let seeds: Vec<u64> = (0..e.evaluations)
                .map(|j| derive_seed(&[seed, g as u64, k as u64, j as u64]))
                .collect();
            evaluate(e, &setup, genome, &seeds)
        });
        Run {
            run: r,
            seed,
            simulations: found.evaluated * e.evaluations,
            best_params: params_of(e.objective, &found.best_genome),
            best_fitness: found.best_fitness,
            best_by_generation: found.best_by_generation,
            mean_by_generation: found.mean_by_generation,
        }
    })
}

/// The Mann–Whitney U test of two samples (normal approximation with the tie correction,
/// two-sided): U of `a`, and the p-value.
pub fn mann_whitney(a: &[f64], b: &[f64]) -> (f64, f64) {
    use statrs::distribution::{ContinuousCDF, Normal};
    let (n1, n2) = (a.len() as f64, b.len() as f64);
    let mut all: Vec<(f64, usize)> = a
        .iter()
        .map(|&x| (x, 0))
        .chain(b.iter().map(|&x| (x, 1)))
        .collect();
    all.sort_by(|x, y| x.0.total_cmp(&y.0));
    let (mut rank_a, mut ties) = (0.0, 0.0);
    let mut i = 0;
    while i < all.len() {
        let j = (i..all.len())
            .find(|&j| all[j].0 != all[i].0)
            .unwrap_or(all.len());
        let rank = (i + j + 1) as f64 / 2.0;
        let t = (j - i) as f64;
        ties += t * t * t - t;
        rank_a += rank * all[i..j].iter().filter(|x| x.1 == 0).count() as f64;
        i = j;
    }
    let u = rank_a - n1 * (n1 + 1.0) / 2.0;
    let n = n1 + n2;
    let sd = (n1 * n2 / 12.0 * ((n + 1.0) - ties / (n * (n - 1.0)))).sqrt();
    if sd == 0.0 {
        return (u, 1.0);
    }
    let z = (u - n1 * n2 / 2.0).abs() / sd;
    let p = 2.0 * (1.0 - Normal::standard().cdf(z));
    (u, p.min(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rank_test_matches_scipy_on_a_small_case() {
        // scipy.stats.mannwhitneyu([1, 2, 3, 4, 5], [3, 6, 7, 8, 9], method="asymptotic",
        // use_continuity=False): U = 2.5, p = 0.03614514204656228.
        let (u, p) = mann_whitney(&[1.0, 2.0, 3.0, 4.0, 5.0], &[3.0, 6.0, 7.0, 8.0, 9.0]);
        assert_eq!(u, 2.5);
        assert!((p - 0.03614514204656228).abs() < 1e-10, "{p}");
    }

    /// Brought towards an outline of 14 module lengths, 12 modules: the population's mean
    /// distance to the target falls, and the best structures, grown again, are nearer it
    /// than the first generation's mean.
    #[test]
    fn a_morphology_objective_brings_the_structures_near_its_target() {
        use crate::vmc::occupancy::{measure, occupancy, segments, Goal, Measure};
        let mut e = Evolution::text(Objective::Morphology, Optimizer::Ga, 3);
        let goal = Goal {
            measure: Measure::Boundary,
            target: Some(14.0),
            modules: 12,
        };
        e.morphology = Some(goal);
        (e.runs, e.generations, e.population, e.threads) = (2, 10, 10, 2);
        let runs = evolve(&e);
        e.threads = 1;
        assert_eq!(runs, evolve(&e), "the same seed, any threads");
        assert_eq!(e.setup().modules, 12);
        for r in &runs {
            let (first, last) = (r.mean_by_generation[0], r.mean_by_generation[9]);
            assert!(last > first, "mean fitness {first} → {last}");
            let grown = grow(r.best_params, &e.setup(), derive_seed(&[r.seed, 99]));
            let outline = measure(&occupancy(&segments(&grown.robot), 12), Measure::Boundary);
            assert!((outline - 14.0).abs() < -first, "{outline} against {first}");
        }
    }

    #[test]
    fn an_evolution_is_reproducible_and_improves_on_its_start() {
        let mut e = Evolution::text(Objective::Tall, Optimizer::Ga, 7);
        (e.runs, e.generations, e.population, e.threads) = (2, 6, 8, 2);
        let a = evolve(&e);
        e.threads = 1;
        let b = evolve(&e);
        assert_eq!(a, b, "the same seed gives the same runs on 1 and 2 threads");
        for r in &a {
            assert_eq!(r.simulations, 6 * 8 * 3);
            assert!(r.best_fitness >= r.best_by_generation[0]);
            assert!(r.best_by_generation[1..]
                .iter()
                .all(|&f| f >= r.best_by_generation[0] - 3.0));
        }
        e.optimizer = Optimizer::Cmaes;
        let c = evolve(&e);
        assert_eq!(c, evolve(&e));
        assert!(
            c.iter().all(|r| r.simulations == 6 * 8 * 3),
            "{:?}",
            c.iter().map(|r| r.simulations).collect::<Vec<_>>()
        );
    }
}
