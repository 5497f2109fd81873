//! The formation-space models against tests/tools/peer_ca_numpy.py (the PyCX rule in
//! numpy): phase-space figures exactly, deterministic runs exactly from the same initial grid,
//! the random tie rule statistically. The peers run in the venv of tests/tools/requirements-peers.txt.

use crate::common::*;
use florarch::models::ca::{self, Boundary, Counting, Grid, Neighbourhood, Rule, Tie};
use florarch::models::characteristics::characteristics;

fn json_of(out: &std::process::Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(text.lines().last().unwrap()).unwrap()
}

#[test]
fn phase_spaces_match_the_peer() {
    let (py, tools) = peers();
    for (w, h, s, tie) in [
        (2, 2, 2, "keep"),
        (3, 3, 2, "keep"),
        (4, 4, 2, "keep"),
        (2, 2, 3, "lowest"),
        (3, 2, 3, "lowest"),
        (3, 3, 2, "lowest"),
    ] {
        let (ws, hs, ss) = (w.to_string(), h.to_string(), s.to_string());
        let setup: &[&str] = &[
            "--width", &ws, "--height", &hs, "--states", &ss, "--tie", tie,
        ];
        let peer = json_of(
            &std::process::Command::new(&py)
                .arg(tools.join("peer_ca_numpy.py"))
                .arg("--enumerate")
                .args(setup)
                .output()
                .unwrap(),
        );
        let d = tempfile::tempdir().unwrap();
        let ours: serde_json::Value = serde_json::from_str(&ok(
            d.path(),
            &[&["formation", "enumerate"][..], setup, &["--json"]].concat(),
            0,
        ))
        .unwrap();
        let what = format!("{w}x{h} s={s} {tie}");
        for k in [
            "configurations",
            "attractors",
            "fixed_points",
            "garden_of_eden",
        ] {
            assert_eq!(ours[k], peer[k], "{what}: {k}");
        }
        let by_period: serde_json::Map<String, serde_json::Value> =
            ours["cycles_by_period"].as_object().unwrap().clone();
        assert_eq!(
            serde_json::Value::Object(by_period),
            peer["cycles_by_period"],
            "{what}"
        );
        let sizes = ours["basin_sizes"].as_array().unwrap();
        match peer.get("basin_sizes") {
            Some(all) => assert_eq!(&serde_json::Value::Array(sizes.clone()), all, "{what}"),
            None => assert_eq!(
                &serde_json::Value::Array(sizes[..20].to_vec()),
                &peer["basin_sizes_top20"],
                "{what}"
            ),
        }
    }
}

