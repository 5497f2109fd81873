//! Faults on a bucket: unreachable endpoints, missing buckets, wrong credentials, a network
//! cut and a killed S3 server in the middle of a commit, a lost answer, a lost race. Each
//! body takes its server: moto here, Garage in `garage`.

use crate::bucket::{
    args, bucket, free_port, mirror_of, sensor_ingest, versions, Client, Server, CONTENT,
};
use crate::common::*;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};
use tempfile::TempDir;

/// The ingests of two sensor logs (versions 1 and 2).
fn two_ingests() -> (Vec<String>, Vec<String>) {
    let logs = fixture_logs();
    (sensor_ingest(&logs[..1]), sensor_ingest(&logs[1..2]))
}

/// The bucket's content as `other` reads it equals a local archive's after the same ingests,
/// and `verify` passes.
fn equals_a_local_archive(other: &Client, url: &str, ingests: [&[String]; 2], d: &Path) {
    let local = d.join("local");
    ok(&local, &["init"], 0);
    for log in ingests {
        let _ = florarch(&local, &args(log));
    }
    for sql in CONTENT {
        assert_same(
            &other.query(url, sql, None),
            &query_csv(&local, sql, None),
            sql,
        );
    }
    other.ok(url, &["verify"], 0);
}

/// A command refused as a fault is: exit 2, an error that says `says` and names the
/// archive, within a minute of `start`.
fn assert_refused(o: &Output, start: Instant, archive: &str, says: &str) {
    assert_eq!(code(o), 2, "{}{}", stdout(o), stderr(o));
    assert!(stderr(o).contains(says), "{}", stderr(o));
    assert!(
        stderr(o).contains(archive),
        "names the archive: {}",
        stderr(o)
    );
    assert!(
        start.elapsed() < Duration::from_secs(60),
        "took {:?}",
        start.elapsed()
    );
}

#[test]
fn faults_on_a_bucket_are_clear_errors_and_the_next_writer_repairs() {
    let (moto, d) = bucket();
    let strict = Server::moto_checking_credentials();
    faults_are_clear_errors_and_the_next_writer_repairs(&moto, &strict, &d);
}

/// Faults: an endpoint nobody listens on, a bucket that does not exist, wrong credentials
/// (on `strict`, a server that checks them, with a bucket `lab`): exit 2 with an error that
/// says which, quickly. A network cut in the middle of a commit (after the data files and
/// Delta commits are in the bucket, as the archive log entry is sent): exit 2, the previous
/// version intact for every reader, and the next writer restores the tables the cut writer
/// left ahead and commits.
pub(super) fn faults_are_clear_errors_and_the_next_writer_repairs(
    server: &Server,
    strict: &Server,
    d: &TempDir,
) {
    let client = Client::new(server, &d.path().join("machine-1"));
    let refused = |c: &Client, archive: &str, args: &[&str], says: &str| {
        let start = Instant::now();
        assert_refused(&c.run(archive, args), start, archive, says);
    };
    let nobody = Client {
        endpoint: format!("http://127.0.0.1:{}", free_port()),
        ..client.clone()
    };
    refused(&nobody, "s3://lab/x", &["init"], "cannot be reached");
    refused(&nobody, "s3://lab/x", &["log"], "cannot be reached");
    refused(
        &client,
        "s3://no-such-bucket/x",
        &["init"],
        "bucket does not exist",
    );
    refused(
        &client,
        "s3://lab/never-made",
        &["log"],
        "not a florarch archive",
    );

    // Wrong credentials, on a server that checks them.
    let good = Client::new(strict, &d.path().join("strict"));
    good.ok("s3://lab/a", &["init"], 0);
    let wrong = Client {
        secret: "not-the-secret".into(),
        ..good.clone()
    };
    refused(&wrong, "s3://lab/a", &["log"], "access was refused");
    let (i1, i2) = two_ingests();
    refused(&wrong, "s3://lab/a", &args(&i1), "access was refused");

    // The network cut: a proxy that drops every connection when the entry of version 2 is
    // sent, after the data files and Delta commits of that version went through it.
    let url = "s3://lab/cut";
    client.ok(url, &["init"], 0);
    let c1 = code(&client.run(url, &args(&i1)));
    assert!(c1 <= 1);
    let before = client.query(url, "SELECT count(*) FROM sensor_readings", None);
    let (mut proxy, through_proxy) = proxy(
        server,
        &client,
        "PUT /lab/cut/_archive_log/00000000000000000002.json",
        false,
    );
    refused(&through_proxy, url, &args(&i2), "cannot be reached");
    let _ = proxy.kill();
    let _ = proxy.wait();
    the_next_writer_repairs(server, &client, url, &before, [&i1, &i2], d.path());
}

