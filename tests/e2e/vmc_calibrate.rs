//! Calibration against recorded growth through the binary: a simulated structure's history
//! written by `vmc simulate --history`, ingested by `ingest growth`, fitted by `calibrate vmc`
//! (GA and CMA-ES) back to its choices; random choices fit to chance; bad histories refused.

use crate::common::*;
use std::path::{Path, PathBuf};

/// A history of 40 modules grown in shadow with the hand-set parameters (in light they
/// saturate every lit leaf's Successin, and choices among equals go by leaf order).
fn simulated_history(dir: &Path, name: &str, choice: &str, seed: &str) -> PathBuf {
    let path = dir.join(format!("{name}.jsonl"));
    let args = [
        "vmc",
        "simulate",
        "--environment",
        "shadow",
        "--modules",
        "40",
        "--seed",
        seed,
        "--choice",
        choice,
        "--structure",
        name,
        "--history",
        path.to_str().unwrap(),
    ];
    ok(&dir.join("unused"), &args, 0);
    path
}

fn calibrate(archive: &Path, args: &[&str]) -> serde_json::Value {
    let mut all = vec!["--json", "calibrate", "vmc"];
    all.extend_from_slice(args);
    let out = ok(archive, &all, 0);
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"))
}

#[test]
fn a_history_simulated_with_known_parameters_is_recovered_and_random_choices_are_not() {
    let d = tempfile::tempdir().unwrap();
    let archive = init(d.path());
    let known = simulated_history(d.path(), "known", "richest", "2");
    let random = simulated_history(d.path(), "random", "random", "2");
    let first = std::fs::read_to_string(&known).unwrap();
    assert!(first.lines().count() >= 39, "one line per growth event");
    ingest_growth(&archive, &[&known, &random], 0);
    // One row per node per event, the chosen leaf marked once per event.
    let events = scalar(
        &archive,
        "SELECT count(DISTINCT event) FROM growth_events WHERE structure = 'known'",
        None,
    );
    assert_eq!(events as usize, first.lines().count());
    assert_eq!(
        scalar(
            &archive,
            "SELECT count(*) FROM growth_events WHERE structure = 'known' AND chosen",
            None
        ),
        events
    );
    // The true parameters predict every recorded choice: the replay is the simulation's.
    let truth = ok(
        &archive,
        &[
            "--json",
            "calibrate",
            "vmc",
            "--structure",
            "known",
            "--seed",
            "3",
            "--params",
            "omega_acc=0.6",
        ],
        0,
    );
    let truth: serde_json::Value = serde_json::from_str(truth.trim()).unwrap();
    assert_eq!(truth["all"]["accuracy"], 1.0, "{truth}");
    let truth_predictions = &truth["held_out"]["predictions"];

    let v = calibrate(&archive, &["--structure", "known", "--seed", "3"]);
    let held = v["held_out_events"].as_u64().unwrap();
    assert!(held >= 5, "{v}");
    let acc = v["held_out_accuracy"].as_f64().unwrap();
    assert!(acc >= 0.9, "CMA-ES: held-out top-1 accuracy {acc}");
    // The fitted parameters' predictions agree with the true ones' on held-out events.
    let p = &v["best_params"];
    let fitted = format!(
        "omega_const={},omega_acc={},omega_light={},rho_const={},rho_light={},alpha={},beta={},c={}",
        p["omega_const"], p["omega_acc"], p["omega_light"], p["rho_const"], p["rho_light"], p["alpha"], p["beta"], p["c"]
    );
    let s = ok(
        &archive,
        &[
            "--json",
            "calibrate",
            "vmc",
            "--structure",
            "known",
            "--seed",
            "3",
            "--params",
            &fitted,
        ],
        0,
    );
    let s: serde_json::Value = serde_json::from_str(s.trim()).unwrap();
    let (a, b) = (
        s["held_out"]["predictions"].as_array().unwrap(),
        truth_predictions.as_array().unwrap(),
    );
    assert_eq!(a.len(), b.len());
    let agree = a.iter().zip(b).filter(|(x, y)| x[2] == y[2]).count();
    assert!(
        agree as f64 >= 0.9 * a.len() as f64,
        "{agree} of {} agree",
        a.len()
    );
    // The GA at the same budget.
    let v = calibrate(
        &archive,
        &["--structure", "known", "--seed", "3", "--optimizer", "ga"],
    );
    let acc = v["held_out_accuracy"].as_f64().unwrap();
    assert!(acc >= 0.9, "GA: held-out top-1 accuracy {acc}");
    // Random choices: the fit finds nothing that carries over to held-out events.
    let v = calibrate(&archive, &["--structure", "random", "--seed", "3"]);
    let (acc, chance) = (
        v["held_out_accuracy"].as_f64().unwrap(),
        v["chance_accuracy"].as_f64().unwrap(),
    );
    assert!(chance < 0.2, "{v}");
    assert!(
        acc <= chance + 0.25,
        "held-out accuracy {acc} on random choices, chance {chance}"
    );
    // Every run is a calibration_runs row naming what it read.
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM calibration_runs WHERE objective = 'replay' AND archive_version_read = 1", None),
        4.0
    );
}

