//! The bucket is the archive, not this machine's mirror: a fresh server with the same bucket
//! name is a bucket without an archive (never the mirror's old one), a bucket whose log is
//! behind the mirror's or was replaced is an error that says so, and two machines working on
//! one bucket through their own mirrors see each other's versions and commit on top of them.

use crate::bucket::*;
use crate::common::*;

fn count(client: &Client, url: &str) -> usize {
    client.query(url, "SELECT count(*) AS n FROM sensor_readings", None)[1]
        .parse()
        .unwrap()
}

fn readings_in(logs: &[std::path::PathBuf]) -> usize {
    logs.iter().map(|l| expected_readings(l).0).sum()
}

/// `ingest sensors` of `logs`, with the exit status wanted (1: records quarantined).
fn ingest(client: &Client, url: &str, logs: &[std::path::PathBuf], want: i32) -> String {
    let v = sensor_ingest(logs);
    client.ok(url, &args(&v), want)
}

/// The exit status the fixture logs' ingest has: 1 where one holds quarantined records.
fn want(logs: &[std::path::PathBuf]) -> i32 {
    let quarantined = logs.iter().any(|l| {
        let t = std::fs::read_to_string(l).unwrap();
        let header = t.lines().next().unwrap_or("");
        !t.is_empty() && (!t.ends_with('\n') || t.lines().skip(1).any(|x| x == header))
    });
    quarantined as i32
}

/// As a new user would: init, ingest, query on one server; then a fresh server with the
/// same bucket name, first at another endpoint, then at the same one (the bucket emptied and
/// made again): every answer is about the bucket in front of it.
#[test]
fn a_fresh_server_with_the_same_bucket_name_holds_no_archive_until_init() {
    let (mut first, d) = bucket();
    let url = "s3://lab/archive";
    let logs = fixture_logs();
    let log_args = sensor_ingest(&logs[..1]);
    let log = args(&log_args);
    let one = Client::new(&first, &d.path().join("machine"));
    one.ok(url, &["init"], 0);
    one.ok(url, &log, want(&logs[..1]));
    let n = count(&one, url);
    assert_eq!(n, readings_in(&logs[..1]));

    // Another server, another endpoint, the same bucket name and the same machine.
    let second = Server::moto(None);
    second.create_bucket("lab");
    let two = Client::new(&second, &d.path().join("machine"));
    for args in [
        vec!["query", "SELECT count(*) FROM sensor_readings"],
        log.clone(),
    ] {
        let o = two.run(url, &args);
        assert_eq!(code(&o), 2, "{args:?}: {}", stdout(&o));
        assert!(
            stderr(&o).contains("is not a florarch archive")
                && stderr(&o).contains("florarch init"),
            "{}",
            stderr(&o)
        );
    }
    let out = two.ok(url, &["init"], 0);
    assert!(!out.contains("already an archive"), "{out}");
    let out = two.ok(url, &log, want(&logs[..1]));
    assert!(!out.contains("already in the archive"), "{out}");
    assert_eq!(count(&two, url), n);
    assert!(
        second
            .keys("lab", "archive/sensor_readings/")
            .iter()
            .any(|k| k.ends_with(".parquet")),
        "the second server's bucket holds the readings"
    );

    // The first server's bucket emptied and made anew at the same endpoint.
    let port = first.port;
    first.kill();
    let first = Server::moto_on(port);
    first.create_bucket("lab");
    let again = Client::new(&first, &d.path().join("machine"));
    let o = again.run(url, &["log"]);
    assert_eq!(code(&o), 2, "{}", stdout(&o));
    assert!(
        stderr(&o).contains("is not a florarch archive"),
        "{}",
        stderr(&o)
    );
    assert!(
        !mirror_of(&again, url)
            .join("florarch-archive.json")
            .exists(),
        "the mirror of the archive that was there is not kept for this bucket"
    );
    again.ok(url, &["init"], 0);
    let out = again.ok(url, &log, want(&logs[..1]));
    assert!(out.contains("ingested"), "{out}");
    assert_eq!(count(&again, url), n);
    assert_eq!(versions(&again.ok(url, &["log", "--json"], 0)), vec![0, 1]);
    again.ok(url, &["verify"], 0);
}

