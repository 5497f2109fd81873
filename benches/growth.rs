//! Growth-history benchmark (issue 17), release build, every tool as a process on the same
//! two cores, rounds alternated, medians with their ranges:
//!
//! 1. cloud-to-cloud change, 2 M points against 2 M (tests/tools/make_growth_pair.py):
//!    `florarch c2c` against scipy's cKDTree (tests/tools/peer_c2c_scipy.py, workers=2) and
//!    CloudCompare (Debian's 2.11, headless, `-C2C_DIST -MAX_TCOUNT 2` on the same points as
//!    PLY), build + query time of each (CloudCompare's own computation time), wall time and
//!    peak RSS, the results compared;
//! 2. M3C2 of the same pair, every point of the earlier file a core point: `florarch m3c2`
//!    against py4dgeo 1.2 (tests/tools/peer_m3c2_py4dgeo.py, OMP_NUM_THREADS=2), trees and
//!    computation of each, wall time and peak RSS, the results compared;
//! 3. `derive growth` of a 20 M-point timestep against a 20 M-point one (the pair at 20 M,
//!    ingested as LAS): wall time and peak RSS (goal 1.5 GiB), as by default (tiles of at most
//!    12 M reference points), in one tree, and in tiles of 5 M;
//! 4. `derive growth` of an 18-timestep site of 6 M points a timestep
//!    (tests/tools/synth_growth.py): time per timestep;
//! 5. box pruning on a 3-scan E57 of 20 M records (16 M valid, tests/tools/make_big_e57.py):
//!    rows read by boxes of 1 % of the bounding volume, and the ingest time, with row groups of
//!    1 Mi rows (FLORARCH_ROW_GROUP_ROWS=1048576, the old layout) and of 16 Ki (the default).
//!
//!     cargo bench --bench growth     # FLORARCH_GROWTH_BENCH=c2c,m3c2,big,site,box (all by default)
//!
//! Data is made once into $FLORARCH_GROWTH_BENCH_DIR (default /tmp/florarch-bench-growth;
//! seeded) and reused. Needs the peers' venv (FLORARCH_PEERS_PYTHON) and CloudCompare
//! (`apt-get install cloudcompare`, or FLORARCH_CLOUDCOMPARE).

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::*;

const ROUNDS: usize = 5;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_florarch")
}

fn run(cmd: &mut Command) -> Vec<u8> {
    let o = cmd.output().unwrap();
    assert!(
        o.status.code().unwrap_or(9) <= 1,
        "{cmd:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o.stdout
}

fn florarch(archive: &Path) -> Command {
    let mut c = Command::new(bin());
    c.arg("--archive").arg(archive);
    c
}

fn synth_growth() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools/synth_growth.py")
}

/// make_growth_pair.py at `points` into `dir` (kept when there).
fn pair(dir: &Path, points: usize) -> (PathBuf, PathBuf) {
    let (a, b) = (dir.join("t0.parquet"), dir.join("t1.parquet"));
    if !b.exists() {
        std::fs::create_dir_all(dir).unwrap();
        let t = std::time::Instant::now();
        run(Command::new(python())
            .arg(tools().join("make_growth_pair.py"))
            .arg(&a)
            .arg(&b)
            .args(["--points", &points.to_string(), "--seed", "0"]));
        eprintln!(
            "{points}-point pair made in {:.0} s",
            t.elapsed().as_secs_f64()
        );
    }
    (a, b)
}

/// An archive of `dir`'s LAS timesteps (t{k}/plant.las) as site `site` (kept when there).
fn archive_of(dir: &Path, site: &str) -> PathBuf {
    let archive = dir.join("archive");
    if archive.join("florarch-archive.json").exists() {
        return archive;
    }
    run(florarch(&archive).arg("init"));
    let t = std::time::Instant::now();
    let mut k = 0;
    while dir.join(format!("t{k}")).is_dir() {
        run(florarch(&archive)
            .args(["ingest", "las", "--site", site, "--timestep"])
            .arg(k.to_string())
            .arg(dir.join(format!("t{k}/plant.las"))));
        k += 1;
    }
    eprintln!(
        "{k} timesteps ingested in {:.0} s",
        t.elapsed().as_secs_f64()
    );
    archive
}

