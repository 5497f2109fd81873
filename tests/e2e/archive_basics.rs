//! Init, ingest, idempotence, lineage, quarantine, log, query formats, time travel, compaction.

use crate::common::*;

#[test]
fn fixtures_round_trip_with_lineage_quarantine_and_idempotence() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let files = fixture_logs();
    let o = ingest(&a, &files);
    // The day-2 log holds a repeated header and a truncated last line: exit 1, rest committed.
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let (mut want_n, mut want_sum) = (0, 0.0);
    for f in &files {
        let (n, s) = expected_readings(f);
        want_n += n;
        want_sum += s;
    }
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sensor_readings", None) as usize,
        want_n
    );
    let sum = scalar(&a, "SELECT sum(value) FROM sensor_readings", None);
    assert!(
        (sum - want_sum).abs() < 1e-6 * want_sum,
        "{sum} vs {want_sum}"
    );
    // Quarantine names the file, the line and the reason.
    let q = query_csv(
        &a,
        "SELECT source_path, line, reason FROM quarantine ORDER BY line",
        None,
    );
    assert_eq!(q.len(), 3, "{q:?}");
    assert!(
        q[1].contains("garden_20161108.csv,73,") && q[1].contains("header"),
        "{q:?}"
    );
    assert!(
        q[2].contains(",152,") && q[2].contains("truncated"),
        "{q:?}"
    );
    // Every reading traces to a source row with sha256, path and size.
    let orphans = scalar(
        &a,
        "SELECT count(*) FROM sensor_readings r LEFT JOIN sources s ON r.source_sha256 = s.sha256 WHERE s.path IS NULL",
        None,
    );
    assert_eq!(orphans, 0.0);
    let src = query_csv(
        &a,
        "SELECT path, status, bytes FROM sources ORDER BY path",
        None,
    );
    assert_eq!(src.len(), 4);
    assert!(
        src[3].contains("garden_20161109_crashed.csv,empty,0"),
        "{src:?}"
    );
    // Re-ingest: a no-op that says so, and no new archive version.
    let before = ok(&a, &["log", "--json"], 0);
    let o = ingest(&a, &files);
    assert_eq!(code(&o), 0);
    assert!(
        stdout(&o).contains("already in the archive")
            && stdout(&o).contains("archive is unchanged")
    );
    assert_eq!(ok(&a, &["log", "--json"], 0), before);
    // The same name with other content is a new source; the old rows stay.
    let tmp = d.path().join("garden_20161107.csv");
    let mut text = std::fs::read_to_string(&files[0]).unwrap();
    text.push_str("1478600000,50.00,60.00,70.00,80.00,EMPTY\n");
    std::fs::write(&tmp, &text).unwrap();
    let o = ingest(&a, &[tmp]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sensor_readings", None) as usize,
        want_n + 4 * 121
    );
    assert_eq!(
        scalar(
            &a,
            "SELECT count(*) FROM sources WHERE path LIKE '%garden_20161107.csv'",
            None
        ),
        2.0
    );
}

#[test]
fn log_json_and_time_travel_by_version_and_time() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let files = fixture_logs();
    assert_eq!(code(&ingest(&a, &files[..1])), 0);
    std::thread::sleep(std::time::Duration::from_millis(20));
    assert_eq!(code(&ingest(&a, &files[1..2])), 1);
    let log: serde_json::Value = serde_json::from_str(&ok(&a, &["log", "--json"], 0)).unwrap();
    let entries = log.as_array().unwrap();
    assert_eq!(entries.len(), 3);
    for (i, e) in entries.iter().enumerate() {
        assert_eq!(e["version"].as_u64(), Some(i as u64));
        assert!(e["time"].is_string() && e["command"].as_str().unwrap().starts_with("florarch"));
        assert!(e["rows"].is_object());
    }
    assert_eq!(entries[1]["rows"]["sensor_readings"].as_u64(), Some(480));
    let n = |as_of: &str| scalar(&a, "SELECT count(*) FROM sensor_readings", Some(as_of));
    assert_eq!(n("0"), 0.0);
    assert_eq!(n("1"), 480.0);
    assert_eq!(n("2"), 480.0 + 596.0);
    // A time between the two ingests resolves to version 1.
    let t1 = chrono::DateTime::parse_from_rfc3339(entries[1]["time"].as_str().unwrap()).unwrap();
    let between = (t1 + chrono::Duration::microseconds(1)).to_rfc3339();
    assert_eq!(n(&between), 480.0);
    let o = florarch(
        &a,
        &["query", "SELECT 1", "--as-of", "1999-01-01T00:00:00Z"],
    );
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("no archive version"), "{}", stderr(&o));
    let o = florarch(&a, &["query", "SELECT 1", "--as-of", "9"]);
    assert!(code(&o) == 2 && stderr(&o).contains("does not exist"));
    // log TABLE lists only versions that wrote to it.
    let q: serde_json::Value =
        serde_json::from_str(&ok(&a, &["log", "quarantine", "--json"], 0)).unwrap();
    let versions: Vec<u64> = q
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["version"].as_u64().unwrap())
        .collect();
    assert_eq!(versions, vec![0, 2]);
}

