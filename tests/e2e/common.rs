//! Helpers: run the binary, locate fixtures, vendored data and the Python peers, read query
//! results.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The florarch binary under test: cargo's build, or `FLORARCH_TEST_BIN` (a copy kept
/// apart, say for a long stress loop while the tree is rebuilt).
pub fn bin() -> String {
    std::env::var("FLORARCH_TEST_BIN").unwrap_or_else(|_| env!("CARGO_BIN_EXE_florarch").into())
}

pub fn florarch(archive: &Path, args: &[&str]) -> Output {
    Command::new(bin())
        .arg("--archive")
        .arg(archive)
        .args(args)
        .env_remove("FLORARCH_TEST_PAUSE_AT")
        .output()
        .expect("florarch runs")
}

pub fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs and asserts the exit status, showing stderr on failure.
pub fn ok(archive: &Path, args: &[&str], want: i32) -> String {
    let o = florarch(archive, args);
    assert_eq!(
        code(&o),
        want,
        "florarch {args:?}\nstdout: {}\nstderr: {}",
        stdout(&o),
        stderr(&o)
    );
    stdout(&o)
}

pub fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(rel)
}

pub fn fixture_logs() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(fixture("sensors/hcsr04"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

/// The tests' own folder (`tests/`): the Python peers and generators under `tools/`, the
/// vendored public sample files under `data/`.
pub fn tests_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests")
}

/// The python of a venv made from `tests/tools/<requirements>.txt` by `tests/tools/venv.sh`
/// (made once per test process; `env` names a python to use instead). A venv that cannot be
/// made fails the test, naming the requirements file: nothing is skipped.
fn venv_python(env: &str, requirements: &str) -> String {
    if let Some(py) = std::env::var_os(env) {
        return py.to_string_lossy().into_owned();
    }
    let tools = tests_dir().join("tools");
    let o = Command::new("bash")
        .arg(tools.join("venv.sh"))
        .arg(tools.join(requirements))
        .stderr(std::process::Stdio::inherit())
        .output()
        .unwrap_or_else(|e| panic!("bash tests/tools/venv.sh {requirements}: {e}"));
    assert!(
        o.status.success(),
        "tests/tools/{requirements}: its venv could not be made (tests/tools/venv.sh)"
    );
    let out = String::from_utf8_lossy(&o.stdout);
    out.lines()
        .last()
        .expect("venv.sh prints the python")
        .to_string()
}

/// The peers' python (tests/tools/requirements-peers.txt, or FLORARCH_PEERS_PYTHON) and the
/// tools folder.
pub fn peers() -> (String, PathBuf) {
    static PY: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    let py = PY.get_or_init(|| venv_python("FLORARCH_PEERS_PYTHON", "requirements-peers.txt"));
    (py.clone(), tests_dir().join("tools"))
}

/// The scale-out engines' and moto's python (tests/tools/requirements-scaleout.txt, or
/// FLORARCH_SCALEOUT_PYTHON).
pub fn scaleout_python() -> String {
    static PY: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    PY.get_or_init(|| venv_python("FLORARCH_SCALEOUT_PYTHON", "requirements-scaleout.txt"))
        .clone()
}

/// python deltalake, polars and DuckDB read every Delta table of `archive` with florarch's
/// rows (tests/tools/check_delta_interop.py --content); returns its summary line.
pub fn assert_engines_agree(archive: &Path) -> serde_json::Value {
    let (python, tools) = peers();
    let o = Command::new(&python)
        .arg(tools.join("check_delta_interop.py"))
        .arg(archive)
        .arg("--content")
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "interop check of {} failed:\n{out}\n{}",
        archive.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    let last: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(last["agree"], serde_json::json!(true), "{out}");
    last
}

/// A vendored public sample file or folder under tests/data (see tests/data/SOURCES.md).
pub fn data(rel: &str) -> PathBuf {
    let p = tests_dir().join("data").join(rel);
    assert!(p.exists(), "tests/data/{rel} is missing from the checkout");
    p
}

/// The synthetic red-marker sequence of seed 0 (10 frames, 24 markers, occlusion from frame 6,
/// exact truth in gt.csv), made once per test process by tests/tools/synth_markers.py.
pub fn synth_markers_seed0() -> PathBuf {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("synth-markers-seed0-{}", std::process::id()));
        let (py, tools) = peers();
        let o = Command::new(py)
            .arg(tools.join("synth_markers.py"))
            .arg(&dir)
            .args(["--seed", "0"])
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "synth_markers.py: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        dir
    })
    .clone()
}