/// A fresh copy of `archive` (so every round derives from scratch).
fn copy_of(archive: &Path, to: &Path) -> PathBuf {
    let _ = std::fs::remove_dir_all(to);
    run(Command::new("cp").arg("-r").arg(archive).arg(to));
    to.to_path_buf()
}

fn report(name: &str, v: Vec<f64>, unit: &str) -> (f64, f64, f64) {
    let (m, lo, hi) = median_range(v);
    println!("  {name}: {m:.3} {unit} ({lo:.3}-{hi:.3})");
    (m, lo, hi)
}

fn c2c(dir: &Path) {
    let (a, b) = pair(&dir.join("pair2m"), 2_000_000);
    let (mut ours, mut peer) = ((vec![], vec![], vec![]), (vec![], vec![], vec![]));
    let mut cc = (vec![], vec![], vec![]);
    let (mut ours_json, mut peer_json, mut cc_mean) = (None, None, None);
    // CloudCompare reads PLY: the same points, written once.
    let (a_ply, b_ply) = (a.with_extension("ply"), b.with_extension("ply"));
    for (from, to) in [(&a, &a_ply), (&b, &b_ply)] {
        if !to.exists() {
            run(Command::new(python())
                .arg(tools().join("parquet_to_ply.py"))
                .arg(from)
                .arg(to));
        }
    }
    // The three sides take turns going first.
    for round in 0..ROUNDS {
        for side in (0..3).map(|k| (k + round) % 3) {
            match side {
                0 => {
                    let (w, rss, out) = timed(
                        Command::new(bin())
                            .args(["--json", "c2c"])
                            .arg(&a)
                            .arg(&b)
                            .args(["--threads", "2"]),
                    );
                    let v = last_json(&out);
                    ours.0.push(
                        v["build_seconds"].as_f64().unwrap() + v["query_seconds"].as_f64().unwrap(),
                    );
                    ours.1.push(w);
                    ours.2.push(rss);
                    ours_json = Some(v);
                }
                1 => {
                    let (w, rss, out) = timed(
                        Command::new(python())
                            .arg(tools().join("peer_c2c_scipy.py"))
                            .arg(&a)
                            .arg(&b)
                            .args(["--workers", "2"]),
                    );
                    let v = last_json(&out);
                    peer.0.push(
                        v["build_seconds"].as_f64().unwrap() + v["query_seconds"].as_f64().unwrap(),
                    );
                    peer.1.push(w);
                    peer.2.push(rss);
                    peer_json = Some(v);
                }
                _ => {
                    let (w, rss, out) = timed(
                        Command::new(cloudcompare())
                            .env("QT_QPA_PLATFORM", "offscreen")
                            .args(["-SILENT", "-NO_TIMESTAMP", "-AUTO_SAVE", "OFF", "-O"])
                            .arg(&b_ply)
                            .arg("-O")
                            .arg(&a_ply)
                            .args(["-C2C_DIST", "-MAX_TCOUNT", "2"]),
                    );
                    let (seconds, mean) = cloudcompare_c2c(&out);
                    cc.0.push(seconds);
                    cc.1.push(w);
                    cc.2.push(rss);
                    cc_mean = Some(mean);
                }
            }
        }
    }
    let (o, p) = (ours_json.unwrap(), peer_json.unwrap());
    println!("C2C 2 M against 2 M points, 2 threads / workers=2, {ROUNDS} alternated rounds:");
    let ob3 = report("florarch c2c, build + query", ours.0, "s");
    let pb3 = report("scipy cKDTree, build + query", peer.0, "s");
    let ow = report("florarch c2c, wall (load included)", ours.1, "s").0;
    let pw = report(
        "scipy peer, wall (python start and load included)",
        peer.1,
        "s",
    )
    .0;
    let orss = report("florarch peak RSS", ours.2, "MiB");
    let prss = report("scipy peak RSS", peer.2, "MiB");
    let (ob, pb) = (ob3.0, pb3.0);
    BenchResult {
        bench: "growth",
        measure: "c2c, 2 M points against 2 M, build + query",
        florarch: fig(ob3, "s"),
        peer: Some(("scipy cKDTree (workers=2)", fig(pb3, "s"))),
        ratio: Some(pb / ob),
        goal: Some("florarch ≥ 4× faster"),
        met: Some(pb / ob >= 4.0),
        extra: serde_json::json!({"rounds": ROUNDS, "wall_ratio": pw / ow,
            "peak_rss_mib": {"florarch": orss.0, "scipy": prss.0}}),
    }
    .record();
    println!(
        "  build + query {:.2}x faster than scipy (goal 4x: {}); wall {:.2}x",
        pb / ob,
        if pb / ob >= 4.0 { "met" } else { "NOT met" },
        pw / ow
    );
    let cc3 = report("CloudCompare C2C_DIST, its computation", cc.0, "s");
    let ccw = report(
        "CloudCompare, wall (start and PLY load included)",
        cc.1,
        "s",
    )
    .0;
    let ccrss = report("CloudCompare peak RSS", cc.2, "MiB");
    BenchResult {
        bench: "growth",
        measure: "c2c, 2 M points against 2 M, against CloudCompare",
        florarch: fig(ob3, "s"),
        peer: Some(("CloudCompare 2.11 -C2C_DIST -MAX_TCOUNT 2", fig(cc3, "s"))),
        ratio: Some(cc3.0 / ob),
        goal: None,
        met: None,
        extra: serde_json::json!({"rounds": ROUNDS, "wall_ratio": ccw / ow,
            "peak_rss_mib": {"florarch": orss.0, "cloudcompare": ccrss.0}}),
    }
    .record();
    println!(
        "  {:.2}x CloudCompare's speed (its computation against build + query); wall {:.2}x",
        cc3.0 / ob,
        ccw / ow
    );
    let s = &o["summary"];
    let cc_mean = cc_mean.unwrap();
    let d = (s["mean_m"].as_f64().unwrap() - cc_mean).abs();
    println!("  CloudCompare's mean {cc_mean:.9} m, |florarch - CloudCompare| = {d:.1e} m");
    // CloudCompare prints its mean to 6 decimals ("Mean distance = 0.001385").
    assert!(d <= 1e-6, "CloudCompare's mean differs by {d}");
    for (ours, theirs) in [
        ("mean_m", "mean"),
        ("median_m", "median"),
        ("p95_m", "p95"),
        ("max_m", "max"),
    ] {
        let d = (s[ours].as_f64().unwrap() - p[theirs].as_f64().unwrap()).abs();
        println!(
            "  {theirs}: {:.9} m, |florarch - scipy| = {d:.1e} m",
            s[ours].as_f64().unwrap()
        );
        assert!(d <= 1e-9, "{theirs} differs by {d}");
    }
}

