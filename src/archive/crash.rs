//! Pause points for crash tests: with `FLORARCH_TEST_PAUSE_AT=<point>` a writer stops at that
//! point (after creating the file named by `FLORARCH_TEST_PAUSE_FILE`, if set) and waits to be
//! killed. The crash tests SIGKILL it there, so every point between two durable steps of an
//! archive commit is exercised with a real killed process. Unset, this costs one env lookup.
//! With `FLORARCH_TEST_PAUSE_RESUME` as well, the writer waits only until the test deletes the
//! pause file, then goes on.
//!
//! With `FLORARCH_TEST_TRACE_POINTS=<file>` every point a writer passes is appended to the
//! file: the crash matrix learns a command's points from an uninterrupted run.
//!
//! A barrier for concurrency tests: with `FLORARCH_TEST_BARRIER=<file>` a writer announces
//! itself (`<file>.waiting.<pid>`) and waits for `<file>` to exist before it asks for the
//! writer lock, so that a test releases many writers at one instant.
//!
//! All of this is compiled only with the cargo feature `test-hooks`, which the tests enable
//! (`bash tests/run.sh`); the binary a lab builds has none of it and ignores the variables.

#[cfg(feature = "test-hooks")]
use std::time::Duration;

/// Passes the named point of a commit (see the module docs); nothing without `test-hooks`.
#[cfg(not(feature = "test-hooks"))]
#[inline(always)]
pub fn point(_name: &str) {}

/// Waits at the test barrier; nothing without `test-hooks`.
#[cfg(not(feature = "test-hooks"))]
#[inline(always)]
pub fn barrier() {}

/// Passes the named point of a commit (see the module docs).
#[cfg(feature = "test-hooks")]
pub fn point(name: &str) {
    if let Ok(trace) = std::env::var("FLORARCH_TEST_TRACE_POINTS") {
        use std::io::Write;
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(trace)
        {
            let _ = writeln!(f, "{name}");
        }
    }
    let Ok(wanted) = std::env::var("FLORARCH_TEST_PAUSE_AT") else {
        return;
    };
    if wanted != name {
        return;
    }
    if let Ok(file) = std::env::var("FLORARCH_TEST_PAUSE_FILE") {
        let _ = std::fs::write(&file, name);
        // With FLORARCH_TEST_PAUSE_RESUME the writer goes on once the test deletes the
        // file: a test that kills the S3 server under a paused writer lets it run into
        // the dead server.
        if std::env::var_os("FLORARCH_TEST_PAUSE_RESUME").is_some() {
            while std::path::Path::new(&file).exists() {
                std::thread::sleep(Duration::from_millis(20));
            }
            return;
        }
    }
    eprintln!("florarch: paused at {name} (FLORARCH_TEST_PAUSE_AT); waiting to be killed");
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}

/// Waits at the test barrier, if one is set (see the module docs).
#[cfg(feature = "test-hooks")]
pub fn barrier() {
    let Ok(file) = std::env::var("FLORARCH_TEST_BARRIER") else {
        return;
    };
    let go = std::path::PathBuf::from(&file);
    let _ = std::fs::write(format!("{file}.waiting.{}", std::process::id()), "");
    while !go.exists() {
        std::thread::sleep(Duration::from_millis(1));
    }
}
