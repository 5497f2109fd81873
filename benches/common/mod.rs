//! Helpers of the benchmarks: the project's peers and generators, their python, timing a
//! command.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The project's peers and generators (tests/tools).
pub fn tools() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools")
}

/// The peers' python: FLORARCH_PEERS_PYTHON, or the venv that tests/tools/venv.sh makes from
/// tests/tools/requirements-peers.txt (made here when missing).
pub fn python() -> String {
    static PY: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    PY.get_or_init(|| {
        if let Ok(py) = std::env::var("FLORARCH_PEERS_PYTHON") {
            return py;
        }
        let o = Command::new("bash")
            .arg(tools().join("venv.sh"))
            .arg(tools().join("requirements-peers.txt"))
            .stderr(std::process::Stdio::inherit())
            .output()
            .expect("bash tests/tools/venv.sh");
        assert!(o.status.success(), "the peers' venv could not be made");
        let out = String::from_utf8_lossy(&o.stdout);
        out.lines().last().unwrap().to_string()
    })
    .clone()
}

pub fn last_json(out: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(out);
    serde_json::from_str(text.lines().last().unwrap_or("{}"))
        .unwrap_or_else(|e| panic!("{e}: {text}"))
}

/// Runs a command under /usr/bin/time: (wall seconds, peak RSS MiB, stdout).
pub fn timed(cmd: &mut Command) -> (f64, f64, Vec<u8>) {
    let marker = std::env::temp_dir().join(format!("florarch-bench-time-{}", std::process::id()));
    let prog = cmd.get_program().to_owned();
    let args: Vec<_> = cmd.get_args().map(|a| a.to_owned()).collect();
    let mut time = Command::new("/usr/bin/time");
    // The command's own environment goes with it (a child selected by a variable).
    for (k, v) in cmd.get_envs() {
        match v {
            Some(v) => time.env(k, v),
            None => time.env_remove(k),
        };
    }
    // Wall time measured here (`%e` has 10 ms steps); the peak RSS from /usr/bin/time.
    let start = std::time::Instant::now();
    let out = time
        .args(["-f", "%e %M", "-o"])
        .arg(&marker)
        .arg(prog)
        .args(args)
        .output()
        .expect("/usr/bin/time runs");
    assert!(
        out.status.code().unwrap_or(9) <= 1,
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let t = std::fs::read_to_string(&marker).unwrap();
    // After "Command exited with non-zero status 1" when it did.
    let mut f = t.lines().last().unwrap_or_default().split_whitespace();
    let _: f64 = f.next().unwrap().parse().unwrap();
    let secs = start.elapsed().as_secs_f64();
    let kib: f64 = f.next().unwrap().parse().unwrap();
    (secs, kib / 1024.0, out.stdout)
}

/// A benchmark setting from the environment, or its default.
pub fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Runs a command that must succeed (exit 0): its stdout.
pub fn must(cmd: &mut Command) -> Vec<u8> {
    let o = cmd.output().unwrap();
    assert!(
        o.status.success(),
        "{cmd:?}: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o.stdout
}

/// (median, lowest, highest) of a round's figures.
pub fn median_range(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[0], v[v.len() - 1])
}

pub fn walk_bytes(dir: &Path) -> u64 {
    let mut n = 0;
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            n += if p.is_dir() {
                walk_bytes(&p)
            } else {
                e.metadata().map(|m| m.len()).unwrap_or(0)
            };
        }
    }
    n
}

/// Files under `dir`, recursively.
pub fn walk_files(dir: &Path) -> u64 {
    let mut n = 0;
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            n += if p.is_dir() { walk_files(&p) } else { 1 };
        }
    }
    n
}

/// A hard-linked copy of the folder `from` at `to`, with a writer lock file of its own:
/// florarch changes no file of an archive in place but that lock.
pub fn linked_copy(from: &Path, to: &Path) {
    let _ = std::fs::remove_dir_all(to);
    std::fs::create_dir_all(to.parent().unwrap()).unwrap();
    let ok = Command::new("cp")
        .arg("-al")
        .arg(from)
        .arg(to)
        .status()
        .expect("cp runs")
        .success();
    assert!(ok, "cp -al {} {}", from.display(), to.display());
    let lock = to.join(".florarch.lock");
    if lock.exists() {
        std::fs::remove_file(&lock).unwrap();
        std::fs::write(&lock, b"").unwrap();
    }
}

/// Registers DejaVu Sans as plotters' "sans-serif" (the benchmarks' pictures).
#[allow(dead_code)]
pub fn register_plot_font() {
    florarch::render::register_plot_font().unwrap_or_else(|e| panic!("{e}"));
}

/// A figure of a result: median and the range of its rounds, in `unit`.
pub fn fig(median_min_max: (f64, f64, f64), unit: &str) -> serde_json::Value {
    let (m, lo, hi) = median_min_max;
    serde_json::json!({"median": m, "min": lo, "max": hi, "unit": unit})
}

/// One measured result, kept as a JSON line in benches/results/<bench>.jsonl when the run
/// is given FLORARCH_BENCH_RECORD=1 (printed either way): the machine, commit and date, the
/// figures (`florarch`, and `peer` with its `name` where one ran beside it), the ratio, the
/// goal and whether it was met, and `extra` (seeds, sizes, the command).
pub struct BenchResult<'a> {
    pub bench: &'a str,
    pub measure: &'a str,
    pub florarch: serde_json::Value,
    pub peer: Option<(&'a str, serde_json::Value)>,
    pub ratio: Option<f64>,
    pub goal: Option<&'a str>,
    pub met: Option<bool>,
    pub extra: serde_json::Value,
}

impl BenchResult<'_> {
    pub fn record(self) {
        let commit = Command::new("git")
            .args(["rev-parse", "--short", "HEAD"])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
            .unwrap_or_else(|| "unknown".into());
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split(':').nth(1))
                    .map(|s| s.trim().to_string())
            })
            .unwrap_or_else(|| "unknown CPU".into());
        let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
        let mut line = serde_json::json!({
            "bench": self.bench,
            "measure": self.measure,
            "date": chrono::Utc::now().format("%Y-%m-%d").to_string(),
            "commit": commit,
            "machine": format!("{cpu}, {cores} cores"),
            "florarch": self.florarch,
            "ratio": self.ratio.map(|r| (r * 100.0).round() / 100.0),
            "goal": self.goal,
            "met": self.met,
            "extra": self.extra,
        });
        if let Some((name, mut v)) = self.peer {
            v["name"] = name.into();
            line["peer"] = v;
        }
        let text = line.to_string();
        println!("result: {text}");
        if std::env::var("FLORARCH_BENCH_RECORD").is_ok_and(|v| v == "1") {
            use std::io::Write;
            let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/results");
            std::fs::create_dir_all(&dir).unwrap();
            let mut f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(dir.join(format!("{}.jsonl", self.bench)))
                .unwrap();
            writeln!(f, "{text}").unwrap();
        }
    }
}