/// A tag names a version for good: `--as-of TAG` reads it after later commits (query,
/// summary, verify), `log` shows it, and a second tag of the same name, a numeric name and an
/// unknown tag are errors that change nothing.
#[test]
fn a_tag_names_a_version_for_as_of_and_log() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let files = fixture_logs();
    assert_eq!(code(&ingest(&a, &files[..1])), 0);
    let made: serde_json::Value = serde_json::from_str(&ok(
        &a,
        &[
            "tag",
            "paper-2027.v1",
            "--message",
            "data of the paper",
            "--json",
        ],
        0,
    ))
    .unwrap();
    assert_eq!(made["version"].as_u64(), Some(1), "{made}");
    ok(&a, &["tag", "before-data", "--as-of", "0"], 0);
    assert_eq!(code(&ingest(&a, &files[1..2])), 1);
    let n = |as_of: &str| scalar(&a, "SELECT count(*) FROM sensor_readings", Some(as_of));
    assert_eq!(n("paper-2027.v1"), n("1"));
    assert_eq!(n("paper-2027.v1"), 480.0);
    assert_eq!(n("before-data"), 0.0);
    assert!(n("2") > 480.0);
    let summary: serde_json::Value = serde_json::from_str(&ok(
        &a,
        &["summary", "--as-of", "paper-2027.v1", "--json"],
        0,
    ))
    .unwrap();
    assert_eq!(summary["archive_version"].as_u64(), Some(1), "{summary}");
    ok(&a, &["verify", "--as-of", "paper-2027.v1"], 0);
    let log: serde_json::Value = serde_json::from_str(&ok(&a, &["log", "--json"], 0)).unwrap();
    let tags: Vec<String> = log
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["tags"].to_string())
        .collect();
    assert_eq!(
        tags,
        vec![r#"["before-data"]"#, r#"["paper-2027.v1"]"#, "[]"]
    );
    assert!(ok(&a, &["log"], 0).contains("[tag paper-2027.v1]"));
    let listed = ok(&a, &["tag"], 0);
    assert!(
        listed.contains("paper-2027.v1") && listed.contains("data of the paper"),
        "{listed}"
    );
    // Tags never change, and names that could read as versions or times are refused.
    let o = florarch(&a, &["tag", "paper-2027.v1", "--as-of", "2"]);
    assert_eq!(code(&o), 2);
    assert!(
        stderr(&o).contains("exists already (archive version 1)"),
        "{}",
        stderr(&o)
    );
    assert_eq!(n("paper-2027.v1"), 480.0);
    for bad in ["2027", "7up", "a b", "../x", ""] {
        let o = florarch(&a, &["tag", bad]);
        assert_eq!(code(&o), 2, "{bad}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("not a tag name"),
            "{bad}: {}",
            stderr(&o)
        );
    }
    // A URL is never taken for a local folder named `gs:` or `s3:`: a scheme other than s3
    // is refused, and s3 without credentials says so (tests/e2e/s3.rs has the rest).
    let url = |archive: &str| {
        std::process::Command::new(bin())
            .current_dir(d.path())
            .args(["--archive", archive, "init"])
            .env("FLORARCH_CACHE_DIR", d.path().join("cache"))
            .env("AWS_ENDPOINT_URL", "http://127.0.0.1:9")
            .env_remove("AWS_ACCESS_KEY_ID")
            .env_remove("AWS_SECRET_ACCESS_KEY")
            .output()
            .unwrap()
    };
    let o = url("gs://bucket/archive");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("gs:// are not supported"),
        "{}",
        stderr(&o)
    );
    let o = url("s3://bucket/archive");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("s3://bucket/archive"), "{}", stderr(&o));
    assert!(!d.path().join("gs:").exists() && !d.path().join("s3:").exists());
    let o = florarch(&a, &["query", "SELECT 1", "--as-of", "no-such-tag"]);
    assert_eq!(code(&o), 2);
    assert!(
        stderr(&o).contains("no tag 'no-such-tag'") && stderr(&o).contains("before-data"),
        "{}",
        stderr(&o)
    );
}

