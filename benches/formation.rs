//! Formation-space benchmark (issue 15), side by side in one run: steps per second of the
//! majority rule (random ties, Moore window, periodic) against tests/tools/peer_ca_numpy.py
//! (numpy, box filter by cumulative sums) for r = 1, 3, 5 and s = 2, 5 on 100×100 and
//! 1000×1000; then the Fig. 8 experiment end to end (start-up and commit included) and the
//! phase-space enumeration (4×4 binary against the peer, 5×5 binary alone: the peer stops at
//! 2^24 configurations).
//!
//!     cargo bench --bench formation
//!
//! Both sides run as processes on the same grids and step counts, three rounds in which the
//! side that goes first alternates, medians with their range.
//! Steps/s are the update phase as each side reports it: the peer times its updates; florarch
//! its updates for one run, and the wall time of the runs (final characteristics included)
//! for two runs side by side. numpy runs on one core; florarch is shown on one thread and on
//! both cores (two runs side by side on 100×100, a run's rows split on 1000×1000). Needs the peers' venv (FLORARCH_PEERS_PYTHON, or the venv of tests/tools/requirements-peers.txt).

use std::process::Command;
use std::time::Instant;

mod common;
use common::*;

const ROUNDS: usize = 3;

fn show((m, lo, hi): (f64, f64, f64)) -> String {
    format!("{m:.0} ({lo:.0}–{hi:.0})")
}

struct Sides {
    archive: std::path::PathBuf,
    py: String,
    tools: std::path::PathBuf,
    bin: &'static str,
}

/// One grid workload, as both sides take it.
#[derive(Clone, Copy)]
struct Workload {
    size: usize,
    states: u8,
    radius: u32,
    steps: usize,
    seed: u64,
}

impl Workload {
    fn args(&self) -> Vec<String> {
        [
            ("--size", self.size.to_string()),
            ("--states", self.states.to_string()),
            ("--radius", self.radius.to_string()),
            ("--steps", self.steps.to_string()),
            ("--seed", self.seed.to_string()),
        ]
        .into_iter()
        .flat_map(|(k, v)| [k.to_string(), v])
        .collect()
    }
}

