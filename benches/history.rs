//! The archive after thousands of versions (issue 16): 2,000 archive versions, each the
//! ingest of one night's garden log (a day of an HC-SR04 logger: 2,880 rows of 4 sensors,
//! seeded, FLORARCH_HISTORY_SEED), into an archive of every table. The archive as it stands
//! at versions 10, 100, 1,000 and 2,000 is kept (hard links) and measured side by side
//! afterwards, in rounds that alternate the order: the time of a 1-row commit (ten in a row
//! from the kept state, on a linked copy, so that the checkpoints and compactions due every
//! few commits land in the spread and not in the median), of `query` of the newest day, of
//! `log -n 1`, and the archive's file count. Goal: version 2,000 costs at most 1.2× version
//! 10 for each. Then time travel: the reading count at seeded random versions, and `verify`.
//!
//!     cargo bench --bench history   # FLORARCH_HISTORY_VERSIONS=2000 FLORARCH_HISTORY_ROUNDS=3
//!                                   # FLORARCH_HISTORY_DIR=/tmp/florarch-bench-history

use chrono::{Duration, NaiveDate};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "common/mod.rs"]
mod common;
#[allow(dead_code)]
#[path = "soak/data.rs"]
mod data;
use common::*;

/// The versions kept and compared (those up to FLORARCH_HISTORY_VERSIONS, and it).
const MARKS: [usize; 4] = [10, 100, 1000, 2000];
/// 1-row commits per kept state and round.
const COMMITS: usize = 10;
const TIME_TRAVEL_CHECKS: usize = 12;

fn florarch(archive: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_florarch"));
    c.arg("--archive").arg(archive);
    c
}

fn ingest(archive: &Path, log: &Path) -> Command {
    let mut c = florarch(archive);
    c.args(["ingest", "sensors"])
        .arg(log)
        .args(["--kind", "ultrasonic", "--device", "garden-pi"]);
    c
}

fn newest_version(archive: &Path) -> u64 {
    let log: serde_json::Value =
        serde_json::from_slice(&must(florarch(archive).args(["log", "-n", "1", "--json"])))
            .unwrap();
    log[0]["version"].as_u64().unwrap()
}

fn day_query(date: NaiveDate) -> String {
    let ns = |d: NaiveDate| d.and_hms_opt(0, 0, 0).unwrap().and_utc().timestamp() * 1_000_000_000;
    format!(
        "SELECT sensor_id, count(*) AS n, avg(value) AS mean FROM sensor_readings \
         WHERE ts_ns >= {} AND ts_ns < {} GROUP BY sensor_id ORDER BY sensor_id",
        ns(date),
        ns(date + Duration::days(1))
    )
}

/// One kept state and its figures over the rounds.
struct Mark {
    ingests: usize,
    version: u64,
    dir: PathBuf,
    /// Every file of the archive folder (time travel keeps each version's).
    files: u64,
    /// The data files its newest version is made of (what a reader of it may open).
    active_files: u64,
    commit_s: Vec<f64>,
    query_s: Vec<f64>,
    log_s: Vec<f64>,
}