/// CloudCompare's binary: FLORARCH_CLOUDCOMPARE, or Debian's (`apt-get install cloudcompare`).
fn cloudcompare() -> String {
    let cc = std::env::var("FLORARCH_CLOUDCOMPARE").unwrap_or("CloudCompare".into());
    let found = Command::new("sh")
        .args(["-c", &format!("command -v {cc}")])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(found, "no {cc}: install Debian's cloudcompare (apt-get install cloudcompare) or set FLORARCH_CLOUDCOMPARE");
    cc
}

/// CloudCompare's C2C log: (its computation in seconds, the mean distance in m).
fn cloudcompare_c2c(out: &[u8]) -> (f64, f64) {
    let text = String::from_utf8_lossy(out);
    let number_after = |tag: &str| -> Option<f64> {
        let line = text.lines().find(|l| l.contains(tag))?;
        let rest = &line[line.find(tag)? + tag.len()..];
        rest.split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-' || c == 'e'))
            .find(|t| !t.is_empty())?
            .parse()
            .ok()
    };
    let seconds = number_after("[ComputeDistances] Time:")
        .unwrap_or_else(|| panic!("no computation time in CloudCompare's log: {text}"));
    let mean = number_after("[ComputeDistances] Mean distance =")
        .unwrap_or_else(|| panic!("no mean distance in CloudCompare's log: {text}"));
    (seconds, mean)
}

/// M3C2 rounds (py4dgeo takes minutes a round on 2 M core points).
const M3C2_ROUNDS: usize = 3;