fn ingest_growth(archive: &Path, files: &[&Path], want: i32) -> String {
    let mut args = vec!["--json", "ingest", "growth"];
    args.extend(files.iter().map(|f| f.to_str().unwrap()));
    ok(archive, &args, want)
}

#[test]
fn a_history_naming_a_leaf_that_does_not_exist_is_refused_with_its_line() {
    let d = tempfile::tempdir().unwrap();
    let archive = init(d.path());
    let good = simulated_history(d.path(), "good", "richest", "1");
    let text = std::fs::read_to_string(&good).unwrap();
    let mut lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    lines[4]["leaf"] = 999.into();
    let bad = d.path().join("bad.jsonl");
    let body: Vec<String> = lines
        .iter()
        .map(|l| l.to_string().replace("\"good\"", "\"bad\""))
        .collect();
    std::fs::write(&bad, body.join("\n") + "\n").unwrap();
    let out = ingest_growth(&archive, &[&good, &bad], 1);
    assert!(
        out.contains("line 5") && out.contains("leaf 999 does not exist"),
        "{out}"
    );
    // The good file landed, the bad one is in quarantine with its reason, nothing of it in the table.
    assert_eq!(
        scalar(
            &archive,
            "SELECT count(*) FROM growth_events WHERE structure = 'bad'",
            None
        ),
        0.0
    );
    assert!(
        scalar(
            &archive,
            "SELECT count(*) FROM growth_events WHERE structure = 'good'",
            None
        ) > 0.0
    );
    assert_eq!(
        scalar(
            &archive,
            "SELECT count(*) FROM quarantine WHERE reason LIKE '%leaf 999 does not exist%'",
            None
        ),
        1.0
    );
    // Calibrating a structure with no history, or with a bad name, writes nothing: exit 2.
    for (args, says) in [
        (
            vec!["calibrate", "vmc", "--structure", "bad"],
            "no growth events of structure 'bad'",
        ),
        (
            vec!["calibrate", "vmc", "--structure", "a/b"],
            "--structure",
        ),
        (
            vec![
                "calibrate",
                "vmc",
                "--structure",
                "good",
                "--params",
                "beta=2",
            ],
            "beta = 2 is outside",
        ),
        (
            vec![
                "calibrate",
                "vmc",
                "--structure",
                "good",
                "--holdout-share",
                "1",
            ],
            "--holdout-share",
        ),
    ] {
        let o = florarch(&archive, &args);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM calibration_runs", None),
        0.0
    );
}

#[test]
fn the_growth_fixture_is_what_vmc_simulate_writes_and_calibrates() {
    // fixtures/growth/tower.jsonl (the main job's growth source) is made by this command.
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("tower.jsonl");
    let args = [
        "vmc",
        "simulate",
        "--environment",
        "half-shadow",
        "--modules",
        "12",
        "--seed",
        "1",
        "--structure",
        "tower",
        "--history",
        path.to_str().unwrap(),
    ];
    ok(&d.path().join("unused"), &args, 0);
    let want = std::fs::read(fixture("growth/tower.jsonl")).unwrap();
    assert!(
        std::fs::read(&path).unwrap() == want,
        "fixtures/growth/tower.jsonl differs from what vmc simulate writes"
    );
    let archive = init(d.path());
    ingest_growth(&archive, &[&fixture("growth/tower.jsonl")], 0);
    let s = ok(
        &archive,
        &[
            "--json",
            "calibrate",
            "vmc",
            "--structure",
            "tower",
            "--params",
            "omega_acc=0.6",
        ],
        0,
    );
    let s: serde_json::Value = serde_json::from_str(s.trim()).unwrap();
    assert_eq!(s["all"]["accuracy"], 1.0, "{s}");
}