/// `export --as-of TAG DEST` makes an archive of that version alone: `verify` passes on it,
/// its queries equal the source's at that version (lineage and quarantine included), it
/// keeps the version's number and tags, and it takes new commits like any archive.
#[test]
fn an_exported_version_is_an_archive_of_its_own() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let files = fixture_logs();
    assert_eq!(code(&ingest(&a, &files[..2])), 1); // one log has quarantined lines
    ok(&a, &["tag", "paper", "-m", "the paper's data"], 0);
    assert_eq!(code(&ingest(&a, &files[2..])), 0); // an empty (crashed) log
    let out = d.path().join("handed-over");
    let r: serde_json::Value = serde_json::from_str(&ok(
        &a,
        &[
            "export",
            out.to_str().unwrap(),
            "--as-of",
            "paper",
            "--json",
        ],
        0,
    ))
    .unwrap();
    assert_eq!(r["archive_version"].as_u64(), Some(1), "{r}");
    assert_eq!(r["tags"], serde_json::json!(["paper"]));
    let v: serde_json::Value = serde_json::from_str(&ok(&out, &["verify", "--json"], 0)).unwrap();
    assert!(v["problems"].as_array().unwrap().is_empty(), "{v}");
    assert_eq!(v["files"].as_u64(), r["files"].as_u64());
    for sql in [
        "SELECT count(*) FROM sensor_readings",
        "SELECT sum(value) FROM sensor_readings",
        "SELECT count(*) FROM sources",
        "SELECT count(*) FROM quarantine",
        "SELECT count(*) FROM runs",
    ] {
        let there = query_csv(&out, sql, None);
        assert_eq!(there, query_csv(&a, sql, Some("paper")), "{sql}");
        assert_eq!(there, query_csv(&out, sql, Some("paper")), "{sql}");
    }
    // The later version (an empty log's source row) is not in the export.
    let sources = "SELECT count(*) FROM sources";
    assert_eq!(scalar(&a, sources, None), scalar(&out, sources, None) + 1.0);
    let log: serde_json::Value = serde_json::from_str(&ok(&out, &["log", "--json"], 0)).unwrap();
    let entries = log.as_array().unwrap();
    assert_eq!(entries.len(), 1, "{log}");
    assert_eq!(entries[0]["version"].as_u64(), Some(1));
    assert_eq!(entries[0]["operation"], "export");
    // The newest version exported equals the source whole; a used folder is refused.
    let whole = d.path().join("whole");
    ok(&a, &["export", whole.to_str().unwrap()], 0);
    assert_same(
        &content(&whole),
        &content(&a),
        "the exported newest version",
    );
    let o = florarch(&a, &["export", out.to_str().unwrap()]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("not empty"), "{}", stderr(&o));
    // The export takes commits of its own.
    assert_eq!(code(&ingest(&out, &files[2..])), 0);
    ok(&out, &["verify"], 0);
    assert_same(
        &content(&out),
        &content(&a),
        "the export after the same ingest",
    );
}

#[test]
fn query_formats_and_pushdown_of_partition_predicates() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    ingest(&a, &fixture_logs());
    let json = ok(&a, &["query", "SELECT sensor_id, count(*) AS n FROM sensor_readings GROUP BY sensor_id ORDER BY sensor_id", "--format", "json"], 0);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), 4);
    assert_eq!(rows[0]["sensor_id"], "HCSR04_001");
    assert_eq!(rows[0]["n"].as_u64(), Some(269));
    // `--json`, as for every command, is the same JSON.
    let global = ok(&a, &["--json", "query", "SELECT sensor_id, count(*) AS n FROM sensor_readings GROUP BY sensor_id ORDER BY sensor_id"], 0);
    assert_eq!(
        serde_json::from_str::<serde_json::Value>(&global).unwrap(),
        v
    );
    // Partition columns come back typed (date) and filter correctly.
    let by_day = query_csv(&a, "SELECT date, count(*) AS n FROM sensor_readings WHERE kind = 'ultrasonic' GROUP BY date ORDER BY date", None);
    assert_eq!(by_day, vec!["date,n", "2016-11-07,480", "2016-11-08,596"]);
    let out = d.path().join("r.parquet");
    ok(
        &a,
        &[
            "query",
            "SELECT * FROM sensor_readings WHERE date = '2016-11-08'",
            "--format",
            "parquet",
            "--out",
            out.to_str().unwrap(),
        ],
        0,
    );
    let f = std::fs::File::open(&out).unwrap();
    let meta = parquet::file::reader::SerializedFileReader::new(f).unwrap();
    use parquet::file::reader::FileReader;
    assert_eq!(meta.metadata().file_metadata().num_rows(), 596);
    // An unknown table: a clear error listing the tables, exit 2.
    let o = florarch(&a, &["query", "SELECT * FROM sensor_readingz"]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("sensor_readingz") && stderr(&o).contains("sensor_readings"));
}

