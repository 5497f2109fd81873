//! VMC benchmark (issue 18): the text's experiment, 20 runs × 24 generations × 20 genomes ×
//! 3 evaluations (28,800 growth simulations) per objective, through the binary
//! (`florarch vmc evolve --json`, its archive commit included), on both cores, with the GA and
//! with CMA-ES. Three rounds of the headline (light: 80 modules in the layered environment,
//! GA), alternating with CMA-ES, medians with their range; every round of a setup must give
//! the same best genomes (the same seed). Then GA against CMA-ES on the best fitness of the
//! 20 runs: medians and the Mann–Whitney U test.
//!
//!     cargo bench --bench vmc     # FLORARCH_VMC_DIR=/tmp/florarch-bench-vmc for the pictures
//!
//! Goal: the experiment in under 30 s on this 2-core machine. The pictures (Fig. 15 and 16 of
//! the text, from the GA's runs and CMA-ES's) go to vmc_fitness.png and vmc_parameters.png.

use std::process::Command;

#[path = "../common/mod.rs"]
mod common;
mod plot;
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
    let mut curves: Vec<((String, String), serde_json::Value)> = vec![];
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
            if objective == "light" {
                BenchResult {
                    bench: "vmc",
                    measure: &format!("the text's evolution (28,800 growths), {optimizer}"),
                    florarch: fig((m, lo, hi), "s"),
                    peer: None,
                    ratio: None,
                    goal: Some("< 30 s"),
                    met: Some(m < 30.0),
                    extra: serde_json::json!({"rounds": rounds, "seed": 2027,
                        "simulations": json["simulations"]}),
                }
                .record();
            }
            best.insert((objective.to_string(), optimizer.to_string()), fitness);
            curves.push(((objective.to_string(), optimizer.to_string()), json.clone()));
        }
    }
    let out = std::path::PathBuf::from(
        std::env::var("FLORARCH_VMC_DIR").unwrap_or_else(|_| "/tmp/florarch-bench-vmc".into()),
    );
    std::fs::create_dir_all(&out).unwrap();
    let panels: Vec<plot::Curves> = curves
        .iter()
        .map(|((objective, optimizer), json)| plot::Curves {
            title: format!("{objective}, {optimizer}: best fitness (median, quartiles)"),
            median: floats(&json["median_best_by_generation"]),
            q1: floats(&json["q1_best_by_generation"]),
            q3: floats(&json["q3_best_by_generation"]),
        })
        .collect();
    plot::fitness(&out.join("vmc_fitness.png"), &panels);
    let names = [
        "ω_const", "ω_acc", "ω_light", "ρ_const", "ρ_light", "α", "β", "c",
    ];
    let keys = [
        "omega_const",
        "omega_acc",
        "omega_light",
        "rho_const",
        "rho_light",
        "alpha",
        "beta",
        "c",
    ];
    let genomes: Vec<(String, Vec<Vec<f64>>)> = curves
        .iter()
        .filter(|((_, optimizer), _)| optimizer == "ga")
        .map(|((objective, _), json)| {
            let g = json["best_params"]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| keys.iter().map(|k| p[*k].as_f64().unwrap()).collect())
                .collect();
            (format!("{objective}: best genomes of the GA's runs"), g)
        })
        .collect();
    plot::parameters(&out.join("vmc_parameters.png"), &names, &genomes);
    // The text's observations on Fig. 16: a parameter's median and quartiles per objective,
    // and whether β differs between objectives (it did not in the text).
    println!("\nthe GA's best genomes, per parameter: median [q1, q3] over the 20 runs");
    println!(
        "  {:<9} {}",
        "objective",
        names.map(|n| format!("{n:>18}")).join("")
    );
    for (objective, g) in &genomes {
        let cells: Vec<String> = (0..names.len())
            .map(|i| {
                let mut xs: Vec<f64> = g.iter().map(|x| x[i]).collect();
                let mut q = |p: f64| florarch::calibrate::quantile(&mut xs, p);
                let (median, q1, q3) = (q(0.5), q(0.25), q(0.75));
                format!("{median:>6.2} [{q1:>5.2},{q3:>5.2}]")
            })
            .collect();
        println!(
            "  {:<9} {}",
            objective.split(':').next().unwrap(),
            cells.join("")
        );
    }
    for i in [6usize, 7, 5] {
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            let pick = |k: usize| -> Vec<f64> { genomes[k].1.iter().map(|x| x[i]).collect() };
            let (_, p) = florarch::models::vmc::evolve::mann_whitney(&pick(a), &pick(b));
            let name = |k: usize| genomes[k].0.split(':').next().unwrap().to_string();
            println!(
                "  {} {} vs {}: Mann–Whitney p = {p:.3}",
                names[i],
                name(a),
                name(b)
            );
        }
    }
    println!(
        "fitness curves and parameters: {} and {}",
        out.join("vmc_fitness.png").display(),
        out.join("vmc_parameters.png").display()
    );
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
