//! The year's ratio measured side by side: the nights of the two windows the curve compares
//! (light nights 6–15 and the last ten) are kept as they were before each ran — the archive
//! and the drop folder — and replayed afterwards in rounds that pair a young night with an
//! old one, alternating which goes first. A machine that slows down or speeds up over the
//! year's minutes then moves both sides alike, which the curve alone cannot tell from the
//! archive's age; and both sides hold the same mix of nights (checkpoints every 10th table
//! version and compactions make some nights of each window heavier).
//!
//! Kept states and the copies each replay runs on are hard-linked: florarch never changes a
//! file in place but its writer lock (each copy gets its own), and the soak rewrites drop
//! files in place only on its fault days, outside both windows. The drop folder is a symbolic
//! link (`drop` → `drop.d`): sources are recorded by their path through it, so a kept folder
//! answers to the same paths when the link points at it. A run that moves what it archived
//! (`move_archived_to`) runs on a linked copy of the kept folder, into an empty `archived`
//! (the year's is set aside meanwhile), so that it moves that night's files as it did.

use super::common::{linked_copy, median_range, timed};
use std::path::{Path, PathBuf};
use std::process::Command;

/// One side's figures over its nights and rounds: (median, min, max) of each.
pub struct Side {
    pub runs: usize,
    /// Each run's seconds, in the order of the rounds and pairs (a side's i-th run is paired
    /// with the other side's i-th).
    pub each_run_s: Vec<f64>,
    pub run_s: (f64, f64, f64),
    pub query_s: (f64, f64, f64),
    pub rss_mib: (f64, f64, f64),
}

/// A night kept for its replay: the drop folder and the archive before it ran, its query.
pub struct Kept {
    pub day: usize,
    drop: PathBuf,
    archive: PathBuf,
    query: String,
}

/// Keeps night `day` as it is before its run.
pub fn keep(root: &Path, day: usize, drop_dir: &Path, archive: &Path, query: String) -> Kept {
    let dir = root.join(format!("replay/kept-{day:03}"));
    let (drop, kept) = (dir.join("drop.d"), dir.join("archive"));
    linked_copy(drop_dir, &drop);
    linked_copy(archive, &kept);
    Kept {
        day,
        drop,
        archive: kept,
        query,
    }
}

/// Points the drop folder's link at `target`.
fn point(link: &Path, target: &Path) {
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(target, link).unwrap();
}

fn side(figures: &[(f64, f64, f64)]) -> Side {
    let col = |i: usize| figures.iter().map(|f| [f.0, f.1, f.2][i]).collect();
    Side {
        runs: figures.len(),
        each_run_s: col(0),
        run_s: median_range(col(0)),
        query_s: median_range(col(1)),
        rss_mib: median_range(col(2)),
    }
}

/// Replays every kept night of two sides `rounds` times (a night of each in turn,
/// alternating which goes first), each side its nights run with its pipeline file (in the
/// drop folder): the young and the old nights with one pipeline, or the same nights with two.
/// The drop link points at `last_drop` afterwards.
pub fn alternate(
    root: &Path,
    link: &Path,
    last_drop: &Path,
    florarch: &Path,
    [(young, young_pipeline), (old, old_pipeline)]: [(&[Kept], &str); 2],
    rounds: usize,
) -> [Side; 2] {
    let mut figures = [vec![], vec![]];
    // Each night's runs, for the line per night printed at the end (which nights of a
    // window are the heavy ones: checkpoints, compactions).
    let mut by_night = std::collections::BTreeMap::<(usize, &str), Vec<f64>>::new();
    let pairs = young.len().max(old.len());
    let (moved, year) = (root.join("archived"), root.join("archived.year"));
    let had_moves = moved.exists();
    if had_moves {
        std::fs::rename(&moved, &year).unwrap();
    }
    for round in 0..rounds {
        for pair in 0..pairs {
            let nights = [&young[pair % young.len()], &old[pair % old.len()]];
            let pipelines = [young_pipeline, old_pipeline];
            let order = if (round + pair) % 2 == 0 {
                [0, 1]
            } else {
                [1, 0]
            };
            for s in order {
                let night = nights[s];
                let archive = root.join("replay/run");
                linked_copy(&night.archive, &archive);
                let drop = root.join("replay/run-drop");
                linked_copy(&night.drop, &drop);
                let _ = std::fs::remove_dir_all(&moved);
                point(link, &drop);
                let (run_s, rss_mib, out) = timed(
                    Command::new(florarch)
                        .arg("--archive")
                        .arg(&archive)
                        .arg("run")
                        .arg(link.join(pipelines[s]))
                        .arg("--json"),
                );
                // The night it was: its own two logs ingested, nothing else read.
                let report: serde_json::Value = serde_json::from_slice(&out).unwrap();
                let ingested = report["sources"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter(|r| r["status"] == "ingested")
                    .count();
                assert_eq!(ingested, 2, "night {} replayed: {report}", night.day);
                let (query_s, _, _) =
                    timed(Command::new(florarch).arg("--archive").arg(&archive).args([
                        "query",
                        "--json",
                        &night.query,
                    ]));
                figures[s].push((run_s, query_s, rss_mib));
                by_night
                    .entry((night.day, pipelines[s]))
                    .or_default()
                    .push(run_s);
            }
        }
    }
    let nights: Vec<String> = by_night
        .into_iter()
        .map(|((day, pipeline), runs)| {
            let with = match young_pipeline == old_pipeline {
                true => String::new(),
                false => format!(" ({pipeline})"),
            };
            format!("{day}{with}: {:.0} ms", median_range(runs).0 * 1e3)
        })
        .collect();
    println!("  replayed, each night's median run: {}", nights.join(", "));
    let _ = std::fs::remove_dir_all(root.join("replay/run"));
    let _ = std::fs::remove_dir_all(root.join("replay/run-drop"));
    let _ = std::fs::remove_dir_all(&moved);
    if had_moves {
        std::fs::rename(&year, &moved).unwrap();
    }
    point(link, last_drop);
    [side(&figures[0]), side(&figures[1])]
}
