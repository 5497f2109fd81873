//! `florarch run` over drop folders, as a nightly job uses it.

use crate::common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// A drop folder holding copies of the fixtures, and a pipeline over it.
fn setup(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let drop = dir.join("drop");
    std::fs::create_dir_all(&drop).unwrap();
    for f in fixture_logs() {
        std::fs::copy(&f, drop.join(f.file_name().unwrap())).unwrap();
    }
    let archive = dir.join("archive");
    let pipeline = dir.join("nightly.toml");
    std::fs::write(
        &pipeline,
        format!(
            "archive = \"archive\"\n\n[[source]]\nname = \"garden\"\nreader = \"sensors\"\nglob = \"{}/*.csv\"\nkind = \"ultrasonic\"\ndevice = \"pi\"\n",
            drop.display()
        ),
    )
    .unwrap();
    (drop, archive, pipeline)
}

fn run(pipeline: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(bin())
        .arg("run")
        .arg(pipeline)
        .args(extra)
        .env_remove("FLORARCH_TEST_PAUSE_AT")
        .env_remove("FLORARCH_ARCHIVE")
        .output()
        .unwrap()
}

fn st(v: &[(&str, &str)]) -> Vec<(String, String)> {
    v.iter()
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect()
}

#[test]
fn nightly_runs_ingest_only_what_is_new_and_retry_failures() {
    let d = tempfile::tempdir().unwrap();
    let (drop, archive, pipeline) = setup(d.path());
    // First run: the archive is created and every fixture ingested.
    let o = run(&pipeline, &["--json"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o)); // fixtures hold quarantined lines
    let r = report(&o);
    assert_eq!(
        statuses(&r),
        st(&[
            ("garden_20161107.csv", "ingested"),
            ("garden_20161108.csv", "ingested"),
            ("garden_20161109_crashed.csv", "empty")
        ])
    );
    assert_eq!(r["archive_version"].as_u64(), Some(1));
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", None),
        1076.0
    );
    // Second run: a no-op without reading a file.
    let log = ok(&archive, &["log", "--json"], 0);
    let o = run(&pipeline, &["--json"]);
    assert_eq!(code(&o), 0);
    let r = report(&o);
    assert!(statuses(&r).iter().all(|(_, s)| s == "unchanged"), "{r}");
    assert!(r["archive_version"].is_null());
    assert_eq!(ok(&archive, &["log", "--json"], 0), log);
    // A new file is the only thing the next run ingests; a corrupt one is rejected with its
    // reason in the report and in quarantine, the rest committed.
    let mut new_log = std::fs::read_to_string(&fixture_logs()[0]).unwrap();
    new_log = new_log.replace("14785", "14790");
    std::fs::write(drop.join("garden_20161113.csv"), new_log).unwrap();
    std::fs::write(
        drop.join("garden_20161114.csv"),
        b"\x00\x01PK\x03\x04 zip, not a log\n",
    )
    .unwrap();
    let o = run(&pipeline, &["--json"]);
    assert_eq!(code(&o), 1);
    let r = report(&o);
    let s = statuses(&r);
    assert_eq!(
        s.iter().filter(|(_, x)| x == "unchanged").count(),
        3,
        "{s:?}"
    );
    assert!(
        s.contains(&("garden_20161113.csv".into(), "ingested".into())),
        "{s:?}"
    );
    assert!(
        s.contains(&("garden_20161114.csv".into(), "rejected".into())),
        "{s:?}"
    );
    let rejected = r["sources"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["status"] == "rejected")
        .unwrap();
    assert!(
        rejected["error"]
            .as_str()
            .unwrap()
            .contains("garden_20161114.csv"),
        "{rejected}"
    );
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", None),
        1076.0 + 480.0
    );
    let q = query_csv(
        &archive,
        "SELECT source_path, reason FROM quarantine WHERE reason LIKE 'file rejected%'",
        None,
    );
    assert_eq!(q.len(), 2, "{q:?}");
    assert!(
        q[1].contains("garden_20161114.csv") && q[1].contains("ultrasonic log"),
        "{q:?}"
    );
    // The report is stored in runs.
    let runs = query_csv(&archive, "SELECT pipeline, report_json FROM runs WHERE report_json IS NOT NULL ORDER BY archive_version_written", None);
    assert_eq!(runs.len(), 3, "{runs:?}");
    assert!(runs[2].contains("garden_20161114.csv") && runs[2].contains("rejected"));
    // The failed file is tried again next run; the others are not read.
    let o = run(&pipeline, &["--json"]);
    assert_eq!(code(&o), 1);
    let s = statuses(&report(&o));
    assert_eq!(
        s.iter().filter(|(_, x)| x == "unchanged").count(),
        4,
        "{s:?}"
    );
    assert!(s.contains(&("garden_20161114.csv".into(), "rejected".into())));
}

