//! The two optimisers of the VMC's parameters over a box of genes: the text's genetic
//! algorithm (§3.2.3) and CMA-ES (the `cmaes` crate), at the same budget of evaluations.
//! Both maximise; evolution (`evolve`) and calibration against a history (`history`) give
//! them their fitness.

use rand::{Rng, SeedableRng};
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
pub enum Optimizer {
    Ga,
    Cmaes,
}

/// One gene: its range, and the range the GA draws its first genomes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gene {
    pub min: f64,
    pub max: f64,
    pub init: (f64, f64),
}

/// The budget and the GA's operators.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Search {
    pub optimizer: Optimizer,
    pub generations: usize,
    pub population: usize,
    /// GA: genomes kept unchanged, the share of children bred by crossover, the standard
    /// deviation of the mutation of every gene of every other genome, the tournament size.
    pub elitism: usize,
    pub crossover: f64,
    pub mutation_sd: f64,
    /// The mutation's deviation in the last generation, reached geometrically from
    /// `mutation_sd` (equal to it: a constant deviation, as the text's GA).
    pub mutation_sd_last: f64,
    pub tournament: usize,
}

impl Search {
    /// The text's GA budget and operators: 24 generations of 20, elitism 1, 20 % crossover,
    /// mutation N(0, 0.2), tournaments of 2.
    pub const TEXT: Search = Search {
        optimizer: Optimizer::Ga,
        generations: 24,
        population: 20,
        elitism: 1,
        crossover: 0.2,
        mutation_sd: 0.2,
        mutation_sd_last: 0.2,
        tournament: 2,
    };
}

impl Search {
    /// The budget and operators of a calibration against a history: 100 generations of 20,
    /// CMA-ES by default; the GA with tournaments of 4, 50 % crossover and its mutation
    /// shrinking from 0.2 to 0.01 (the text's fixed steps do not reach the fine ranking of
    /// the leaves that a history asks for).
    pub const CALIBRATION: Search = Search {
        optimizer: Optimizer::Cmaes,
        generations: 100,
        tournament: 4,
        crossover: 0.5,
        mutation_sd_last: 0.01,
        ..Search::TEXT
    };
}

/// What a search found.
#[derive(Debug, Clone, PartialEq)]
pub struct Found {
    /// Best and mean fitness in each generation.
    pub best_by_generation: Vec<f64>,
    pub mean_by_generation: Vec<f64>,
    pub best_fitness: f64,
    pub best_genome: Vec<f64>,
    /// Genomes evaluated.
    pub evaluated: usize,
}

impl Found {
    /// What a search found from the fitness of every evaluation, in order (`population` a
    /// generation), and its best.
    fn of(all: &[f64], population: usize, best_fitness: f64, best_genome: Vec<f64>) -> Found {
        let generations = all.chunks(population);
        Found {
            best_by_generation: generations
                .clone()
                .map(|g| g.iter().copied().fold(f64::NEG_INFINITY, f64::max))
                .collect(),
            mean_by_generation: generations
                .map(|g| g.iter().sum::<f64>() / g.len() as f64)
                .collect(),
            best_fitness,
            best_genome,
            evaluated: all.len(),
        }
    }
}

/// Maximises `fitness(generation, index in the generation, genome)` over `genes`; `seed`
/// fixes every random choice of the optimiser.
pub fn search(
    s: &Search,
    genes: &[Gene],
    seed: u64,
    fitness: impl FnMut(usize, usize, &[f64]) -> f64,
) -> Found {
    match s.optimizer {
        Optimizer::Ga => ga(s, genes, seed, fitness),
        Optimizer::Cmaes => cmaes(s, genes, seed, fitness),
    }
}