fn m3c2(dir: &Path) {
    let (a, b) = pair(&dir.join("pair2m"), 2_000_000);
    let params = [
        "--normal-radius",
        "0.01",
        "--cyl-radius",
        "0.005",
        // An odd number of py4dgeo's segments (21), which count the core point once.
        "--max-depth",
        "0.105",
        "--registration-error",
        "0.0005",
    ];
    let (ours_out, peer_out) = (
        dir.join("m3c2-ours.parquet"),
        dir.join("m3c2-py4dgeo.parquet"),
    );
    let (mut ours, mut peer) = ((vec![], vec![], vec![]), (vec![], vec![], vec![]));
    let mut summary = None;
    for round in 0..M3C2_ROUNDS {
        // The side that goes first alternates.
        for side in [round % 2, (round + 1) % 2] {
            if side == 0 {
                let (w, rss, out) = timed(
                    Command::new(bin())
                        .args(["--json", "m3c2"])
                        .arg(&a)
                        .arg(&b)
                        .args(params)
                        .args(["--threads", "2", "--out"])
                        .arg(&ours_out),
                );
                let v = last_json(&out);
                ours.0.push(
                    v["build_seconds"].as_f64().unwrap() + v["compute_seconds"].as_f64().unwrap(),
                );
                ours.1.push(w);
                ours.2.push(rss);
                summary = Some(v["summary"].clone());
                continue;
            }
            // Every point of the earlier file is a core point: py4dgeo reads them from it.
            let (w, rss, out) = timed(
                Command::new(python())
                    .env("OMP_NUM_THREADS", "2")
                    .arg(tools().join("peer_m3c2_py4dgeo.py"))
                    .arg(&a)
                    .arg(&b)
                    .arg(&a)
                    .arg(&peer_out)
                    .args(params),
            );
            peer.0.push(last_json(&out)["seconds"].as_f64().unwrap());
            peer.1.push(w);
            peer.2.push(rss);
        }
    }
    println!("M3C2, 2 M core points of a 2 M-point pair, 2 threads each, {M3C2_ROUNDS} alternated rounds:");
    let o = report("florarch m3c2, trees + normals + cylinders", ours.0, "s");
    let p = report("py4dgeo 1.2, epochs + normals + cylinders", peer.0, "s");
    let ow = report("florarch m3c2, wall (load and write included)", ours.1, "s").0;
    let pw = report(
        "py4dgeo peer, wall (python start, load and write included)",
        peer.1,
        "s",
    )
    .0;
    let orss = report("florarch peak RSS", ours.2, "MiB");
    let prss = report("py4dgeo peak RSS", peer.2, "MiB");
    let ratio = p.0 / o.0;
    // The two agree (the e2e test checks row by row on a smaller pair): same significant count.
    let compare = must(
        Command::new(python())
            .arg(tools().join("compare_m3c2.py"))
            .arg(&ours_out)
            .arg(&peer_out),
    );
    let agree = last_json(&compare);
    let s = summary.unwrap();
    println!(
        "  agreement: {agree}; florarch significant {}",
        s["significant"]
    );
    assert!(
        agree["distance_close"].as_f64().unwrap() >= 0.999,
        "{agree}"
    );
    assert_eq!(agree["significant"], s["significant"]);
    BenchResult {
        bench: "growth",
        measure: "m3c2, 2 M core points of a 2 M-point pair",
        florarch: fig(o, "s"),
        peer: Some(("py4dgeo 1.2 (OMP_NUM_THREADS=2)", fig(p, "s"))),
        ratio: Some(ratio),
        goal: Some("florarch ≥ 10× faster"),
        met: Some(ratio >= 10.0),
        extra: serde_json::json!({"rounds": M3C2_ROUNDS, "wall_ratio": pw / ow,
            "peak_rss_mib": {"florarch": orss.0, "py4dgeo": prss.0}, "agreement": agree}),
    }
    .record();
    println!(
        "  {ratio:.1}x py4dgeo's speed (goal 10x: {}); wall {:.1}x",
        if ratio >= 10.0 { "met" } else { "NOT met" },
        pw / ow
    );
}