/// The stress tier (`FLORARCH_STRESS=1`, as `bash tests/run.sh --stress` runs it): the heavy
/// tests run their full case (8 × 50 writers, every kill point, every random kill); the default
/// tier runs one smaller case of each kind.
pub fn stress() -> bool {
    std::env::var("FLORARCH_STRESS").is_ok_and(|v| v == "1")
}

/// `default` in the default tier, `stress` in the stress tier (see [`stress`]).
pub fn tier<T>(default: T, stress_case: T) -> T {
    if stress() {
        stress_case
    } else {
        default
    }
}

pub fn init(dir: &Path) -> PathBuf {
    let a = dir.join("archive");
    ok(&a, &["init"], 0);
    a
}

pub fn ingest(archive: &Path, files: &[PathBuf]) -> Output {
    let mut args: Vec<String> = vec!["ingest".into(), "sensors".into()];
    args.extend(files.iter().map(|f| f.display().to_string()));
    args.extend([
        "--kind".into(),
        "ultrasonic".into(),
        "--device".into(),
        "pi".into(),
    ]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    florarch(archive, &refs)
}

/// A query's CSV output as lines (header first).
pub fn query_csv(archive: &Path, sql: &str, as_of: Option<&str>) -> Vec<String> {
    let mut args = vec!["query", sql, "--format", "csv"];
    if let Some(v) = as_of {
        args.extend(["--as-of", v]);
    }
    ok(archive, &args, 0).lines().map(String::from).collect()
}

/// A single number from a one-row, one-column query.
pub fn scalar(archive: &Path, sql: &str, as_of: Option<&str>) -> f64 {
    let lines = query_csv(archive, sql, as_of);
    assert_eq!(lines.len(), 2, "{lines:?}");
    lines[1]
        .parse()
        .unwrap_or_else(|_| panic!("not a number: {lines:?}"))
}

/// The content a run leaves that must not depend on how it got there: every reading, and the
/// sources with their outcome (run ids and times differ between runs by design).
pub fn content(archive: &Path) -> Vec<String> {
    let mut v = query_csv(
        archive,
        "SELECT source_sha256, source_line, sensor_id, ts_ns, value, quality, seq, device_id FROM sensor_readings ORDER BY source_sha256, source_line, sensor_id",
        None,
    );
    v.extend(query_csv(
        archive,
        "SELECT sha256, status, rows, quarantined FROM sources WHERE status <> 'rejected' ORDER BY sha256",
        None,
    ));
    v.extend(query_csv(
        archive,
        "SELECT source_sha256, line, reason FROM quarantine ORDER BY source_sha256, line",
        None,
    ));
    v
}

/// Independent count of readings in a wide CSV: data lines with the header's field count,
/// times the number of sensor columns (parsed here without florarch).
pub fn expected_readings(path: &Path) -> (usize, f64) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return (0, 0.0);
    };
    let names: Vec<&str> = header.split(',').collect();
    let sensors: Vec<usize> = (0..names.len())
        .filter(|&i| names[i] != "Time" && names[i] != "ObjectClass")
        .collect();
    let complete = text.ends_with('\n');
    let all: Vec<&str> = text.lines().skip(1).collect();
    let (mut n, mut sum) = (0, 0.0);
    for (i, l) in all.iter().enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        if *l == header || f.len() != names.len() || (!complete && i == all.len() - 1) {
            continue;
        }
        for &s in &sensors {
            n += 1;
            if let Ok(v) = f[s].parse::<f64>() {
                sum += v * 10.0;
            }
        }
    }
    (n, sum)
}

