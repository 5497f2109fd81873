//! A year of nightly runs on one archive (issue 14): 365 runs of one pipeline, each over a
//! day of sensor logs (an HC-SR04 garden log, a tower robot's photoresistors), with a weekly
//! LAS scan timestep of a growing poplar and a monthly load test (frames and force log), all
//! generated seeded (FLORARCH_SOAK_SEED) into a drop folder. The pipeline moves what the
//! archive holds out of it once committed (`move_archived_to = "../archived"`, as a lab's
//! nightly job is set up); `FLORARCH_SOAK_KEEP=1` keeps every night's files there instead,
//! so that every run stats a year of files.
//! Faults: on day 100 the run is SIGKILLed after its first table commit (the next night repairs
//! it); on day 200 the tower log is garbage (rejected every night until the operator puts the
//! good file back on day 207); on day 300 the garden's 300 logs are copied beside the garden
//! folder (from where the moves took them, as a restore would, and the drop folder).
//!
//! Per run: the run's wall time (file to committed version, as cron sees it), its peak RSS,
//! and the wall time of a fixed query (last week's readings per kind), each as its own process.
//! At the end the archive's counts are checked against the generator's tally, `verify` must
//! pass, and the curve goes to soak.csv and soak.png beside the archive. The goal: the last
//! runs cost at most 1.2× the tenth. The curve gives medians over runs 6–15 and the last ten
//! of the days with sensor logs only (weekly and monthly inputs make their days heavier);
//! the ratio judged is measured side by side (`replay`): those same nights, kept as they
//! were before they ran, replayed afterwards in alternating rounds.
//!
//!     cargo bench --features test-hooks --bench soak   # FLORARCH_SOAK_DAYS=365, FLORARCH_SOAK_DIR=/tmp/...

use chrono::{Datelike, Duration, NaiveDate};
use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "../common/mod.rs"]
mod common;
mod data;
mod plot;
mod replay;
mod scale;
use common::*;

const KILLED_DAY: usize = 100;
const CORRUPT_DAY: usize = 200;
const FIXED_DAY: usize = 207;
const COPY_DAY: usize = 300;
/// The young window of the curve and of the replay (light nights only).
const YOUNG: std::ops::RangeInclusive<usize> = 6..=15;

const PIPELINE: &str = r#"# The soak's nightly job (benches/soak).
archive = "../archive"
settle_seconds = 0

[[source]]
name = "garden"
reader = "sensors"
glob = "sensors/garden*/*.csv"
kind = "ultrasonic"
device = "garden-pi"

[[source]]
name = "tower"
reader = "sensors"
glob = "sensors/tower/*.csv"
kind = "photoresistor"
device = "tower-robot"
adc_bits = 12

[[source]]
name = "poplar"
reader = "las"
glob = "scans/{site}/t{timestep}/*.las"

[[source]]
name = "load-tests"
reader = "markers"
glob = "loadtests/{sequence}/"
force_log = "force.csv"
fps = 2
start_offset_s = 0.5
mm_per_px = 0.25

# After a new scan timestep: the poplar's growth history (the report's growth section).
[[derive]]
name = "growth"
site = "poplar"
voxel = 0.02
cell = 0.1

# After new or late sensor logs: their hourly and daily rollups (the report's year).
[[derive]]
name = "rollups"
"#;

/// The derivation of the nightly pipeline, left out of `PLAIN` (the rollups' share of a
/// night is the two replayed side by side).
const ROLLUPS: &str = "\n# After new or late sensor logs: their hourly and daily rollups (the report's year).\n[[derive]]\nname = \"rollups\"\n";
const PLAIN: &str = "nightly-plain.toml";

/// What the generator wrote and what the archive must hold at the end.
#[derive(Default, Debug)]
struct Tally {
    readings: usize,
    points: usize,
    markers: usize,
    files: usize,
}