#[test]
fn compaction_keeps_content_and_time_travel() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let files = fixture_logs();
    for f in &files {
        ingest(&a, std::slice::from_ref(f));
    }
    let before = content(&a);
    let head: serde_json::Value = serde_json::from_str(&ok(&a, &["log", "--json"], 0)).unwrap();
    let v_before = head.as_array().unwrap().last().unwrap()["version"]
        .as_u64()
        .unwrap();
    let files_of = |t: &str| {
        walk(&a.join(t))
            .into_iter()
            .filter(|p| p.ends_with(".parquet"))
            .count()
    };
    let sources_files = files_of("sources");
    let out = ok(&a, &["compact", "sources", "runs", "--json"], 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(
        v["tables"]["sources"]["files_removed"].as_u64().unwrap() >= 2,
        "{out}"
    );
    assert_eq!(v["tables"]["sources"]["files_added"].as_u64(), Some(1));
    assert_same(&content(&a), &before, "content after compaction");
    // Old versions still read the files the compaction replaced.
    assert_eq!(
        scalar(
            &a,
            "SELECT count(*) FROM sources",
            Some(&v_before.to_string())
        ),
        scalar(&a, "SELECT count(*) FROM sources", None)
    );
    assert_eq!(
        files_of("sources"),
        sources_files + 1,
        "removed files stay on disk"
    );
    ok(&a, &["verify"], 0);
}

pub fn walk(dir: &std::path::Path) -> Vec<String> {
    let mut out = vec![];
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p.display().to_string());
            }
        }
    }
    out
}

#[test]
fn real_hcsr04_logs_match_an_independent_parse() {
    let (_d, a, files) = real_hcsr04_archive();
    let (mut n, mut sum) = (0, 0.0);
    for f in &files {
        let (fn_, fs) = expected_readings(f);
        n += fn_;
        sum += fs;
    }
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sensor_readings", None) as usize,
        n
    );
    let got = scalar(&a, "SELECT sum(value) FROM sensor_readings", None);
    assert!((got - sum).abs() < 1e-6 * sum);
    // The known faults are flagged, not dropped: the 5,180 cm echo and readings under 2 cm.
    assert!(
        scalar(
            &a,
            "SELECT count(*) FROM sensor_readings WHERE raw_value > 5000 AND quality = 2",
            None
        ) > 0.0
    );
    assert!(
        scalar(
            &a,
            "SELECT count(*) FROM sensor_readings WHERE raw_value < 2 AND quality = 2",
            None
        ) > 0.0
    );
    assert_eq!(
        scalar(
            &a,
            "SELECT count(*) FROM sensor_readings WHERE value > 4000 AND quality = 0",
            None
        ),
        0.0
    );
    // The 0-byte file is recorded as empty.
    assert_eq!(
        scalar(
            &a,
            "SELECT count(*) FROM sources WHERE status = 'empty' AND bytes = 0",
            None
        ),
        1.0
    );
}

#[test]
fn schema_command_prints_every_table() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("x");
    let all: serde_json::Value = serde_json::from_str(&ok(&a, &["schema", "--json"], 0)).unwrap();
    assert_eq!(all.as_array().unwrap().len(), table_count());
    assert!(all
        .as_array()
        .unwrap()
        .iter()
        .any(|t| t["name"] == "growth_events"));
    let one: serde_json::Value =
        serde_json::from_str(&ok(&a, &["schema", "sensor_readings", "--json"], 0)).unwrap();
    assert_eq!(one["partition_by"], serde_json::json!(["kind", "month"]));
    let human = ok(&a, &["schema", "sensor_readings"], 0);
    assert!(human.contains("ts_ns") && human.contains("ns") && human.contains("schema version 3"));
    let o = florarch(&a, &["schema", "nope"]);
    assert_eq!(code(&o), 2);
}

/// Every file under `dir` (relative paths), but the generator's own sources.
fn data_files(dir: &std::path::Path, base: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if p.is_dir() {
            // growth/ is written by `florarch vmc simulate` (tests/e2e/vmc_calibrate.rs).
            if name != "__pycache__" && !(dir == base && name == "growth") {
                data_files(&p, base, out);
            }
        } else if !name.ends_with(".py") {
            out.push(p.strip_prefix(base).unwrap().to_path_buf());
        }
    }
}