/// Asserts two contents are equal, showing only the first difference.
pub fn assert_same(got: &[String], want: &[String], what: &str) {
    if got == want {
        return;
    }
    let first = got
        .iter()
        .zip(want)
        .position(|(a, b)| a != b)
        .unwrap_or(got.len().min(want.len()));
    panic!(
        "{what}: {} lines vs {} expected; first difference at line {first}:\n  got:  {:?}\n  want: {:?}",
        got.len(),
        want.len(),
        got.get(first),
        want.get(first)
    );
}

/// Spawns florarch with `args`, to pause at `point` (see src/archive/crash.rs), and waits
/// until it is there; the caller then kills it or lets it hold the archive.
pub fn spawn_paused(args: &[&std::ffi::OsStr], point: &str, marker: &Path) -> std::process::Child {
    let mut child = Command::new(bin())
        .args(args)
        .env("FLORARCH_TEST_PAUSE_AT", point)
        .env("FLORARCH_TEST_PAUSE_FILE", marker)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn florarch");
    wait_for(marker, &mut child);
    child
}

/// Runs florarch with `args` to `point` and SIGKILLs it there.
pub fn killed_at(args: &[&std::ffi::OsStr], point: &str, marker: &Path) {
    let mut child = spawn_paused(args, point, marker);
    child.kill().expect("SIGKILL");
    child.wait().unwrap();
}

/// Waits for a paused writer's marker file.
pub fn wait_for(marker: &Path, child: &mut std::process::Child) {
    let start = std::time::Instant::now();
    while !marker.exists() {
        if let Ok(Some(status)) = child.try_wait() {
            panic!("writer exited ({status}) before reaching its pause point");
        }
        assert!(
            start.elapsed() < std::time::Duration::from_secs(60),
            "pause point not reached"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// A new archive with the real HC-SR04 logs of tests/data ingested, and the files.
pub fn real_hcsr04_archive() -> (tempfile::TempDir, PathBuf, Vec<PathBuf>) {
    let dir = data("sensors/hcsr04");
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let o = ingest(&a, &files);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    (d, a, files)
}

/// The JSON report a command printed (`--json`: its last line of stdout).
pub fn report(o: &Output) -> serde_json::Value {
    serde_json::from_str(stdout(o).lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("{e}: {}", stdout(o)))
}

/// (file name, status) of every source of a run or ingest report.
pub fn statuses(r: &serde_json::Value) -> Vec<(String, String)> {
    r["sources"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let p = s["path"].as_str().unwrap();
            let name = Path::new(p)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned();
            (name, s["status"].as_str().unwrap().to_string())
        })
        .collect()
}

/// Copies a folder tree (fixtures into a drop folder, an archive before a kill).
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

/// The archive's tables: one per file of schemas/.
pub fn table_count() -> usize {
    std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "toml"))
        })
        .count()
}

/// Runs `py` with `args`, which must succeed; its stdout.
pub fn run_py(py: &str, args: &[&std::ffi::OsStr]) -> String {
    let o = Command::new(py).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Two timesteps of a growing plant (tests/tools/make_growth_pair.py, `points` each, seeded)
/// as `dir`/t0.parquet and `dir`/t1.parquet.
pub fn growth_pair(dir: &Path, points: usize, seed: u64) -> (PathBuf, PathBuf) {
    let (py, tools) = peers();
    let (t0, t1) = (dir.join("t0.parquet"), dir.join("t1.parquet"));
    run_py(
        &py,
        &[
            tools.join("make_growth_pair.py").as_os_str(),
            t0.as_os_str(),
            t1.as_os_str(),
            "--points".as_ref(),
            points.to_string().as_ref(),
            "--seed".as_ref(),
            seed.to_string().as_ref(),
        ],
    );
    (t0, t1)
}