/// One night's figures.
struct Night {
    day: usize,
    run_s: f64,
    rss_mib: f64,
    query_s: f64,
    /// The rollups' own seconds inside the run (its `derived` report).
    rollups_s: f64,
    heavy: bool,
    statuses: String,
}

fn florarch() -> Command {
    Command::new(env!("CARGO_BIN_EXE_florarch"))
}

/// A command on the archive that must succeed: its stdout.
fn on_archive(archive: &Path, args: &[&str]) -> Vec<u8> {
    must(florarch().arg("--archive").arg(archive).args(args))
}

fn query(archive: &Path, sql: &str) -> serde_json::Value {
    serde_json::from_slice(&on_archive(archive, &["query", "--json", sql])).unwrap()
}

fn count(archive: &Path, sql: &str) -> usize {
    let rows = query(archive, sql);
    let row = &rows.as_array().expect("rows")[0];
    row.as_object()
        .unwrap()
        .values()
        .next()
        .unwrap()
        .as_u64()
        .unwrap() as usize
}

/// Runs the night's pipeline killed after its first table commit; the next night repairs.
fn killed_run(pipeline: &Path, root: &Path) {
    let paused = root.join("paused");
    let mut child = florarch()
        .arg("run")
        .arg(pipeline)
        .env("FLORARCH_TEST_PAUSE_AT", "after-commit:sensor_readings")
        .env("FLORARCH_TEST_PAUSE_FILE", &paused)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    while !paused.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run to kill ended before its pause point"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    std::fs::remove_file(paused).unwrap();
}

fn copy_dir(from: &Path, to: &Path) -> usize {
    std::fs::create_dir_all(to).unwrap();
    let mut n = 0;
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, to.join(p.file_name().unwrap())).unwrap();
        n += 1;
    }
    n
}

fn median(v: impl Iterator<Item = f64>) -> f64 {
    median_range(v.collect()).0
}

