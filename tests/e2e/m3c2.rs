//! `florarch m3c2` against py4dgeo 1.2 (tests/tools/peer_m3c2_py4dgeo.py) on a growing
//! plant pair (tests/tools/make_growth_pair.py), with the same core points and parameters,
//! and its parameter errors.

use crate::common::*;
use std::path::Path;
use std::process::Command;

fn m3c2(args: &[&str]) -> std::process::Output {
    Command::new(bin()).arg("m3c2").args(args).output().unwrap()
}

/// With one normal radius, py4dgeo as it comes (its k-d tree).
#[test]
fn m3c2_equals_py4dgeo_on_a_growing_plant_pair() {
    equals_py4dgeo("0.01", "kdtree");
}

/// With two normal radii (the most planar taken), py4dgeo searching with its octree: its k-d
/// tree search does not clear its result between radii (the second radius sees the first
/// one's points twice), its octree search does.
#[test]
fn multiscale_normals_equal_py4dgeo_with_its_octree() {
    equals_py4dgeo("0.01,0.02", "octree");
}

/// The same core points, normal radii, cylinder, depth and registration error: distances and
/// levels of detection within 1e-6 m on at least 99.9 % of the core points, the same NaN set
/// and the same significant set.
fn equals_py4dgeo(normal_radii: &str, search_tree: &str) {
    let (py, tools) = peers();
    let d = tempfile::tempdir().unwrap();
    let (t0, t1) = growth_pair(d.path(), 100_000, 5);
    let (ours, theirs) = (
        d.path().join("ours.parquet"),
        d.path().join("theirs.parquet"),
    );
    let params = [
        "--normal-radius",
        normal_radii,
        "--cyl-radius",
        "0.005",
        // 21 segments of py4dgeo's cylinder: with an even number it counts the core point
        // (on the boundary of the middle two) twice or not at all, as the rounding falls.
        "--max-depth",
        "0.105",
        "--registration-error",
        "0.0005",
    ];
    let mut args = vec![t0.to_str().unwrap(), t1.to_str().unwrap()];
    args.extend(params);
    args.extend([
        "--core-spacing",
        "0.01",
        "--json",
        "--out",
        ours.to_str().unwrap(),
    ]);
    let o = m3c2(&args);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let report: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let s = &report["summary"];
    assert!(s["core_points"].as_u64().unwrap() > 3_000, "{s}");
    // A core point with fewer than 3 neighbours has no normal (nor has it in py4dgeo).
    assert!(
        s["with_normal"].as_f64().unwrap() >= 0.999 * s["core_points"].as_f64().unwrap(),
        "{s}"
    );
    let script = tools.join("peer_m3c2_py4dgeo.py");
    let mut peer: Vec<&std::ffi::OsStr> = vec![
        script.as_os_str(),
        t0.as_os_str(),
        t1.as_os_str(),
        ours.as_os_str(),
        theirs.as_os_str(),
    ];
    peer.extend(params.iter().map(std::ffi::OsStr::new));
    peer.extend(["--search-tree", search_tree].map(std::ffi::OsStr::new));
    run_py(&py, &peer);
    let compare = tools.join("compare_m3c2.py");
    let cmp: serde_json::Value = serde_json::from_str(&run_py(
        &py,
        &[compare.as_os_str(), ours.as_os_str(), theirs.as_os_str()],
    ))
    .unwrap();
    eprintln!("florarch against py4dgeo: {cmp}");
    assert_eq!(cmp["rows"], cmp["peer_rows"]);
    assert_eq!(cmp["nan_differs"], 0, "{cmp}");
    assert_eq!(cmp["lod_nan_differs"], 0, "{cmp}");
    assert!(cmp["distance_close"].as_f64().unwrap() >= 0.999, "{cmp}");
    assert!(cmp["lod_close"].as_f64().unwrap() >= 0.999, "{cmp}");
    assert_eq!(cmp["significant_differs"], 0, "{cmp}");
    // The pair has growth and noise both: some change is significant, some is not.
    let sig = cmp["significant"].as_u64().unwrap();
    assert!(sig > 0 && sig < s["core_points"].as_u64().unwrap(), "{cmp}");
    assert_eq!(s["significant"].as_u64().unwrap(), sig);
}

