//! The morning report's figures of scale (issue 39) on the year's archive: what the rollups'
//! incremental update adds to a night (the old nights replayed with and without their
//! `[[derive]] rollups`, side by side, in alternating rounds), and the report of the whole
//! year made as a process in rounds: its seconds and its bytes.

use super::common::{fig, median_range, timed, BenchResult};
use super::replay::{self, Kept};
use std::path::Path;
use std::process::Command;

/// The goals: the rollups add at most 5 % to a night; the page takes at most 2 s and 5 MB.
const ROLLUPS_RATIO: f64 = 1.05;
const REPORT_S: f64 = 2.0;
const REPORT_MB: f64 = 5.0;

/// The rollups' share of the old nights: `with` and `plain` are the drop folder's pipeline
/// files with and without the derivation; `in_run` the rollups' own seconds over the run's,
/// per night of the year's old window (as the runs reported them).
#[allow(clippy::too_many_arguments)]
pub fn rollups_share(
    root: &Path,
    link: &Path,
    last_drop: &Path,
    florarch: &Path,
    old: &[Kept],
    [plain, with]: [&str; 2],
    rounds: usize,
    in_run: Vec<f64>,
) -> serde_json::Value {
    let [p, w] = replay::alternate(
        root,
        link,
        last_drop,
        florarch,
        [(old, plain), (old, with)],
        rounds,
    );
    // Paired: each night's run with its rollups over the same night's run without, the two
    // run one after the other (the order alternating). The nights' own spread (checkpoints,
    // compactions, the machine's moods across a round) then cancels, which the ratio of the
    // two sides' medians leaves in (printed beside it).
    let paired = median_range(
        w.each_run_s
            .iter()
            .zip(&p.each_run_s)
            .map(|(w, p)| w / p)
            .collect(),
    );
    let ratio = paired.0;
    let of_medians = w.run_s.0 / p.run_s.0;
    let share = median_range(in_run);
    let show = |(m, lo, hi): (f64, f64, f64)| {
        format!("{:.1} ms ({:.1}–{:.1})", m * 1e3, lo * 1e3, hi * 1e3)
    };
    println!(
        "  the rollups' share of a night ({rounds} rounds, {} runs each): without {}, with {}; paired {ratio:.3}× ({:.3}–{:.3}; goal ≤ {ROLLUPS_RATIO}×), the medians' ratio {of_medians:.3}×; inside the year's runs {:.1} % of the run ({:.1}–{:.1} %)",
        p.runs,
        show(p.run_s),
        show(w.run_s),
        paired.1,
        paired.2,
        100.0 * share.0,
        100.0 * share.1,
        100.0 * share.2
    );
    let days = format!("{}–{}", old[0].day, old[old.len() - 1].day);
    BenchResult {
        bench: "soak",
        measure: &format!("a night's run with its rollups, nights {days} replayed against the same nights without"),
        florarch: fig(w.run_s, "s"),
        peer: Some(("the same nights without rollups", fig(p.run_s, "s"))),
        ratio: Some(ratio),
        goal: Some("with/without ≤ 1.05× (the median of the paired runs' ratios)"),
        met: Some(ratio <= ROLLUPS_RATIO),
        extra: serde_json::json!({"rounds": rounds, "runs": p.runs,
            "paired_ratio": {"median": paired.0, "min": paired.1, "max": paired.2},
            "ratio_of_medians": of_medians,
            "rollups_share_in_run": {"median": share.0, "min": share.1, "max": share.2}}),
    }
    .record();
    serde_json::json!({"rollups_ratio": ratio, "rollups_share_in_run": share.0})
}

/// `florarch report` of the whole archive, `rounds` times as a process: seconds and bytes.
pub fn report(root: &Path, archive: &Path, florarch: &Path, rounds: usize) -> serde_json::Value {
    let out = root.join("reports/year.html");
    let (mut secs, mut rss) = (Vec::new(), Vec::new());
    let mut made = serde_json::Value::Null;
    for _ in 0..rounds {
        let (s, mib, stdout) = timed(
            Command::new(florarch)
                .arg("--archive")
                .arg(archive)
                .args(["report", "--json", "--out"])
                .arg(&out),
        );
        secs.push(s);
        rss.push(mib);
        made = serde_json::from_slice(&stdout).unwrap();
    }
    let bytes = std::fs::metadata(&out).unwrap().len();
    assert_eq!(made["bytes"].as_u64(), Some(bytes), "{made}");
    let sections: Vec<&str> = made["sections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    // The year's archive holds every kind of record the report shows, but calibrations.
    for wanted in ["night", "sensors", "growth", "load-tests", "archive"] {
        assert!(sections.contains(&wanted), "{wanted} is missing: {made}");
    }
    let (t, peak) = (median_range(secs), median_range(rss));
    let mb = bytes as f64 / 1e6;
    println!(
        "  the report of the year's archive ({rounds} rounds): {:.2} s ({:.2}–{:.2}; goal ≤ {REPORT_S} s), {mb:.2} MB (goal ≤ {REPORT_MB} MB), peak RSS {:.0} MiB, {} charts, in {}",
        t.0,
        t.1,
        t.2,
        peak.0,
        made["charts"],
        out.display()
    );
    let extra = serde_json::json!({"rounds": rounds, "charts": made["charts"], "sections": sections,
        "archive_version": made["archive_version"], "peak_rss_mib": peak.0});
    BenchResult {
        bench: "soak",
        measure: "the morning report of the year's archive, made as a process",
        florarch: fig(t, "s"),
        peer: None,
        ratio: None,
        goal: Some("≤ 2 s"),
        met: Some(t.0 <= REPORT_S),
        extra: extra.clone(),
    }
    .record();
    BenchResult {
        bench: "soak",
        measure: "the morning report of the year's archive, its bytes",
        florarch: fig((mb, mb, mb), "MB"),
        peer: None,
        ratio: None,
        goal: Some("≤ 5 MB"),
        met: Some(mb <= REPORT_MB),
        extra,
    }
    .record();
    serde_json::json!({"report_s": t.0, "report_mb": mb})
}
