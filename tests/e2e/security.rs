//! Security: credentials never reach any output; hostile E57 XML sections are refused or
//! read in bounded time and memory.

use crate::bucket::*;
use crate::common::*;
use std::path::Path;
use std::process::Command;

/// A secret no output may hold, whatever the command, its verbosity or its failure.
const SECRET: &str = "florarchSECRETkey7f3c9dQ";
const TOKEN: &str = "florarchSESSIONtoken42aZ";

fn assert_no_secret(o: &std::process::Output, what: &str) {
    for (name, text) in [("stdout", stdout(o)), ("stderr", stderr(o))] {
        assert!(
            !text.contains(SECRET) && !text.contains(TOKEN),
            "{what}: the secret is in its {name}:\n{text}"
        );
    }
}

/// Every command of a night on a bucket, at `-vv`, succeeding and failing (refused
/// credentials, an unreachable endpoint, a missing bucket): no output holds the secret key
/// or the session token, nor does anything the archive stores (the bucket's objects).
#[test]
fn credentials_never_appear_in_any_output_or_in_the_archive() {
    let (moto, d) = bucket();
    let url = "s3://lab/secret";
    let client = Client {
        secret: SECRET.into(),
        ..Client::new(&moto, &d.path().join("machine"))
    }
    .with_env("AWS_SESSION_TOKEN", TOKEN)
    .with_env("FLORARCH_LOG", "debug");
    let logs = fixture_logs();
    let ingest = sensor_ingest(&logs);
    let mut commands: Vec<Vec<String>> = vec![
        vec!["init".into()],
        ingest.clone(),
        vec![
            "query".into(),
            "SELECT count(*) FROM sensor_readings".into(),
        ],
        vec!["summary".into()],
        vec!["log".into(), "--json".into()],
        vec!["verify".into()],
        vec!["manifest".into()],
        vec!["mirror".into()],
        vec!["query".into(), "SELECT * FROM no_such_table".into()],
    ];
    for c in &mut commands {
        c.insert(0, "-vv".into());
    }
    for c in &commands {
        let o = client.run(url, &args(c));
        assert!(code(&o) <= 2, "{c:?}");
        assert_no_secret(&o, &format!("{c:?}"));
    }
    // Failures: a server that checks credentials and refuses these, an endpoint nobody
    // answers, a bucket that does not exist.
    let strict = Server::moto(Some(0));
    let refused = Client {
        endpoint: strict.endpoint(),
        ..client.clone()
    };
    let gone = Client {
        endpoint: format!("http://127.0.0.1:{}", free_port()),
        ..client.clone()
    };
    for (who, c) in [
        (&refused, "s3://lab/x"),
        (&gone, "s3://lab/x"),
        (&client, "s3://nobucket/x"),
    ] {
        for cmd in [vec!["-vv", "init"], vec!["-vv", "log"]] {
            let o = who.run(c, &cmd);
            assert_eq!(code(&o), 2, "{cmd:?} on {c}: {}", stderr(&o));
            assert_no_secret(&o, &format!("{cmd:?} on {c}"));
        }
    }
    for key in moto.keys("lab", "secret/") {
        let bytes = moto.object("lab", &key);
        let text = String::from_utf8_lossy(&bytes);
        assert!(
            !text.contains(SECRET) && !text.contains(TOKEN),
            "{key} holds the secret"
        );
    }
}

/// Runs `florarch ingest e57 FILE` under /usr/bin/time: (exit status, its stdout and
/// stderr, seconds, peak RSS in MiB).
fn ingest_timed(archive: &Path, file: &Path) -> (i32, String, f64, f64) {
    let marker = archive.with_extension("time");
    let start = std::time::Instant::now();
    let o = Command::new("/usr/bin/time")
        .args(["-f", "%M", "-o"])
        .arg(&marker)
        .arg(bin())
        .arg("--archive")
        .arg(archive)
        .args(["ingest", "e57"])
        .arg(file)
        .args(["--site", "s", "--timestep", "0"])
        .output()
        .expect("/usr/bin/time (Debian's time, which tests/run.sh installs)");
    let secs = start.elapsed().as_secs_f64();
    let text = std::fs::read_to_string(&marker).unwrap();
    let kib: f64 = text.lines().last().unwrap().trim().parse().unwrap();
    (code(&o), stdout(&o) + &stderr(&o), secs, kib / 1024.0)
}

/// An E57 whose XML section is a billion-laughs entity bomb is refused at once, naming the
/// file (the DTD is refused, so nothing is ever expanded), and the rest of the batch
/// proceeds; one whose XML nests 100,000 elements deep is read in bounded time and memory.
#[test]
fn hostile_e57_xml_is_refused_or_read_in_bounded_time_and_memory() {
    let (py, tools) = peers();
    let d = tempfile::tempdir().unwrap();
    let make = |kind: &str| {
        let out = d.path().join(format!("{kind}.e57"));
        let o = Command::new(&py)
            .arg(tools.join("hostile_e57.py"))
            .arg(&out)
            .args(["--kind", kind])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        out
    };
    let (bomb, deep) = (make("bomb"), make("deep"));
    let a = init(d.path());
    let (status, err, secs, mib) = ingest_timed(&a, &bomb);
    assert_eq!(status, 1, "{err}");
    assert!(
        err.contains(&bomb.display().to_string()) && err.contains("DTD"),
        "{err}"
    );
    assert!(secs < 30.0 && mib < 512.0, "{secs} s, {mib} MiB");
    let (status, err, secs, mib) = ingest_timed(&a, &deep);
    assert!(status <= 1, "{err}");
    assert!(secs < 60.0 && mib < 1024.0, "{secs} s, {mib} MiB");
    // A batch with the bomb in it: the bomb rejected alone, the good file ingested.
    let good = fixture("scans/bonsai/t00/bonsai_t00.e57");
    let o = florarch(
        &a,
        &[
            "ingest",
            "e57",
            &bomb.display().to_string(),
            &good.display().to_string(),
            "--site",
            "b",
            "--timestep",
            "1",
        ],
    );
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(scalar(&a, "SELECT count(*) FROM points WHERE site = 'b'", None) > 1000.0);
    ok(&a, &["verify"], 0);
}
