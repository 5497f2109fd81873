//! The archive's own files as bad input: the marker, `_head`, log entries, a tag, a claim and
//! a Delta commit, each truncated, a byte flipped, a wrong version number, JSON of the wrong
//! shape, a huge number or emptied, in a local folder and in a bucket. Every case ends in a
//! clear error naming the file, or in the right answer; never a panic, never a wrong answer
//! read silently. The cases are drawn from a seed (`FLORARCH_FUZZ_SEED`, 0 by default), and
//! a failure names its seed and case.

use crate::bucket::*;
use crate::common::*;
use std::path::Path;

/// The files of an archive that florarch reads besides its data files (relative paths).
fn targets(tag: &str) -> Vec<String> {
    vec![
        "florarch-archive.json".into(),
        "_archive_log/_head".into(),
        "_archive_log/00000000000000000002.json".into(),
        "_archive_log/00000000000000000001.json".into(),
        format!("_archive_log/tags/{tag}.json"),
        "_archive_log/.claims/00000000000000000003-000000".into(),
        "sensor_readings/_delta_log/00000000000000000002.json".into(),
    ]
}

const KINDS: [&str; 6] = ["truncate", "flip", "version", "shape", "huge", "empty"];

/// A small deterministic generator (the cases must not depend on a crate's version).
struct Draw(u64);

impl Draw {
    fn next(&mut self, n: usize) -> usize {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 33) % n.max(1) as u64) as usize
    }
}

/// `bytes` damaged as `kind` says.
fn mutate(bytes: &[u8], kind: &str, draw: &mut Draw) -> Vec<u8> {
    match kind {
        "truncate" => bytes[..draw.next(bytes.len())].to_vec(),
        "flip" => {
            let mut b = bytes.to_vec();
            if !b.is_empty() {
                let at = draw.next(b.len());
                b[at] ^= 1 << draw.next(8);
            }
            b
        }
        "version" => {
            let text = String::from_utf8_lossy(bytes);
            text.replacen("\"version\":", "\"version\": 7", 1)
                .replacen("\"version\": 7 ", "\"version\": 7", 1)
                .into_bytes()
        }
        "shape" => [&b"[]"[..], b"{}", b"\"x\"", b"{\"version\": \"two\"}"][draw.next(4)].to_vec(),
        "huge" => {
            // The first run of digits made a number no integer holds.
            let text = String::from_utf8_lossy(bytes).into_owned();
            match text.find(|c: char| c.is_ascii_digit()) {
                Some(at) => {
                    let end = text[at..]
                        .find(|c: char| !c.is_ascii_digit())
                        .map_or(text.len(), |e| at + e);
                    format!("{}99999999999999999999999999{}", &text[..at], &text[end..])
                        .into_bytes()
                }
                None => b"99999999999999999999999999".to_vec(),
            }
        }
        _ => Vec::new(),
    }
}

/// How an archive answers after a case: (exit status, stdout, stderr) of `log`, the count of
/// readings and `verify`.
fn answers(run: &dyn Fn(&[&str]) -> std::process::Output) -> Vec<(i32, String, String)> {
    [
        vec!["log"],
        vec![
            "query",
            "SELECT count(*) AS n FROM sensor_readings",
            "--format",
            "csv",
        ],
        vec!["verify"],
    ]
    .iter()
    .map(|a| {
        let o = run(a);
        (code(&o), stdout(&o), stderr(&o))
    })
    .collect()
}

/// Checks one case's answers against the undamaged archive's readings count.
fn judge(case: &str, file: &str, count: &str, got: &[(i32, String, String)]) {
    let name = Path::new(file)
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned();
    for (i, (status, out, err)) in got.iter().enumerate() {
        assert!(
            (0..=2).contains(status) && !err.contains("panicked"),
            "{case}: command {i} ended {status}: {err}"
        );
        if *status == 2 {
            assert!(
                err.contains(&name) || err.contains("not a florarch archive"),
                "{case}: the error does not name {file}: {err}"
            );
        }
        if i == 1 && *status == 0 {
            assert_eq!(
                out.lines().nth(1),
                Some(count),
                "{case}: a wrong count read silently"
            );
        }
    }
}