#[test]
fn committed_fixtures_are_what_the_generator_makes() {
    let d = tempfile::tempdir().unwrap();
    let gen = fixture("make_fixtures.py");
    let o = std::process::Command::new("python3")
        .arg(&gen)
        .arg(d.path())
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .expect("python3 runs fixtures/make_fixtures.py");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (mut committed, mut fresh) = (Vec::new(), Vec::new());
    data_files(&fixture(""), &fixture(""), &mut committed);
    data_files(d.path(), d.path(), &mut fresh);
    committed.sort();
    fresh.sort();
    assert_eq!(
        committed, fresh,
        "the committed fixtures are not the files the generator makes"
    );
    assert!(committed.len() >= 30, "{committed:?}");
    for rel in &committed {
        assert!(
            std::fs::read(fixture("").join(rel)).unwrap()
                == std::fs::read(d.path().join(rel)).unwrap(),
            "fixtures/{} differs from the generator's output",
            rel.display()
        );
    }
}

#[test]
fn a_manifest_lists_exactly_the_files_of_a_version() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let files = fixture_logs();
    assert!(code(&ingest(&a, &files[..1])) <= 1);
    ok(&a, &["tag", "paper"], 0);
    assert!(code(&ingest(&a, &files[1..])) <= 1);
    let m: serde_json::Value = serde_json::from_str(&ok(
        &a,
        &["manifest", "--as-of", "paper", "--table", "sensor_readings"],
        0,
    ))
    .unwrap();
    assert_eq!(m["archive_version"], 1, "{m}");
    assert_eq!(m["tag"], "paper");
    let tables = m["tables"].as_array().unwrap();
    assert_eq!(tables.len(), 1);
    let t = &tables[0];
    assert_eq!(t["partition_by"], serde_json::json!(["kind", "month"]));
    // The files hold the version's rows, counted from their own footers; each lies in the
    // folders of its partition values.
    let mut rows = 0i64;
    let mut uris = std::collections::BTreeSet::new();
    for f in t["files"].as_array().unwrap() {
        let uri = f["uri"].as_str().unwrap();
        let path = url::Url::parse(uri).unwrap().to_file_path().unwrap();
        let reader = parquet::file::serialized_reader::SerializedFileReader::new(
            std::fs::File::open(&path).unwrap(),
        )
        .unwrap();
        let n = parquet::file::reader::FileReader::metadata(&reader)
            .file_metadata()
            .num_rows();
        assert_eq!(f["rows"].as_i64(), Some(n), "{uri}");
        rows += n;
        let pv = &f["partition_values"];
        let dirs = format!(
            "kind={}/month={}/",
            pv["kind"].as_str().unwrap(),
            pv["month"].as_str().unwrap()
        );
        assert!(f["path"].as_str().unwrap().starts_with(&dirs), "{f}");
        uris.insert(uri.to_string());
    }
    let count = "SELECT count(*) FROM sensor_readings";
    assert_eq!(rows as f64, scalar(&a, count, Some("paper")));
    assert!(
        rows as f64 != scalar(&a, count, None),
        "the newest version has more rows"
    );
    // Delta's symlink-format manifests list the same files, a manifest per partition.
    let out = d.path().join("manifests");
    ok(
        &a,
        &[
            "manifest",
            "--as-of",
            "1",
            "--format",
            "symlink",
            "--out",
            out.to_str().unwrap(),
        ],
        0,
    );
    let root = out.join("sensor_readings/_symlink_format_manifest");
    let mut listed = std::collections::BTreeSet::new();
    let mut manifests = vec![];
    walk(&root)
        .into_iter()
        .map(std::path::PathBuf::from)
        .filter(|p| p.file_name().is_some_and(|n| n == "manifest"))
        .for_each(|p| {
            let text = std::fs::read_to_string(&p).unwrap();
            listed.extend(text.lines().map(String::from));
            manifests.push(p.strip_prefix(&root).unwrap().display().to_string());
        });
    assert_eq!(listed, uris);
    assert!(
        manifests.iter().all(|m| m.starts_with("kind=")),
        "{manifests:?}"
    );
    // Every table of the version is in the whole manifest.
    let all: serde_json::Value =
        serde_json::from_str(&ok(&a, &["manifest", "--as-of", "paper"], 0)).unwrap();
    assert_eq!(all["tables"].as_array().unwrap().len(), table_count());
    // Bad requests: exit 2, nothing written.
    assert_eq!(code(&florarch(&a, &["manifest", "--format", "symlink"])), 2);
    assert_eq!(code(&florarch(&a, &["manifest", "--table", "nope"])), 2);
}
