//! Archives in a bucket, through the binary, against a real S3 API server on 127.0.0.1
//! (moto, started and stopped by each test: `bucket.rs`). Each writer process works in a
//! mirror of its own, as writers on different machines do.

use crate::bucket::*;
use crate::common::*;
use crate::concurrency::{assert_each_log_once, assert_no_claim_held, busy_plan};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Every command on `s3://lab/garden` as on a local folder: init, ingest of sensor logs and
/// E57 timesteps, a pipeline run, tag, compact, repair, verify, log, manifest, export (to a
/// folder and to another prefix). A second machine's mirror reads the same content as the
/// local archive holds, the manifest names the bucket's objects, and deltalake (Python,
/// reading the bucket itself) counts the same rows.
#[test]
fn every_command_works_on_a_bucket_as_on_a_local_folder() {
    let (moto, d) = bucket();
    every_command_works_as_on_a_local_folder(&moto, &d);
}

/// The body of [`every_command_works_on_a_bucket_as_on_a_local_folder`] on `moto` (moto, or
/// Garage: `garage.rs`), bucket `lab`.
pub(super) fn every_command_works_as_on_a_local_folder(moto: &Server, d: &tempfile::TempDir) {
    let local = d.path().join("local");
    let local_s = local.display().to_string();
    let url = "s3://lab/garden";
    let here = Client::new(&moto, &d.path().join("machine-1"));
    let there = Client::new(&moto, &d.path().join("machine-2"));
    let f = |rel: &str| fixture(rel).display().to_string();
    let sensors_args = sensor_ingest(&fixture_logs());
    let sensors = args(&sensors_args);
    let e57 = |t: u32| {
        vec![
            "ingest".to_string(),
            "e57".into(),
            f(&format!("scans/bonsai/t{t:02}/bonsai_t{t:02}.e57")),
            "--site".into(),
            "bonsai".into(),
            "--timestep".into(),
            t.to_string(),
        ]
    };
    let pipeline = |archive: &str, name: &str| {
        let path = d.path().join(name);
        std::fs::write(
            &path,
            format!(
                "archive = \"{archive}\"\nsettle_seconds = 0\n[[source]]\nname = \"phyto\"\nreader = \"sensors\"\nglob = \"{}/*.csv\"\nkind = \"phytosensor\"\ndevice = \"rpi1\"\ntimezone = \"Europe/Copenhagen\"\n",
                f("sensors/phytosensor")
            ),
        )
        .unwrap();
        path.display().to_string()
    };
    let (p_local, p_bucket) = (
        pipeline(&local_s, "local.toml"),
        pipeline(url, "bucket.toml"),
    );
    let steps: Vec<Vec<String>> = vec![
        vec!["init".into()],
        sensors.iter().map(|s| s.to_string()).collect(),
        e57(0),
        vec![
            "tag".into(),
            "paper-1".into(),
            "--message".into(),
            "two nights, one scan".into(),
        ],
        e57(1),
        vec!["run".into(), "PIPELINE".into()],
        vec!["compact".into()],
        vec!["repair".into()],
        // Again: nothing new.
        sensors.iter().map(|s| s.to_string()).collect(),
    ];
    for step in &steps {
        let at = |p: &str| -> Vec<String> {
            step.iter()
                .map(|s| {
                    if s == "PIPELINE" {
                        p.to_string()
                    } else {
                        s.clone()
                    }
                })
                .collect()
        };
        let (a, b) = (at(&p_local), at(&p_bucket));
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        let b: Vec<&str> = b.iter().map(String::as_str).collect();
        let want = code(&florarch(&local, &a));
        here.ok(url, &b, want);
    }
    // The other machine sees what this one committed, as the local archive holds it.
    for sql in CONTENT {
        let want = query_csv(&local, sql, None);
        assert!(want.len() > 1, "{sql}: {want:?}");
        assert_same(&there.query(url, sql, None), &want, sql);
        assert_same(
            &there.query(url, sql, Some("paper-1")),
            &query_csv(&local, sql, Some("paper-1")),
            sql,
        );
    }
    let log = there.ok(url, &["log", "--json"], 0);
    assert_eq!(
        versions(&log),
        versions(&ok(&local, &["log", "--json"], 0)),
        "the same versions"
    );
    assert!(log.contains("paper-1"), "log shows the tag: {log}");
    there.ok(url, &["verify"], 0);
    there.ok(url, &["verify", "--as-of", "paper-1"], 0);
    // Tags are immutable across machines too.
    let o = there.run(url, &["tag", "paper-1"]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("exists already"), "{}", stderr(&o));

    // The manifest names the bucket's objects, each of which exists there.
    let manifest: serde_json::Value = serde_json::from_str(&there.ok(
        url,
        &[
            "manifest",
            "--as-of",
            "paper-1",
            "--table",
            "sensor_readings",
        ],
        0,
    ))
    .unwrap();
    let uris: Vec<String> = manifest["tables"][0]["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["uri"].as_str().unwrap().to_string())
        .collect();
    assert!(!uris.is_empty());
    let keys = moto.keys("lab", "garden/sensor_readings/");
    for uri in &uris {
        let key = uri
            .strip_prefix("s3://lab/")
            .expect("an s3:// URI of the bucket");
        assert!(keys.iter().any(|k| k == key), "{uri} is not in the bucket");
    }

    // An independent reader of the bucket: deltalake (Python) reads the Delta tables there.
    // It leaves by `os._exit` once its lines are out: its runtime's threads can abort the
    // interpreter's teardown ("terminate called without an active exception",
    // delta-io/delta-rs#2184; seen here under load).
    {
        let (py, _) = peers();
        let script = format!(
            "import deltalake\nopts = {{'AWS_ENDPOINT_URL': '{}', 'AWS_ACCESS_KEY_ID': '{}', 'AWS_SECRET_ACCESS_KEY': '{}', 'AWS_REGION': '{}', 'AWS_ALLOW_HTTP': 'true'}}\nfor t in ['sensor_readings', 'points', 'sources']:\n    print(t, deltalake.DeltaTable('s3://lab/garden/' + t, storage_options=opts).to_pyarrow_dataset().count_rows(), flush=True)\nimport os\nos._exit(0)",
            moto.endpoint(),
            moto.key,
            moto.secret,
            moto.region
        );
        let o = Command::new(&py).arg("-c").arg(&script).output().unwrap();
        assert!(o.status.success(), "deltalake: {}", stderr(&o));
        for line in stdout(&o).lines() {
            let (table, n) = line.split_once(' ').unwrap();
            let want = scalar(&local, &format!("SELECT count(*) FROM {table}"), None);
            assert_eq!(
                n.parse::<f64>().unwrap(),
                want,
                "{table} rows read by deltalake"
            );
        }
    }

    // Export of the tagged version, to a folder and to another prefix of the bucket.
    let folder = d.path().join("paper-folder");
    here.ok(
        url,
        &[
            "export",
            "--as-of",
            "paper-1",
            &folder.display().to_string(),
        ],
        0,
    );
    ok(&folder, &["verify"], 0);
    let paper = "s3://lab/paper-1";
    here.ok(url, &["export", "--as-of", "paper-1", paper], 0);
    there.ok(paper, &["verify"], 0);
    for sql in CONTENT {
        let want = query_csv(&local, sql, Some("paper-1"));
        assert_same(&query_csv(&folder, sql, None), &want, sql);
        assert_same(&there.query(paper, sql, None), &want, sql);
    }
}

/// The main job on a bucket: pipelines/example.toml (every reader — sensor logs of every kind,
/// E57 and LAS timesteps, a marker load test, a stem sequence, growth events — and the
/// occupancy and growth derivations), then `derive occupancy` again, gives the summary a
/// local folder gives, read from another machine's mirror.
#[test]
fn the_main_job_on_a_bucket_reads_as_on_a_local_folder() {
    let (moto, d) = bucket();
    let repo = env!("CARGO_MANIFEST_DIR");
    let example = std::fs::read_to_string(format!("{repo}/pipelines/example.toml")).unwrap();
    let pipeline = |archive: &str, name: &str| {
        let text: String = example
            .replace("\"../", &format!("\"{repo}/"))
            .lines()
            .map(|l| match l.starts_with("archive = ") {
                true => format!("archive = \"{archive}\"\n"),
                false => format!("{l}\n"),
            })
            .collect();
        let path = d.path().join(name);
        std::fs::write(&path, text).unwrap();
        path.display().to_string()
    };
    let local = d.path().join("local");
    let url = "s3://lab/example";
    let here = Client::new(&moto, &d.path().join("machine-1"));
    let there = Client::new(&moto, &d.path().join("machine-2"));
    let p_local = pipeline(&local.display().to_string(), "local.toml");
    let p_bucket = pipeline(url, "bucket.toml");
    let want = code(&florarch(&local, &["run", &p_local]));
    assert!(want <= 1, "the example runs on a folder");
    here.ok(url, &["run", &p_bucket], want);
    ok(&local, &["derive", "occupancy"], 0);
    here.ok(url, &["derive", "occupancy"], 0);
    // A later day's log, rolled up by the other machine: its buckets are appended without
    // loading sensor_rollups (`archive::unloaded`), through its mirror into the bucket.
    let later = d.path().join("garden_20300101.csv");
    let mut text = String::from("Time,HCSR04_001,HCSR04_002,ObjectClass\n");
    for k in 0..120 {
        text += &format!(
            "{},{:.2},{:.2},EMPTY\n",
            1_893_456_000 + 60 * k,
            100.0 + k as f64,
            50.0
        );
    }
    std::fs::write(&later, text).unwrap();
    let later = later.display().to_string();
    let ingest = [
        "ingest",
        "sensors",
        &later,
        "--kind",
        "ultrasonic",
        "--device",
        "pi",
    ];
    ok(&local, &ingest, 0);
    ok(&local, &["derive", "rollups"], 0);
    there.ok(url, &ingest, 0);
    let derived = there
        .with_env("FLORARCH_LOG", "florarch=debug")
        .with_env("NO_COLOR", "1")
        .run(url, &["derive", "rollups"]);
    assert_eq!(code(&derived), 0, "{}", stderr(&derived));
    let log = stderr(&derived);
    assert!(log.contains("rollups_append"), "{log}");
    assert!(!log.contains("load{table=\"sensor_rollups\"}"), "{log}");
    let rollups = "SELECT device_id, sensor_id, quantity, resolution, bucket_start_ns, readings, \
                   min_value, max_value FROM sensor_rollups ORDER BY device_id, sensor_id, quantity, \
                   resolution, bucket_start_ns";
    let want = ok(&local, &["query", "--format", "csv", rollups], 0);
    assert!(want.contains("1893456000000000000"), "{want}");
    assert_eq!(
        here.ok(url, &["query", "--format", "csv", rollups], 0),
        want
    );
    // The first line names the archive and the command; the rest is the content.
    let body = |text: String| text.lines().skip(1).map(String::from).collect::<Vec<_>>();
    let want = body(ok(&local, &["summary"], 0));
    assert!(
        want.iter().any(|l| l.starts_with("marker_points")),
        "{want:?}"
    );
    assert_same(&body(there.ok(url, &["summary"], 0)), &want, "summary");
    there.ok(url, &["verify"], 0);
}

/// Processes committing many times to one bucket, each in a mirror of its own (as on as many
/// machines): in the stress tier 8 × 50, each ingesting 45 logs of its own and trying 5 that
/// all 8 try; in the default tier 4 × 12 (3 logs all try). Every commit lands or is
/// reported; none is lost, no source is in twice, the versions are contiguous, every
/// reading is there, `verify` is clean and no claim is left in the bucket.
#[test]
fn writers_on_many_machines_commit_many_times_each_to_one_bucket() {
    let (n_writers, commits, shared_logs) = tier((4, 12, 3), (8, 50, 5));
    let (moto, d) = bucket();
    writers_on_many_machines(&moto, &d, n_writers, commits, shared_logs);
}

/// The body of [`writers_on_many_machines_commit_many_times_each_to_one_bucket`] on `moto`
/// (moto, or Garage: `garage.rs`): `n_writers` × `commits`, `shared_logs` tried by all.
pub(super) fn writers_on_many_machines(
    moto: &Server,
    d: &tempfile::TempDir,
    n_writers: usize,
    commits: usize,
    shared_logs: usize,
) {
    let url = "s3://lab/busy";
    let reader = Client::new(&moto, &d.path().join("reader"));
    reader.ok(url, &["init"], 0);
    let writers: Vec<_> = busy_plan(&d.path().join("logs"), n_writers, commits, shared_logs)
        .into_iter()
        .enumerate()
        .map(|(w, mine)| {
            let client = Client::new(&moto, &d.path().join(format!("machine-{w}")));
            std::thread::spawn(move || {
                mine.iter()
                    .map(|file| {
                        let file_s = file.display().to_string();
                        let args = [
                            "--lock-timeout",
                            "600",
                            "ingest",
                            "sensors",
                            &file_s,
                            "--kind",
                            "ultrasonic",
                            "--device",
                            "pi",
                        ];
                        (file.clone(), client.run(url, &args))
                    })
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    let distinct = assert_each_log_once(writers, n_writers, commits, shared_logs);
    assert_eq!(
        versions(&reader.ok(url, &["log", "--json"], 0)),
        (0..=distinct as u64).collect::<Vec<_>>(),
        "one version per ingested log, contiguous"
    );
    let count = |sql: &str| reader.query(url, sql, None)[1].parse::<usize>().unwrap();
    assert_eq!(
        count("SELECT count(DISTINCT sha256) FROM sources"),
        distinct
    );
    assert_eq!(count("SELECT count(*) FROM sources"), distinct);
    assert_eq!(count("SELECT count(*) FROM sensor_readings"), distinct);
    reader.ok(url, &["verify"], 0);
    let names: Vec<String> = moto
        .keys("lab", "busy/_archive_log/.claims/")
        .iter()
        .map(|k| k.rsplit('/').next().unwrap().to_string())
        .collect();
    assert_no_claim_held(&names, distinct as u64);
}

/// Writers on two machines (`FLORARCH_TEST_HOST`), claims with a lease of 1 s: a live
/// holder's renewals keep its claim (the other machine's writer is told who holds the
/// version, and gives up after its timeout), and once the holder is killed its claim
/// expires and the other machine's writer takes the version over and commits it.
#[test]
fn a_claim_of_another_machine_lives_while_renewed_and_expires_after_its_lease() {
    let (moto, d) = bucket();
    let url = "s3://lab/lease";
    let a = Client::new(&moto, &d.path().join("machine-a"));
    let b = Client::new(&moto, &d.path().join("machine-b"));
    a.ok(url, &["init"], 0);
    let logs = fixture_logs();
    let ingest = |log: &Path| {
        vec![
            "ingest".to_string(),
            "sensors".into(),
            "--kind".into(),
            "ultrasonic".into(),
            "--device".into(),
            "pi".into(),
            log.display().to_string(),
        ]
    };
    let marker = d.path().join("paused");
    let (ia, ib) = (ingest(&logs[0]), ingest(&logs[1]));
    let mut holder = a
        .command(url, &args(&ia))
        .env("FLORARCH_TEST_HOST", "machine-a")
        .env("FLORARCH_CLAIM_LEASE_S", "5")
        .env("FLORARCH_TEST_PAUSE_AT", "before-table-commits")
        .env("FLORARCH_TEST_PAUSE_FILE", &marker)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for(&marker, &mut holder);
    // Held past its lease: renewed, so never stale.
    std::thread::sleep(Duration::from_millis(6000));
    let mut other = vec!["--lock-timeout".to_string(), "3".into()];
    other.extend(ib.iter().cloned());
    let o = b
        .command(url, &args(&other))
        .env("FLORARCH_TEST_HOST", "machine-b")
        .env("FLORARCH_CLAIM_LEASE_S", "5")
        .output()
        .unwrap();
    assert_eq!(code(&o), 2, "{}{}", stdout(&o), stderr(&o));
    assert!(
        stderr(&o).contains("committing version 1") && stderr(&o).contains("on machine-a"),
        "{}",
        stderr(&o)
    );
    // The holder dies: no more renewals, and after its lease the claim is taken over.
    holder.kill().unwrap();
    holder.wait().unwrap();
    let start = Instant::now();
    let o = b
        .command(url, &args(&ib))
        .env("FLORARCH_TEST_HOST", "machine-b")
        .env("FLORARCH_CLAIM_LEASE_S", "5")
        .output()
        .unwrap();
    assert!(code(&o) <= 1, "{}{}", stdout(&o), stderr(&o));
    assert!(start.elapsed() < Duration::from_secs(30));
    let other_reader = Client::new(&moto, &d.path().join("machine-c"));
    assert_eq!(
        versions(&other_reader.ok(url, &["log", "--json"], 0)),
        vec![0, 1]
    );
    let sha = florarch::util::sha256_file(&logs[1]).unwrap().0;
    let sources = other_reader.query(url, "SELECT sha256 FROM sources", None);
    assert_eq!(
        sources[1..].to_vec(),
        vec![sha],
        "version 1 is the second machine's log"
    );
    other_reader.ok(url, &["verify"], 0);
}

/// The data files of a mirror (Parquet files of its tables, outside the Delta logs): count
/// and bytes.
fn mirror_data(mirror: &Path) -> (u64, u64) {
    walkdir::WalkDir::new(mirror)
        .into_iter()
        .filter_entry(|e| e.file_name() != "_delta_log")
        .flatten()
        .filter(|e| e.file_type().is_file() && e.depth() > 1)
        .filter(|e| e.path().extension().is_some_and(|x| x == "parquet"))
        .fold((0, 0), |(n, b), e| (n + 1, b + e.metadata().unwrap().len()))
}

/// A mirror's data files are a cache, kept under `FLORARCH_MIRROR_MAX_SIZE`: a machine whose
/// limit is half of what its queries read ends each command under it (the least recently
/// used evicted), reads what a machine keeping everything reads, and fetches again what it
/// evicted; its metadata stays. A writer whose mirror keeps no data file commits as usual.
/// While another process uses the mirror, eviction is put off; `mirror` shows and evicts;
/// a limit that is not a size is an error naming the variable.
#[test]
fn a_mirror_stays_under_its_size_limit_and_fetches_again_what_it_evicted() {
    let (moto, d) = bucket();
    let url = "s3://lab/cache";
    let writer = Client::new(&moto, &d.path().join("writer"));
    writer.ok(url, &["init"], 0);
    // Exit 1: the fixtures' bad lines are quarantined.
    writer.ok(url, &args(&sensor_ingest(&fixture_logs())), 1);
    for t in [0u32, 1] {
        let scan = fixture(&format!("scans/bonsai/t{t:02}/bonsai_t{t:02}.e57"));
        let (scan, t) = (scan.display().to_string(), t.to_string());
        let ingest = ["ingest", "e57", &scan, "--site", "bonsai", "--timestep", &t];
        writer.ok(url, &ingest, 0);
    }
    let keeps_all = Client::new(&moto, &d.path().join("keeps-all"))
        .with_env("FLORARCH_MIRROR_MAX_SIZE", "unlimited");
    let want: Vec<Vec<String>> = CONTENT
        .iter()
        .map(|sql| keeps_all.query(url, sql, None))
        .collect();
    let (files, full) = mirror_data(&mirror_of(&keeps_all, url));
    assert!(files > 4 && full > 10_000, "{files} files, {full} bytes");

    let limit = full / 2;
    let small = Client::new(&moto, &d.path().join("small"))
        .with_env("FLORARCH_MIRROR_MAX_SIZE", &limit.to_string());
    let mirror = mirror_of(&small, url);
    for _round in 0..2 {
        for (sql, want) in CONTENT.iter().zip(&want) {
            assert_same(&small.query(url, sql, None), want, sql);
            let (_, bytes) = mirror_data(&mirror);
            assert!(bytes <= limit, "{bytes} bytes kept, limit {limit}: {sql}");
        }
    }
    let log = |c: &Client| versions(&c.ok(url, &["log", "--json"], 0));
    assert_eq!(log(&small), log(&keeps_all), "the metadata stays");
    let usage = |c: &Client, args: &[&str]| -> serde_json::Value {
        let mut all = vec!["--json", "mirror"];
        all.extend(args);
        serde_json::from_str(&c.ok(url, &all, 0)).unwrap()
    };
    let u = usage(&small, &[]);
    let (n, bytes) = mirror_data(&mirror);
    assert!(n > 0, "the last query's files are kept");
    assert_eq!(u["data_files"], n);
    assert_eq!(u["data_bytes"], bytes);
    assert_eq!(u["max_bytes"], limit);
    assert_eq!(u["mirror"], mirror.display().to_string());

    // Another process uses the mirror (its users' lock, shared): eviction is put off.
    let users = std::fs::File::open(mirror.join(".florarch-users.lock")).unwrap();
    users.lock_shared().unwrap();
    let tiny = small.with_env("FLORARCH_MIRROR_MAX_SIZE", "1");
    assert_same(&tiny.query(url, CONTENT[0], None), &want[0], CONTENT[0]);
    let u = usage(&tiny, &["--evict", "--max-size", "0"]);
    assert_eq!(u["deferred"], true, "{u}");
    assert_eq!(u["evicted_files"], 0);
    assert!(mirror_data(&mirror).0 > 0);
    drop(users);
    let u = usage(&tiny, &["--evict", "--max-size", "0"]);
    assert_eq!(
        (u["deferred"].clone(), u["data_files"].clone()),
        (false.into(), 0.into()),
        "{u}"
    );
    assert!(u["evicted_files"].as_u64().unwrap() > 0, "{u}");
    assert_eq!(mirror_data(&mirror), (0, 0));
    for (sql, want) in CONTENT.iter().zip(&want) {
        assert_same(&tiny.query(url, sql, None), want, sql);
    }

    // A writer keeping no data file: its commit reads what it needs from the bucket.
    let lean_writer = writer.with_env("FLORARCH_MIRROR_MAX_SIZE", "0");
    let more = d.path().join("more.csv");
    std::fs::write(&more, "Time,HCSR04_001\n1478563200,123\n").unwrap();
    lean_writer.ok(url, &args(&sensor_ingest(&[more])), 0);
    assert_eq!(mirror_data(&mirror_of(&writer, url)), (0, 0));
    lean_writer.ok(url, &args(&sensor_ingest(&fixture_logs())), 0);
    keeps_all.ok(url, &["verify"], 0);
    let count = |c: &Client| c.query(url, "SELECT count(*) FROM sources", None);
    assert_eq!(count(&tiny), count(&keeps_all));

    let bad = small.with_env("FLORARCH_MIRROR_MAX_SIZE", "lots");
    let o = bad.run(url, &["log"]);
    assert_eq!(code(&o), 2);
    assert!(
        stderr(&o).contains("FLORARCH_MIRROR_MAX_SIZE=lots: not a size"),
        "{}",
        stderr(&o)
    );
    let local = florarch(&d.path().join("folder"), &["mirror"]);
    assert_eq!(code(&local), 2);
    assert!(stderr(&local).contains("only an archive in a bucket has a mirror"));
}
