//! `florarch report`: the morning report of the main job's archive, read as a page (its
//! sections, charts and self-containment) and opened in headless Chromium.

use crate::common::*;
use std::path::{Path, PathBuf};

/// The main job's archive (pipelines/example.toml over the fixtures) with a calibration.
fn main_job(d: &Path) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::create_dir(d.join("pipelines")).unwrap();
    std::fs::copy(
        root.join("pipelines/example.toml"),
        d.join("pipelines/example.toml"),
    )
    .unwrap();
    std::os::unix::fs::symlink(root.join("fixtures"), d.join("fixtures")).unwrap();
    let a = d.join("archive");
    let pipeline = d.join("pipelines/example.toml").display().to_string();
    // Exit 1: the sensor fixtures' quarantined lines, on purpose.
    let o = florarch(&a, &["run", &pipeline]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    ok(
        &a,
        &[
            "vmc",
            "evolve",
            "--objective",
            "tall",
            "--runs",
            "1",
            "--generations",
            "2",
            "--population",
            "4",
            "--evaluations",
            "1",
        ],
        0,
    );
    a
}

/// The archive log's entries that record a compaction, read from its files.
fn compactions_in_log(a: &Path) -> usize {
    std::fs::read_dir(a.join("_archive_log"))
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            (p.extension()? == "json").then_some(p)
        })
        .filter(|p| {
            let v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
            v["compacted"].as_object().is_some_and(|c| !c.is_empty())
        })
        .count()
}

/// The chunks of `html` from each `<tag` to its closing tag.
fn elements<'a>(html: &'a str, tag: &str) -> Vec<&'a str> {
    let (open, close) = (format!("<{tag}"), format!("</{tag}>"));
    let mut out = Vec::new();
    let mut rest = html;
    while let Some(i) = rest.find(&open) {
        let j = rest[i..].find(&close).expect("every element is closed") + i + close.len();
        out.push(&rest[i..j]);
        rest = &rest[j..];
    }
    out
}

/// The texts of an SVG's `<text>` elements.
fn texts(svg: &str) -> Vec<String> {
    elements(svg, "text")
        .iter()
        .map(|t| {
            t[t.find('>').unwrap() + 1..t.rfind("</text>").unwrap()]
                .trim()
                .to_string()
        })
        .collect()
}