/// A small archive (two ingests, a tag) and the holder of a claim of version 3.
fn build(run: &dyn Fn(&[&str]) -> std::process::Output) -> String {
    let logs = fixture_logs();
    for a in [
        vec!["init".to_string()],
        sensor_ingest(&logs[..1]),
        sensor_ingest(&logs[1..2]),
    ] {
        let o = run(&args(&a));
        assert!(code(&o) <= 1, "{}", stderr(&o));
    }
    assert_eq!(code(&run(&["tag", "paper"])), 0);
    let o = run(&[
        "query",
        "SELECT count(*) AS n FROM sensor_readings",
        "--format",
        "csv",
    ]);
    stdout(&o).lines().nth(1).unwrap().to_string()
}

fn claim_holder() -> Vec<u8> {
    serde_json::json!({"host": "another-machine", "pid": 7, "start_ticks": null,
        "command": "florarch ingest sensors a.csv", "since": "2026-01-01T00:00:00Z", "token": "t"})
    .to_string()
    .into_bytes()
}

fn seed() -> u64 {
    std::env::var("FLORARCH_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

#[test]
fn damaged_archive_files_in_a_folder_are_named_or_read_right_never_a_panic() {
    let d = tempfile::tempdir().unwrap();
    let start = d.path().join("start");
    let count = build(&|a| florarch(&start, a));
    std::fs::write(
        start.join("_archive_log/.claims/00000000000000000003-000000"),
        claim_holder(),
    )
    .unwrap();
    let mut draw = Draw(seed());
    let mut case_no = 0;
    for file in targets("paper") {
        for kind in KINDS {
            case_no += 1;
            let case = format!(
                "FLORARCH_FUZZ_SEED={} case {case_no} ({kind} {file})",
                seed()
            );
            let a = d.path().join(format!("case-{case_no}"));
            copy_dir(&start, &a);
            let path = a.join(&file);
            let bytes = std::fs::read(&path).unwrap();
            std::fs::write(&path, mutate(&bytes, kind, &mut draw)).unwrap();
            judge(&case, &file, &count, &answers(&|args| florarch(&a, args)));
            std::fs::remove_dir_all(&a).unwrap();
        }
    }
}

#[test]
fn damaged_archive_files_in_a_bucket_are_named_or_read_right_never_a_panic() {
    let (moto, d) = bucket();
    let url = "s3://lab/fuzzed";
    let writer = Client::new(&moto, &d.path().join("writer"));
    let count = build(&|a| writer.run(url, a));
    let claim = "fuzzed/_archive_log/.claims/00000000000000000003-000000";
    moto.put("lab", claim, &claim_holder());
    let mut draw = Draw(seed() + 1);
    let mut case_no = 0;
    for file in targets("paper") {
        // `_head` is not in a bucket: florarch asks for entries by name there.
        if file.ends_with("_head") {
            continue;
        }
        let key = format!("fuzzed/{file}");
        let bytes = moto.object("lab", &key);
        for kind in KINDS {
            case_no += 1;
            let case = format!(
                "FLORARCH_FUZZ_SEED={} bucket case {case_no} ({kind} {file})",
                seed()
            );
            moto.put("lab", &key, &mutate(&bytes, kind, &mut draw));
            // A machine that never saw the archive: everything it reads is the bucket's.
            let fresh = Client::new(&moto, &d.path().join(format!("fresh-{case_no}")));
            judge(&case, &file, &count, &answers(&|args| fresh.run(url, args)));
            moto.put("lab", &key, &bytes);
        }
    }
    writer.ok(url, &["verify"], 0);
}
