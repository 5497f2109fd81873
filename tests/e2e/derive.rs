//! The occupancy derivation against the fixtures' known visits, in a pipeline and alone.

use crate::common::*;
use std::path::Path;

/// (sensor, start_s, end_s) of every visit in the fixtures' ground truth.
fn visits() -> Vec<(String, i64, i64)> {
    let text = std::fs::read_to_string(fixture("truth/garden_visits.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].to_string(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
            )
        })
        .collect()
}

fn pipeline_with_derive(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let archive = dir.join("archive");
    let p = dir.join("p.toml");
    std::fs::write(
        &p,
        format!(
            "archive = \"archive\"\n[[source]]\nname = \"garden\"\nreader = \"sensors\"\nglob = \"{}/*.csv\"\nkind = \"ultrasonic\"\n\n[[derive]]\nname = \"occupancy\"\nbaseline_label = \"EMPTY\"\nwindow_seconds = 60\n",
            fixture("sensors/hcsr04").display()
        ),
    )
    .unwrap();
    (p, archive)
}

fn run_json(pipeline: &Path) -> std::process::Output {
    std::process::Command::new(bin())
        .arg("run")
        .arg(pipeline)
        .arg("--json")
        .output()
        .unwrap()
}

#[test]
fn presence_matches_the_known_visits() {
    let d = tempfile::tempdir().unwrap();
    let (p, archive) = pipeline_with_derive(d.path());
    let o = run_json(&p);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let report: serde_json::Value =
        serde_json::from_str(stdout(&o).lines().last().unwrap()).unwrap();
    let version = report["archive_version"].as_u64().unwrap();
    assert_eq!(report["derived"][0]["derivation"], "occupancy");
    assert_eq!(
        report["derived"][0]["archive_version_read"].as_u64(),
        Some(version)
    );
    let rows = query_csv(
        &archive,
        "SELECT sensor_id, window_start_ns, present, archive_version_read FROM presence WHERE present IS NOT NULL",
        None,
    );
    let visits = visits();
    let (mut inside, mut outside, mut hits, mut false_alarms) = (0, 0, 0, 0);
    for r in &rows[1..] {
        let f: Vec<&str> = r.split(',').collect();
        let (sensor, start) = (f[0], f[1].parse::<i64>().unwrap() / 1_000_000_000);
        let present = f[2] == "true";
        assert_eq!(f[3].parse::<u64>().unwrap(), version);
        let mine: Vec<_> = visits.iter().filter(|v| v.0 == sensor).collect();
        if mine.iter().any(|v| v.1 <= start && start + 60 <= v.2) {
            inside += 1;
            hits += present as i32;
        } else if !mine.iter().any(|v| v.1 < start + 60 && start < v.2) {
            outside += 1;
            false_alarms += present as i32;
        }
    }
    assert!(
        inside >= 10 && outside >= 200,
        "inside {inside}, outside {outside}"
    );
    assert_eq!(hits, inside, "every window inside a visit is present");
    assert_eq!(false_alarms, 0, "no window away from visits is present");
    // Occupancy per window agrees with presence.
    let mismatch = scalar(
        &archive,
        "SELECT count(*) FROM occupancy o JOIN (SELECT window_start_ns, sum(CASE WHEN present THEN 1 ELSE 0 END) AS n FROM presence GROUP BY window_start_ns) p ON o.window_start_ns = p.window_start_ns WHERE o.sensors_present <> p.n",
        None,
    );
    assert_eq!(mismatch, 0.0);
    // Nothing new: no derivation, no new version.
    let o = run_json(&p);
    let again: serde_json::Value =
        serde_json::from_str(stdout(&o).lines().last().unwrap()).unwrap();
    assert!(again["derived"].as_array().unwrap().is_empty() && again["archive_version"].is_null());
}

#[test]
fn derive_alone_replaces_the_content_and_names_what_it_read() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    ingest(&a, &fixture_logs());
    let out = ok(&a, &["derive", "occupancy", "--json"], 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["derive"]["archive_version_read"].as_u64(), Some(1));
    assert_eq!(v["version"].as_u64(), Some(2));
    let n60 = scalar(&a, "SELECT count(*) FROM presence", None);
    ok(&a, &["derive", "occupancy", "--window-seconds", "600"], 0);
    let n600 = scalar(&a, "SELECT count(*) FROM presence", None);
    assert!(
        n600 < n60,
        "{n600} vs {n60}: the 10-minute windows replaced the 1-minute ones"
    );
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM presence", Some("2")),
        n60,
        "version 2 keeps its windows"
    );
    assert_eq!(
        scalar(&a, "SELECT min(window_s) FROM occupancy", None),
        600.0
    );
    assert_eq!(
        scalar(&a, "SELECT max(archive_version_read) FROM occupancy", None),
        2.0
    );
    ok(&a, &["verify"], 0);
}
