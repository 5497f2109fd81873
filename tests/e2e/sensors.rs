//! Every sensor format on its fixtures: readings and every fault flag counted against the
//! generator's own count of what it injected (fixtures/truth/sensor_faults.json), and the
//! real HC-SR04 logs against an independent parse.

use crate::common::*;

const FLAGS: &[(&str, i32)] = &[
    ("missing", 1),
    ("out_of_range", 2),
    ("sentinel", 4),
    ("clock_jump", 8),
    ("duplicate", 16),
    ("ambiguous_time", 32),
    ("nonexistent_time", 64),
    ("stuck", 128),
    ("floating", 256),
    ("saturated", 512),
];

fn ingest_with(archive: &std::path::Path, dir: &str, kind: &str, extra: &[&str]) {
    let mut files: Vec<String> = std::fs::read_dir(fixture(&format!("sensors/{dir}")))
        .unwrap()
        .map(|e| e.unwrap().path().display().to_string())
        .collect();
    files.sort();
    let mut args = vec!["ingest", "sensors"];
    args.extend(files.iter().map(String::as_str));
    args.extend(["--kind", kind]);
    args.extend(extra);
    let o = florarch(archive, &args);
    assert!(code(&o) <= 1, "{dir}: {}", stderr(&o));
}

#[test]
fn every_format_flags_exactly_the_injected_faults() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    ingest_with(&a, "ultrasonic", "ultrasonic", &["--max-distance-m", "1"]);
    ingest_with(
        &a,
        "phytosensor",
        "phytosensor",
        &["--timezone", "Europe/Copenhagen"],
    );
    ingest_with(&a, "photoresistor", "photoresistor", &[]);
    ingest_with(&a, "ir_proximity", "ir_proximity", &[]);
    ingest_with(&a, "force_tester", "force_tester", &[]);
    let truth: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture("truth/sensor_faults.json")).unwrap(),
    )
    .unwrap();
    for (file, want) in truth.as_object().unwrap() {
        let like = format!("s.path LIKE '%/{file}'");
        let count = |cond: &str| {
            scalar(
                &a,
                &format!("SELECT count(*) FROM sensor_readings r JOIN sources s ON r.source_sha256 = s.sha256 WHERE {like} AND {cond}"),
                None,
            ) as u64
        };
        assert_eq!(
            count("true"),
            want["readings"].as_u64().unwrap(),
            "{file}: readings"
        );
        let quarantined = scalar(
            &a,
            &format!("SELECT count(*) FROM quarantine q JOIN sources s ON q.source_sha256 = s.sha256 WHERE {like}"),
            None,
        ) as u64;
        assert_eq!(
            quarantined,
            want["quarantined"].as_u64().unwrap(),
            "{file}: quarantined"
        );
        for (name, bit) in FLAGS {
            let expected = want.get(*name).and_then(|v| v.as_u64()).unwrap_or(0);
            assert_eq!(
                count(&format!("(r.quality & {bit}) <> 0")),
                expected,
                "{file}: {name}"
            );
        }
    }
    // The night the clocks went back: the repeated hour resolved so that time only moves on.
    let steps = query_csv(
        &a,
        "SELECT r.ts_ns FROM sensor_readings r JOIN sources s ON r.source_sha256 = s.sha256 WHERE r.sensor_id = 'temp_external' AND s.path LIKE '%00-00-00.csv' ORDER BY r.seq",
        None,
    );
    let ts: Vec<i64> = steps[1..].iter().map(|s| s.parse().unwrap()).collect();
    assert!(
        ts.windows(2).all(|w| w[1] - w[0] == 600_000_000_000),
        "10-minute steps in UTC throughout"
    );
    assert_eq!(
        ts[0], 1_477_778_400_000_000_000,
        "00:00 CEST is 22:00 UTC the day before"
    );
    // The Pi that booted at a stale time: its readings until the NTP jump are re-dated
    // (ts_source inferred), so that time runs on in regular steps into the corrected clock.
    assert_eq!(
        scalar(
            &a,
            "SELECT count(*) FROM sensor_readings WHERE ts_source = 'inferred'",
            None
        ),
        30.0
    );
    let us0 = query_csv(
        &a,
        "SELECT ts_ns, ts_source FROM sensor_readings WHERE sensor_id = 'US0' AND (quality & 16) = 0 ORDER BY seq",
        None,
    );
    let times: Vec<(i64, String)> = us0[1..]
        .iter()
        .map(|l| {
            let (t, s) = l.split_once(',').unwrap();
            (t.parse().unwrap(), s.to_string())
        })
        .collect();
    assert!(times.windows(2).all(|w| w[1].0 > w[0].0), "time runs on");
    let last_inferred = times.iter().rposition(|t| t.1 == "inferred").unwrap();
    assert_eq!(
        times[last_inferred + 1].0 - times[last_inferred].0,
        20_000_000_000
    );
    // Units and conversions.
    let v = |sql: &str| scalar(&a, sql, None);
    assert!((v("SELECT max(abs(value - (raw_value - 512000) / 1000)) FROM sensor_readings WHERE quantity = 'electric_potential' AND unit = 'mV' AND raw_value > 100000")) < 1e-9);
    assert!((v("SELECT max(abs(value - raw_value / 1023 * 3.3)) FROM sensor_readings WHERE kind = 'photoresistor' AND unit = 'V' AND conversion LIKE '%10-bit%'")) < 1e-12);
    assert_eq!(v("SELECT count(*) FROM sensor_readings WHERE kind = 'photoresistor' AND conversion LIKE '%12-bit%'"), 90.0);
    assert_eq!(
        v("SELECT max(value) FROM sensor_readings WHERE kind = 'force_tester' AND unit = 'N'"),
        42.0
    );
    assert_eq!(
        v("SELECT min(ts_ns) FROM sensor_readings WHERE kind = 'force_tester'"),
        1_462_863_600_000_000_000.0
    );
    assert_eq!(v("SELECT count(DISTINCT ts_source) FROM sensor_readings WHERE kind = 'force_tester' AND ts_source = 'device_rtc'"), 1.0);
    // The wide view for analysis: one column per quantity through polars SQL.
    let wide = query_csv(
        &a,
        "SELECT ts_ns, max(CASE WHEN sensor_id = 'displacement' THEN value END) AS displacement_mm, max(CASE WHEN sensor_id = 'force' THEN value END) AS force_n FROM sensor_readings WHERE kind = 'force_tester' GROUP BY ts_ns ORDER BY ts_ns",
        None,
    );
    assert_eq!(wide.len(), 201);
    assert_eq!(wide[101], "1462863602000000000,1.8,42.0");
    // The same through the wide view.
    let view = query_csv(
        &a,
        "SELECT ts_ns, displacement, force FROM sensor_readings_wide WHERE kind = 'force_tester' ORDER BY ts_ns",
        None,
    );
    let mut want = wide.clone();
    want[0] = "ts_ns,displacement,force".into();
    assert_eq!(view, want);
}