#[test]
fn files_still_being_written_wait_for_the_next_run() {
    let d = tempfile::tempdir().unwrap();
    let (_drop, archive, pipeline) = setup(d.path());
    let o = run(&pipeline, &["--settle", "3600", "--json"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let r = report(&o);
    assert!(statuses(&r).iter().all(|(_, s)| s == "unsettled"), "{r}");
    assert!(r["archive_version"].is_null());
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", None),
        0.0
    );
    let o = run(&pipeline, &["--settle", "0", "--json"]);
    assert_eq!(code(&o), 1);
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", None),
        1076.0
    );
}

#[test]
fn dry_run_says_what_would_happen_and_changes_nothing() {
    let d = tempfile::tempdir().unwrap();
    let (drop, archive, pipeline) = setup(d.path());
    ok(&archive, &["init"], 0);
    let o = run(&pipeline, &["--dry-run", "--json"]);
    assert_eq!(code(&o), 0);
    assert!(statuses(&report(&o)).iter().all(|(_, s)| s == "new"));
    assert_eq!(scalar(&archive, "SELECT count(*) FROM sources", None), 0.0);
    run(&pipeline, &[]);
    let f = drop.join("garden_20161107.csv");
    let mut text = std::fs::read_to_string(&f).unwrap();
    text.push_str("1478600000,1,2,3,4,EMPTY\n");
    std::fs::write(&f, text).unwrap();
    let s = statuses(&report(&run(&pipeline, &["--dry-run", "--json"])));
    assert_eq!(s[0], ("garden_20161107.csv".into(), "changed".into()));
    assert_eq!(s[1].1, "unchanged");
}

#[test]
fn bad_pipeline_files_are_refused_with_their_line() {
    let d = tempfile::tempdir().unwrap();
    let (_drop, _archive, pipeline) = setup(d.path());
    let text = std::fs::read_to_string(&pipeline).unwrap();
    std::fs::write(
        &pipeline,
        text.replace("device = \"pi\"", "device = \"pi\"\ncolour = 3"),
    )
    .unwrap();
    let o = run(&pipeline, &[]);
    assert_eq!(code(&o), 2);
    assert!(
        stderr(&o).contains("nightly.toml:9") && stderr(&o).contains("colour"),
        "{}",
        stderr(&o)
    );
    std::fs::write(&pipeline, text.replace("/*.csv", "/missing/*.csv")).unwrap();
    let o = run(&pipeline, &[]);
    assert!(
        code(&o) == 2
            && stderr(&o).contains("nightly.toml:6")
            && stderr(&o).contains("does not exist"),
        "{}",
        stderr(&o)
    );
    assert!(
        !d.path().join("archive").exists(),
        "nothing is created for an invalid pipeline"
    );
}

#[test]
fn a_killed_run_is_repaired_by_the_next_and_overlapping_runs_never_double_ingest() {
    let d = tempfile::tempdir().unwrap();
    let (_drop, archive, pipeline) = setup(d.path());
    let reference = {
        let (_, a2, p2) = setup(&d.path().join("ref"));
        run(&p2, &[]);
        content(&a2)
    };
    let marker = d.path().join("paused");
    let args: Vec<&std::ffi::OsStr> = vec!["run".as_ref(), pipeline.as_os_str()];
    let mut child = spawn_paused(&args, "after-commit:sensor_readings", &marker);
    // While it holds the archive, an overlapping run says so and exits 2 (also with a short --wait).
    let o = run(&pipeline, &[]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("busy"), "{}", stderr(&o));
    let o = run(&pipeline, &["--wait", "--lock-timeout", "0.3"]);
    assert_eq!(code(&o), 2);
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", None),
        0.0
    );
    // Two runs at once with --wait: one ingests, the other finds everything unchanged.
    let spawn = || {
        Command::new(bin())
            .arg("run")
            .arg(&pipeline)
            .args(["--wait", "--json"])
            .env_remove("FLORARCH_TEST_PAUSE_AT")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn(), spawn());
    let (oa, ob) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    let mut codes = vec![code(&oa), code(&ob)];
    codes.sort();
    assert_eq!(codes, vec![0, 1], "{} / {}", stderr(&oa), stderr(&ob));
    let repaired = [&oa, &ob]
        .iter()
        .any(|o| !report(o)["repaired"].as_array().unwrap().is_empty());
    assert!(repaired, "the run after the kill reports its repair");
    assert_same(
        &content(&archive),
        &reference,
        "content differs from an uninterrupted run",
    );
    ok(&archive, &["verify"], 0);
}

