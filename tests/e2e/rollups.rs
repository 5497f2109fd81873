//! `derive rollups`: hourly and daily sensor buckets equal to a direct aggregate of the
//! readings, and a late log (last Monday's, arriving after Tuesday's; a fifth sensor's of
//! Tuesday morning) recomputes its own buckets only.

use crate::common::*;

/// Every bucket of one resolution as "device,sensor,quantity,start,readings,flagged,min,max"
/// lines, from the rollups or straight from the readings.
fn rolled(a: &std::path::Path, resolution: &str) -> Vec<String> {
    query_csv(
        a,
        &format!(
            "SELECT device_id, sensor_id, quantity, bucket_start_ns, readings, flagged, min_value, max_value, \
             round(mean_value, 6) AS mean FROM sensor_rollups WHERE resolution = '{resolution}' \
             ORDER BY device_id, sensor_id, quantity, bucket_start_ns"
        ),
        None,
    )
}

fn direct(a: &std::path::Path, bucket_ns: i64) -> Vec<String> {
    query_csv(
        a,
        &format!(
            "SELECT device_id, sensor_id, quantity, CAST(ts_ns / {bucket_ns} AS BIGINT) * {bucket_ns} AS bucket_start_ns, \
             count(*) AS readings, sum(CASE WHEN quality = 0 THEN 0 ELSE 1 END) AS flagged, \
             min(value) AS min_value, max(value) AS max_value, round(avg(value), 6) AS mean \
             FROM sensor_readings GROUP BY device_id, sensor_id, quantity, bucket_start_ns \
             ORDER BY device_id, sensor_id, quantity, bucket_start_ns"
        ),
        None,
    )
}

const HOUR: i64 = 3_600_000_000_000;

/// The note of the rollups' commits: no bucket starts after it.
const NOTE: &str = "florarch.note.rollupsNewestBucketStartNs";

/// A log of two sensors from `start_s` (a UTC midnight) on: three hours, a reading a minute.
fn day_log(dir: &std::path::Path, name: &str, start_s: i64) -> std::path::PathBuf {
    let mut text = String::from("Time,HCSR04_001,HCSR04_002,ObjectClass\n");
    for k in 0..180 {
        let t = start_s + 60 * k;
        text += &format!(
            "{t},{:.2},{:.2},EMPTY\n",
            100.0 + k as f64,
            200.0 - k as f64
        );
    }
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// The actions of sensor_rollups' newest Delta commit.
fn newest_commit(a: &std::path::Path) -> Vec<serde_json::Value> {
    let commits = a.join("sensor_rollups/_delta_log");
    let newest = std::fs::read_dir(&commits)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".json"))
        .max()
        .unwrap();
    std::fs::read_to_string(commits.join(&newest))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// `derive rollups` of a new day's log (three hours and a day of two sensors) makes archive
/// version `version` by an append that does not load sensor_rollups (its debug log says), its
/// buckets those of the readings, its note the table's newest bucket.
fn appended_without_loading(a: &std::path::Path, version: u64) {
    let o = std::process::Command::new(bin())
        .arg("--archive")
        .arg(a)
        .args(["--json", "derive", "rollups"])
        .env("FLORARCH_LOG", "florarch=debug")
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let next: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(next["version"], version, "{next}");
    assert_eq!(
        next["derive"]["buckets_computed"].as_u64(),
        Some(2 * 3 + 2),
        "three hours and a day of two sensors: {next}"
    );
    let log = stderr(&o);
    assert!(log.contains("rollups_append"), "{log}");
    assert!(
        !log.contains("load{table=\"sensor_rollups\"}"),
        "sensor_rollups was loaded: {log}"
    );
    assert_eq!(rolled(a, "hour"), direct(a, HOUR));
    assert_eq!(rolled(a, "day"), direct(a, 24 * HOUR));
    assert_eq!(
        newest_commit(a)[0]["commitInfo"][NOTE].as_f64(),
        Some(scalar(
            a,
            "SELECT max(bucket_start_ns) FROM sensor_rollups",
            None
        )),
    );
}

