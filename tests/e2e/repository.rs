//! The repository stands alone: the vendored sample files are what their manifest says, and
//! nothing the tests, benchmarks or CI run reaches outside the clone.

use crate::common::*;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

fn files_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            files_under(&p, out);
        } else {
            out.push(p);
        }
    }
}

#[test]
fn vendored_point_clouds_match_their_manifest() {
    let root = data("pointclouds");
    let manifest = std::fs::read_to_string(root.join("MANIFEST.tsv")).unwrap();
    let mut listed = vec![];
    for (n, line) in manifest.lines().enumerate() {
        if line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.split('\t').collect();
        assert!(f.len() >= 4, "MANIFEST.tsv line {}: {line}", n + 1);
        let path = root.join(f[0]);
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", f[0]));
        assert_eq!(bytes.len().to_string(), f[1], "{}: size", f[0]);
        assert_eq!(
            hex::encode(Sha256::digest(&bytes)),
            f[2],
            "{}: sha256",
            f[0]
        );
        assert!(f[3].contains('@'), "{}: no commit in its source", f[0]);
        listed.push(path);
    }
    let mut present = vec![];
    files_under(&root.join("e57"), &mut present);
    files_under(&root.join("las"), &mut present);
    present.sort();
    listed.sort();
    assert_eq!(
        present, listed,
        "files under tests/data/pointclouds not in MANIFEST.tsv"
    );
    // Every licence SOURCES.md names is there.
    let sources = std::fs::read_to_string(data("SOURCES.md")).unwrap();
    for name in sources.split('`').filter(|w| w.ends_with(".LICENSE")) {
        let name = name.trim_start_matches("licences/");
        assert!(data(&format!("licences/{name}")).is_file(), "{name}");
    }
}

#[test]
fn nothing_run_at_test_or_bench_time_reaches_outside_the_clone() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = vec![];
    for dir in ["tests", "benches", "src", ".ci", "pipelines", "fixtures"] {
        files_under(&root.join(dir), &mut files);
    }
    // Spelled in two pieces so that this file does not find itself.
    let needles = [format!("../{}", "shared"), format!("FLORARCH_{}", "SHARED")];
    for f in files {
        let Ok(text) = std::fs::read_to_string(&f) else {
            continue; // binary data
        };
        for needle in &needles {
            assert!(
                !text.contains(needle.as_str()),
                "{} names {needle}",
                f.display()
            );
        }
    }
}
