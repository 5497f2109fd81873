//! A writer SIGKILLed at every point between two durable steps of an archive commit leaves the
//! previous version fully readable; the next run repairs and ends with the same content as an
//! uninterrupted run.

use crate::common::*;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

fn spawn_paused(archive: &Path, files: &[std::path::PathBuf], point: &str, marker: &Path) -> Child {
    let mut cmd = Command::new(bin());
    cmd.arg("--archive")
        .arg(archive)
        .args(["ingest", "sensors"]);
    cmd.args(files)
        .args(["--kind", "ultrasonic", "--device", "pi"]);
    cmd.env("FLORARCH_TEST_PAUSE_AT", point)
        .env("FLORARCH_TEST_PAUSE_FILE", marker)
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    cmd.spawn().expect("spawn florarch")
}

/// The content of an archive that ingested `files` without interruption.
fn reference(
    dir: &Path,
    first: &[std::path::PathBuf],
    files: &[std::path::PathBuf],
) -> Vec<String> {
    let a = dir.join("reference");
    ok(&a, &["init"], 0);
    ingest(&a, first);
    ingest(&a, files);
    content(&a)
}

#[test]
fn sigkill_at_every_commit_step_is_invisible_and_repaired() {
    let d = tempfile::tempdir().unwrap();
    let logs = fixture_logs();
    let (first, rest) = (logs[..1].to_vec(), logs[1..].to_vec());
    let want = reference(d.path(), &first, &rest);
    let points = [
        "before-table-commits",
        "after-commit:quarantine",
        "after-commit:sensor_readings",
        "after-commit:sources",
        "after-commit:runs",
        "before-log",
    ];
    for point in points {
        let a = d.path().join(format!("a-{}", point.replace(':', "-")));
        ok(&a, &["init"], 0);
        ingest(&a, &first);
        let before = content(&a);
        let log_before = ok(&a, &["log", "--json"], 0);
        let marker = d.path().join(format!("{}.paused", point.replace(':', "-")));
        let mut child = spawn_paused(&a, &rest, point, &marker);
        wait_for(&marker, &mut child);
        child.kill().expect("SIGKILL");
        child.wait().unwrap();
        // Nothing of the killed run is visible, and the archive stays usable.
        assert_same(
            &content(&a),
            &before,
            &format!("killed at {point}: readers saw the unfinished commit"),
        );
        assert_eq!(
            ok(&a, &["log", "--json"], 0),
            log_before,
            "killed at {point}"
        );
        ok(&a, &["verify"], 0);
        // The next run repairs, then ingests what the killed run did not commit.
        let o = ingest(&a, &rest);
        assert_eq!(code(&o), 1, "killed at {point}: {}", stderr(&o));
        if point != "before-table-commits" {
            assert!(
                stderr(&o).contains("repaired"),
                "killed at {point}: {}",
                stderr(&o)
            );
        }
        assert_same(
            &content(&a),
            &want,
            &format!("killed at {point}: content differs from an uninterrupted run"),
        );
        ok(&a, &["verify"], 0);
    }
}

#[test]
fn sigkill_after_the_log_entry_keeps_the_commit() {
    let d = tempfile::tempdir().unwrap();
    let logs = fixture_logs();
    let a = init(d.path());
    let marker = d.path().join("after-log.paused");
    let mut child = spawn_paused(&a, &logs, "after-log", &marker);
    wait_for(&marker, &mut child);
    child.kill().unwrap();
    child.wait().unwrap();
    let want = reference(d.path(), &[], &logs);
    assert_same(&content(&a), &want, "killed after the log entry");
    let o = ingest(&a, &logs);
    assert_eq!(code(&o), 0);
    assert!(stdout(&o).contains("archive is unchanged"));
}

#[test]
fn sigkill_at_random_times_never_corrupts() {
    // A bigger log so that a kill lands inside the write as well as around it.
    let d = tempfile::tempdir().unwrap();
    let big = d.path().join("big.csv");
    let mut text = String::from("Time,S1,S2,S3,S4,S5,S6,S7,S8\n");
    for i in 0..40_000 {
        text.push_str(&format!(
            "{},{},55.5,66.6,77.7,88.8,99.9,11.1,22.2\n",
            1_600_000_000 + i * 17,
            i % 400
        ));
    }
    std::fs::write(&big, text).unwrap();
    let files = vec![big];
    let want = reference(d.path(), &[], &files);
    for (i, delay_ms) in [5u64, 40, 120, 250, 500].into_iter().enumerate() {
        let a = d.path().join(format!("r{i}"));
        ok(&a, &["init"], 0);
        let mut child = Command::new(bin())
            .arg("--archive")
            .arg(&a)
            .args(["ingest", "sensors"])
            .args(&files)
            .args(["--kind", "ultrasonic", "--device", "pi"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(delay_ms));
        let _ = child.kill();
        child.wait().unwrap();
        // Either the commit happened or it did not; never half.
        let n = scalar(&a, "SELECT count(*) FROM sensor_readings", None);
        assert!(
            n == 0.0 || n == 320_000.0,
            "after a kill at {delay_ms} ms: {n} rows visible"
        );
        let o = ingest(&a, &files);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        assert_same(&content(&a), &want, &format!("kill at {delay_ms} ms"));
    }
}
