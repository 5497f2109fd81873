//! Real processes committing to one archive at once: two, or eight released together at a
//! barrier while a reader queries in a loop.

use crate::common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The archive versions `florarch log` lists.
fn log_versions(a: &std::path::Path) -> Vec<u64> {
    let log: serde_json::Value = serde_json::from_str(&ok(a, &["log", "--json"], 0)).unwrap();
    log.as_array()
        .unwrap()
        .iter()
        .map(|e| e["version"].as_u64().unwrap())
        .collect()
}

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
        let versions = log_versions(&a);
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

/// A sensor log of `rows` readings of its own (distinct times, so nothing overlaps).
fn distinct_log(dir: &std::path::Path, i: usize, rows: usize) -> std::path::PathBuf {
    let mut text = String::from("Time,HCSR04_001\n");
    for k in 0..rows {
        let t = 1_478_563_200 + i as i64 * 86_400 + k as i64 * 60;
        text.push_str(&format!("{t},{}\n", 100 + (k % 50)));
    }
    let path = dir.join(format!("writer_{i}.csv"));
    std::fs::write(&path, text).unwrap();
    path
}

/// `writers` processes wait at a barrier, then all ask for the lock at once (with
/// `shared_file`, the last two with the same file) while a reader queries the head in a loop:
/// every writer commits or finds its file in, no source twice, versions consecutive, and
/// every count the reader saw is the count of a committed version, never of a half-written
/// one.
fn released_together(writers: usize, shared_file: bool) {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let rows = 40;
    let distinct = writers - shared_file as usize;
    let logs: Vec<_> = (0..distinct)
        .map(|i| distinct_log(d.path(), i, rows))
        .collect();
    let go = d.path().join("go");
    let children: Vec<_> = (0..writers)
        .map(|w| {
            Command::new(bin())
                .arg("--archive")
                .arg(&a)
                .args(["--lock-timeout", "120", "ingest", "sensors"])
                .arg(&logs[w.min(distinct - 1)])
                .args(["--kind", "ultrasonic", "--device", "pi"])
                .env("FLORARCH_TEST_BARRIER", &go)
                .env_remove("FLORARCH_TEST_PAUSE_AT")
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    // Every writer at the barrier before any is released.
    let start = std::time::Instant::now();
    loop {
        let waiting = std::fs::read_dir(d.path())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .starts_with("go.waiting.")
            })
            .count();
        if waiting == writers {
            break;
        }
        assert!(
            start.elapsed().as_secs() < 120,
            "{waiting} of {writers} writers at the barrier"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let reader = {
        let (a, done) = (a.clone(), done.clone());
        std::thread::spawn(move || {
            let mut seen = vec![];
            while !done.load(std::sync::atomic::Ordering::Relaxed) {
                seen.push(scalar(&a, "SELECT count(*) FROM sensor_readings", None) as u64);
            }
            seen
        })
    };
    std::fs::write(&go, "").unwrap();
    let outputs: Vec<_> = children
        .into_iter()
        .map(|c| c.wait_with_output().unwrap())
        .collect();
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    let seen = reader.join().unwrap();
    for o in &outputs {
        assert_eq!(code(o), 0, "{}", stderr(o));
    }
    let said: String = outputs.iter().map(stdout).collect();
    assert_eq!(
        said.matches("already in the archive").count(),
        shared_file as usize,
        "{said}"
    );
    let versions = log_versions(&a);
    assert_eq!(versions, (0..=distinct as u64).collect::<Vec<_>>());
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sources", None),
        distinct as f64
    );
    assert_eq!(
        scalar(
            &a,
            "SELECT count(DISTINCT source_sha256) FROM sensor_readings",
            None
        ),
        distinct as f64
    );
    // Each version holds one more file than the one before; the reader saw only those counts,
    // in order.
    let committed: Vec<u64> = versions
        .iter()
        .map(|v| {
            scalar(
                &a,
                "SELECT count(*) FROM sensor_readings",
                Some(&v.to_string()),
            ) as u64
        })
        .collect();
    assert_eq!(
        committed,
        (0..=distinct as u64)
            .map(|k| k * rows as u64)
            .collect::<Vec<_>>()
    );
    assert!(!seen.is_empty());
    assert!(seen.iter().all(|c| committed.contains(c)), "{seen:?}");
    assert!(seen.windows(2).all(|w| w[0] <= w[1]), "{seen:?}");
    ok(&a, &["verify"], 0);
}

#[test]
fn two_writers_released_together_at_a_barrier() {
    released_together(2, false);
}

#[test]
fn eight_writers_released_together_while_a_reader_queries() {
    released_together(8, true);
}

/// Processes committing many times each to one archive with the file lock turned off
/// (`FLORARCH_WRITER_LOCK=claim`): in the stress tier 8 processes × 50 commits, each ingesting
/// 45 logs of its own and trying 5 logs that all 8 try; in the default tier 4 × 12 (3 logs
/// all try). Every commit lands or is reported; none is lost, no source is in twice, the
/// versions are contiguous, every reading is there, and `verify` is clean.
#[test]
fn writers_without_the_file_lock_commit_many_times_each() {
    let (n_writers, commits, shared_logs) = tier((4, 12, 3), (8, 50, 5));
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let writers: Vec<_> = busy_plan(&d.path().join("logs"), n_writers, commits, shared_logs)
        .into_iter()
        .map(|mine| {
            let a = a.clone();
            std::thread::spawn(move || {
                mine.iter()
                    .map(|file| {
                        let o = Command::new(bin())
                            .arg("--archive")
                            .arg(&a)
                            .args(["--lock-timeout", "300", "ingest", "sensors"])
                            .arg(file)
                            .args(["--kind", "ultrasonic", "--device", "pi"])
                            .env("FLORARCH_WRITER_LOCK", "claim")
                            .env_remove("FLORARCH_TEST_PAUSE_AT")
                            .output()
                            .unwrap();
                        (file.clone(), o)
                    })
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    let distinct = assert_each_log_once(writers, n_writers, commits, shared_logs);
    assert_eq!(
        log_versions(&a),
        (0..=distinct as u64).collect::<Vec<_>>(),
        "one version per ingested log, contiguous"
    );
    assert_eq!(
        scalar(&a, "SELECT count(DISTINCT sha256) FROM sources", None) as usize,
        distinct
    );
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sources", None) as usize,
        distinct
    );
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sensor_readings", None) as usize,
        distinct
    );
    ok(&a, &["verify"], 0);
    // Claims of committed versions are gone; a writer with nothing to do after the last
    // commit released its claim of the next version.
    let names: Vec<String> = std::fs::read_dir(a.join("_archive_log/.claims"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_no_claim_held(&names, distinct as u64);
}

/// Every claim left in a claims folder (`names`) is of the version after `head` and released.
pub fn assert_no_claim_held(names: &[String], head: u64) {
    let next = format!("{:020}-", head + 1);
    for n in names {
        assert!(
            n.starts_with(&next),
            "a claim of a committed version is left: {n}"
        );
        let released = n.ends_with(".released") || names.contains(&format!("{n}.released"));
        assert!(released, "a claim is left held: {n} ({names:?})");
    }
}

/// The logs of `writers` busy writers, `commits` each (a reading per log, at a time of its
/// own), in `dir`: every writer's `shared` logs are the same files, the others its own.
pub fn busy_plan(dir: &Path, writers: usize, commits: usize, shared: usize) -> Vec<Vec<PathBuf>> {
    std::fs::create_dir(dir).unwrap();
    let log = |name: String, i: usize| {
        let path = dir.join(name);
        let t = 1_478_563_200 + i as i64 * 60;
        std::fs::write(&path, format!("Time,HCSR04_001\n{t},{}\n", 100 + i % 50)).unwrap();
        path
    };
    let common: Vec<_> = (0..shared)
        .map(|s| log(format!("shared_{s}.csv"), s))
        .collect();
    (0..writers)
        .map(|w| {
            (0..commits)
                .map(|k| match k % (commits / shared) {
                    0 => common[k / (commits / shared)].clone(),
                    _ => log(format!("w{w}_{k}.csv"), shared + w * commits + k),
                })
                .collect()
        })
        .collect()
}

/// What the writers of a [`busy_plan`] said: every process exited 0, each log was ingested
/// once and every other try of a shared log was "already in the archive". Returns the
/// number of distinct logs.
pub fn assert_each_log_once(
    writers: Vec<std::thread::JoinHandle<Vec<(PathBuf, std::process::Output)>>>,
    n_writers: usize,
    commits: usize,
    shared: usize,
) -> usize {
    let mut ingested = std::collections::BTreeSet::new();
    let mut already = 0;
    for w in writers {
        for (file, o) in w.join().unwrap() {
            assert_eq!(
                code(&o),
                0,
                "{}: {}{}",
                file.display(),
                stdout(&o),
                stderr(&o)
            );
            let said = stdout(&o);
            if said.contains("already in the archive") {
                already += 1;
            } else {
                assert!(said.contains("ingested"), "{said}");
                assert!(ingested.insert(file), "ingested twice: {said}");
            }
        }
    }
    let distinct = n_writers * (commits - shared) + shared;
    assert_eq!(ingested.len(), distinct);
    assert_eq!(already, n_writers * shared - shared);
    distinct
}