/// Log entries removed from the bucket or replaced there, behind florarch's back: the next
/// command stops with an error naming the version and what to do; nothing is published
/// again or dropped, and once the bucket is restored the same command works.
#[test]
fn a_bucket_whose_log_lost_or_replaced_a_version_the_mirror_took_is_an_error() {
    let (moto, d) = bucket();
    let url = "s3://lab/truth";
    let logs = fixture_logs();
    let client = Client::new(&moto, &d.path().join("machine"));
    client.ok(url, &["init"], 0);
    ingest(&client, url, &logs[..1], want(&logs[..1]));
    ingest(&client, url, &logs[1..2], want(&logs[1..2]));
    let newest = "truth/_archive_log/00000000000000000002.json";
    let entry = moto.object("lab", newest);

    moto.delete("lab", newest);
    let third = sensor_ingest(&logs[2..]);
    for cmd in [vec!["log"], args(&third)] {
        let o = client.run(url, &cmd);
        assert_eq!(code(&o), 2, "{cmd:?}: {}", stdout(&o));
        let e = stderr(&o);
        assert!(
            e.contains("the bucket's archive log ends at version 1")
                && e.contains("took version 2")
                && e.contains("move the mirror aside"),
            "{e}"
        );
    }
    assert!(
        !moto
            .keys("lab", "truth/_archive_log/")
            .iter()
            .any(|k| k == newest),
        "the mirror's copy was not published again"
    );
    assert!(mirror_of(&client, url)
        .join("_archive_log/00000000000000000002.json")
        .exists());
    // `repair` puts the lost entry back from this machine's mirror, on request.
    let out = client.ok(url, &["repair"], 0);
    assert!(
        out.contains("restored archive log/00000000000000000002.json in the bucket"),
        "{out}"
    );
    assert_eq!(moto.object("lab", newest), entry);
    assert_eq!(
        versions(&client.ok(url, &["log", "--json"], 0)),
        vec![0, 1, 2]
    );

    // Replaced by other bytes: the same refusal, naming the replacement; `repair` cannot
    // tell which is right and says so.
    let mut other: serde_json::Value = serde_json::from_slice(&entry).unwrap();
    other["command"] = "florarch something else".into();
    moto.put("lab", newest, other.to_string().as_bytes());
    let o = client.run(url, &["query", "SELECT count(*) FROM sources"]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("was replaced"), "{}", stderr(&o));
    let o = client.run(url, &["repair"]);
    assert_eq!(code(&o), 2, "{}", stdout(&o));
    assert!(
        stdout(&o).contains("cannot restore archive log/00000000000000000002.json"),
        "{}",
        stdout(&o)
    );

    // The bucket restored: everything as before.
    moto.put("lab", newest, &entry);
    assert_eq!(
        versions(&client.ok(url, &["log", "--json"], 0)),
        vec![0, 1, 2]
    );
    ingest(&client, url, &logs[2..], want(&logs[2..]));
    assert_eq!(count(&client, url), readings_in(&logs));
    client.ok(url, &["verify"], 0);

    // The bucket as it is taken for right: the mirror moved aside, the bucket mirrored anew.
    moto.delete("lab", "truth/_archive_log/00000000000000000003.json");
    assert_eq!(code(&client.run(url, &["log"])), 2);
    let mirror = mirror_of(&client, url);
    std::fs::rename(&mirror, mirror.with_extension("aside")).unwrap();
    assert_eq!(
        versions(&client.ok(url, &["log", "--json"], 0)),
        vec![0, 1, 2]
    );
}

/// Machine A's mirror is behind machine B's commits: A's query sees B's versions, A's ingest
/// commits on top of B's head (never over it, never beside it), and B then sees A's.
#[test]
fn two_machines_on_one_bucket_see_and_build_on_each_others_versions() {
    let (moto, d) = bucket();
    let url = "s3://lab/shared";
    let logs = fixture_logs();
    let a = Client::new(&moto, &d.path().join("machine-a"));
    let b = Client::new(&moto, &d.path().join("machine-b"));
    a.ok(url, &["init"], 0);
    ingest(&a, url, &logs[..1], want(&logs[..1]));
    // B commits twice while A does nothing.
    assert_eq!(count(&b, url), readings_in(&logs[..1]));
    ingest(&b, url, &logs[1..2], want(&logs[1..2]));
    b.ok(url, &["tag", "from-b"], 0);
    // A sees B's version and tag.
    assert_eq!(count(&a, url), readings_in(&logs[..2]));
    assert!(a.ok(url, &["log"], 0).contains("from-b"));
    // A's ingest of B's log is "already in the archive"; of the next log, version 3.
    let out = ingest(&a, url, &logs[1..2], 0);
    assert!(out.contains("already in the archive"), "{out}");
    ingest(&a, url, &logs[2..], want(&logs[2..]));
    let log_a = versions(&a.ok(url, &["log", "--json"], 0));
    let log_b = versions(&b.ok(url, &["log", "--json"], 0));
    assert_eq!(log_a, vec![0, 1, 2, 3]);
    assert_eq!(log_a, log_b);
    assert_eq!(count(&b, url), readings_in(&logs));
    let entry3: serde_json::Value = serde_json::from_slice(
        &moto.object("lab", "shared/_archive_log/00000000000000000003.json"),
    )
    .unwrap();
    assert_eq!(entry3["parent"], 2, "A's commit is on top of B's head");
    b.ok(url, &["verify"], 0);
    a.ok(url, &["verify"], 0);
}

/// Objects changed in the bucket behind florarch's back: a data file deleted, another
/// overwritten, a Delta commit truncated, an older log entry replaced, a claim left by a dead
/// writer. `verify` names each; a machine without a copy that needs the deleted file fails
/// naming it (never fewer rows); `repair` on the machine whose mirror holds good copies puts
/// back what it can and says what it cannot.
#[test]
fn objects_changed_behind_florarchs_back_are_named_and_what_can_be_is_restored() {
    let (moto, d) = bucket();
    objects_changed_behind_florarchs_back(&moto, &d);
}

