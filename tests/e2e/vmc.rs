//! `florarch vmc`: one growth through the binary (its JSON, its picture, the same seed the
//! same structure, Fig. 14's light/shadow contrast), an evolution committed to
//! calibration_runs with the archive version it ran against, and bad input.

use crate::common::*;

fn simulate(dir: &std::path::Path, args: &[&str]) -> serde_json::Value {
    let mut all = vec!["--json", "vmc", "simulate"];
    all.extend_from_slice(args);
    let out = ok(&dir.join("unused"), &all, 0);
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"))
}

#[test]
fn a_growth_reports_its_structure_and_the_same_seed_grows_the_same() {
    let d = tempfile::tempdir().unwrap();
    let png = d.path().join("tree.png");
    let a = simulate(
        d.path(),
        &[
            "--environment",
            "half-shadow",
            "--modules",
            "15",
            "--seed",
            "4",
            "--render",
            png.to_str().unwrap(),
        ],
    );
    for key in ["modules", "height", "childless_modules", "light", "seed"] {
        assert!(a.get(key).is_some(), "{key} in {a}");
    }
    assert_eq!(a["modules"], 15);
    assert_eq!(a["seed"], 4);
    assert!(a["height"].as_f64().unwrap() > 1.0);
    // 15 modules: the base and 14 branching ones, at most 14 childless.
    let childless = a["childless_modules"].as_u64().unwrap();
    assert!((1..=14).contains(&childless), "{a}");
    let img = image::open(&png).unwrap();
    assert!(img.width() > 100 && img.height() > 100);
    let b = simulate(
        d.path(),
        &[
            "--environment",
            "half-shadow",
            "--modules",
            "15",
            "--seed",
            "4",
        ],
    );
    assert_eq!(a, b, "the same seed grows the same structure");
    let c = simulate(
        d.path(),
        &[
            "--environment",
            "half-shadow",
            "--modules",
            "15",
            "--seed",
            "5",
        ],
    );
    assert_ne!(a["height"], c["height"], "another seed, other joints");
}

#[test]
fn the_hand_set_parameters_grow_bushier_in_light_and_taller_in_shadow_through_the_binary() {
    let d = tempfile::tempdir().unwrap();
    let mean = |env: &str, key: &str| {
        let xs: Vec<f64> = (0..6)
            .map(|s| {
                simulate(
                    d.path(),
                    &[
                        "--environment",
                        env,
                        "--modules",
                        "20",
                        "--seed",
                        &s.to_string(),
                    ],
                )[key]
                    .as_f64()
                    .unwrap()
            })
            .collect();
        xs.iter().sum::<f64>() / xs.len() as f64
    };
    assert!(mean("shadow", "height") > mean("uniform", "height"));
    assert!(mean("uniform", "childless_modules") > mean("shadow", "childless_modules"));
}

/// The morphology objective through the binary: a structure's boundary brought near a
/// target, the goal and the setup stored with the runs (the library's test shows that the
/// population comes near the target).
#[test]
fn an_evolution_towards_a_morphology_target_stores_its_goal_and_comes_near_it() {
    let d = tempfile::tempdir().unwrap();
    let archive = init(d.path());
    let out = ok(
        &archive,
        &[
            "--json",
            "vmc",
            "evolve",
            "--objective",
            "morphology",
            "--measure",
            "boundary",
            "--target",
            "14",
            "--modules",
            "12",
            "--runs",
            "2",
            "--generations",
            "6",
            "--population",
            "8",
            "--evaluations",
            "2",
            "--seed",
            "5",
        ],
        0,
    );
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["simulations"], 2 * 6 * 8 * 2);
    let goal = &v["evolution"]["morphology"];
    assert_eq!(goal["measure"], "boundary");
    assert_eq!(goal["target"], 14.0);
    assert_eq!(goal["modules"], 12);
    for g in v["median_best_by_generation"].as_array().unwrap() {
        // −|boundary − 14|: never above 0.
        assert!(g.as_f64().unwrap() <= 0.0, "{v}");
    }
    let rows = ok(
        &archive,
        &[
            "--json",
            "query",
            "SELECT objective, fitness, setup_json FROM calibration_runs ORDER BY run_index",
        ],
        0,
    );
    let rows: serde_json::Value = serde_json::from_str(&rows).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for (row, best) in rows.iter().zip(v["best_fitness"].as_array().unwrap()) {
        assert_eq!(row["objective"], "morphology");
        assert_eq!(row["fitness"], *best);
        let setup: serde_json::Value =
            serde_json::from_str(row["setup_json"].as_str().unwrap()).unwrap();
        assert_eq!(
            setup["setup"]["modules"], 12,
            "the setup grows 12 modules: {setup}"
        );
        assert_eq!(setup["evolution"]["morphology"], *goal);
    }
}

