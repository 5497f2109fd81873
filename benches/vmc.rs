//! VMC benchmark (issue 18): the text's experiment, 20 runs × 24 generations × 20 genomes ×
//! 3 evaluations (28,800 growth simulations) per objective, through the binary
//! (`florarch vmc evolve --json`, its archive commit included), on both cores, with the GA and
//! with CMA-ES. Three rounds of the headline (light: 80 modules in the layered environment,
//! GA), alternating with CMA-ES, medians with their range; every round of a setup must give
//! the same best genomes (the same seed). Then GA against CMA-ES on the best fitness of the
//! 20 runs: medians and the Mann–Whitney U test.
//!
//!     cargo bench --bench vmc
//!
//! Goal: the experiment in under 30 s on this 2-core machine.

use std::process::Command;

mod common;
use common::*;

const ROUNDS: usize = 3;

fn evolve(
    archive: &std::path::Path,
    objective: &str,
    optimizer: &str,
    seed: u64,
) -> (f64, serde_json::Value) {
    let (secs, _, out) = timed(
        Command::new(env!("CARGO_BIN_EXE_florarch"))
            .args(["--json", "--archive"])
            .arg(archive)
            .args([
                "vmc",
                "evolve",
                "--objective",
                objective,
                "--optimizer",
                optimizer,
            ])
            .args(["--seed", &seed.to_string(), "--threads", "2"]),
    );
    (secs, last_json(&out))
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let archive = dir.path().join("archive");
    let init = Command::new(env!("CARGO_BIN_EXE_florarch"))
        .arg("--archive")
        .arg(&archive)
        .arg("init")
        .output()
        .unwrap();
    assert!(init.status.success());
    println!("objective optimizer  seconds (median, range)  simulations  best fitness of the 20 runs: median (range)");
    let mut best: std::collections::BTreeMap<(String, String), Vec<f64>> = Default::default();
    for objective in ["light", "tall", "bushy"] {
        let rounds = if objective == "light" { ROUNDS } else { 1 };
        let mut secs: std::collections::BTreeMap<&str, Vec<f64>> = Default::default();
        let mut first: std::collections::BTreeMap<&str, serde_json::Value> = Default::default();
        for _ in 0..rounds {
            for optimizer in ["ga", "cmaes"] {
                let (s, json) = evolve(&archive, objective, optimizer, 2027);
                secs.entry(optimizer).or_default().push(s);
                let genomes = json["best_params"].clone();
                let seen = first.entry(optimizer).or_insert_with(|| json.clone());
                assert_eq!(
                    seen["best_params"], genomes,
                    "{objective} {optimizer}: the same seed gives the same best genomes"
                );
            }
        }
        for optimizer in ["ga", "cmaes"] {
            let json = &first[optimizer];
            let (m, lo, hi) = median_range(secs[optimizer].clone());
            let fitness = floats(&json["best_fitness"]);
            let (fm, flo, fhi) = median_range(fitness.clone());
            println!(
                "{objective:<9} {optimizer:<9} {m:>7.2} ({lo:.2}–{hi:.2})  {:>11}  {fm:.3} ({flo:.3}–{fhi:.3})",
                json["simulations"]
            );
            best.insert((objective.to_string(), optimizer.to_string()), fitness);
        }
    }
    println!("\nGA against CMA-ES, best fitness of the 20 runs (two-sided Mann–Whitney U, normal approximation):");
    for objective in ["light", "tall", "bushy"] {
        let ga = &best[&(objective.to_string(), "ga".to_string())];
        let cma = &best[&(objective.to_string(), "cmaes".to_string())];
        let (u, p) = florarch::models::vmc::evolve::mann_whitney(ga, cma);
        println!(
            "{objective:<9} GA median {:.3}, CMA-ES median {:.3}: U = {u}, p = {p:.3}",
            median_range(ga.clone()).0,
            median_range(cma.clone()).0
        );
    }
}
