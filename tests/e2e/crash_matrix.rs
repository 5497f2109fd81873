//! The crash matrix: every writing command — ingest of each kind, `run`, `derive`, `compact`,
//! `repair`, `calibrate vmc`, `vmc evolve` — SIGKILLed at every durable write it makes. An uninterrupted run lists the
//! command's points (`FLORARCH_TEST_TRACE_POINTS`); then, from the same starting archive,
//! the command is paused at each point and killed there. Before the log entry the previous
//! version must read exactly as before; after it, the commit is whole; either way `verify`
//! passes and a rerun ends with the content of the uninterrupted run.

use crate::common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// What the archive holds, every table a command writes, in a comparable form (queried in
/// this process: a process per query made the matrix too slow for CI), and its log entries.
fn content_all(a: &Path) -> Vec<String> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let archive = florarch::archive::Archive::open(a).unwrap();
    let snapshot = archive.snapshot(&florarch::archive::AsOf::Head).unwrap();
    let mut out = Vec::new();
    for sql in [
        "SELECT site, timestep, count(*) AS n, sum(x) AS sx, sum(z) AS sz FROM points GROUP BY site, timestep ORDER BY site, timestep",
        "SELECT site, timestep, scan_index, points FROM scans ORDER BY site, timestep, scan_index",
        "SELECT sequence, frame, marker_count, force_n FROM marker_frames ORDER BY sequence, frame",
        "SELECT sequence, frame, marker_id, x_px, y_px FROM marker_points ORDER BY sequence, frame, marker_id",
        "SELECT plant, frame, count(*) AS n, sum(x_px) AS sx FROM stem_tracks GROUP BY plant, frame ORDER BY plant, frame",
        "SELECT count(*) AS n, sum(value) AS s FROM sensor_readings",
        "SELECT count(*) AS n FROM presence",
        "SELECT count(*) AS n, sum(sensors_present) AS s FROM occupancy",
        "SELECT sha256, status, rows FROM sources WHERE status <> 'rejected' ORDER BY sha256",
        "SELECT source_sha256, line, reason FROM quarantine ORDER BY source_sha256, line",
        "SELECT structure, count(*) AS n, sum(light) AS sl FROM growth_events GROUP BY structure ORDER BY structure",
        "SELECT objective, optimizer, run_index, seed, fitness, archive_version_read FROM calibration_runs ORDER BY objective, run_index",
        "SELECT resolution, count(*) AS n, sum(readings) AS r, max(bucket_start_ns) AS newest FROM sensor_rollups GROUP BY resolution ORDER BY resolution",
    ] {
        let df = rt.block_on(florarch::query::sql(&snapshot, sql)).unwrap();
        for i in 0..df.height() {
            let row: Vec<String> = df
                .columns()
                .iter()
                .map(|c| c.get(i).unwrap().to_string())
                .collect();
            out.push(row.join(","));
        }
    }
    out
}