#[test]
fn an_evolution_lands_in_calibration_runs_with_the_version_it_read() {
    let d = tempfile::tempdir().unwrap();
    let archive = init(d.path());
    let out = ok(
        &archive,
        &[
            "--json",
            "vmc",
            "evolve",
            "--objective",
            "tall",
            "--runs",
            "3",
            "--generations",
            "4",
            "--population",
            "6",
            "--evaluations",
            "2",
            "--seed",
            "11",
        ],
        0,
    );
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["simulations"], 3 * 4 * 6 * 2);
    assert_eq!(v["best_fitness"].as_array().unwrap().len(), 3);
    assert_eq!(v["mean_best_by_generation"].as_array().unwrap().len(), 4);
    assert_eq!(v["archive_version_read"], 0);
    assert_eq!(v["version"], 1);
    let rows = query_csv(
        &archive,
        "SELECT model, objective, optimizer, run_index, simulations, archive_version_read, fitness, parameters_json FROM calibration_runs ORDER BY run_index",
        None,
    );
    assert_eq!(rows.len(), 4, "{rows:?}");
    assert!(rows[1].starts_with("vmc,tall,ga,0,48,0,"), "{rows:?}");
    // The stored fitness is the run's best.
    let best = v["best_fitness"][0].as_f64().unwrap();
    let stored: f64 = rows[1].split(',').nth(6).unwrap().parse().unwrap();
    assert!((stored - best).abs() < 1e-12);
    // A second evolution reads version 1; CMA-ES spends the same budget.
    let out = ok(
        &archive,
        &[
            "--json",
            "vmc",
            "evolve",
            "--objective",
            "bushy",
            "--optimizer",
            "cmaes",
            "--runs",
            "2",
            "--generations",
            "3",
            "--population",
            "6",
            "--evaluations",
            "2",
        ],
        0,
    );
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(
        (
            v["archive_version_read"].as_u64(),
            v["simulations"].as_u64()
        ),
        (Some(1), Some(2 * 3 * 6 * 2))
    );
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM calibration_runs WHERE optimizer = 'cmaes' AND archive_version_read = 1", None),
        2.0
    );
}

#[test]
fn bad_parameters_and_settings_are_refused_naming_the_item() {
    let d = tempfile::tempdir().unwrap();
    let archive = init(d.path());
    for (args, says) in [
        (
            vec!["vmc", "simulate", "--params", "gamma=1"],
            "unknown VMC parameter 'gamma'",
        ),
        (
            vec!["vmc", "simulate", "--params", "alpha=1.5"],
            "alpha = 1.5 is outside its range [0, 1]",
        ),
        (
            vec!["vmc", "simulate", "--params", "rho_light=x"],
            "'rho_light' needs a number",
        ),
        (
            vec!["vmc", "simulate", "--environment", "moon"],
            "invalid value 'moon'",
        ),
        (
            vec!["vmc", "simulate", "--params", "no-such-file.toml"],
            "no-such-file.toml",
        ),
        (
            vec!["vmc", "evolve", "--objective", "tall", "--population", "1"],
            "--population 2 or more",
        ),
        (
            vec!["vmc", "evolve", "--objective", "morphology"],
            "--objective morphology needs --measure",
        ),
        (
            vec![
                "vmc",
                "evolve",
                "--objective",
                "tall",
                "--measure",
                "density",
            ],
            "are for --objective morphology",
        ),
        (
            vec![
                "vmc",
                "evolve",
                "--objective",
                "morphology",
                "--target",
                "3",
            ],
            "--measure",
        ),
        (
            vec![
                "vmc",
                "evolve",
                "--objective",
                "morphology",
                "--measure",
                "boundary",
                "--target",
                "NaN",
            ],
            "--target must be a finite number",
        ),
        (
            vec![
                "vmc",
                "evolve",
                "--objective",
                "morphology",
                "--measure",
                "volume",
            ],
            "invalid value 'volume'",
        ),
    ] {
        let o = florarch(&archive, &args);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
    // Nothing was written.
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM calibration_runs", None),
        0.0
    );
    let log = ok(&archive, &["--json", "log"], 0);
    assert_eq!(log.lines().count(), 1, "only version 0: {log}");
}
