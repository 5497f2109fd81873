//! Scaling out: Dask `distributed` (a LocalCluster of 2 worker processes) and Spark
//! (local[2], on Java 17) read an archive version that is not the newest through
//! `florarch manifest`, and agree with `florarch query --as-of` at that version: point counts
//! per site and timestep exactly, per-sensor daily means within 1e-12 (relative).
//! The engines run in the venv of tests/tools/requirements-scaleout.txt, made by the
//! tests themselves (or FLORARCH_SCALEOUT_PYTHON).

use crate::common::*;
use serde_json::Value;
use std::path::Path;

/// Six archive versions: readings and scans alternate, then a compaction whose removed
/// files stay in the table folders. Version 4 (tagged) holds two days of readings and two
/// scan timesteps; the versions after it add a phytosensor log and a third timestep.
fn archive_with_history(dir: &Path) -> std::path::PathBuf {
    let a = init(dir);
    let f = |rel: &str| fixture(rel).display().to_string();
    // (ingest arguments, exit code): 1 where a log has quarantined lines.
    let sensors = |log: &str, kind: &str, device: &[&str], code| {
        let mut v = vec!["sensors".to_string(), f(log), "--kind".into(), kind.into()];
        v.extend(device.iter().map(|s| s.to_string()));
        (v, code)
    };
    let e57 = |timestep: u32| {
        let file = f(&format!(
            "scans/bonsai/t{timestep:02}/bonsai_t{timestep:02}.e57"
        ));
        let v = vec!["e57".into(), file, "--site".into(), "bonsai".into()];
        (
            [v, vec!["--timestep".into(), timestep.to_string()]].concat(),
            0,
        )
    };
    let pi = ["--device", "pi"];
    let steps = [
        sensors("sensors/hcsr04/garden_20161107.csv", "ultrasonic", &pi, 0),
        e57(0),
        sensors("sensors/hcsr04/garden_20161108.csv", "ultrasonic", &pi, 1),
        e57(1),
        sensors(
            "sensors/phytosensor/phytonode_2016-11-07.csv",
            "phytosensor",
            &["--timezone", "Europe/Copenhagen"],
            0,
        ),
        e57(2),
    ];
    for (step, code) in &steps {
        let mut args = vec!["ingest"];
        args.extend(step.iter().map(String::as_str));
        ok(&a, &args, *code);
    }
    ok(&a, &["tag", "paper-2026", "--as-of", "4"], 0);
    ok(&a, &["compact"], 0);
    a
}

const MEANS: &str = "SELECT device_id, sensor_id, date, avg(value) AS m FROM sensor_readings \
                     GROUP BY device_id, sensor_id, date ORDER BY device_id, sensor_id, date";
const COUNTS: &str = "SELECT site, timestep, count(*) AS n, min(z) AS lo, max(z) AS hi \
                      FROM points GROUP BY site, timestep ORDER BY site, timestep";

fn query_json(a: &Path, sql: &str, as_of: &str) -> Vec<Value> {
    let out = ok(a, &["query", sql, "--as-of", as_of, "--format", "json"], 0);
    serde_json::from_str::<Value>(&out)
        .unwrap()
        .as_array()
        .unwrap()
        .clone()
}

#[test]
fn dask_and_spark_read_a_pinned_version_through_the_manifest_as_florarch_does() {
    let python = scaleout_python();
    let d = tempfile::tempdir().unwrap();
    let a = archive_with_history(d.path());
    let manifest = d.path().join("manifest.json");
    ok(
        &a,
        &[
            "manifest",
            "--as-of",
            "paper-2026",
            "--out",
            manifest.to_str().unwrap(),
        ],
        0,
    );
    let m: Value = serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
    assert_eq!(m["archive_version"], 4);
    assert_eq!(m["tag"], "paper-2026");

    let means = query_json(&a, MEANS, "paper-2026");
    let counts = query_json(&a, COUNTS, "paper-2026");
    // The pin matters: the newest version has more days' sensors and a third timestep.
    assert_eq!(counts.len(), 2, "{counts:?}");
    assert!(query_json(&a, COUNTS, "7").len() == 3);
    assert!(query_json(&a, MEANS, "7").len() > means.len());
    assert!(means.len() >= 8, "{means:?}");

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools/scaleout.py");
    for engine in ["dask", "spark"] {
        let o = std::process::Command::new(&python)
            .arg(&script)
            .arg(engine)
            .arg(&manifest)
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{engine} failed:\n{out}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let got: Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
        assert_eq!(got["archive_version"], 4, "{engine}");
        let got_counts = got["point_counts"].as_array().unwrap();
        let want_counts: Vec<Value> = counts
            .iter()
            .map(|r| serde_json::json!([r["site"], r["timestep"], r["n"], r["lo"], r["hi"]]))
            .collect();
        assert_eq!(
            got_counts, &want_counts,
            "{engine}: points per site and timestep, and their z range in metres (decimals)"
        );
        let got_means = got["daily_means"].as_array().unwrap();
        assert_eq!(got_means.len(), means.len(), "{engine}: {got_means:?}");
        for (g, w) in got_means.iter().zip(&means) {
            assert_eq!(
                (&g[0], &g[1], &g[2]),
                (&w["device_id"], &w["sensor_id"], &w["date"]),
                "{engine}"
            );
            match (g[3].as_f64(), w["m"].as_f64()) {
                (Some(x), Some(y)) => assert!(
                    (x - y).abs() <= 1e-12 * y.abs().max(1.0),
                    "{engine}: {g:?} against florarch's {w:?}"
                ),
                (x, y) => assert_eq!(x, y, "{engine}: {g:?} against {w:?}"),
            }
        }
    }
}