fn big(dir: &Path) {
    let d = dir.join("pair20m");
    let (a, b) = pair(&d, 20_000_000);
    if !d.join("t1/plant.las").exists() {
        run(Command::new(python())
            .arg(synth_growth())
            .arg(&d)
            .arg("--pair")
            .arg(format!("{},{}", a.display(), b.display())));
    }
    let archive = archive_of(&d, "tree");
    println!("derive growth, a 20 M-point timestep against a 20 M-point one:");
    for (name, extra) in [
        ("default (tiles of at most 12 M)", None),
        ("one tree (--tile-points 25000000)", Some("25000000")),
        ("tiles of 5 M", Some("5000000")),
    ] {
        let (mut wall, mut rss) = (vec![], vec![]);
        for r in 0..2 {
            let work = copy_of(&archive, &dir.join(format!("work-{r}")));
            let mut cmd = florarch(&work);
            cmd.args(["--json", "derive", "growth", "--site", "tree"]);
            if let Some(t) = extra {
                cmd.args(["--tile-points", t]);
            }
            let (w, m, _) = timed(&mut cmd);
            wall.push(w);
            rss.push(m);
            let _ = std::fs::remove_dir_all(&work);
        }
        let w = report(&format!("{name}: wall"), wall, "s");
        let m3 = report(&format!("{name}: peak RSS"), rss, "MiB");
        let m = m3.0;
        println!(
            "  {name}: goal 1.5 GiB: {}",
            if m <= 1536.0 { "met" } else { "NOT met" }
        );
        BenchResult {
            bench: "growth",
            measure: &format!("derive growth, 20 M points against 20 M, {name}: peak RSS"),
            florarch: fig(m3, "MiB"),
            peer: None,
            ratio: None,
            goal: Some("≤ 1,536 MiB"),
            met: Some(m <= 1536.0),
            extra: serde_json::json!({"wall_s": fig(w, "s"), "rounds": 2}),
        }
        .record();
    }
}

fn site(dir: &Path) {
    let d = dir.join("site18");
    if !d.join("t17/plant.las").exists() {
        let shoots: Vec<String> = (0..18).map(|k| (1 + k / 3).to_string()).collect();
        let t = std::time::Instant::now();
        run(Command::new(python()).arg(synth_growth()).arg(&d).args([
            "--seed",
            "1",
            "--points",
            "6000000",
            "--shoots",
            &shoots.join(","),
        ]));
        eprintln!("18 timesteps made in {:.0} s", t.elapsed().as_secs_f64());
    }
    let archive = archive_of(&d, "bonsai");
    let (mut wall, mut rss) = (vec![], vec![]);
    for r in 0..2 {
        let work = copy_of(&archive, &dir.join(format!("work-{r}")));
        let (w, m, out) =
            timed(florarch(&work).args(["--json", "derive", "growth", "--site", "bonsai"]));
        assert_eq!(last_json(&out)["derive"]["timesteps_computed"], 18);
        wall.push(w / 18.0);
        rss.push(m);
        let _ = std::fs::remove_dir_all(&work);
    }
    println!("derive growth, 18 timesteps of 6 M points (one commit), 2 rounds:");
    let per = report("per timestep", wall, "s");
    let m = report("peak RSS", rss, "MiB");
    BenchResult {
        bench: "growth",
        measure: "derive growth, 18 timesteps of 6 M points: per timestep",
        florarch: fig(per, "s"),
        peer: None,
        ratio: None,
        goal: Some("≤ 5 s"),
        met: Some(per.0 <= 5.0),
        extra: serde_json::json!({"peak_rss_mib": fig(m, "MiB"), "rounds": 2}),
    }
    .record();
}