impl Sides {
    fn peer_steps_per_s(&self, w: Workload) -> f64 {
        let o = Command::new(&self.py)
            .arg(self.tools.join("peer_ca_numpy.py"))
            .args(w.args())
            .args(["--tie", "random"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        last_json(&o.stdout)["steps_per_s"].as_f64().unwrap()
    }

    /// florarch's updates per second over `runs` runs on `threads` threads.
    fn ours_steps_per_s(&self, w: Workload, runs: usize, threads: usize) -> f64 {
        let o = Command::new(self.bin)
            .arg("--archive")
            .arg(&self.archive)
            .args(["formation", "simulate", "--json", "--run-to-limit"])
            .args(w.args())
            .args([
                "--runs",
                &runs.to_string(),
                "--threads",
                &threads.to_string(),
            ])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j = last_json(&o.stdout);
        // One run: its updates' own time, as the peer times its updates. Runs side by side:
        // the wall time of all runs, characteristics included (a little against florarch).
        let key = if runs == 1 {
            "update_seconds"
        } else {
            "simulate_seconds"
        };
        j["steps_computed"].as_f64().unwrap() / j[key].as_f64().unwrap()
    }
}

fn wall(cmd: &mut Command) -> f64 {
    let t = Instant::now();
    let o = cmd.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    t.elapsed().as_secs_f64()
}

fn main() {
    let work = std::env::temp_dir().join("florarch-bench-formation");
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).unwrap();
    let sides = Sides {
        archive: work.join("archive"),
        py: python(),
        tools: tools(),
        bin: env!("CARGO_BIN_EXE_florarch"),
    };
    assert!(Command::new(sides.bin)
        .arg("init")
        .arg("--archive")
        .arg(&sides.archive)
        .output()
        .unwrap()
        .status
        .success());
    let mut json = vec![];
    println!("majority rule, steps/s (random ties), median (range) of {ROUNDS} rounds");
    println!(
        "  {:<11} {:>3} {:>3} {:>18} {:>20} {:>20} {:>8} {:>8}",
        "grid",
        "s",
        "r",
        "numpy (1 core)",
        "florarch 1 thread",
        "florarch 2 cores",
        "1 thr ×",
        "2 cores ×"
    );
    // Both sides take the same steps of the same grids.
    for (size, steps) in [(100usize, 400usize), (1000, 20)] {
        for states in [2u8, 5] {
            for radius in [1u32, 3, 5] {
                let (mut peer, mut one, mut two) = (vec![], vec![], vec![]);
                for round in 0..ROUNDS {
                    let w = Workload {
                        size,
                        states,
                        radius,
                        steps,
                        seed: round as u64 + 1,
                    };
                    // Both cores: two runs side by side, or one run's rows split.
                    let runs = if size <= 100 { 2 } else { 1 };
                    // The side that goes first alternates from round to round.
                    if round % 2 == 1 {
                        one.push(sides.ours_steps_per_s(w, 1, 1));
                        two.push(sides.ours_steps_per_s(w, runs, 2));
                    }
                    peer.push(sides.peer_steps_per_s(w));
                    if round % 2 == 0 {
                        one.push(sides.ours_steps_per_s(w, 1, 1));
                        two.push(sides.ours_steps_per_s(w, runs, 2));
                    }
                }
                let (p, o, t) = (median_range(peer), median_range(one), median_range(two));
                println!(
                    "  {:<11} {:>3} {:>3} {:>18} {:>20} {:>20} {:>8.1} {:>8.1}",
                    format!("{size}×{size}"),
                    states,
                    radius,
                    show(p),
                    show(o),
                    show(t),
                    o.0 / p.0,
                    t.0 / p.0
                );
                if size == 100 && states == 5 && radius == 5 {
                    BenchResult {
                        bench: "formation",
                        measure: "majority rule 100×100, r 5, 5 states, random ties: steps/s",
                        florarch: fig(t, "steps/s"),
                        peer: Some(("numpy (peer_ca_numpy.py)", fig(p, "steps/s"))),
                        ratio: Some(t.0 / p.0),
                        goal: Some("florarch ≥ 20× the peer"),
                        met: Some(t.0 / p.0 >= 20.0),
                        extra: serde_json::json!({"rounds": ROUNDS, "one_thread_ratio": o.0 / p.0}),
                    }
                    .record();
                }
                json.push(serde_json::json!({
                    "size": size, "states": states, "radius": radius,
                    "numpy_steps_per_s": p, "florarch_1_thread_steps_per_s": o,
                    "florarch_2_cores_steps_per_s": t,
                    "ratio_1_thread": o.0 / p.0, "ratio_2_cores": t.0 / p.0,
                }));
            }
        }
    }
    // Fig. 8: 4 × 5 setups × 5 runs of 100 steps on 100×100, committed.
    let fig8: Vec<f64> = (0..ROUNDS)
        .map(|_| {
            wall(
                Command::new(sides.bin)
                    .arg("--archive")
                    .arg(&sides.archive)
                    .args([
                        "formation",
                        "simulate",
                        "--states",
                        "2..5",
                        "--radius",
                        "1..5",
                    ])
                    .args([
                        "--size", "100", "--steps", "100", "--runs", "5", "--seed", "1",
                    ]),
            )
        })
        .collect();
    let fig8 = median_range(fig8);
    println!(
        "Fig. 8 experiment (formation simulate --states 2..5 --radius 1..5 --size 100 --steps 100 --runs 5), wall incl. start-up and commit: {:.2} s ({:.2}–{:.2})",
        fig8.0, fig8.1, fig8.2
    );
    BenchResult {
        bench: "formation",
        measure: "the Fig. 8 experiment (20 setups × 5 runs, 100×100), committed",
        florarch: fig(fig8, "s"),
        peer: None,
        ratio: None,
        goal: Some("< 2 s"),
        met: Some(fig8.0 < 2.0),
        extra: serde_json::json!({"rounds": ROUNDS}),
    }
    .record();
    // Phase spaces.
    let enumerate = |w: usize| {
        let mut c = Command::new(sides.bin);
        c.args([
            "formation",
            "enumerate",
            "--states",
            "2",
            "--radius",
            "1",
            "--tie",
            "keep",
        ])
        .args([
            "--width",
            &w.to_string(),
            "--height",
            &w.to_string(),
            "--json",
        ]);
        c
    };
    let (mut ours4, mut peer4) = (vec![], vec![]);
    for round in 0..ROUNDS {
        let peer = || {
            wall(
                Command::new(&sides.py)
                    .arg(sides.tools.join("peer_ca_numpy.py"))
                    .args([
                        "--enumerate",
                        "--width",
                        "4",
                        "--height",
                        "4",
                        "--tie",
                        "keep",
                    ]),
            )
        };
        if round % 2 == 1 {
            peer4.push(peer());
        }
        ours4.push(wall(&mut enumerate(4)));
        if round % 2 == 0 {
            peer4.push(peer());
        }
    }
    let (ours4, peer4) = (median_range(ours4), median_range(peer4));
    println!(
        "4×4 binary phase space (65,536 configurations), wall: florarch {:.3} s ({:.3}–{:.3}), numpy {:.3} s ({:.3}–{:.3})",
        ours4.0, ours4.1, ours4.2, peer4.0, peer4.1, peer4.2
    );
    let mut five = vec![];
    let mut rss = 0.0f64;
    for _ in 0..ROUNDS {
        let (secs, mib, _) = timed(&mut enumerate(5));
        five.push(secs);
        rss = rss.max(mib);
    }
    let five = median_range(five);
    println!(
        "5×5 binary phase space (33,554,432 configurations), wall: florarch {:.2} s ({:.2}–{:.2}), peak RSS {:.0} MiB",
        five.0, five.1, five.2, rss
    );
    json.push(serde_json::json!({
        "fig8_wall_s": fig8, "enumerate_4x4_s": ours4, "peer_enumerate_4x4_s": peer4,
        "enumerate_5x5_s": five, "enumerate_5x5_peak_rss_mib": rss,
    }));
    println!("{}", serde_json::Value::Array(json));
}