#[test]
fn real_hcsr04_fault_counts_match_an_independent_count() {
    let (_d, a, files) = real_hcsr04_archive();
    // Counted here from the CSV text, without florarch: cm values out of 2..=400, and 0 / -1.
    let (mut out_of_range, mut sentinel, mut ok) = (0, 0, 0);
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let mut lines = text.lines();
        let Some(header) = lines.next() else { continue };
        let names: Vec<&str> = header.split(',').collect();
        for l in lines {
            for (i, cell) in l.split(',').enumerate() {
                if names[i].starts_with("HCSR04") {
                    let cm: f64 = cell.parse().unwrap();
                    if cm == 0.0 || cm == -1.0 {
                        sentinel += 1;
                    } else if !(2.0..=400.0).contains(&cm) {
                        out_of_range += 1;
                    } else {
                        ok += 1;
                    }
                }
            }
        }
    }
    assert!(
        out_of_range > 200,
        "the real logs hold many faults: {out_of_range}"
    );
    let count = |q: i32| {
        scalar(
            &a,
            &format!("SELECT count(*) FROM sensor_readings WHERE quality = {q}"),
            None,
        ) as usize
    };
    assert_eq!(count(2), out_of_range);
    assert_eq!(count(4), sentinel);
    assert_eq!(count(0), ok);
}