fn boxes(dir: &Path) {
    let d = dir.join("box");
    std::fs::create_dir_all(&d).unwrap();
    let e57 = d.join("scans.e57");
    if !e57.exists() {
        run(Command::new(python())
            .arg(tools().join("make_big_e57.py"))
            .arg(&e57)
            .args([
                "--points", "20000000", "--scans", "3", "--seed", "7", "--chunk", "100000",
            ]));
    }
    let layouts = [
        ("groups of 1 Mi rows (old)", Some("1048576")),
        ("groups of 16 Ki rows (default)", None),
    ];
    let mut ingest: Vec<Vec<f64>> = vec![vec![], vec![]];
    for r in 0..3 {
        for (i, (_, rows)) in layouts.iter().enumerate() {
            let a = d.join(format!("archive-{i}"));
            let _ = std::fs::remove_dir_all(&a);
            run(florarch(&a).arg("init"));
            let mut cmd = florarch(&a);
            cmd.args(["ingest", "e57", "--site", "room", "--timestep", "0"])
                .arg(&e57);
            match rows {
                Some(n) => cmd.env("FLORARCH_ROW_GROUP_ROWS", n),
                None => cmd.env_remove("FLORARCH_ROW_GROUP_ROWS"),
            };
            let (w, _, _) = timed(&mut cmd);
            ingest[i].push(w);
            let _ = r;
        }
    }
    println!("box queries of 1 % of the bounding volume on a 3-scan E57 (20 M records, 16 M valid), centred on a 3x3x3 lattice (0.2, 0.5, 0.8 of each extent):");
    for (i, (name, _)) in layouts.iter().enumerate() {
        let a = d.join(format!("archive-{i}"));
        let q = |sql: &str| {
            last_json(&run(
                florarch(&a).args(["--json", "query", "--format", "json", sql])
            ))
        };
        let b = q("SELECT min(x) x0, max(x) x1, min(y) y0, max(y) y1, min(z) z0, max(z) z1, count(*) n FROM points");
        let g = |k: &str| b[0][k].as_f64().unwrap();
        let (lo, hi, n) = (
            [g("x0"), g("y0"), g("z0")],
            [g("x1"), g("y1"), g("z1")],
            g("n"),
        );
        let edge: Vec<f64> = (0..3).map(|i| (hi[i] - lo[i]) * 0.01f64.cbrt()).collect();
        let (mut read, mut inside) = (vec![], vec![]);
        for f in 0..27 {
            let at = [0.2, 0.5, 0.8];
            let c: Vec<f64> = (0..3)
                .map(|a| lo[a] + at[f / 3usize.pow(a as u32) % 3] * (hi[a] - lo[a]))
                .collect();
            let corner = |s: f64| {
                (0..3)
                    .map(|a| (c[a] + s * edge[a] / 2.0).to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            };
            let v = last_json(&run(florarch(&a).args([
                "--json",
                "box",
                "--stats-only",
                "--min",
                &corner(-1.0),
                "--max",
                &corner(1.0),
            ])));
            let p = &v["pruning"];
            read.push(
                100.0 * p["rows_in_needed_groups"].as_f64().unwrap() / p["rows"].as_f64().unwrap(),
            );
            let cond: Vec<String> = ["x", "y", "z"]
                .iter()
                .enumerate()
                .map(|(a, ax)| {
                    format!(
                        "{ax} BETWEEN {} AND {}",
                        c[a] - edge[a] / 2.0,
                        c[a] + edge[a] / 2.0
                    )
                })
                .collect();
            inside.push(
                100.0
                    * q(&format!(
                        "SELECT count(*) n FROM points WHERE {}",
                        cond.join(" AND ")
                    ))[0]["n"]
                        .as_f64()
                        .unwrap()
                    / n,
            );
        }
        println!("  {name}:");
        report("points inside a box", inside, "%");
        let worst = read.iter().copied().fold(0.0, f64::max);
        let r = report("rows read by a box", read, "%");
        println!(
            "    worst box {worst:.2} %; goal under 5 %: {}",
            if worst < 5.0 { "met" } else { "NOT met" }
        );
        BenchResult {
            bench: "growth",
            measure: &format!("box of 1 % of the volume, 20 M records, {name}: rows read"),
            florarch: fig(r, "%"),
            peer: None,
            ratio: None,
            goal: Some("worst box < 5 %"),
            met: Some(worst < 5.0),
            extra: serde_json::json!({"worst_percent": worst, "boxes": 27}),
        }
        .record();
        report("ingest e57 (3 alternated rounds)", ingest[i].clone(), "s");
    }
}

fn main() {
    let dir = PathBuf::from(
        std::env::var("FLORARCH_GROWTH_BENCH_DIR").unwrap_or("/tmp/florarch-bench-growth".into()),
    );
    std::fs::create_dir_all(&dir).unwrap();
    let parts = std::env::var("FLORARCH_GROWTH_BENCH").unwrap_or("c2c,m3c2,big,site,box".into());
    for part in parts.split(',') {
        match part.trim() {
            "c2c" => c2c(&dir),
            "m3c2" => m3c2(&dir),
            "big" => big(&dir),
            "site" => site(&dir),
            "box" => boxes(&dir),
            other => panic!("unknown part {other}"),
        }
    }
}