/// The body of [`objects_changed_behind_florarchs_back_are_named_and_what_can_be_is_restored`]
/// on `moto` (moto, or Garage: `garage.rs`), bucket `lab`.
pub(super) fn objects_changed_behind_florarchs_back(moto: &Server, d: &tempfile::TempDir) {
    let url = "s3://lab/damaged";
    let logs = fixture_logs();
    let here =
        Client::new(&moto, &d.path().join("machine")).with_env("FLORARCH_CLAIM_LEASE_S", "1");
    here.ok(url, &["init"], 0);
    ingest(&here, url, &logs[..1], want(&logs[..1]));
    ingest(&here, url, &logs[1..2], want(&logs[1..2]));
    let n = count(&here, url);
    here.ok(url, &["verify"], 0);
    let keys = moto.keys("lab", "damaged/");
    let data: Vec<&String> = keys
        .iter()
        .filter(|k| k.starts_with("damaged/sensor_readings/") && k.ends_with(".parquet"))
        .collect();
    assert!(!data.is_empty(), "{keys:?}");
    let deleted = data[0].clone();
    let overwritten = keys
        .iter()
        .find(|k| k.starts_with("damaged/sources/") && k.ends_with(".parquet"))
        .unwrap()
        .clone();
    let commit = "damaged/runs/_delta_log/00000000000000000001.json".to_string();
    let entry1 = "damaged/_archive_log/00000000000000000001.json".to_string();
    moto.delete("lab", &deleted);
    moto.put(
        "lab",
        &overwritten,
        b"PAR1 not the file florarch wrote PAR1",
    );
    let whole = moto.object("lab", &commit);
    moto.put("lab", &commit, &whole[..whole.len() / 2]);
    let mut replaced: serde_json::Value =
        serde_json::from_slice(&moto.object("lab", &entry1)).unwrap();
    replaced["command"] = "edited by hand".into();
    moto.put("lab", &entry1, replaced.to_string().as_bytes());
    let holder = serde_json::json!({"host": "another-machine", "pid": 4242, "start_ticks": null,
        "command": "florarch ingest sensors x.csv", "since": "2026-01-01T00:00:00Z", "token": "t"});
    moto.put(
        "lab",
        "damaged/_archive_log/.claims/00000000000000000003-000000",
        holder.to_string().as_bytes(),
    );
    std::thread::sleep(std::time::Duration::from_millis(2500));

    let o = here.run(url, &["verify"]);
    assert_eq!(code(&o), 1, "{}", stdout(&o));
    let report = stdout(&o);
    let line = |kind: &str, key: &str| {
        report
            .lines()
            .any(|l| l.starts_with(kind) && l.contains(key.trim_start_matches("damaged/")))
    };
    assert!(line("missing", &deleted), "{report}");
    assert!(line("modified", &overwritten), "{report}");
    assert!(
        line("modified", "runs/_delta_log/00000000000000000001.json"),
        "{report}"
    );
    assert!(
        report.lines().any(|l| l.starts_with("modified")
            && l.contains("00000000000000000001.json")
            && l.contains("was replaced")),
        "{report}"
    );
    assert!(
        line("stale-claim", ".claims/00000000000000000003-000000"),
        "{report}"
    );

    // Another machine, with no copy: a query that needs the deleted file fails naming it.
    let there = Client::new(&moto, &d.path().join("other"));
    let o = there.run(url, &["query", "SELECT count(*) FROM sensor_readings"]);
    assert_eq!(code(&o), 2, "{}", stdout(&o));
    assert!(
        stderr(&o).contains(deleted.trim_start_matches("damaged/"))
            && stderr(&o).contains("no such object"),
        "{}",
        stderr(&o)
    );

    // Repair here: the deleted, overwritten and truncated files come back from the mirror;
    // the replaced entry cannot be decided, and repair says so (exit 1).
    let o = here.run(url, &["repair"]);
    assert_eq!(code(&o), 1, "{}{}", stdout(&o), stderr(&o));
    let out = stdout(&o);
    for key in [&deleted, &overwritten, &commit] {
        assert!(
            out.contains(&format!("restored {}", key.trim_start_matches("damaged/"))),
            "{key}: {out}"
        );
    }
    assert!(
        out.contains("cannot restore archive log/00000000000000000001.json"),
        "{out}"
    );
    assert_eq!(
        count(&there, url),
        n,
        "the other machine reads every row again"
    );
    // The entry put back by hand: verify is clean, and notes the claim, which the next
    // writer supersedes.
    moto.put(
        "lab",
        &entry1,
        &std::fs::read(mirror_of(&here, url).join("_archive_log/00000000000000000001.json"))
            .unwrap(),
    );
    let report = here.ok(url, &["verify"], 0);
    let notes: Vec<&str> = report
        .lines()
        .filter(|l| !l.starts_with("archive version"))
        .collect();
    assert!(
        notes.len() == 1 && notes[0].starts_with("stale-claim"),
        "{report}"
    );
    ingest(&here, url, &logs[2..], want(&logs[2..]));
    here.ok(url, &["verify"], 0);
}