/// `tests/tools/cutproxy.py` between `client` and the server, acting on the request that holds
/// `cue`: every connection cut, or (`lose_answer`) the server's answer replaced by a 500.
/// Returns the proxy and `client` through it.
fn proxy(server: &Server, client: &Client, cue: &str, lose_answer: bool) -> (Child, Client) {
    let port = free_port();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools/cutproxy.py");
    let mut proxy = Command::new(&server.python)
        .arg(&script)
        .args([&port.to_string(), &server.port.to_string(), cue])
        .args(lose_answer.then_some("--lose-answer"))
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(proxy.stdout.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim(), "ready");
    let through = Client {
        endpoint: format!("http://127.0.0.1:{port}"),
        ..client.clone()
    };
    (proxy, through)
}

/// The key and version of the newest Delta commit of `table` (`prefix/table`) in bucket lab.
fn newest_commit(server: &Server, table: &str) -> (String, u64) {
    let newest = server
        .keys("lab", &format!("{table}/_delta_log/"))
        .into_iter()
        .filter(|k| k.ends_with(".json") && !k.contains("_last"))
        .max()
        .unwrap();
    let v = newest.rsplit('/').next().unwrap()[..20].parse().unwrap();
    (newest, v)
}

#[test]
fn a_put_whose_answer_is_lost_is_known_for_the_writers_own() {
    let (moto, d) = bucket();
    a_lost_answer_is_known_for_the_writers_own(&moto, &d);
}

/// A put whose answer is lost: the server stores the object, the answer never comes (here a
/// 500 in its place), and object_store sends the put again. Where creates are atomic, the
/// second finds the object there, and the writer reads it back and knows it for its own;
/// where they are not, the second put stores it again and the read-back after the settle
/// finds it. Either way no conflict and no second run. Lost here: the answer to an archive
/// log entry (version 1), then the answer to the first Delta commit of version 2.
pub(super) fn a_lost_answer_is_known_for_the_writers_own(server: &Server, d: &TempDir) {
    let client = Client::new(server, &d.path().join("machine-1"));
    let url = "s3://lab/lost";
    client.ok(url, &["init"], 0);
    let (i1, i2) = two_ingests();
    let through_proxy = |cue: &str, ingest: &[String]| {
        let (mut proxy, through) = proxy(server, &client, cue, true);
        let o = through.run(url, &args(ingest));
        let mut said = String::new();
        let _ = proxy.kill();
        let _ = proxy.wait();
        let _ = proxy.stdout.take().unwrap().read_to_string(&mut said);
        assert_eq!(said.trim(), "lost", "the proxy lost an answer");
        assert!(code(&o) <= 1, "{}{}", stdout(&o), stderr(&o));
        assert!(
            !stderr(&o).contains("running again")
                && (stderr(&o).contains("found its own object") || !server.atomic_creates()),
            "{}",
            stderr(&o)
        );
    };
    through_proxy("PUT /lab/lost/_archive_log/00000000000000000001.json", &i1);
    let (_, v) = newest_commit(server, "lost/runs");
    through_proxy(
        &format!("PUT /lab/lost/runs/_delta_log/{:020}.json", v + 1),
        &i2,
    );
    let other = Client::new(server, &d.path().join("machine-2"));
    assert_eq!(
        versions(&other.ok(url, &["log", "--json"], 0)),
        vec![0, 1, 2]
    );
    assert!(
        server.keys("lab", "lost/_archive_log/.claims/").is_empty(),
        "no claim is left"
    );
    equals_a_local_archive(&other, url, [&i1, &i2], d.path());
}