fn main() {
    let versions: usize = env_or("FLORARCH_HISTORY_VERSIONS", 2000);
    let rounds: usize = env_or("FLORARCH_HISTORY_ROUNDS", 3);
    let seed: u64 = env_or("FLORARCH_HISTORY_SEED", 2027);
    let root = PathBuf::from(std::env::var("FLORARCH_HISTORY_DIR").unwrap_or_else(|_| {
        std::env::temp_dir()
            .join("florarch-bench-history")
            .display()
            .to_string()
    }));
    let _ = std::fs::remove_dir_all(&root);
    let (archive, logs) = (root.join("archive"), root.join("logs"));
    std::fs::create_dir_all(&logs).unwrap();
    must(florarch(&archive).arg("init"));
    let first = NaiveDate::from_ymd_opt(2027, 1, 1).unwrap();
    let date_of = |n: usize| first + Duration::days(n as i64 - 1);
    let mut marks: Vec<Mark> = vec![];
    let wanted: Vec<usize> = MARKS
        .iter()
        .copied()
        .filter(|&m| m < versions)
        .chain([versions])
        .collect();
    println!(
        "history: {versions} versions of a night's log each, seed {seed}, in {}",
        root.display()
    );
    let (mut readings, start) = (0usize, std::time::Instant::now());
    for n in 1..=versions {
        let log = logs.join(format!("garden_{}.csv", date_of(n).format("%Y%m%d")));
        readings += data::garden_log(&log, seed, n, date_of(n));
        must(&mut ingest(&archive, &log));
        std::fs::remove_file(&log).unwrap();
        if n % 250 == 0 {
            println!("  {n} ingests in {:.0} s", start.elapsed().as_secs_f64());
        }
        if wanted.contains(&n) {
            let dir = root.join(format!("kept/{n:05}"));
            linked_copy(&archive, &dir);
            marks.push(Mark {
                ingests: n,
                version: newest_version(&dir),
                files: walk_files(&dir),
                active_files: active_files(&dir),
                dir,
                commit_s: vec![],
                query_s: vec![],
                log_s: vec![],
            });
        }
    }
    // Side by side: every kept state in each round, the order turned round by round.
    let work = root.join("work");
    let mut row = 0usize;
    for round in 0..rounds {
        let mut order: Vec<usize> = (0..marks.len()).collect();
        order.rotate_left(round % marks.len());
        if round % 2 == 1 {
            order.reverse();
        }
        for i in order {
            let m = &mut marks[i];
            linked_copy(&m.dir, &work);
            for _ in 0..COMMITS {
                // One row of four readings, at a time of its own (nothing overlaps).
                row += 1;
                let one = logs.join(format!("one_{row}.csv"));
                let t = date_of(versions + 10)
                    .and_hms_opt(0, 0, 0)
                    .unwrap()
                    .and_utc()
                    .timestamp()
                    + row as i64 * 60;
                std::fs::write(
                    &one,
                    format!("Time,HCSR04_001,HCSR04_002,HCSR04_003,HCSR04_004,ObjectClass\n{t},1000.0,1001.0,1002.0,1003.0,EMPTY\n"),
                )
                .unwrap();
                let (s, _, _) = timed(&mut ingest(&work, &one));
                m.commit_s.push(s);
                std::fs::remove_file(&one).unwrap();
            }
            let (s, _, out) =
                timed(florarch(&m.dir).args(["query", "--json", &day_query(date_of(m.ingests))]));
            let rows: serde_json::Value = serde_json::from_slice(&out).unwrap();
            assert_eq!(
                rows.as_array().unwrap().len(),
                data::GARDEN_SENSORS,
                "{rows}"
            );
            m.query_s.push(s);
            let (s, _, _) = timed(florarch(&m.dir).args(["log", "-n", "1"]));
            m.log_s.push(s);
        }
    }
    let _ = std::fs::remove_dir_all(&work);
    // Time travel after all the checkpoints: the readings of seeded random versions.
    let per_log = readings / versions;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut travelled = vec![];
    for _ in 0..TIME_TRAVEL_CHECKS {
        let n = rng.random_range(1..=versions);
        let v = (n as u64).to_string();
        let out = must(florarch(&archive).args([
            "query",
            "--json",
            "SELECT count(*) AS n FROM sensor_readings",
            "--as-of",
            &v,
        ]));
        let got: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(
            got[0]["n"].as_u64(),
            Some((n * per_log) as u64),
            "as of version {v}"
        );
        travelled.push(n);
    }
    must(florarch(&archive).arg("verify"));
    let show = |v: &[f64]| {
        let (m, lo, hi) = median_range(v.to_vec());
        format!("{m:.3} s ({lo:.3}–{hi:.3})")
    };
    println!("  side by side, {rounds} rounds ({COMMITS} commits each):");
    for m in &marks {
        println!(
            "  version {:>5}: 1-row commit {}, query of a day {}, log -n 1 {}, {} files ({} data files active)",
            m.version,
            show(&m.commit_s),
            show(&m.query_s),
            show(&m.log_s),
            m.files,
            m.active_files
        );
    }
    let med = |v: &[f64]| median_range(v.to_vec()).0;
    let (a, z) = (&marks[0], &marks[marks.len() - 1]);
    let ratio = serde_json::json!({
        "commit": med(&z.commit_s) / med(&a.commit_s),
        "query": med(&z.query_s) / med(&a.query_s),
        "log": med(&z.log_s) / med(&a.log_s),
        "files": z.files as f64 / a.files as f64,
        "active_files": z.active_files as f64 / a.active_files as f64,
    });
    println!(
        "  version {} against {}: {ratio} (goal ≤ 1.2×); time travel checked at versions {travelled:?}; verify clean",
        z.version, a.version
    );
    let figures = serde_json::json!({
        "versions": versions, "seed": seed, "rounds": rounds, "commits_per_round": COMMITS,
        "marks": marks.iter().map(|m| serde_json::json!({
            "version": m.version, "files": m.files, "active_files": m.active_files,
            "commit_s": median_range(m.commit_s.clone()), "query_s": median_range(m.query_s.clone()),
            "log_s": median_range(m.log_s.clone()),
        })).collect::<Vec<_>>(),
        "ratio": ratio, "time_travel_versions": travelled,
    });
    println!("{figures}");
    // One result per measure: the newest version (florarch) against the first kept (its
    // "peer": the same archive, young).
    let young = format!("version {}", a.version);
    for (measure, old, new, unit) in [
        ("1-row commit", &a.commit_s, &z.commit_s, "s"),
        ("query of the newest day", &a.query_s, &z.query_s, "s"),
        ("log -n 1", &a.log_s, &z.log_s, "s"),
    ] {
        BenchResult {
            bench: "history",
            measure: &format!("{measure} at version {} against {}", z.version, a.version),
            florarch: fig(median_range(new.clone()), unit),
            peer: Some((&young, fig(median_range(old.clone()), unit))),
            ratio: Some(med(new) / med(old)),
            goal: Some("old/young ≤ 1.2×"),
            met: Some(med(new) / med(old) <= 1.2),
            extra: serde_json::json!({"seed": seed, "rounds": rounds}),
        }
        .record();
    }
    BenchResult {
        bench: "history",
        measure: &format!("files at version {} against {}", z.version, a.version),
        florarch: fig((z.files as f64, z.files as f64, z.files as f64), "files"),
        peer: Some((
            &young,
            fig((a.files as f64, a.files as f64, a.files as f64), "files"),
        )),
        ratio: Some(z.files as f64 / a.files as f64),
        goal: Some("old/young ≤ 1.2× (cannot hold: a Delta commit file per version)"),
        met: Some(z.files as f64 / a.files as f64 <= 1.2),
        extra: serde_json::json!({"active_data_files": [a.active_files, z.active_files]}),
    }
    .record();
}

/// The data files of the newest version of the archive at `dir`, every table (its manifest).
fn active_files(dir: &Path) -> u64 {
    let out = must(florarch(dir).args(["manifest", "--format", "json"]));
    let manifest: serde_json::Value = serde_json::from_slice(&out).unwrap();
    manifest["tables"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["files"].as_array().unwrap().len() as u64)
        .sum()
}