#[test]
fn the_morning_report_has_a_section_per_kind_of_record_and_every_chart_is_labelled() {
    let d = tempfile::tempdir().unwrap();
    let a = main_job(d.path());
    // A load test of an independent elastica, calibrated (version 3), and a verify.
    let (py, tools) = peers();
    let load = d.path().join("load");
    crate::braid::synth(
        &py,
        &tools,
        &load,
        &[
            "--noise", "0.02", "--up", "30", "--down", "15", "--set", "0.15", "--seed", "5",
        ],
    );
    crate::braid::ingest_load_test(&a, &load, "load");
    let fit: serde_json::Value = serde_json::from_str(&ok(
        &a,
        &["--json", "calibrate", "braid", "--sequence", "load"],
        0,
    ))
    .unwrap();
    ok(&a, &["verify"], 0);
    let out = d.path().join("morning/night.html");
    let made: serde_json::Value = serde_json::from_str(
        ok(&a, &["--json", "report", "--out", out.to_str().unwrap()], 0).trim(),
    )
    .unwrap();
    let html = std::fs::read_to_string(&out).unwrap();
    assert_eq!(made["bytes"].as_u64(), Some(html.len() as u64));
    assert_eq!(made["archive_version"], 4);
    assert!(
        html.contains("at version <b>4</b>"),
        "the page names its version"
    );
    // A section for every kind of record the archive holds.
    let sections: Vec<&str> = made["sections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert_eq!(
        sections,
        [
            "night",
            "sensors",
            "growth",
            "load-tests",
            "calibrations",
            "archive"
        ]
    );
    for id in &sections {
        assert!(html.contains(&format!("<section id=\"{id}\">")), "{id}");
    }
    // Self-contained: no script, nothing fetched (the SVG namespace is a name, not a fetch).
    for banned in [
        "<script",
        "src=\"http",
        "href=\"http",
        "@import",
        "url(",
        "<link",
        "<img src=\"http",
    ] {
        assert!(!html.contains(banned), "{banned}");
    }
    // Every chart has a title and both axes' labels; sensor and growth charts a unit.
    let svgs = elements(&html, "svg");
    assert_eq!(svgs.len() as u64, made["charts"].as_u64().unwrap());
    assert!(svgs.len() >= 10, "{}", svgs.len());
    for svg in &svgs {
        let t = texts(svg);
        assert!(t.len() >= 4, "a title, two axis labels and ticks: {t:?}");
        assert!(
            t.iter().any(|s| s.contains('(') && s.ends_with(')')),
            "an axis with its unit: {t:?}"
        );
    }
    // The sensors: one chart per device and quantity with readings in the window, the
    // ultrasonic ones in mm with a legend of their sensors; the load cell's device, whose
    // readings end months before the newest one, named as quiet.
    let garden = svgs
        .iter()
        .find(|s| s.contains("social-garden-pi: distance"))
        .expect("the garden's ultrasonic chart");
    let t = texts(garden);
    assert!(t.iter().any(|s| s == "distance (mm)"), "{t:?}");
    for sensor in ["HCSR04_001", "HCSR04_004"] {
        assert!(t.iter().any(|s| s == sensor), "{sensor}: {t:?}");
    }
    // Flagged readings marked by their flag: a legend entry for each flag the garden's
    // readings in the window carry (the schema's bits), and no other.
    let newest = scalar(&a, "SELECT max(ts_ns) FROM sensor_readings", None);
    let window_ns = newest as i64 - 7 * 86_400_000_000_000 + 1;
    let out_q = ok(
        &a,
        &[
            "query",
            "--format",
            "json",
            &format!("SELECT DISTINCT quality FROM sensor_readings WHERE device_id = 'social-garden-pi' AND quality <> 0 AND ts_ns >= {window_ns}"),
        ],
        0,
    );
    let bits = serde_json::from_str::<serde_json::Value>(&out_q)
        .unwrap()
        .as_array()
        .unwrap()
        .iter()
        .fold(0, |acc, r| acc | r["quality"].as_i64().unwrap());
    let names = [
        (1, "missing"),
        (2, "out of range"),
        (4, "sentinel"),
        (8, "clock jump"),
        (16, "duplicate"),
        (32, "ambiguous local time"),
        (64, "nonexistent local time"),
        (128, "stuck"),
        (256, "floating"),
        (512, "saturated"),
    ];
    let want: Vec<String> = names
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| format!("flagged: {n}"))
        .collect();
    let legend: Vec<String> = t
        .iter()
        .filter(|s| s.starts_with("flagged: "))
        .cloned()
        .collect();
    assert!(
        want.len() >= 2,
        "the fixtures' garden holds several kinds of flag: {want:?}"
    );
    assert_eq!(legend, want);
    // The year-long overview, from the main job's rollups.
    assert!(
        html.contains("social-garden-pi: distance, daily mean over the year"),
        "the year's chart of the garden"
    );
    let quiet = made["quiet_devices"].as_array().unwrap();
    assert_eq!(quiet.len(), 1, "{quiet:?}");
    assert_eq!(quiet[0][0], "mecmesin");
    assert!(html.contains("Quiet over the window"));
    // The night is the newest run or ingest: the load test's.
    let night = elements(&html, "section")[0];
    assert!(
        night.contains(" ingest markers "),
        "the newest ingest: {night}"
    );
    // Growth: the bonsai's timeline; load tests: the loop; calibrations: the run.
    assert!(html.contains("bonsai: occupied volume") && html.contains("volume (m³)"));
    assert!(html.contains("force against deflection") && html.contains("force (N)"));
    // The calibrated load test's loop against its fit: the row's EI and read version in the
    // title, observed frames and the fit's lines, loading and unloading, in the legend.
    let loop_chart = svgs
        .iter()
        .find(|s| s.contains("load: force against tip deflection, braid fit"))
        .expect("the fitted loop");
    let t = texts(loop_chart);
    let title = format!("EI {:.3e} N·mm²", fit["ei_n_mm2"].as_f64().unwrap());
    assert!(
        t[0].contains(&title) && t[0].contains("(version 3)"),
        "{title}: {t:?}"
    );
    for entry in [
        "loading, fit",
        "loading, observed",
        "unloading, fit",
        "unloading, observed",
        "tip deflection (mm)",
    ] {
        assert!(t.iter().any(|s| s == entry), "{entry}: {t:?}");
    }
    // The archive: the last verify, of this version, and no compaction yet.
    let archive = elements(&html, "section")[5];
    assert!(
        archive.contains("The last verify") && archive.contains("Z: version 4, "),
        "the verify"
    );
    assert!(archive.contains("every file intact"));
    let compactions = compactions_in_log(&a);
    assert!(
        archive.contains(&format!("Compactions: {compactions} up to this version")),
        "{compactions} compactions in the log"
    );
    assert!(elements(&html, "section")[4].contains("<td>tall</td>"));
    assert!(html.contains("vmc, tall: best fitness by generation"));
    // The bonsai's newest height map, embedded: a PNG that decodes, of the render's size.
    let img = html
        .split("src=\"data:image/png;base64,")
        .nth(1)
        .expect("an embedded height map");
    use base64::Engine;
    let png = base64::engine::general_purpose::STANDARD
        .decode(&img[..img.find('"').unwrap()])
        .unwrap();
    let map = image::load_from_memory(&png).expect("the height map decodes");
    assert!(
        map.width() >= 400 && map.height() >= 300,
        "{}x{}",
        map.width(),
        map.height()
    );
    assert!(html.contains("alt=\"bonsai: height map of timestep 3\""));
    // The main job's own page (its pipeline's `report`), written after its commit: of
    // version 1, the run's date in its name.
    let pages: Vec<_> = std::fs::read_dir(d.path().join("reports"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(pages.len(), 1, "{pages:?}");
    assert!(
        pages[0].len() == "2026-12-24.html".len() && pages[0].ends_with(".html"),
        "{pages:?}"
    );
    let nightly = std::fs::read_to_string(d.path().join("reports").join(&pages[0])).unwrap();
    assert!(nightly.contains("at version <b>1</b>"));
    assert!(nightly.contains("Never verified on this machine"));
    // The main job's night: every source of its run with its status, the crashed empty log included,
    // and exactly the records that run quarantined.
    let night = elements(&nightly, "section")[0];
    assert!(
        night.contains("garden_20161109_crashed.csv</td><td>empty"),
        "the empty log"
    );
    let quarantined = scalar(&a, "SELECT count(*) FROM quarantine", None);
    assert!(quarantined > 0.0);
    assert!(night.contains(&format!("Quarantined by this run: {quarantined}")));
    // A compaction is named, table by table.
    ok(&a, &["compact"], 0);
    let after = d.path().join("compacted.html");
    ok(&a, &["report", "--out", after.to_str().unwrap()], 0);
    let after = std::fs::read_to_string(&after).unwrap();
    assert_eq!(compactions_in_log(&a), compactions + 1);
    assert!(
        after.contains(&format!(
            "Compactions: {} up to this version",
            compactions + 1
        )),
        "the compaction"
    );
    assert!(after.contains("sensor_readings: "), "its tables");
    // An older version's page is that version's.
    let old = d.path().join("v1.html");
    ok(
        &a,
        &["report", "--as-of", "1", "--out", old.to_str().unwrap()],
        0,
    );
    let v1 = std::fs::read_to_string(&old).unwrap();
    assert!(v1.contains("at version <b>1</b>") && !v1.contains("id=\"calibrations\""));
}

#[test]
fn bad_report_arguments_are_refused_naming_the_option_or_the_file() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let o = florarch(&a, &["report", "--days", "0", "--out", "r.html"]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("--days"), "{}", stderr(&o));
    // A folder where the page should go.
    let dir = d.path().join("taken");
    std::fs::create_dir_all(dir.join("x")).unwrap();
    let o = florarch(&a, &["report", "--out", dir.to_str().unwrap()]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains(dir.to_str().unwrap()), "{}", stderr(&o));
    // An empty archive still has a page: the night of its creation and its tables.
    let out = d.path().join("empty.html");
    ok(&a, &["report", "--out", out.to_str().unwrap()], 0);
    let html = std::fs::read_to_string(&out).unwrap();
    assert!(html.contains("<section id=\"archive\">") && !html.contains("<svg"));
}