/// Runs the peer's own update and measures on `grid` (written here) for `steps` steps.
fn peer_run(
    py: &str,
    tools: &std::path::Path,
    g: &Grid,
    states: u8,
    radius: u32,
    tie: &str,
    steps: usize,
) -> serde_json::Value {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("grid.txt");
    let rows: Vec<String> = (0..g.height)
        .map(|y| {
            (0..g.width)
                .map(|x| g.get(x, y).to_string())
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect();
    std::fs::write(&f, rows.join("\n")).unwrap();
    let script = format!(
        "import sys, json, numpy as np\nsys.path.insert(0, {tools:?})\nimport peer_ca_numpy as p\n\
         g = np.loadtxt({f:?}, dtype=np.int8, ndmin=2)\n\
         for _ in range({steps}): g = p.choose(p.window_counts(g, {states}, {radius}), g, '{tie}')\n\
         out = dict(grid=g.ravel().tolist(), boundary_pairs=p.boundary_pairs(g), clusters=p.clusters(g, {states}))\n\
         out['ms'] = p.marching_squares(g) if {states} == 2 else None\n\
         print(json.dumps(out))",
        tools = tools.display().to_string(),
        f = f.display().to_string(),
    );
    json_of(
        &std::process::Command::new(py)
            .args(["-c", &script])
            .output()
            .unwrap(),
    )
}

#[test]
fn deterministic_runs_match_the_peer_from_the_same_grid() {
    let (py, tools) = peers();
    for (size, states, radius, tie, t) in [
        (40, 2, 1, Tie::Keep, 30),
        (30, 3, 2, Tie::Lowest, 20),
        (25, 4, 3, Tie::Keep, 15),
        (6, 2, 4, Tie::Keep, 5),
    ] {
        let g = Grid::random(size, size, states, (size * 7 + radius as usize) as u64);
        let rule = Rule {
            states,
            radius,
            neighbourhood: Neighbourhood::Moore,
            counting: Counting::Wrap,
            boundary: Boundary::Periodic,
            tie,
        };
        let (last, _) = ca::run(&g, rule, t, 0, false);
        let tie_name = if tie == Tie::Keep { "keep" } else { "lowest" };
        let peer = peer_run(&py, &tools, &g, states, radius, tie_name, t);
        let what = format!("{size}x{size} s={states} r={radius} {tie_name}");
        let peer_grid: Vec<u8> = peer["grid"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u8)
            .collect();
        assert_eq!(last.cells, peer_grid, "{what}: final grid");
        let c = characteristics(&last, states, true);
        assert_eq!(
            c.boundary_pairs,
            peer["boundary_pairs"].as_u64().unwrap(),
            "{what}"
        );
        for (k, v) in peer["clusters"].as_object().unwrap() {
            assert_eq!(
                c.clusters4[&k.parse::<u8>().unwrap()] as u64,
                v.as_u64().unwrap(),
                "{what}: clusters of {k}"
            );
        }
        if let Some(ms) = peer["ms"].as_f64() {
            assert!(
                (c.marching_squares_length.unwrap() - ms).abs() < 1e-9,
                "{what}: marching squares"
            );
        }
    }
}

#[test]
fn random_ties_agree_with_the_peer_statistically() {
    let (py, tools) = peers();
    // 3 states, r = 1: ties are frequent. Mean final boundary over 8 seeds each.
    let rule = Rule {
        states: 3,
        radius: 1,
        neighbourhood: Neighbourhood::Moore,
        counting: Counting::Wrap,
        boundary: Boundary::Periodic,
        tie: Tie::Random,
    };
    let ours: Vec<f64> = (0..8u64)
        .map(|seed| {
            let (g, _) = ca::run(&Grid::random(60, 60, 3, seed), rule, 40, seed + 100, false);
            characteristics(&g, 3, true).boundary_pairs as f64
        })
        .collect();
    let peer: Vec<f64> = (0..8)
        .map(|seed| {
            let out = std::process::Command::new(&py)
                .arg(tools.join("peer_ca_numpy.py"))
                .args([
                    "--size",
                    "60",
                    "--states",
                    "3",
                    "--radius",
                    "1",
                    "--steps",
                    "40",
                    "--seed",
                    &seed.to_string(),
                ])
                .output()
                .unwrap();
            json_of(&out)["boundary_pairs"].as_f64().unwrap()
        })
        .collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let sd = |v: &[f64]| {
        (v.iter().map(|x| (x - mean(v)).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
    };
    let (a, b) = (mean(&ours), mean(&peer));
    let se = ((sd(&ours).powi(2) + sd(&peer).powi(2)) / 8.0).sqrt();
    assert!(
        (a - b).abs() < 4.0 * se.max(1.0),
        "ours {a:.1} vs peer {b:.1} (se {se:.1})"
    );
}

#[test]
fn simulate_writes_seeded_runs_into_formation_runs() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    const RUNS: [&str; 14] = [
        "formation",
        "simulate",
        "--states",
        "2..3",
        "--radius",
        "1,2",
        "--size",
        "30",
        "--steps",
        "40",
        "--runs",
        "3",
        "--seed",
        "9",
    ];
    let out = ok(&a, &[&RUNS[..], &["--json"]].concat(), 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["runs"].as_u64(), Some(12));
    let est = v["estimates"].as_array().unwrap();
    let bp = est
        .iter()
        .find(|e| e["states"] == 2 && e["radius"] == 1 && e["characteristic"] == "boundary_pairs")
        .unwrap();
    assert_eq!(bp["running_mean"].as_array().unwrap().len(), 3);
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM formation_runs", None),
        12.0
    );
    assert_eq!(
        scalar(&a, "SELECT count(DISTINCT seed) FROM formation_runs", None),
        12.0
    );
    let mean = scalar(
        &a,
        "SELECT avg(boundary_pairs) FROM formation_runs WHERE states = 2 AND radius = 1",
        None,
    );
    assert!((mean - bp["mean"].as_f64().unwrap()).abs() < 1e-9);
    // The same seed gives the same runs: a second experiment adds identical characteristics.
    ok(&a, &RUNS, 0);
    assert_eq!(
        scalar(
            &a,
            "SELECT count(DISTINCT characteristics_json) FROM formation_runs",
            None
        ),
        scalar(&a, "SELECT count(*) FROM formation_runs", None) / 2.0
    );
    // How each run ended: a steady state with its step and period, or the step limit.
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM formation_runs WHERE ending = 'step_limit' AND steps_run = 40 AND steady_at IS NULL", None)
            + scalar(&a, "SELECT count(*) FROM formation_runs WHERE ending = 'fixed_point' AND period = 1 AND steady_at = steps_run", None)
            + scalar(&a, "SELECT count(*) FROM formation_runs WHERE ending = 'cycle' AND period >= 2 AND steady_at = steps_run", None),
        24.0
    );
    // --run-to-limit: every run computes all its steps, and (the draws being the same) the
    // runs reach their steady states at the same steps as when they stopped there.
    let early = "SELECT count(*) FROM formation_runs WHERE steps_run < 40";
    let steady = "SELECT count(*) FROM formation_runs WHERE steady_at IS NOT NULL";
    let (early_before, steady_before) = (scalar(&a, early, None), scalar(&a, steady, None));
    assert!(steady_before > 0.0, "some runs reach a steady state");
    let out = ok(
        &a,
        &[&RUNS[..], &["--run-to-limit", "--threads", "1", "--json"]].concat(),
        0,
    );
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["steps_computed"].as_u64(), Some(12 * 40));
    assert!(v["update_seconds"].as_f64().unwrap() > 0.0);
    assert_eq!(scalar(&a, early, None), early_before);
    assert_eq!(scalar(&a, steady, None), steady_before * 1.5);
    let bad = florarch(&a, &["formation", "simulate", "--states", "five"]);
    assert_eq!(code(&bad), 2);
}

