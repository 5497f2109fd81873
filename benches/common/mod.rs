//! Helpers shared by the benchmarks: the shared folder, the peers' python, timing a command.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn shared() -> PathBuf {
    for c in [
        std::env::var("FLORARCH_SHARED").unwrap_or_default(),
        "../shared".into(),
        "/work/shared".into(),
    ] {
        if !c.is_empty() && Path::new(&c).join("tools").is_dir() {
            return PathBuf::from(c);
        }
    }
    panic!("../shared not found; set FLORARCH_SHARED");
}

pub fn python() -> String {
    std::env::var("FLORARCH_PEERS_PYTHON").unwrap_or_else(|_| {
        format!(
            "{}/.cache/florarch-peers/bin/python",
            std::env::var("HOME").unwrap_or_default()
        )
    })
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
    florarch::util::register_plot_font().unwrap_or_else(|e| panic!("{e}"));
}