/// A reader that appends to its file while reading it, as a logger still writing would.
struct GrowingFile(Box<dyn florarch::ingest::Reader>);

impl florarch::ingest::Reader for GrowingFile {
    fn kind(&self) -> &str {
        self.0.kind()
    }
    fn table(&self) -> &'static str {
        self.0.table()
    }
    fn detect(
        &self,
        ctx: &florarch::ingest::SourceContext,
    ) -> Result<String, florarch::ingest::IngestError> {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&ctx.path)
            .unwrap();
        f.write_all(b"1478600000,1,2,3,4,EMPTY\n").unwrap();
        self.0.detect(ctx)
    }
    fn read<'a>(
        &'a self,
        ctx: &'a florarch::ingest::SourceContext,
    ) -> Result<florarch::ingest::Chunks<'a>, florarch::ingest::IngestError> {
        self.0.read(ctx)
    }
}

#[test]
fn a_file_growing_while_it_is_read_is_left_for_the_next_run() {
    use florarch::archive::{Archive, TxnOptions};
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("growing.csv");
    std::fs::copy(&fixture_logs()[0], &f).unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (archive, _) = rt
        .block_on(Archive::init(d.path().join("a"), "init"))
        .unwrap();
    let reader = GrowingFile(
        florarch::ingest::sensors::reader_for(florarch::ingest::sensors::SensorOptions {
            kind: "ultrasonic".into(),
            device_id: "pi".into(),
            ..Default::default()
        })
        .unwrap(),
    );
    let opts = TxnOptions {
        operation: "test".into(),
        command: "test".into(),
        lock_timeout: Duration::from_secs(5),
    };
    let report = rt
        .block_on(florarch::ingest::ingest_inputs(
            &archive,
            &[florarch::ingest::Input {
                source: None,
                path: f.clone(),
                table: "sensor_readings",
                reader: Ok(florarch::ingest::AnyReader::File(Box::new(reader))),
            }],
            Default::default(),
            opts,
        ))
        .unwrap();
    assert_eq!(
        report.sources[0].status,
        florarch::ingest::SourceStatus::Unsettled,
        "{:?}",
        report.sources[0]
    );
    assert!(report.archive_version.is_none());
    // Settled now: a plain ingest takes it, with the appended line.
    let o = ingest(&d.path().join("a"), &[f]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(
        scalar(
            &d.path().join("a"),
            "SELECT count(*) FROM sensor_readings",
            None
        ),
        484.0
    );
}

/// A garden log of one day (HC-SR04 wide CSV, a row a minute), distinct per `day`.
/// A pipeline file in `dir` with one HC-SR04 source over `glob`, into `dir/archive`.
fn garden_pipeline(dir: &Path, glob: &str) -> PathBuf {
    let pipeline = dir.join("garden.toml");
    std::fs::write(
        &pipeline,
        format!(
            "archive = \"archive\"\nsettle_seconds = 0\n\n[[source]]\nname = \"garden\"\nreader = \"sensors\"\nglob = \"{glob}\"\nkind = \"ultrasonic\"\ndevice = \"pi\"\n"
        ),
    )
    .unwrap();
    pipeline
}

fn day_log(path: &Path, day: i64) {
    let mut text = String::from("Time,HCSR04_001,HCSR04_002,ObjectClass\n");
    for k in 0..60 {
        let t = 1_478_476_800 + day * 86_400 + k * 60;
        text += &format!(
            "{t},{:.2},{:.2},EMPTY\n",
            2800.0 + k as f64,
            1500.0 + day as f64
        );
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn a_long_life_keeps_runs_cheap_copies_recorded_checkpoints_and_lineage_compacted() {
    let d = tempfile::tempdir().unwrap();
    let drop = d.path().join("drop");
    std::fs::create_dir_all(drop.join("garden")).unwrap();
    let pipeline = garden_pipeline(d.path(), &format!("{}/garden*/*.csv", drop.display()));
    let archive = d.path().join("archive");
    // 20 nights, a new log each.
    for day in 0..20 {
        day_log(&drop.join(format!("garden/day_{day:02}.csv")), day);
        let o = run(&pipeline, &["--json"]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    }
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", None),
        20.0 * 120.0
    );
    // Delta checkpoints every 10 table versions, so loading a version replays few commits;
    // the versions before them still read as they did.
    for table in ["sources", "runs", "sensor_readings"] {
        let log = archive.join(table).join("_delta_log");
        assert!(
            log.join("00000000000000000010.checkpoint.parquet")
                .is_file(),
            "{table}: no checkpoint at 10"
        );
    }
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", Some("3")),
        3.0 * 120.0
    );
    // The lineage tables were compacted in a commit once they held 16 files (an OPTIMIZE
    // version in their Delta log), and hold every row.
    let optimized = std::fs::read_dir(archive.join("sources/_delta_log"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
        .any(|e| {
            std::fs::read_to_string(e.path())
                .unwrap()
                .contains("\"operation\":\"OPTIMIZE\"")
        });
    assert!(optimized, "sources was never compacted");
    assert_eq!(scalar(&archive, "SELECT count(*) FROM sources", None), 20.0);
    assert_eq!(scalar(&archive, "SELECT count(*) FROM runs", None), 21.0); // and the init
                                                                           // A copied folder: each copy is skipped, recorded once as a copy (a new version) ...
    copy_dir(&drop.join("garden"), &drop.join("garden-backup"));
    let o = run(&pipeline, &["--json"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let r = report(&o);
    let s = statuses(&r);
    assert_eq!(
        s.iter().filter(|(_, x)| x == "skipped").count(),
        20,
        "{s:?}"
    );
    assert!(r["archive_version"].is_u64(), "{r}");
    assert_eq!(
        scalar(
            &archive,
            "SELECT count(*) FROM sources WHERE status = 'copy'",
            None
        ),
        20.0
    );
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", None),
        20.0 * 120.0
    );
    // ... and the next night every file is unchanged: nothing read, nothing committed, and
    // the stored report lists none of them.
    let o = run(&pipeline, &["--json"]);
    let r = report(&o);
    assert!(statuses(&r).iter().all(|(_, x)| x == "unchanged"), "{r}");
    assert!(r["archive_version"].is_null(), "{r}");
    let stored = query_csv(
        &archive,
        "SELECT report_json FROM runs ORDER BY archive_version_written DESC LIMIT 1",
        None,
    );
    assert!(
        stored[1].contains("unchanged_files") && !stored[1].contains("\"\"unchanged\"\""),
        "{stored:?}"
    );
    // A touched file (same content, new mtime) is a copy of itself once, then unchanged.
    let f = drop.join("garden/day_05.csv");
    let text = std::fs::read(&f).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    std::fs::write(&f, text).unwrap();
    let r = report(&run(&pipeline, &["--json"]));
    assert_eq!(
        statuses(&r).iter().filter(|(_, x)| x == "skipped").count(),
        1,
        "{r}"
    );
    let r = report(&run(&pipeline, &["--json"]));
    assert!(statuses(&r).iter().all(|(_, x)| x == "unchanged"), "{r}");
    ok(&archive, &["verify"], 0);
}

/// Hourly logs of one day land in one partition of `sensor_readings`: the commit after which
/// it holds 16 small files compacts them, and the versions before read as they did; the next
/// 16 are merged into a file of their own, the first merge left as it is (a merge is never
/// rewritten with small files). A query bounded by `ts_ns` opens only the files whose
/// statistics allow it, with the same result. Once the month is over, the next month's first
/// commit merges its remaining small files once.
#[test]
fn hourly_logs_are_compacted_in_their_day_and_a_bounded_query_opens_only_its_files() {
    let d = tempfile::tempdir().unwrap();
    let drop = d.path().join("drop");
    std::fs::create_dir_all(&drop).unwrap();
    let pipeline = garden_pipeline(d.path(), &format!("{}/*.csv", drop.display()));
    let archive = d.path().join("archive");
    let day0 = 1_478_476_800_i64;
    let log = |name: &str, start_s: i64| {
        let mut text = String::from("Time,HCSR04_001,HCSR04_002,ObjectClass\n");
        for k in 0..30 {
            text += &format!(
                "{},{:.2},1500.00,EMPTY\n",
                start_s + k * 60,
                2800.0 + k as f64
            );
        }
        std::fs::write(drop.join(name), text).unwrap();
    };
    let partition_files = |as_of: &florarch::archive::AsOf| {
        let a = florarch::archive::Archive::open(&archive).unwrap();
        let snapshot = a.snapshot(as_of).unwrap();
        let rt = tokio::runtime::Runtime::new().unwrap();
        let mut files: Vec<String> = rt
            .block_on(snapshot.table_files("sensor_readings"))
            .unwrap()
            .files
            .iter()
            .map(|f| f.to_string_lossy().into_owned())
            .collect();
        files.sort();
        files
    };
    let mut versions = vec![];
    for hour in 0..24 {
        log(&format!("h{hour:02}.csv"), day0 + hour * 3600);
        let r = report(&run(&pipeline, &["--json"]));
        versions.push(r["archive_version"].as_u64().unwrap());
    }
    for hour in 0..9 {
        log(&format!("i{hour:02}.csv"), day0 + hour * 3600 + 1800);
        let r = report(&run(&pipeline, &["--json"]));
        versions.push(r["archive_version"].as_u64().unwrap());
    }
    // 15 files after 15 runs; the 16th run's commit compacted the day's 16 into one, the
    // 32nd the next 16 into another, leaving the first as it was.
    let at = |v: u64| florarch::archive::AsOf::Version(v);
    assert_eq!(partition_files(&at(versions[14])).len(), 15);
    let first = partition_files(&at(versions[15]));
    assert_eq!(first.len(), 1);
    assert_eq!(partition_files(&at(versions[30])).len(), 16);
    let second = partition_files(&at(versions[31]));
    assert_eq!(second.len(), 2, "{second:?}");
    assert!(second.contains(&first[0]), "{second:?} lost {first:?}");
    assert_eq!(partition_files(&florarch::archive::AsOf::Head).len(), 3);
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", None),
        33.0 * 60.0
    );
    let v14 = versions[14].to_string();
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", Some(&v14)),
        15.0 * 60.0
    );
    ok(&archive, &["verify"], 0);
    // Three more days, one file each: a query of the last two opens two files of six,
    // and counts what an unprunable form of the same condition counts.
    for day in 1..=3 {
        log(&format!("day{day}.csv"), day0 + day * 86_400);
    }
    report(&run(&pipeline, &["--json"]));
    let from = (day0 + 2 * 86_400) * 1_000_000_000;
    let bounded = format!("SELECT count(*) FROM sensor_readings WHERE ts_ns >= {from}");
    let a = florarch::archive::Archive::open(&archive).unwrap();
    let snapshot = a.snapshot(&florarch::archive::AsOf::Head).unwrap();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let plans = rt
        .block_on(florarch::query::plan(&snapshot, &bounded))
        .unwrap();
    assert_eq!(plans[0].files.len(), 2, "{:?}", plans[0].files);
    let unbounded = format!("SELECT count(*) FROM sensor_readings WHERE ts_ns + 0 >= {from}");
    let plans = rt
        .block_on(florarch::query::plan(&snapshot, &unbounded))
        .unwrap();
    assert_eq!(plans[0].files.len(), 6);
    assert_eq!(scalar(&archive, &bounded, None), 2.0 * 60.0);
    assert_eq!(scalar(&archive, &unbounded, None), 2.0 * 60.0);
    // December: November's two merges stay, its four small files become a third.
    let november = partition_files(&florarch::archive::AsOf::Head);
    log("dec.csv", day0 + 30 * 86_400);
    report(&run(&pipeline, &["--json"]));
    let now = partition_files(&florarch::archive::AsOf::Head);
    let kept: Vec<_> = now.iter().filter(|f| november.contains(f)).collect();
    assert_eq!(
        (november.len(), now.len(), kept.len()),
        (6, 4, 2),
        "{now:?}"
    );
    assert_eq!(
        scalar(&archive, "SELECT count(*) FROM sensor_readings", None),
        37.0 * 60.0
    );
    ok(&archive, &["verify"], 0);
}
