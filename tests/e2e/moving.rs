//! `move_archived_to` through the binary: what the archive holds leaves the drop folder once
//! its version is committed, what was rejected stays, a run killed between its commit and
//! its moves leaves everything in place for the next run to move, and the archive's content
//! is that of a run that keeps its files.

use crate::bucket::versions;
use crate::common::*;
use crate::nightly::{content_all, drop_folder, run};
use std::path::{Path, PathBuf};

/// Every file under `dir` but the archive and the pipeline, relative to it, sorted.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let p = e.path();
            let rel = p.strip_prefix(root).unwrap().to_path_buf();
            if rel.starts_with("archive") || rel == Path::new("nightly.toml") {
                continue;
            }
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.push(rel);
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

#[test]
fn archived_files_leave_the_drop_folder_once_committed_and_rejected_ones_stay() {
    let t = tempfile::tempdir().unwrap();
    // The reference: the same drop folder, files kept.
    let kept = drop_folder(&t.path().join("kept"));
    assert_eq!(code(&run(&kept, &[])), 0);
    let want: Vec<String> = content_all(&kept.join("archive"))
        .into_iter()
        .map(|l| l.replace(&kept.display().to_string(), "DROP"))
        .collect();

    let drop = drop_folder(&t.path().join("moving"));
    let archived = t.path().join("moving/archived");
    let pipeline = drop.join("nightly.toml");
    let text = std::fs::read_to_string(&pipeline).unwrap().replace(
        "settle_seconds = 0",
        "settle_seconds = 0\nmove_archived_to = \"../archived\"",
    );
    std::fs::write(&pipeline, text).unwrap();
    let dropped = files_under(&drop);
    assert!(dropped.len() >= 17, "{dropped:?}");
    // Killed once its version is committed, before any move: every file stays.
    let a = drop.join("archive");
    ok(&a, &["init"], 0);
    killed_at(
        &["run".as_ref(), pipeline.as_os_str()],
        "after-log",
        &t.path().join("paused"),
    );
    assert_eq!(versions(&ok(&a, &["log", "--json"], 0)), vec![0, 1]);
    assert_eq!(files_under(&drop), dropped);
    assert!(!archived.exists());

    // The next run finds everything archived, commits nothing, and moves it all: each file
    // to the same path under `archived`, each sequence folder whole.
    std::fs::write(drop.join("sensors/broken.csv"), "not a sensor log\n").unwrap();
    let o = run(&drop, &["--json"]);
    assert_eq!(code(&o), 1, "the broken log is rejected: {}", stderr(&o));
    let r = report(&o);
    assert_eq!(r["archive_version"], 2, "only the broken log's rejection");
    let moved = r["moves"]["moved"].as_array().unwrap();
    assert!(
        r["moves"]["not_moved"].as_array().unwrap().is_empty(),
        "{r}"
    );
    // 4 scan files, 2 sequence folders, 1 sensor log.
    assert_eq!(moved.len(), 4 + 2 + 1, "{moved:?}");
    assert_eq!(
        files_under(&drop),
        vec![PathBuf::from("sensors/broken.csv")]
    );
    assert_eq!(files_under(&archived), dropped);
    for rel in &dropped {
        assert_eq!(
            std::fs::read(archived.join(rel)).unwrap(),
            std::fs::read(kept.join(rel)).unwrap(),
            "{rel:?}"
        );
    }
    let got: Vec<String> = content_all(&a)
        .into_iter()
        .filter(|l| !l.contains("broken.csv"))
        .map(|l| l.replace(&drop.display().to_string(), "DROP"))
        .collect();
    assert_same(
        &got,
        &want,
        "moved, the archive holds what a kept drop folder gives",
    );
    ok(&a, &["verify"], 0);

    // A log dropped again after its move: already archived, so it goes too (its copy is
    // there); one of the same name with other content stays, with the reason (exit 1).
    let log = "sensors/garden_20161107.csv";
    std::fs::copy(archived.join(log), drop.join(log)).unwrap();
    let o = run(&drop, &["--json"]);
    let r = report(&o);
    assert_eq!(r["moves"]["moved"].as_array().unwrap().len(), 1, "{r}");
    assert!(!drop.join(log).exists());
    std::fs::write(drop.join(log), "Time,HCSR04_001\n1478563200,120\n").unwrap();
    let o = run(&drop, &["--json"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let r = report(&o);
    let not_moved = r["moves"]["not_moved"].as_array().unwrap();
    assert_eq!(not_moved.len(), 1, "{r}");
    assert!(
        not_moved[0]["reason"]
            .as_str()
            .unwrap()
            .contains("exists already with other content"),
        "{r}"
    );
    assert!(drop.join(log).exists());
}
