//! Bad input and a damaged archive: clear errors, right exit statuses, nothing else harmed.

use crate::archive_basics::walk;
use crate::common::*;

fn data_file(archive: &std::path::Path, table: &str) -> std::path::PathBuf {
    let mut files: Vec<String> = walk(&archive.join(table))
        .into_iter()
        .filter(|p| p.ends_with(".parquet"))
        .collect();
    files.sort();
    std::path::PathBuf::from(files.pop().expect("a data file"))
}

#[test]
fn verify_names_every_modified_and_missing_file() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    ingest(&a, &fixture_logs());
    let out = ok(&a, &["verify", "--json"], 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["files"].as_u64().unwrap() >= 5 && v["problems"].as_array().unwrap().is_empty());
    let modified = data_file(&a, "sensor_readings");
    let mut bytes = std::fs::read(&modified).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&modified, bytes).unwrap();
    let missing = data_file(&a, "sources");
    std::fs::remove_file(&missing).unwrap();
    let o = florarch(&a, &["verify"]);
    assert_eq!(code(&o), 1);
    let text = stdout(&o);
    let name = |p: &std::path::Path| p.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        text.contains("modified") && text.contains(&name(&modified)),
        "{text}"
    );
    assert!(
        text.contains("missing") && text.contains(&name(&missing)),
        "{text}"
    );
    // A query over the deleted file fails clearly; other tables still answer.
    let o = florarch(&a, &["query", "SELECT count(*) FROM sources"]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("error"), "{}", stderr(&o));
    assert_eq!(scalar(&a, "SELECT count(*) FROM quarantine", None), 2.0);
}

#[test]
fn not_an_archive_and_bad_arguments_exit_2() {
    let d = tempfile::tempdir().unwrap();
    let nowhere = d.path().join("nowhere");
    for args in [&["log"][..], &["query", "SELECT 1"], &["verify"]] {
        let o = florarch(&nowhere, args);
        assert_eq!(code(&o), 2, "{args:?}");
        assert!(
            stderr(&o).contains("not a florarch archive") && stderr(&o).contains("florarch init"),
            "{}",
            stderr(&o)
        );
    }
    let o = ingest(&nowhere, &fixture_logs());
    assert_eq!(code(&o), 2);
    let a = init(d.path());
    let o = florarch(&a, &["ingest", "sensors", "x.csv", "--kind", "seismograph"]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("seismograph"));
    let o = florarch(&a, &["query", "SELECT 1", "--as-of", "yesterday"]);
    assert!(code(&o) == 2 && stderr(&o).contains("RFC 3339"));
    // init refuses a folder that holds something else.
    let other = d.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "x").unwrap();
    let o = florarch(&other, &["init"]);
    assert!(code(&o) == 2 && stderr(&o).contains("not empty"));
}

#[test]
fn a_rejected_file_commits_nothing_and_the_rest_proceeds() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let bad = d.path().join("not_a_log.csv");
    std::fs::write(&bad, "hello,world\n1,2\n").unwrap();
    let missing = d.path().join("gone.csv");
    let logs = fixture_logs();
    let o = ingest(&a, &[bad.clone(), missing, logs[0].clone()]);
    assert_eq!(code(&o), 1);
    let out = stdout(&o);
    assert!(
        out.contains("not_a_log.csv: rejected") && out.contains("line 1"),
        "{out}"
    );
    assert!(out.contains("gone.csv: rejected"), "{out}");
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sensor_readings", None),
        480.0
    );
    let r = query_csv(
        &a,
        "SELECT status, error FROM sources WHERE path LIKE '%not_a_log.csv'",
        None,
    );
    assert!(
        r[1].starts_with("rejected,") && r[1].contains("Time"),
        "{r:?}"
    );
    // A rejected file is tried again next time (the reader may have learned its format).
    let o = ingest(&a, &[bad]);
    assert!(stdout(&o).contains("rejected"));
}

#[test]
fn corrupt_logs_are_named() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    ingest(&a, &fixture_logs()[..1]);
    // A corrupt Delta log entry of one table: queries of that table fail naming it.
    let entry = a.join("sensor_readings/_delta_log/00000000000000000001.json");
    std::fs::write(&entry, b"{\"add\": {\"path\": tru").unwrap();
    let o = florarch(&a, &["query", "SELECT count(*) FROM sensor_readings"]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("sensor_readings"), "{}", stderr(&o));
    assert_eq!(scalar(&a, "SELECT count(*) FROM sources", None), 1.0);
    let o = florarch(&a, &["verify"]);
    assert_eq!(code(&o), 1);
    assert!(stdout(&o).contains("unreadable") && stdout(&o).contains("sensor_readings"));
    // A corrupt archive log entry: every command says which file.
    std::fs::write(a.join("_archive_log/00000000000000000001.json"), b"{oops").unwrap();
    let o = florarch(&a, &["log"]);
    assert_eq!(code(&o), 2);
    assert!(
        stderr(&o).contains("00000000000000000001.json"),
        "{}",
        stderr(&o)
    );
}

/// A long sensor log (900,000 readings of noisy values: megabytes of Parquet).
fn long_log(dir: &std::path::Path) -> std::path::PathBuf {
    let mut text = String::from("Time,HCSR04_001,HCSR04_002,HCSR04_003\n");
    // Values that do not compress away (a linear congruential sequence).
    let mut x: u64 = 7;
    let mut next = || {
        x = x
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        2 + (x >> 33) % 398
    };
    for k in 0..300_000i64 {
        let t = 1_478_563_200 + k;
        text.push_str(&format!("{t},{},{},{}\n", next(), next(), next()));
    }
    let path = dir.join("long.csv");
    std::fs::write(&path, text).unwrap();
    path
}

/// The disk fills during a commit (a file-size limit, RLIMIT_FSIZE, with SIGXFSZ ignored, so
/// a write past it fails as a write to a full disk does): a clear error naming the file, exit
/// 2, the previous version as it was, and the next run without the limit completes.
#[test]
fn a_full_disk_during_an_ingest_is_a_clear_error_and_the_previous_version_stands() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let logs = fixture_logs();
    assert_eq!(code(&ingest(&a, &logs[..1])), 0);
    let before = content(&a);
    let log_before = ok(&a, &["log", "--json"], 0);
    let long = long_log(d.path());
    let o = std::process::Command::new("bash")
        .arg("-c")
        // 1 MiB: the log entries fit, the data files do not.
        .arg("trap '' XFSZ; ulimit -f 1024; exec \"$0\" \"$@\"")
        .arg(bin())
        .arg("--archive")
        .arg(&a)
        .args(["ingest", "sensors"])
        .arg(&long)
        .args(["--kind", "ultrasonic", "--device", "pi"])
        .env_remove("FLORARCH_TEST_PAUSE_AT")
        .output()
        .unwrap();
    let e = stderr(&o);
    assert_eq!(code(&o), 2, "{e}");
    assert!(
        e.contains("File too large") || e.contains("No space"),
        "{e}"
    );
    assert!(
        e.contains(&a.display().to_string()),
        "the error names the file: {e}"
    );
    assert_same(&content(&a), &before, "after the failed write");
    assert_eq!(ok(&a, &["log", "--json"], 0), log_before);
    ok(&a, &["verify"], 0);
    let o = ingest(&a, &[long]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sensor_readings", None),
        480.0 + 900_000.0
    );
    ok(&a, &["verify"], 0);
}