fn ga(
    s: &Search,
    genes: &[Gene],
    seed: u64,
    mut fitness: impl FnMut(usize, usize, &[f64]) -> f64,
) -> Found {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut pop: Vec<Vec<f64>> = (0..s.population)
        .map(|_| {
            genes
                .iter()
                .map(|g| rng.random_range(g.init.0..g.init.1))
                .collect()
        })
        .collect();
    let ratio = if s.generations > 2 {
        (s.mutation_sd_last / s.mutation_sd).powf(1.0 / (s.generations - 2) as f64)
    } else {
        1.0
    };
    let mut all_fitness: Vec<f64> = Vec::with_capacity(s.generations * s.population);
    let (mut best_fitness, mut best_genome) = (f64::NEG_INFINITY, pop[0].clone());
    for g in 0..s.generations {
        let fit: Vec<f64> = pop
            .iter()
            .enumerate()
            .map(|(k, genome)| fitness(g, k, genome))
            .collect();
        all_fitness.extend_from_slice(&fit);
        let mut order: Vec<usize> = (0..pop.len()).collect();
        order.sort_by(|&a, &b| fit[b].total_cmp(&fit[a]).then(a.cmp(&b)));
        if fit[order[0]] > best_fitness {
            best_fitness = fit[order[0]];
            best_genome = pop[order[0]].clone();
        }
        if g + 1 == s.generations {
            break;
        }
        let pick = |rng: &mut rand::rngs::StdRng| {
            (0..s.tournament.max(1))
                .map(|_| rng.random_range(0..pop.len()))
                .max_by(|&a, &b| fit[a].total_cmp(&fit[b]).then(b.cmp(&a)))
                .expect("a tournament of one or more")
        };
        let sd = s.mutation_sd * ratio.powi(g as i32);
        let normal = rand_distr::Normal::new(0.0, sd).expect("a positive deviation");
        let mut next: Vec<Vec<f64>> = order[..s.elitism.min(pop.len())]
            .iter()
            .map(|&k| pop[k].clone())
            .collect();
        while next.len() < s.population {
            let a = pick(&mut rng);
            let mut child = pop[a].clone();
            if rng.random_bool(s.crossover) {
                let b = pick(&mut rng);
                for (x, y) in child.iter_mut().zip(&pop[b]) {
                    if rng.random_bool(0.5) {
                        *x = *y;
                    }
                }
            }
            for (x, gene) in child.iter_mut().zip(genes) {
                *x = (*x + rng.sample(normal)).clamp(gene.min, gene.max);
            }
            next.push(child);
        }
        pop = next;
    }
    Found::of(&all_fitness, s.population, best_fitness, best_genome)
}

fn cmaes(
    s: &Search,
    genes: &[Gene],
    seed: u64,
    mut fitness: impl FnMut(usize, usize, &[f64]) -> f64,
) -> Found {
    // CMA-ES searches the unit cube, each coordinate mapped onto its gene's range; outside
    // the cube a point is reflected back in (clamping would give it flat walls to stall on).
    let to_genome = |x: &cmaes::DVector<f64>| -> Vec<f64> {
        genes
            .iter()
            .zip(x.iter())
            .map(|(g, &u)| {
                let m = u.rem_euclid(2.0);
                let u = if m > 1.0 { 2.0 - m } else { m };
                g.min + u * (g.max - g.min)
            })
            .collect()
    };
    let budget = s.generations * s.population;
    let mut all_fitness: Vec<f64> = Vec::with_capacity(budget);
    let mut best: Option<(f64, Vec<f64>)> = None;
    // CMA-ES may stop before the budget is spent (its search has converged); it then starts
    // again (IPOP): from a random point, with twice the population and a seed of its own,
    // until the budget is spent.
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let (mut restart, mut population) = (0u64, s.population);
    while all_fitness.len() + population <= budget {
        let generations_left = (budget - all_fitness.len()) / population;
        let start: Vec<f64> = if restart == 0 {
            vec![0.5; genes.len()]
        } else {
            (0..genes.len())
                .map(|_| rng.random_range(0.0..1.0))
                .collect()
        };
        let objective = |x: &cmaes::DVector<f64>| {
            let n = all_fitness.len();
            let f = fitness(n / s.population, n % s.population, &to_genome(x));
            all_fitness.push(f);
            -f
        };
        let mut state = cmaes::CMAESOptions::new(start, 0.3)
            .population_size(population)
            .max_generations(generations_left)
            .tol_fun(0.0)
            .tol_fun_hist(0.0)
            .seed(if restart == 0 {
                seed
            } else {
                super::evolve::derive_seed(&[seed, restart])
            })
            .build(objective)
            .expect("valid CMA-ES options");
        while state.next().is_none() {}
        if let Some(b) = state.overall_best_individual() {
            if best.as_ref().is_none_or(|(f, _)| -b.value > *f) {
                best = Some((-b.value, to_genome(&b.point)));
            }
        }
        restart += 1;
        population *= 2;
    }
    let (best_fitness, best_genome) = best.unwrap_or((f64::NEG_INFINITY, vec![0.0; genes.len()]));
    Found::of(&all_fitness, s.population, best_fitness, best_genome)
}