#[test]
fn rollups_equal_the_readings_and_a_late_log_recomputes_only_its_own_buckets() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    // Tuesday's log first (version 1), rolled up (version 2).
    let tuesday = fixture("sensors/hcsr04/garden_20161108.csv");
    assert_eq!(
        code(&ingest(&a, &[tuesday])),
        1,
        "two records quarantined on purpose"
    );
    let first: serde_json::Value =
        serde_json::from_str(ok(&a, &["--json", "derive", "rollups"], 0).trim()).unwrap();
    assert_eq!(first["version"], 2);
    assert_eq!(rolled(&a, "hour"), direct(&a, HOUR));
    assert_eq!(rolled(&a, "day"), direct(&a, 24 * HOUR));
    let tuesday_hours = scalar(
        &a,
        "SELECT count(*) FROM sensor_rollups WHERE resolution = 'hour'",
        None,
    );
    assert!(tuesday_hours >= 4.0, "{tuesday_hours}");
    // Nothing new: nothing recomputed, no version.
    let again: serde_json::Value =
        serde_json::from_str(ok(&a, &["--json", "derive", "rollups"], 0).trim()).unwrap();
    assert_eq!(again["version"], 2, "{again}");
    // Monday's log arrives late (version 3): only Monday's buckets are recomputed; Tuesday's
    // keep the version they were computed from.
    let monday = fixture("sensors/hcsr04/garden_20161107.csv");
    assert_eq!(code(&ingest(&a, &[monday])), 0);
    let late: serde_json::Value =
        serde_json::from_str(ok(&a, &["--json", "derive", "rollups"], 0).trim()).unwrap();
    assert_eq!(late["version"], 4);
    assert_eq!(rolled(&a, "hour"), direct(&a, HOUR));
    assert_eq!(rolled(&a, "day"), direct(&a, 24 * HOUR));
    let by_version = query_csv(
        &a,
        "SELECT archive_version_read, min(bucket_start_ns) AS first, max(bucket_start_ns) AS last, count(*) AS n \
         FROM sensor_rollups WHERE resolution = 'hour' GROUP BY archive_version_read ORDER BY archive_version_read",
        None,
    );
    assert_eq!(by_version.len(), 3, "{by_version:?}");
    let row = |i: usize| -> Vec<i64> {
        by_version[i]
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect()
    };
    let (tue, mon) = (row(1), row(2));
    assert_eq!(tue[0], 1, "Tuesday's hours were computed from version 1");
    assert_eq!(tue[3] as f64, tuesday_hours, "and all of them kept");
    assert_eq!(mon[0], 3, "Monday's from version 3");
    assert!(
        mon[2] < tue[1],
        "Monday's hours are before Tuesday's: {by_version:?}"
    );
    assert_eq!(
        late["derive"]["buckets_computed"].as_u64().unwrap() as f64,
        scalar(
            &a,
            "SELECT count(*) FROM sensor_rollups WHERE archive_version_read = 3",
            None
        ),
        "exactly Monday's buckets were computed"
    );
    // A late log of a fifth sensor on Tuesday morning (version 5): its buckets are computed
    // (from version 5) beside Tuesday's others, read from Tuesday's files, and those others
    // keep their version, though the rollup file holding them is rewritten.
    let kept_before = scalar(
        &a,
        "SELECT count(*) FROM sensor_rollups WHERE archive_version_read = 1",
        None,
    );
    let fifth = d.path().join("garden_20161108_fifth.csv");
    let mut text = String::from("Time,HCSR04_005,ObjectClass\n");
    for k in 0..90 {
        // 09:00 to 10:29 UTC, a reading a minute; one out of range.
        let mm = if k == 7 { 9000.0 } else { 1500.0 + k as f64 };
        text += &format!("{},{:.2},EMPTY\n", 1_478_595_600 + 60 * k, mm / 10.0);
    }
    std::fs::write(&fifth, text).unwrap();
    assert_eq!(code(&ingest(&a, &[fifth])), 0);
    let overlap: serde_json::Value =
        serde_json::from_str(ok(&a, &["--json", "derive", "rollups"], 0).trim()).unwrap();
    assert_eq!(overlap["version"], 6);
    assert_eq!(rolled(&a, "hour"), direct(&a, HOUR));
    assert_eq!(rolled(&a, "day"), direct(&a, 24 * HOUR));
    assert_eq!(
        overlap["derive"]["buckets_computed"].as_u64(),
        Some(3),
        "two hours and a day of the fifth sensor"
    );
    assert_eq!(
        scalar(
            &a,
            "SELECT count(*) FROM sensor_rollups WHERE archive_version_read = 5",
            None
        ),
        3.0
    );
    assert_eq!(
        scalar(
            &a,
            "SELECT count(*) FROM sensor_rollups WHERE archive_version_read = 1",
            None
        ),
        kept_before,
        "Tuesday's other buckets keep their version"
    );
    // The longest gap of every hour bucket, against the readings' own timestamps.
    let stamps = query_csv(
        &a,
        "SELECT device_id, sensor_id, quantity, ts_ns FROM sensor_readings ORDER BY device_id, sensor_id, quantity, ts_ns",
        None,
    );
    let mut want: std::collections::BTreeMap<String, i64> = std::collections::BTreeMap::new();
    let mut last: Option<(String, i64)> = None;
    for line in &stamps[1..] {
        let (key, ts) = line.rsplit_once(',').unwrap();
        let ts: i64 = ts.parse().unwrap();
        let bucket = format!("{key},{}", ts.div_euclid(HOUR) * HOUR);
        if let Some((k, prev)) = &last {
            if *k == bucket {
                let gap = want.entry(bucket.clone()).or_insert(0);
                *gap = (*gap).max(ts - prev);
            }
        }
        want.entry(bucket.clone()).or_insert(0);
        last = Some((bucket, ts));
    }
    let got = query_csv(
        &a,
        "SELECT device_id, sensor_id, quantity, bucket_start_ns, coalesce(longest_gap_ns, 0) AS gap \
         FROM sensor_rollups WHERE resolution = 'hour' ORDER BY device_id, sensor_id, quantity, bucket_start_ns",
        None,
    );
    let got: std::collections::BTreeMap<String, i64> = got[1..]
        .iter()
        .map(|l| {
            let (k, g) = l.rsplit_once(',').unwrap();
            (k.to_string(), g.parse().unwrap())
        })
        .collect();
    assert_eq!(got, want);
    assert!(got.values().any(|&g| g > 0));
    // A new day after every bucket (Wednesday, version 7): appended as one file without
    // loading sensor_rollups (its log is not replayed; the Delta commit is only the add),
    // read like any other by florarch and by the other engines.
    let wednesday = day_log(d.path(), "garden_20161109.csv", 1_478_649_600);
    assert_eq!(code(&ingest(&a, &[wednesday])), 0);
    appended_without_loading(&a, 8);
    let commit = newest_commit(&a);
    let kinds: Vec<&str> = commit
        .iter()
        .map(|a| a.as_object().unwrap().keys().next().unwrap().as_str())
        .collect();
    assert_eq!(kinds, ["commitInfo", "add", "txn"], "{commit:?}");
    assert_eq!(commit[0]["commitInfo"]["florarch.archiveVersion"], 8);
    assert_eq!(commit[2]["txn"]["version"], 8);
    // A compaction of the rollups changes no bucket: its commit carries the note forward,
    // and Thursday (version 10) is appended as Wednesday was.
    ok(&a, &["compact", "sensor_rollups"], 0);
    let compaction = newest_commit(&a);
    assert_eq!(
        compaction[0]["commitInfo"]["operation"], "OPTIMIZE",
        "{compaction:?}"
    );
    assert_eq!(
        compaction[0]["commitInfo"][NOTE], commit[0]["commitInfo"][NOTE],
        "{compaction:?}"
    );
    let thursday = day_log(d.path(), "garden_20161110.csv", 1_478_736_000);
    assert_eq!(code(&ingest(&a, &[thursday])), 0);
    appended_without_loading(&a, 11);
    ok(&a, &["verify"], 0);
    assert_engines_agree(&a);
    // Older versions keep their rollups.
    assert_eq!(
        scalar(
            &a,
            "SELECT count(*) FROM sensor_rollups WHERE resolution = 'hour'",
            Some("2")
        ),
        tuesday_hours
    );
}
