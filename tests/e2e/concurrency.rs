//! Two real processes committing to one archive at once.

use crate::common::*;
use std::process::{Command, Stdio};

fn spawn_ingest(
    archive: &std::path::Path,
    file: &std::path::Path,
    extra: &[&str],
) -> std::process::Child {
    Command::new(bin())
        .arg("--archive")
        .arg(archive)
        .args(extra)
        .args(["ingest", "sensors"])
        .arg(file)
        .args(["--kind", "ultrasonic", "--device", "pi"])
        .env_remove("FLORARCH_TEST_PAUSE_AT")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn two_writers_at_once_both_commit_without_duplicates() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let logs = fixture_logs();
    for round in 0..3 {
        let a = if round == 0 {
            a.clone()
        } else {
            init(&d.path().join(format!("r{round}")))
        };
        let p1 = spawn_ingest(&a, &logs[0], &[]);
        let p2 = spawn_ingest(&a, &logs[1], &[]);
        let (o1, o2) = (
            p1.wait_with_output().unwrap(),
            p2.wait_with_output().unwrap(),
        );
        assert_eq!(code(&o1), 0, "{}", stderr(&o1));
        assert_eq!(code(&o2), 1, "{}", stderr(&o2)); // the day-2 log has quarantined lines
        let log: serde_json::Value = serde_json::from_str(&ok(&a, &["log", "--json"], 0)).unwrap();
        let versions: Vec<u64> = log
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["version"].as_u64().unwrap())
            .collect();
        assert_eq!(versions, vec![0, 1, 2]);
        assert_eq!(
            scalar(&a, "SELECT count(*) FROM sensor_readings", None),
            480.0 + 596.0
        );
        ok(&a, &["verify"], 0);
    }
}

#[test]
fn the_same_file_from_two_writers_is_ingested_once() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let logs = fixture_logs();
    let p1 = spawn_ingest(&a, &logs[0], &[]);
    let p2 = spawn_ingest(&a, &logs[0], &[]);
    let (o1, o2) = (
        p1.wait_with_output().unwrap(),
        p2.wait_with_output().unwrap(),
    );
    assert_eq!((code(&o1), code(&o2)), (0, 0));
    let said = stdout(&o1) + &stdout(&o2);
    assert_eq!(said.matches("already in the archive").count(), 1, "{said}");
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sensor_readings", None),
        480.0
    );
    assert_eq!(scalar(&a, "SELECT count(*) FROM sources", None), 1.0);
}

#[test]
fn a_writer_that_cannot_wait_gets_a_clear_busy_error() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let logs = fixture_logs();
    let marker = d.path().join("holding.paused");
    let args: Vec<&std::ffi::OsStr> = vec![
        "--archive".as_ref(),
        a.as_os_str(),
        "ingest".as_ref(),
        "sensors".as_ref(),
        logs[0].as_os_str(),
        "--kind".as_ref(),
        "ultrasonic".as_ref(),
    ];
    let mut holder = spawn_paused(&args, "before-log", &marker);
    let o = spawn_ingest(&a, &logs[1], &["--lock-timeout", "0.3"])
        .wait_with_output()
        .unwrap();
    assert_eq!(code(&o), 2);
    let e = stderr(&o);
    assert!(e.contains("busy") && e.contains("pid"), "{e}");
    // Readers are not blocked by a writer.
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sensor_readings", None),
        0.0
    );
    holder.kill().unwrap();
    holder.wait().unwrap();
    let o = ingest(&a, &logs[1..2]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
}