#[test]
fn render_evaluate_and_runs_from_a_raster() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    // Pictures: one tile per setup, reproducible from the seed.
    let out = d.path().join("png");
    let args = [
        "render", "ca", "--states", "2..3", "--radius", "1..3", "--size", "30", "--steps", "30",
        "--scale", "2", "--out",
    ];
    let mut full: Vec<&str> = args.to_vec();
    let out_s = out.display().to_string();
    full.push(&out_s);
    ok(&a, &full, 0);
    let sheet = image::open(out.join("ca_contact_sheet.png"))
        .unwrap()
        .to_rgb8();
    // The tiles, and margins for the state and radius labels (left 36 px, top 18 px).
    assert_eq!(
        (sheet.width(), sheet.height()),
        (3 * (60 + 4) + 4 + 36, 2 * (60 + 4) + 4 + 18)
    );
    let black_in = |x0: u32, x1: u32, y0: u32, y1: u32| {
        (y0..y1).any(|y| (x0..x1).any(|x| sheet.get_pixel(x, y)[0] == 0))
    };
    assert!(black_in(0, 36, 18, sheet.height()), "state labels");
    assert!(black_in(36, sheet.width(), 0, 18), "radius labels");
    let first = std::fs::read(out.join("ca_boundaries.png")).unwrap();
    ok(&a, &full, 0);
    assert_eq!(std::fs::read(out.join("ca_boundaries.png")).unwrap(), first);
    // --out FILE.png makes one picture, and --boundaries chooses which: the same pictures.
    let one = d.path().join("sheet.png");
    let mut single: Vec<&str> = args.to_vec();
    let one_s = one.display().to_string();
    single.push(&one_s);
    ok(&a, &single, 0);
    assert!(one.is_file());
    assert_eq!(
        std::fs::read(&one).unwrap(),
        std::fs::read(out.join("ca_contact_sheet.png")).unwrap()
    );
    single.push("--boundaries");
    ok(&a, &single, 0);
    assert_eq!(std::fs::read(&one).unwrap(), first);
    // Several pictures need a folder.
    let o = florarch(
        &a,
        &["render", "tracks", "--sequence", "s", "--out", &one_s],
    );
    assert_eq!(code(&o), 2);
    assert!(
        stderr(&o).contains("--out names a folder"),
        "{}",
        stderr(&o)
    );
    // The attractor distribution of a setup, then a raster placed against it: an unsmoothed
    // random grid is far more heterogeneous than any settled run.
    ok(
        &a,
        &[
            "formation",
            "simulate",
            "--states",
            "2",
            "--radius",
            "1",
            "--size",
            "30",
            "--steps",
            "50",
            "--runs",
            "6",
        ],
        0,
    );
    let raster = d.path().join("noise.txt");
    let g = Grid::random(30, 30, 2, 77);
    let text: Vec<String> = (0..30)
        .map(|y| {
            (0..30)
                .map(|x| g.get(x, y).to_string())
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect();
    std::fs::write(&raster, text.join("\n")).unwrap();
    let evaluate = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "formation",
            "evaluate",
            raster.to_str().unwrap(),
            "--states",
            "2",
            "--radius",
            "1",
            "--json",
        ];
        args.extend_from_slice(extra);
        serde_json::from_str(&ok(&a, &args, 0)).unwrap()
    };
    let v = evaluate(&[]);
    assert_eq!(v["archive_version_read"].as_u64(), Some(1));
    assert!(v["tag_read"].is_null(), "{v}");
    // Asked for by tag, the evaluation says which tag it read.
    ok(&a, &["tag", "fig8-runs"], 0);
    let tagged = evaluate(&["--as-of", "fig8-runs"]);
    assert_eq!(tagged["tag_read"], "fig8-runs", "{tagged}");
    assert_eq!(tagged["archive_version_read"].as_u64(), Some(1));
    let het = v["placements"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["characteristic"] == "heterogeneity")
        .unwrap();
    assert_eq!(het["runs"].as_u64(), Some(6));
    assert_eq!(het["percentile"].as_f64(), Some(100.0));
    assert!(het["z"].as_f64().unwrap() > 3.0, "{het}");
    // Runs may start from the raster: every run then has its size.
    ok(
        &a,
        &[
            "formation",
            "simulate",
            "--states",
            "2",
            "--radius",
            "2",
            "--steps",
            "20",
            "--runs",
            "2",
            "--init",
            raster.to_str().unwrap(),
        ],
        0,
    );
    assert_eq!(
        scalar(
            &a,
            "SELECT count(*) FROM formation_runs WHERE radius = 2 AND width = 30 AND height = 30",
            None
        ),
        2.0
    );
    // A setup without runs is a clear error.
    let o = florarch(
        &a,
        &[
            "formation",
            "evaluate",
            raster.to_str().unwrap(),
            "--states",
            "2",
            "--radius",
            "4",
        ],
    );
    assert!(
        code(&o) == 2 && stderr(&o).contains("formation simulate"),
        "{}",
        stderr(&o)
    );
}
