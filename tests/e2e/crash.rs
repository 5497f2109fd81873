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

/// Bytes under the archive's table folders (what a writer has put down so far), and the
/// number of log entries.
fn written(a: &Path) -> (u64, usize) {
    let total = crate::archive_basics::walk(a)
        .iter()
        .map(|p| std::fs::metadata(p).map_or(0, |m| m.len()))
        .sum();
    let entries = std::fs::read_dir(a.join("_archive_log")).map_or(0, |rd| {
        rd.flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".json"))
            .count()
    });
    (total, entries)
}

#[test]
fn sigkill_at_random_byte_counts_lands_mid_write_and_never_corrupts() {
    // A long log of noisy readings: megabytes written over a few seconds.
    let d = tempfile::tempdir().unwrap();
    let big = d.path().join("big.csv");
    let mut text = String::from("Time,S1,S2,S3,S4,S5,S6,S7,S8\n");
    let mut x: u64 = 11;
    let mut next = || {
        x = x
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        2 + (x >> 33) % 398
    };
    for i in 0..60_000 {
        text.push_str(&format!("{}", 1_600_000_000 + i * 17));
        for _ in 0..8 {
            text.push_str(&format!(",{}", next()));
        }
        text.push('\n');
    }
    std::fs::write(&big, text).unwrap();
    let files = vec![big];
    let want = reference(d.path(), &[], &files);
    let empty = d.path().join("empty");
    ok(&empty, &["init"], 0);
    let (start_bytes, start_entries) = written(&empty);
    let (end_bytes, _) = written(&d.path().join("reference"));
    let span = end_bytes - start_bytes;
    // The kill points: byte counts drawn (seed 5) over the first 90 % of what the ingest
    // writes, so each lands before the log entry: 20 in the stress tier, 5 in the default.
    let kills = tier(5, 20);
    let mut seed: u64 = 5;
    let mut draw = || {
        seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        start_bytes + 1 + (seed >> 11) % (span * 9 / 10)
    };
    let mut landed = 0;
    for k in 0..kills {
        let at = draw();
        let a = d.path().join(format!("r{k}"));
        copy_dir(&empty, &a);
        let mut child = Command::new(bin())
            .arg("--archive")
            .arg(&a)
            .args(["ingest", "sensors"])
            .args(&files)
            .args(["--kind", "ultrasonic", "--device", "pi"])
            .env_remove("FLORARCH_TEST_PAUSE_AT")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let (bytes, entries) = loop {
            let w = written(&a);
            if w.0 >= at || child.try_wait().unwrap().is_some() {
                break w;
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        let _ = child.kill();
        let exited_first = matches!(child.wait().unwrap().code(), Some(_));
        // Landed mid-write: bytes were down, the log entry was not, and the writer was alive.
        let mid_write = bytes > start_bytes && entries == start_entries && !exited_first;
        landed += mid_write as usize;
        let n = scalar(&a, "SELECT count(*) FROM sensor_readings", None);
        assert_eq!(
            n, 0.0,
            "kill {k} at {bytes} bytes (wanted {at}): {n} rows visible"
        );
        ok(&a, &["verify"], 0);
        // Every fifth archive is also completed by a rerun (the rest only checked intact).
        if k % 5 == 0 {
            let o = ingest(&a, &files);
            assert_eq!(code(&o), 0, "{}", stderr(&o));
            assert_same(&content(&a), &want, &format!("kill {k} at {bytes} bytes"));
        }
        std::fs::remove_dir_all(&a).unwrap();
    }
    eprintln!(
        "random kills: {landed} of {kills} landed mid-write ({span} bytes written per ingest)"
    );
    assert_eq!(
        landed, kills,
        "every kill landed between the first byte and the log entry"
    );
}

/// The binary a lab builds (without the cargo feature `test-hooks`; tests/run.sh builds it and
/// names it in FLORARCH_PLAIN_BIN) ignores the test variables: told to pause before its log
/// entry, it commits and exits.
#[test]
fn a_binary_without_test_hooks_ignores_the_pause_point() {
    let plain = std::env::var("FLORARCH_PLAIN_BIN").expect(
        "FLORARCH_PLAIN_BIN names the binary built without test-hooks (bash tests/run.sh builds it)",
    );
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("archive");
    let marker = d.path().join("paused");
    let run = |args: &[&std::ffi::OsStr]| {
        Command::new(&plain)
            .arg("--archive")
            .arg(&a)
            .args(args)
            .env("FLORARCH_TEST_PAUSE_AT", "before-log")
            .env("FLORARCH_TEST_PAUSE_FILE", &marker)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    let mut init = run(&["init".as_ref()]);
    assert!(init.wait().unwrap().success());
    let logs = fixture_logs();
    let mut args: Vec<&std::ffi::OsStr> = vec!["ingest".as_ref(), "sensors".as_ref()];
    args.push(logs[0].as_os_str());
    args.extend(["--kind", "ultrasonic", "--device", "pi"].map(std::ffi::OsStr::new));
    let mut child = run(&args);
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("{plain} paused at a test hook: it was built with test-hooks");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.code().is_some_and(|c| c <= 1), "{status}");
    assert!(!marker.exists(), "the pause file was written");
    assert!(scalar(&a, "SELECT count(*) FROM sensor_readings", None) > 0.0);
}