/// Bad parameters are exit 2 naming the option and what to try; the summary is printed.
#[test]
fn m3c2_refuses_bad_parameters_naming_the_option() {
    let d = tempfile::tempdir().unwrap();
    let pts = d.path().join("p.parquet");
    write_plane(&pts, 0.0);
    let p = pts.to_str().unwrap();
    for (args, says) in [
        (vec!["--cyl-radius", "0"], "--cyl-radius"),
        (vec!["--normal-radius", "-1"], "--normal-radius"),
        (vec!["--max-depth", "nan"], "--max-depth"),
        (vec!["--core-spacing", "0"], "--core-spacing"),
        // Far below the 5 mm point spacing: no normal anywhere.
        (
            vec!["--normal-radius", "0.0001"],
            "try a radius of several point spacings",
        ),
    ] {
        let mut all = vec![p, p];
        all.extend(&args);
        let o = m3c2(&all);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
    let o = m3c2(&[p, "/no/such.parquet"]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("/no/such.parquet"), "{}", stderr(&o));
    // A plane against itself moved up 3 mm: every core point grew 3 mm, significantly.
    let up = d.path().join("up.parquet");
    write_plane(&up, 0.003);
    let o = m3c2(&[
        p,
        up.to_str().unwrap(),
        "--normal-radius",
        "0.02",
        "--cyl-radius",
        "0.01",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        stdout(&o).contains("100.0 %") && stdout(&o).contains("3.000 mm"),
        "{}",
        stdout(&o)
    );
}

/// A 0.2 m square grid of points 5 mm apart at height z, as a Parquet point file.
fn write_plane(path: &Path, z: f64) {
    let (py, _) = peers();
    run_py(
        &py,
        &[
            "-c".as_ref(),
            "import sys, numpy as np, pyarrow as pa, pyarrow.parquet as pq\ng = np.arange(0, 0.2, 0.005)\nx, y = [a.ravel() for a in np.meshgrid(g, g)]\npq.write_table(pa.table({'x': x, 'y': y, 'z': np.full(x.size, float(sys.argv[2]))}), sys.argv[1])".as_ref(),
            path.as_os_str(),
            z.to_string().as_ref(),
        ],
    );
}

/// `render change`: the picture of a timestep's `growth_change` rows, its counts those of the
/// table, new shoots red, the insignificant grey.
#[test]
fn render_change_draws_what_growth_change_holds() {
    let (py, _) = peers();
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    crate::growth::synth_site(
        &py,
        &d.path().join("r"),
        &a,
        "r",
        &["--seed", "4", "--shoots", "1,4", "--points", "30000"],
    );
    ok(&a, &["derive", "growth", "--site", "r"], 0);
    let png = d.path().join("c.png");
    let args = [
        "render",
        "change",
        "--site",
        "r",
        "--timestep",
        "1",
        "--out",
    ];
    let out = ok(
        &a,
        &[&["--json"][..], &args[..], &[png.to_str().unwrap()]].concat(),
        0,
    );
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let count = |filter: &str| {
        scalar(
            &a,
            &format!(
                "SELECT count(*) FROM growth_change WHERE site = 'r' AND timestep = 1{filter}"
            ),
            None,
        ) as u64
    };
    assert_eq!(v["cells"].as_u64(), Some(count("")));
    assert_eq!(
        v["grown"].as_u64(),
        Some(count(" AND significant = true AND distance_m > 0"))
    );
    assert_eq!(
        v["receded"].as_u64(),
        Some(count(" AND significant = true AND distance_m < 0"))
    );
    assert!(v["grown"].as_u64().unwrap() > 20, "{v}");
    let p = crate::growth::pixels(&png);
    assert_eq!(p.dimensions(), (1000, 820));
    let reds = p
        .pixels()
        .filter(|c| c[0] > 150 && c[1] < 100 && c[2] < 100)
        .count();
    assert!(reds > 100, "new shoots show red: {reds} pixels");
    assert!(p.pixels().any(|c| c.0 == [190, 190, 190]));
    // The first timestep has nothing to compare with.
    let first = florarch(
        &a,
        &[
            "render",
            "change",
            "--site",
            "r",
            "--timestep",
            "0",
            "--out",
            png.to_str().unwrap(),
        ],
    );
    assert_eq!(code(&first), 2);
    assert!(stderr(&first).contains("timestep 0"), "{}", stderr(&first));
}
