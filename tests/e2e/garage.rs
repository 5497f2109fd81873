//! The bucket tests on a real S3 server labs self-host: Garage 2.5.0 (one node, built once
//! by `tests/run.sh --stress`), which ignores conditional writes (a create replaces an
//! existing object). florarch finds that at `init`, records it in the archive's marker, and
//! makes each create there as a check, a put and a read-back after a settle: every command,
//! four writers on as many machines, objects changed behind its back and the faults of
//! `s3_faults` (a network cut, a lost answer, a killed server, a lost race, wrong
//! credentials) behave as on moto, and no commit reported made is missing. In the stress
//! tier.

use crate::bucket::*;
use crate::common::*;
use std::process::Command;

/// The archive's marker in the bucket, as JSON.
fn marker(server: &Server, prefix: &str) -> serde_json::Value {
    serde_json::from_slice(&server.object("lab", &format!("{prefix}/florarch-archive.json")))
        .unwrap()
}

/// put_race.py finds Garage's put-if-absent not atomic and moto's atomic, and `init` records
/// what it finds in each archive's marker (and removes what it probed with).
#[test]
fn init_finds_and_records_whether_the_servers_conditional_writes_are_atomic() {
    let race = |server: &Server| {
        let script = tests_dir().join("tools/put_race.py");
        Command::new(&server.python)
            .arg(&script)
            .args([&server.endpoint(), "lab", "--rounds", "50"])
            .env("AWS_REGION", &server.region)
            .env("AWS_ACCESS_KEY_ID", &server.key)
            .env("AWS_SECRET_ACCESS_KEY", &server.secret)
            .output()
            .unwrap()
    };
    let (garage, d) = garage_bucket();
    let o = race(&garage);
    assert_eq!(code(&o), 1, "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("not atomic"), "{}", stdout(&o));
    let client = Client::new(&garage, &d.path().join("machine"));
    let o = client.run("s3://lab/probed", &["init"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("conditional writes are not atomic"),
        "init says what it found: {}",
        stderr(&o)
    );
    let found = &marker(&garage, "probed")["conditional_writes"];
    // Garage 2.5.0 stores a second create of an object over the first.
    assert_eq!(found["writes"], "ignored", "{found}");
    assert!(found["doubled"].as_u64().unwrap() > 0, "{found}");
    assert!(
        garage.keys("lab", "probed/_archive_log/.probe/").is_empty(),
        "the probe's objects are removed"
    );

    let (moto, d) = bucket();
    let o = race(&moto);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    Client::new(&moto, &d.path().join("machine")).ok("s3://lab/probed", &["init"], 0);
    let found = &marker(&moto, "probed")["conditional_writes"];
    assert_eq!(found["writes"], "atomic", "{found}");
    assert_eq!(found["doubled"], 0, "{found}");
}

#[test]
fn every_command_works_on_garage_as_on_a_local_folder() {
    let (garage, d) = garage_bucket();
    crate::s3::every_command_works_as_on_a_local_folder(&garage, &d);
}

/// The case that lost commits before (4 writers × 5 commits each, every one exit 0 while the
/// archive held 17 or 18 of the 20 sources): now every commit reported is in the archive.
#[test]
fn four_writers_on_garage_lose_no_commit() {
    let (garage, d) = garage_bucket();
    crate::s3::writers_on_many_machines(&garage, &d, 4, 5, 1);
}

#[test]
fn objects_changed_behind_florarchs_back_on_garage_are_named_and_restored() {
    let (garage, d) = garage_bucket();
    crate::bucket_truth::objects_changed_behind_florarchs_back(&garage, &d);
}

/// Garage checks credentials itself: the server of the wrong-credentials case is the same.
#[test]
fn faults_on_garage_are_clear_errors_and_the_next_writer_repairs() {
    let (garage, d) = garage_bucket();
    crate::s3_faults::faults_are_clear_errors_and_the_next_writer_repairs(&garage, &garage, &d);
}

#[test]
fn a_lost_answer_on_garage_is_known_for_the_writers_own() {
    let (garage, d) = garage_bucket();
    crate::s3_faults::a_lost_answer_is_known_for_the_writers_own(&garage, &d);
}

/// Garage keeps its objects on disk: it is started again on the same folder.
#[test]
fn a_killed_garage_mid_commit_is_a_clear_error_and_the_next_writer_repairs() {
    let (mut garage, d) = garage_bucket();
    crate::s3_faults::a_killed_server_is_a_clear_error_and_the_next_writer_repairs(&mut garage, &d);
}

#[test]
fn a_commit_that_loses_a_race_on_garage_runs_again_and_commits_once() {
    let (garage, d) = garage_bucket();
    crate::s3_faults::a_lost_race_runs_again_and_commits_once(&garage, &d);
}