fn main() {
    let days: usize = env_or("FLORARCH_SOAK_DAYS", 365);
    let seed: u64 = env_or("FLORARCH_SOAK_SEED", 2027);
    let root = PathBuf::from(std::env::var("FLORARCH_SOAK_DIR").unwrap_or_else(|_| {
        std::env::temp_dir()
            .join("florarch-bench-soak")
            .display()
            .to_string()
    }));
    let _ = std::fs::remove_dir_all(&root);
    // The drop folder is a link, for the replay of a young night (see `replay`).
    let (drop_dir, drop, archive) = (root.join("drop.d"), root.join("drop"), root.join("archive"));
    std::fs::create_dir_all(&drop_dir).unwrap();
    std::os::unix::fs::symlink(&drop_dir, &drop).unwrap();
    for d in [
        "sensors/garden",
        "sensors/tower",
        "scans/poplar",
        "loadtests",
    ] {
        std::fs::create_dir_all(drop.join(d)).unwrap();
    }
    let pipeline = drop.join("nightly.toml");
    let keep_files = std::env::var("FLORARCH_SOAK_KEEP").is_ok_and(|v| v == "1");
    let text = match keep_files {
        true => PIPELINE.to_string(),
        false => PIPELINE.replace(
            "settle_seconds = 0\n",
            "settle_seconds = 0\nmove_archived_to = \"../archived\"\n",
        ),
    };
    assert!(text.contains(ROLLUPS), "the pipeline names its rollups");
    std::fs::write(drop.join(PLAIN), text.replace(ROLLUPS, "")).unwrap();
    std::fs::write(&pipeline, text).unwrap();
    let first = NaiveDate::from_ymd_opt(2027, 1, 1).unwrap();
    let last_week = |date: NaiveDate| {
        let ns =
            |d: NaiveDate| d.and_hms_opt(0, 0, 0).unwrap().and_utc().timestamp() * 1_000_000_000;
        format!(
            "SELECT kind, count(*) AS n, avg(value) AS mean FROM sensor_readings \
             WHERE ts_ns >= {} AND ts_ns < {} GROUP BY kind ORDER BY kind",
            ns(date - Duration::days(6)),
            ns(date + Duration::days(1))
        )
    };
    let mut tally = Tally::default();
    let mut nights = vec![];
    let mut good_tower = None;
    let mut kept: [Vec<replay::Kept>; 2] = [vec![], vec![]];
    println!(
        "soak: {days} nightly runs, seed {seed}, in {}; the drop folder {}",
        root.display(),
        match keep_files {
            true => "keeps every file (FLORARCH_SOAK_KEEP=1)",
            false => "moves what is archived to ../archived",
        }
    );
    for day in 1..=days {
        let date = first + Duration::days(day as i64 - 1);
        let stamp = date.format("%Y%m%d");
        tally.readings += data::garden_log(
            &drop.join(format!("sensors/garden/garden_{stamp}.csv")),
            seed,
            day,
            date,
        );
        let tower = drop.join(format!("sensors/tower/tower_{stamp}.csv"));
        tally.readings += data::tower_log(&tower, seed, day, date);
        tally.files += 2;
        let mut heavy = false;
        if day % 7 == 0 {
            let dir = drop.join(format!("scans/poplar/t{:03}", day / 7));
            std::fs::create_dir_all(&dir).unwrap();
            tally.points += data::scan(&dir.join("poplar.las"), seed, day / 7);
            tally.files += 1;
            heavy = true;
        }
        if date.day() == 15 {
            tally.markers += data::load_test(
                &drop.join(format!("loadtests/braid-{:02}", date.month())),
                seed,
                day,
            );
            tally.files += data::FRAMES + 1;
            heavy = true;
        }
        if day == CORRUPT_DAY {
            let good = std::fs::read(&tower).unwrap();
            let junk: Vec<u8> = (0..good.len()).map(|i| (i * 7919 % 251) as u8).collect();
            std::fs::write(&tower, junk).unwrap();
            good_tower = Some((tower.clone(), good));
        }
        if day == FIXED_DAY {
            let (path, good) = good_tower.take().unwrap();
            std::fs::write(path, good).unwrap();
        }
        if day == COPY_DAY {
            // The garden's logs so far copied whole beside them: from the drop folder, and
            // (when archived files move out) from where they went, as a restore would.
            let backup = drop.join("sensors/garden-backup");
            let mut copied = copy_dir(&drop.join("sensors/garden"), &backup);
            if !keep_files {
                copied += copy_dir(&root.join("archived/sensors/garden"), &backup);
            }
            assert_eq!(copied, COPY_DAY, "the garden's logs so far");
        }
        // The nights of the two windows, kept for the replay; not those whose drop files the
        // fault days rewrite in place (the kept folders are hard links).
        let old_window = days.saturating_sub(9).max(YOUNG.end() + 1)..=days;
        let faulty = (CORRUPT_DAY..=FIXED_DAY).contains(&day) || day == KILLED_DAY;
        if !heavy && !faulty && (YOUNG.contains(&day) || old_window.contains(&day)) {
            let night = replay::keep(&root, day, &drop_dir, &archive, last_week(date));
            kept[usize::from(old_window.contains(&day))].push(night);
        }
        if day == KILLED_DAY {
            killed_run(&pipeline, &root);
            nights.push(Night {
                day,
                run_s: f64::NAN,
                rss_mib: f64::NAN,
                query_s: f64::NAN,
                rollups_s: f64::NAN,
                heavy,
                statuses: "killed".into(),
            });
            continue;
        }
        let (run_s, rss_mib, out) = timed(florarch().arg("run").arg(&pipeline).arg("--json"));
        let report: serde_json::Value = serde_json::from_slice(&out).unwrap();
        let mut statuses = std::collections::BTreeMap::<String, usize>::new();
        for s in report["sources"].as_array().unwrap() {
            *statuses
                .entry(s["status"].as_str().unwrap().to_string())
                .or_default() += 1;
        }
        let statuses = statuses
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ");
        let rollups_s = report["derived"]
            .as_array()
            .unwrap()
            .iter()
            .find(|d| d["derivation"] == "rollups")
            .map_or(f64::NAN, |d| d["seconds"].as_f64().unwrap());
        let (query_s, _, _) = timed(florarch().arg("--archive").arg(&archive).args([
            "query",
            "--json",
            &last_week(date),
        ]));
        if day <= 3
            || day % 30 == 0
            || [KILLED_DAY + 1, CORRUPT_DAY, FIXED_DAY, COPY_DAY].contains(&day)
        {
            println!("  day {day:>3} {date}: run {run_s:.2} s, {rss_mib:.0} MiB, query {query_s:.2} s  [{statuses}]");
        }
        nights.push(Night {
            day,
            run_s,
            rss_mib,
            query_s,
            rollups_s,
            heavy,
            statuses,
        });
    }
    // Nothing lost: the archive against the generator's tally.
    let held = Tally {
        readings: count(&archive, "SELECT count(*) AS n FROM sensor_readings"),
        points: count(&archive, "SELECT count(*) AS n FROM points"),
        markers: count(&archive, "SELECT count(*) AS n FROM marker_points"),
        files: count(
            &archive,
            "SELECT count(DISTINCT path) AS n FROM sources WHERE status IN ('ingested', 'empty')",
        ),
    };
    println!("  tally  {tally:?}\n  archive {held:?}");
    if days >= COPY_DAY {
        // The copied folder is recorded once, path by path, and then left alone.
        let copies = count(
            &archive,
            "SELECT count(*) AS n FROM sources WHERE status = 'copy'",
        );
        assert_eq!(
            copies, COPY_DAY,
            "one copy row per file of the copied folder"
        );
    }
    on_archive(&archive, &["verify"]);
    assert_eq!(
        (held.readings, held.points, held.markers, held.files),
        (tally.readings, tally.points, tally.markers, tally.files),
        "the archive holds what was generated"
    );
    // The curve.
    let mut csv = String::from("day,run_s,peak_rss_mib,query_s,rollups_s,heavy,statuses\n");
    for n in &nights {
        csv += &format!(
            "{},{:.4},{:.1},{:.4},{:.4},{},\"{}\"\n",
            n.day, n.run_s, n.rss_mib, n.query_s, n.rollups_s, n.heavy, n.statuses
        );
    }
    std::fs::write(root.join("soak.csv"), csv).unwrap();
    plot::curve(
        &root.join("soak.png"),
        &nights
            .iter()
            .map(|n| (n.day, n.run_s, n.query_s, n.rss_mib))
            .collect::<Vec<_>>(),
    );
    let light = |lo: usize, hi: usize| {
        nights
            .iter()
            .filter(move |n| !n.heavy && n.run_s.is_finite() && (lo..=hi).contains(&n.day))
    };
    let (lo, hi) = (*YOUNG.start(), *YOUNG.end());
    let tenth = (
        median(light(lo, hi).map(|n| n.run_s)),
        median(light(lo, hi).map(|n| n.query_s)),
        median(light(lo, hi).map(|n| n.rss_mib)),
    );
    let end = (
        median(light(days - 9, days).map(|n| n.run_s)),
        median(light(days - 9, days).map(|n| n.query_s)),
        median(light(days - 9, days).map(|n| n.rss_mib)),
    );
    println!(
        "  runs 6–15: run {:.3} s, query {:.3} s, {:.0} MiB; the last ten: run {:.3} s ({:.2}×), query {:.3} s ({:.2}×), {:.0} MiB (goal ≤ 1.2×)",
        tenth.0, tenth.1, tenth.2, end.0, end.0 / tenth.0, end.1, end.1 / tenth.1, end.2
    );
    println!("  soak.csv and soak.png in {}", root.display());
    let mut figures = serde_json::json!({"days": days, "seed": seed, "tally_readings": tally.readings, "tally_points": tally.points,
        "tally_markers": tally.markers, "run_s_tenth": tenth.0, "run_s_last": end.0, "run_ratio": end.0 / tenth.0,
        "query_s_tenth": tenth.1, "query_s_last": end.1, "query_ratio": end.1 / tenth.1,
        "rss_mib_tenth": tenth.2, "rss_mib_last": end.2});
    if kept.iter().all(|k| !k.is_empty()) {
        let rounds = env_or("FLORARCH_SOAK_ROUNDS", 3);
        let [y, o] = replay::alternate(
            &root,
            &drop,
            &drop_dir,
            Path::new(env!("CARGO_BIN_EXE_florarch")),
            [(&kept[0], "nightly.toml"), (&kept[1], "nightly.toml")],
            rounds,
        );
        let show = |(m, lo, hi): (f64, f64, f64)| format!("{m:.3} s ({lo:.3}–{hi:.3})");
        let days_of = |k: &[replay::Kept]| format!("{}–{}", k[0].day, k[k.len() - 1].day);
        println!(
            "  replayed side by side ({rounds} rounds, {} and {} runs): nights {} run {}, nights {} run {} ({:.2}×); query {} vs {} ({:.2}×); peak RSS {:.0} vs {:.0} MiB ({:.2}×) (goal ≤ 1.2×)",
            y.runs, o.runs, days_of(&kept[0]), show(y.run_s), days_of(&kept[1]), show(o.run_s), o.run_s.0 / y.run_s.0,
            show(y.query_s), show(o.query_s), o.query_s.0 / y.query_s.0, y.rss_mib.0, o.rss_mib.0, o.rss_mib.0 / y.rss_mib.0
        );
        figures["replay_rounds"] = serde_json::json!(rounds);
        figures["replay_run_s"] = serde_json::json!([y.run_s, o.run_s]);
        figures["replay_run_ratio"] = serde_json::json!(o.run_s.0 / y.run_s.0);
        figures["replay_query_s"] = serde_json::json!([y.query_s, o.query_s]);
        figures["replay_query_ratio"] = serde_json::json!(o.query_s.0 / y.query_s.0);
        figures["replay_rss_mib"] = serde_json::json!([y.rss_mib, o.rss_mib]);
        figures["replay_rss_ratio"] = serde_json::json!(o.rss_mib.0 / y.rss_mib.0);
        let old_days = kept[1].iter().map(|k| k.day).collect::<Vec<_>>();
        let in_run = nights
            .iter()
            .filter(|n| old_days.contains(&n.day))
            .map(|n| n.rollups_s / n.run_s)
            .collect();
        let share = scale::rollups_share(
            &root,
            &drop,
            &drop_dir,
            Path::new(env!("CARGO_BIN_EXE_florarch")),
            &kept[1],
            [PLAIN, "nightly.toml"],
            env_or("FLORARCH_SOAK_ROLLUP_ROUNDS", 8),
            in_run,
        );
        figures["rollups"] = share;
        let young = format!("nights {}", days_of(&kept[0]));
        for (measure, a, b, unit) in [
            ("a night's run", y.run_s, o.run_s, "s"),
            ("the fixed query", y.query_s, o.query_s, "s"),
            ("a night's peak RSS", y.rss_mib, o.rss_mib, "MiB"),
        ] {
            BenchResult {
                bench: "soak",
                measure: &format!(
                    "{measure}, nights {} against {}, replayed",
                    days_of(&kept[1]),
                    young
                ),
                florarch: fig(b, unit),
                peer: Some((&young, fig(a, unit))),
                ratio: Some(b.0 / a.0),
                goal: Some("old/young ≤ 1.2×"),
                met: Some(b.0 / a.0 <= 1.2),
                extra: serde_json::json!({"rounds": rounds, "days": figures["days"]}),
            }
            .record();
        }
    }
    figures["report"] = scale::report(
        &root,
        &archive,
        Path::new(env!("CARGO_BIN_EXE_florarch")),
        env_or("FLORARCH_SOAK_REPORT_ROUNDS", 5),
    );
    println!("{figures}");
}