/// The archive's log entries, as files (a version is visible once its entry exists).
fn log_entries(a: &Path) -> Vec<(String, String)> {
    let mut v: Vec<(String, String)> = std::fs::read_dir(a.join("_archive_log"))
        .unwrap()
        .map(|e| e.unwrap().path())
        // Entries only: `_head`, the newest-version hint, is written after an entry.
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .map(|p| {
            (
                p.display().to_string(),
                std::fs::read_to_string(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

/// `florarch verify`'s check, in this process.
fn verified(a: &Path) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let archive = florarch::archive::Archive::open(a).unwrap();
    let r = rt
        .block_on(florarch::archive::verify::verify(
            &archive,
            &florarch::archive::AsOf::Head,
        ))
        .unwrap();
    assert!(r.problems.is_empty(), "{}: {:?}", a.display(), r.problems);
}

fn florarch(archive: &Path, args: &[String]) -> Command {
    let mut c = Command::new(bin());
    c.arg("--archive")
        .arg(archive)
        .args(args)
        .env_remove("FLORARCH_TEST_PAUSE_AT")
        .env_remove("FLORARCH_ARCHIVE");
    c
}

/// `--archive ARCHIVE` and then `args`.
fn with_archive(archive: &Path, args: &[String]) -> Vec<std::ffi::OsString> {
    let mut v: Vec<std::ffi::OsString> = vec!["--archive".into(), archive.into()];
    v.extend(args.iter().map(std::ffi::OsString::from));
    v
}

fn refs(v: &[std::ffi::OsString]) -> Vec<&std::ffi::OsStr> {
    v.iter().map(|a| a.as_os_str()).collect()
}

fn run(archive: &Path, args: &[String]) -> Output {
    florarch(archive, args).output().unwrap()
}

/// One writing command and the archive it starts from.
struct Case {
    name: &'static str,
    args: Vec<String>,
    /// Builds the starting archive in the given folder.
    setup: Box<dyn Fn(&Path)>,
}

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

fn path(p: &Path) -> String {
    p.display().to_string()
}

fn sensors(files: &[PathBuf]) -> Vec<String> {
    let mut a = s(&["ingest", "sensors"]);
    a.extend(files.iter().map(|f| path(f)));
    a.extend(s(&["--kind", "ultrasonic", "--device", "pi"]));
    a
}

fn cases(work: &Path) -> Vec<Case> {
    let logs = fixture_logs();
    let loadtest = work.join("braid-a");
    copy_dir(&fixture("loadtests/braid-a"), &loadtest);
    let ivy = work.join("ivy");
    copy_dir(&fixture("stems/ivy"), &ivy);
    let pipeline = work.join("nightly.toml");
    std::fs::write(
        &pipeline,
        format!(
            "[[source]]\nname = \"garden\"\nreader = \"sensors\"\nglob = \"{}/*.csv\"\nkind = \"ultrasonic\"\ndevice = \"pi\"\n\n[[derive]]\nname = \"occupancy\"\nbaseline_label = \"EMPTY\"\nwindow_seconds = 60\n",
            fixture("sensors/hcsr04").display()
        ),
    )
    .unwrap();
    let init = |a: &Path| {
        ok(a, &["init"], 0);
    };
    let (first, second) = (logs[0].clone(), logs[1].clone());
    vec![
        Case {
            name: "ingest sensors",
            args: sensors(&logs[..2]),
            setup: Box::new(init),
        },
        Case {
            name: "ingest e57",
            args: vec![
                "ingest".into(),
                "e57".into(),
                path(&fixture("scans/bonsai/t00/bonsai_t00.e57")),
                "--site".into(),
                "bonsai".into(),
                "--timestep".into(),
                "0".into(),
            ],
            setup: Box::new(init),
        },
        Case {
            name: "ingest las",
            args: vec![
                "ingest".into(),
                "las".into(),
                path(&fixture("scans/bonsai/t03/bonsai_t03.las")),
                "--site".into(),
                "bonsai".into(),
                "--timestep".into(),
                "3".into(),
            ],
            setup: Box::new(init),
        },
        Case {
            name: "ingest markers",
            args: vec![
                "ingest".into(),
                "markers".into(),
                path(&loadtest),
                "--sequence".into(),
                "braid-a".into(),
                "--force-log".into(),
                path(&loadtest.join("force.csv")),
                "--fps".into(),
                "2".into(),
                "--start-offset".into(),
                "0.5".into(),
            ],
            setup: Box::new(init),
        },
        Case {
            name: "ingest stems",
            args: vec![
                "ingest".into(),
                "stems".into(),
                path(&ivy),
                "--plant".into(),
                "ivy".into(),
                "--baseline".into(),
                path(&ivy.join("background.png")),
            ],
            setup: Box::new(init),
        },
        Case {
            name: "run",
            args: vec!["run".into(), path(&pipeline)],
            setup: Box::new(init),
        },
        Case {
            name: "derive",
            args: s(&["derive", "occupancy", "--baseline-label", "EMPTY"]),
            setup: Box::new(move |a: &Path| {
                ok(a, &["init"], 0);
                ingest(a, std::slice::from_ref(&first));
            }),
        },
        // A new day's rollups: appended without loading sensor_rollups (`archive::unloaded`).
        Case {
            name: "derive rollups",
            args: s(&["derive", "rollups"]),
            setup: Box::new({
                let logs = logs.clone();
                move |a: &Path| {
                    ok(a, &["init"], 0);
                    ingest(a, &logs[..1]);
                    ok(a, &["derive", "rollups"], 0);
                    ingest(a, &logs[1..2]);
                }
            }),
        },
        Case {
            name: "compact",
            args: s(&["compact"]),
            setup: Box::new({
                let logs = logs.clone();
                move |a: &Path| {
                    ok(a, &["init"], 0);
                    for f in &logs {
                        ingest(a, std::slice::from_ref(f));
                    }
                }
            }),
        },
        Case {
            name: "ingest growth",
            args: vec![
                "ingest".into(),
                "growth".into(),
                path(&fixture("growth/tower.jsonl")),
            ],
            setup: Box::new(init),
        },
        Case {
            name: "calibrate vmc",
            args: s(&[
                "calibrate",
                "vmc",
                "--structure",
                "tower",
                "--runs",
                "2",
                "--generations",
                "3",
                "--population",
                "4",
            ]),
            setup: Box::new(|a: &Path| {
                ok(a, &["init"], 0);
                ok(
                    a,
                    &["ingest", "growth", &path(&fixture("growth/tower.jsonl"))],
                    0,
                );
            }),
        },
        Case {
            name: "calibrate braid",
            // The fixture's load test stretches the braid; fitted as a bend from its lightest
            // frame it still exercises the command's commit.
            args: s(&[
                "calibrate",
                "braid",
                "--sequence",
                "braid-a",
                "--unloaded-n",
                "6",
                "--pull-angle-deg",
                "90",
            ]),
            setup: Box::new(|a: &Path| {
                ok(a, &["init"], 0);
                let dir = fixture("loadtests/braid-a");
                let force = path(&dir.join("force.csv"));
                let args = [
                    "ingest",
                    "markers",
                    &path(&dir),
                    "--sequence",
                    "braid-a",
                    "--force-log",
                    &force,
                    "--fps",
                    "2",
                    "--start-offset",
                    "0.5",
                    "--mm-per-px",
                    "0.25",
                ];
                ok(a, &args, 0);
            }),
        },
        Case {
            name: "vmc evolve",
            args: s(&[
                "vmc",
                "evolve",
                "--objective",
                "bushy",
                "--runs",
                "2",
                "--generations",
                "2",
                "--population",
                "4",
                "--evaluations",
                "1",
            ]),
            setup: Box::new(init),
        },
        Case {
            name: "repair",
            args: s(&["repair"]),
            // A writer killed before its log entry left table versions to restore.
            setup: Box::new(move |a: &Path| {
                ok(a, &["init"], 0);
                ingest(a, std::slice::from_ref(&second));
                let args = with_archive(a, &sensors(&logs[2..]));
                killed_at(&refs(&args), "before-log", &a.with_extension("paused"));
            }),
        },
    ]
}

/// Kills each of the commands `names` at each of its points.
fn matrix(names: &[&str]) {
    let d = tempfile::tempdir().unwrap();
    let mut kills = 0;
    let mut summary = Vec::new();
    for case in cases(d.path())
        .into_iter()
        .filter(|c| names.contains(&c.name))
    {
        let dir = d.path().join(case.name.replace(' ', "-"));
        let start = dir.join("start");
        (case.setup)(&start);
        let before = content_all(&start);
        let log_before = log_entries(&start);
        // The uninterrupted run, and the points it passes.
        let reference = dir.join("reference");
        copy_dir(&start, &reference);
        let trace = dir.join("points.txt");
        let o = florarch(&reference, &case.args)
            .env("FLORARCH_TEST_TRACE_POINTS", &trace)
            .output()
            .unwrap();
        let want_code = code(&o);
        assert!(want_code <= 1, "{}: {}", case.name, stderr(&o));
        let want = content_all(&reference);
        // Compact and repair change files, not content: every command commits a version.
        assert_eq!(
            log_entries(&reference).len(),
            log_before.len() + 1,
            "{}: one version committed",
            case.name
        );
        // Each point once, where the command first passes it (a pause stops it there).
        let mut points: Vec<String> = Vec::new();
        for p in std::fs::read_to_string(&trace).unwrap_or_default().lines() {
            if !points.iter().any(|q| q == p) {
                points.push(p.to_string());
            }
        }
        assert!(
            points.iter().any(|p| p == "before-log") && points.len() >= 4,
            "{}: {points:?}",
            case.name
        );
        // The default tier kills each command just before and just after its log entry; the
        // stress tier at every point it passes.
        if !stress() {
            points.retain(|p| p == "before-log" || p == "after-log");
            assert_eq!(points.len(), 2, "{}: {points:?}", case.name);
        }
        for point in &points {
            let a = dir.join(format!("killed-{}", point.replace(':', "-")));
            copy_dir(&start, &a);
            let marker = dir.join(format!("{}.paused", point.replace(':', "-")));
            killed_at(&refs(&with_archive(&a, &case.args)), point, &marker);
            kills += 1;
            let what = format!("{} killed at {point}", case.name);
            if point == "after-log" {
                assert_same(
                    &content_all(&a),
                    &want,
                    &format!("{what}: the commit is whole"),
                );
            } else {
                assert_same(
                    &content_all(&a),
                    &before,
                    &format!("{what}: the previous version"),
                );
                assert_eq!(log_entries(&a).len(), log_before.len(), "{what}");
            }
            verified(&a);
            // A calibration or an evolution adds a result each time it runs: once its commit
            // stands, a rerun adds another, by design.
            let appends = matches!(
                case.name,
                "calibrate vmc" | "calibrate braid" | "vmc evolve"
            );
            if appends && point == "after-log" {
                std::fs::remove_dir_all(&a).unwrap();
                continue;
            }
            let again = run(&a, &case.args);
            assert!(code(&again) <= 1, "{what}: the rerun: {}", stderr(&again));
            assert_same(&content_all(&a), &want, &format!("{what}: after the rerun"));
            verified(&a);
            std::fs::remove_dir_all(&a).unwrap();
        }
        summary.push(format!("{} ({} points)", case.name, points.len()));
    }
    assert_eq!(summary.len(), names.len(), "every command named has a case");
    eprintln!("crash matrix: {kills} kills: {}", summary.join(", "));
}

#[test]
fn every_ingest_killed_at_every_durable_write_is_invisible_or_whole() {
    matrix(&[
        "ingest sensors",
        "ingest e57",
        "ingest las",
        "ingest markers",
        "ingest stems",
    ]);
}

#[test]
fn run_and_derive_killed_at_every_durable_write_are_invisible_or_whole() {
    matrix(&["run", "derive", "derive rollups"]);
}

#[test]
fn growth_logs_calibration_and_evolution_killed_at_every_durable_write_are_invisible_or_whole() {
    matrix(&[
        "ingest growth",
        "calibrate vmc",
        "calibrate braid",
        "vmc evolve",
    ]);
}

#[test]
fn compact_and_repair_killed_at_every_durable_write_are_invisible_or_whole() {
    matrix(&["compact", "repair"]);
}