/// A page the run cannot write is reported and undoes nothing: the commit stands, exit 1.
#[test]
fn a_report_the_run_cannot_write_leaves_its_commit_and_exits_1() {
    let d = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::create_dir(d.path().join("pipelines")).unwrap();
    let text = std::fs::read_to_string(root.join("pipelines/example.toml"))
        .unwrap()
        .replace(
            "report = \"../reports/{date}.html\"",
            "report = \"../taken/page.html\"",
        );
    assert!(text.contains("../taken/page.html"));
    std::fs::write(d.path().join("pipelines/example.toml"), text).unwrap();
    std::os::unix::fs::symlink(root.join("fixtures"), d.path().join("fixtures")).unwrap();
    // A folder where the page should go.
    std::fs::create_dir_all(d.path().join("taken/page.html/x")).unwrap();
    let a = d.path().join("archive");
    let pipeline = d.path().join("pipelines/example.toml");
    let o = florarch(&a, &["--json", "run", pipeline.to_str().unwrap()]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(r["archive_version"], 1);
    assert!(
        r["page"]["error"].as_str().unwrap().contains("page.html"),
        "{r}"
    );
    assert!(r["page"]["bytes"].is_null());
    assert!(scalar(&a, "SELECT count(*) FROM sensor_readings", None) > 0.0);
}

/// Headless Chromium: the page loads from disk with no console error, its DOM holds every
/// section and chart, and the screenshot shows them (not a blank page).
#[test]
fn the_morning_report_opens_in_a_real_browser() {
    let chromium = std::env::var("FLORARCH_CHROMIUM").unwrap_or_else(|_| "chromium".into());
    let d = tempfile::tempdir().unwrap();
    let a = main_job(d.path());
    let out = d.path().join("night.html");
    ok(&a, &["report", "--out", out.to_str().unwrap()], 0);
    let url = format!("file://{}", out.display());
    let profile = d.path().join("profile");
    let run = |extra: &[&str]| {
        std::process::Command::new(&chromium)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--enable-logging=stderr",
                "--v=0",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .args(extra)
            .arg(&url)
            .current_dir(d.path())
            .output()
            .unwrap_or_else(|e| panic!("{chromium}: {e} (tests/run.sh installs Debian's chromium)"))
    };
    let dom = run(&["--dump-dom"]);
    assert!(
        dom.status.success(),
        "{}",
        String::from_utf8_lossy(&dom.stderr)
    );
    let (dom_html, log) = (
        String::from_utf8_lossy(&dom.stdout).to_string(),
        String::from_utf8_lossy(&dom.stderr).to_string(),
    );
    assert!(
        !log.lines()
            .any(|l| l.contains("CONSOLE") && (l.contains("rror") || l.contains("Uncaught"))),
        "console errors: {log}"
    );
    let page = std::fs::read_to_string(&out).unwrap();
    assert_eq!(
        elements(&dom_html, "svg").len(),
        elements(&page, "svg").len(),
        "every chart is in the browser's DOM"
    );
    for id in [
        "night",
        "sensors",
        "growth",
        "load-tests",
        "calibrations",
        "archive",
    ] {
        assert!(dom_html.contains(&format!("id=\"{id}\"")), "{id}");
    }
    let shot = d.path().join("shot.png");
    let o = run(&[
        &format!("--screenshot={}", shot.display()),
        "--window-size=1200,2400",
        "--hide-scrollbars",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = image::open(&shot)
        .expect("the screenshot decodes")
        .to_rgb8();
    assert_eq!(img.dimensions(), (1200, 2400));
    // Charts' lines are coloured: a blank or unstyled page has no such pixels.
    let coloured = img
        .pixels()
        .filter(|p| {
            let [r, g, b] = p.0.map(i32::from);
            (r - g).abs() > 60 || (g - b).abs() > 60 || (r - b).abs() > 60
        })
        .count();
    assert!(coloured > 2_000, "{coloured} coloured pixels");
    if let Ok(keep) = std::env::var("FLORARCH_REPORT_SHOT") {
        std::fs::copy(&shot, keep).unwrap();
    }
}