#[test]
fn a_killed_s3_server_mid_commit_is_a_clear_error_and_the_next_writer_repairs() {
    let (mut moto, d) = bucket();
    a_killed_server_is_a_clear_error_and_the_next_writer_repairs(&mut moto, &d);
}

/// The S3 server killed in the middle of a commit: SIGKILLed while the writer is paused
/// after its data files and Delta commits went in, before its archive log entry; the writer
/// then runs into the dead server and exits 2 saying the bucket cannot be reached. The
/// server is started again on its port with the objects it held (`Server::crash`); then, as
/// after a network cut, version 1 is intact for every reader and the next writer repairs
/// and commits.
pub(super) fn a_killed_server_is_a_clear_error_and_the_next_writer_repairs(
    server: &mut Server,
    d: &TempDir,
) {
    let client = Client::new(server, &d.path().join("machine-1"));
    let url = "s3://lab/killed";
    client.ok(url, &["init"], 0);
    let (i1, i2) = two_ingests();
    assert!(code(&client.run(url, &args(&i1))) <= 1);
    let before = client.query(url, "SELECT count(*) FROM sensor_readings", None);
    let pause = d.path().join("paused");
    let mut writer = client
        .command(url, &args(&i2))
        .env("FLORARCH_TEST_PAUSE_AT", "push:before-entry")
        .env("FLORARCH_TEST_PAUSE_FILE", &pause)
        .env("FLORARCH_TEST_PAUSE_RESUME", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for(&pause, &mut writer);
    let kept = d.path().join("bucket-at-the-kill");
    server.crash(&kept);
    let start = Instant::now();
    std::fs::remove_file(&pause).unwrap();
    let o = writer.wait_with_output().unwrap();
    assert_refused(&o, start, url, "cannot be reached");
    server.start_again(&kept);
    the_next_writer_repairs(server, &client, url, &before, [&i1, &i2], d.path());
}

/// After a writer cut off in the middle of its commit of version 2 (its data files and Delta
/// commits in the bucket, not its archive log entry): every reader (a fresh mirror, and the
/// cut writer's own) sees version 1 intact and `verify` passes; the next writer restores the
/// tables the cut writer left ahead and commits; the result equals a local archive's.
fn the_next_writer_repairs(
    server: &Server,
    client: &Client,
    url: &str,
    before: &[String],
    [i1, i2]: [&[String]; 2],
    d: &Path,
) {
    let prefix = url.trim_start_matches("s3://lab/");
    // What the cut writer sent: Delta commits past the pins, and no entry 2.
    let keys = server.keys("lab", &format!("{prefix}/"));
    assert!(!keys
        .iter()
        .any(|k| k.ends_with("_archive_log/00000000000000000002.json")));
    assert!(
        keys.iter().any(
            |k| k.starts_with(&format!("{prefix}/sensor_readings/_delta_log/"))
                && k.ends_with("1.json")
        ),
        "the cut writer's Delta commit is in the bucket: {keys:?}"
    );
    // Every reader (a fresh mirror, and the cut writer's own) sees version 1 intact.
    let other = Client::new(server, &d.join("machine-2"));
    for c in [&other, &client] {
        assert_eq!(versions(&c.ok(url, &["log", "--json"], 0)), vec![0, 1]);
        assert_eq!(
            c.query(url, "SELECT count(*) FROM sensor_readings", None),
            before
        );
        c.ok(url, &["verify"], 0);
    }
    // The next writer (on the cut writer's machine) restores and commits.
    let c2 = code(&client.run(url, &args(i2)));
    assert!(c2 <= 1);
    let log: serde_json::Value =
        serde_json::from_str(&other.ok(url, &["log", "--json"], 0)).unwrap();
    let entries = log.as_array().unwrap();
    assert_eq!(entries.len(), 3);
    let repaired = entries[2]["repaired"].as_array().unwrap();
    assert!(
        repaired
            .iter()
            .any(|m| m.as_str().unwrap().contains("sensor_readings")),
        "version 2 restored the cut writer's sensor_readings: {repaired:?}"
    );
    equals_a_local_archive(&other, url, [i1, i2], d);
}

#[test]
fn a_commit_that_loses_a_race_runs_again_and_commits_once() {
    let (moto, d) = bucket();
    a_lost_race_runs_again_and_commits_once(&moto, &d);
}

/// A writer whose commit loses a race runs the command again: another writer's Delta commit
/// (here planted under the next version's name, which no entry pins: it removes the row the
/// first ingest added) is where the writer's first commit goes. Its publish fails before
/// anything of it is in the bucket; it pulls by listing, drops its own commit of that name for
/// the bucket's, restores the table the stray version left ahead, and commits; every version
/// keeps its `runs` row, and the result equals a local archive's.
pub(super) fn a_lost_race_runs_again_and_commits_once(server: &Server, d: &TempDir) {
    let client = Client::new(server, &d.path().join("machine-1"));
    let url = "s3://lab/race";
    client.ok(url, &["init"], 0);
    // Clean logs: their ingests write `runs`, `sensor_readings` and `sources`, published in
    // name order, so `runs` is the first (a log with rejected lines writes `quarantine`).
    let ingest = |name: &str, t: i64| {
        let log = d.path().join(name);
        std::fs::write(&log, format!("Time,HCSR04_001\n{t},120\n{},121\n", t + 60)).unwrap();
        sensor_ingest(&[log])
    };
    let (i1, i2) = (
        ingest("a.csv", 1_478_563_200),
        ingest("b.csv", 1_478_649_600),
    );
    assert_eq!(code(&client.run(url, &args(&i1))), 0);
    let (newest, v) = newest_commit(server, "race/runs");
    let stray = format!("race/runs/_delta_log/{:020}.json", v + 1);
    server.boto(&format!(
        "import json\ns3 = boto3.client('s3', **kw)\nb = s3.get_object(Bucket='lab', Key='{newest}')['Body'].read()\nadds = [json.loads(l)['add']['path'] for l in b.splitlines() if b'\"add\"' in l]\nlines = [json.dumps({{'remove': {{'path': p, 'deletionTimestamp': 0, 'dataChange': True}}}}) for p in adds]\nlines.append(json.dumps({{'commitInfo': {{'operation': 'DELETE'}}}}))\ns3.put_object(Bucket='lab', Key='{stray}', Body='\\n'.join(lines).encode())"
    ));
    let o = client.run(url, &args(&i2));
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    assert!(
        stderr(&o).contains("conflict") && stderr(&o).contains("running again (1 of 3)"),
        "{}",
        stderr(&o)
    );
    let other = Client::new(server, &d.path().join("machine-2"));
    let log: serde_json::Value =
        serde_json::from_str(&other.ok(url, &["log", "--json"], 0)).unwrap();
    let entries = log.as_array().unwrap();
    assert_eq!(
        versions(&other.ok(url, &["log", "--json"], 0)),
        vec![0, 1, 2]
    );
    // The loser's mirror holds the bucket's commit of that name, not its own.
    let mirrored = std::fs::read(mirror_of(&client, url).join(&stray[5..]));
    assert_eq!(
        String::from_utf8_lossy(&mirrored.unwrap()),
        String::from_utf8_lossy(&server.object("lab", &stray))
    );
    assert_eq!(
        other.query(
            url,
            "SELECT archive_version_written FROM runs ORDER BY 1",
            None
        )[1..],
        ["0", "1", "2"]
    );
    let repaired = entries[2]["repaired"].as_array().unwrap();
    assert!(
        repaired
            .iter()
            .any(|m| m.as_str().unwrap().contains("runs")),
        "version 2 restored the stray version of runs: {repaired:?}"
    );
    equals_a_local_archive(&other, url, [&i1, &i2], d.path());
}
