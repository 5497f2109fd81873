//! Tests of pipeline files: paths, validation, line numbers.

use super::*;

fn parse(text: &str) -> Result<Pipeline, ConfigError> {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("logs")).unwrap();
    let file = dir.path().join("p.toml");
    std::fs::write(&file, text).unwrap();
    Pipeline::load(&file)
}

const GOOD: &str = "archive = \"arch\"\nsettle_seconds = 5\n\n[[source]]\nname = \"u\"\nreader = \"sensors\"\nglob = \"logs/*.csv\"\nkind = \"ultrasonic\"\ndevice = \"pi\"\n";

#[test]
fn a_good_pipeline_resolves_paths_against_its_folder() {
    let p = parse(GOOD).unwrap();
    assert!(p.archive.unwrap().ends_with("arch"));
    assert_eq!(p.settle_seconds, 5.0);
    assert!(
        p.sources[0].glob.ends_with("logs/*.csv") && Path::new(&p.sources[0].glob).is_absolute()
    );
    let ReaderSpec::Sensors(o) = &p.sources[0].reader else {
        panic!("a sensor source")
    };
    assert_eq!(
        (o.kind.as_str(), o.device_id.as_str()),
        ("ultrasonic", "pi")
    );
}

#[test]
fn errors_name_the_line() {
    let e =
        parse(&GOOD.replace("device = \"pi\"", "device = \"pi\"\ncolour = \"red\"")).unwrap_err();
    assert_eq!(e.line, 10, "{e}");
    assert!(e.to_string().contains("colour"), "{e}");
    let e = parse(&GOOD.replace("logs/*.csv", "nowhere/*.csv")).unwrap_err();
    assert_eq!(e.line, 7, "{e}");
    assert!(e.to_string().contains("does not exist"), "{e}");
    let e = parse(&GOOD.replace("ultrasonic", "seismic")).unwrap_err();
    assert_eq!(e.line, 8, "{e}");
    let e = parse(&GOOD.replace(
        "device = \"pi\"",
        "device = \"pi\"\ntimezone = \"Mars/Olympus\"",
    ))
    .unwrap_err();
    assert_eq!(e.line, 10, "{e}");
    assert!(e.to_string().contains("Mars/Olympus"), "{e}");
    let e = parse(&GOOD.replace("reader = \"sensors\"", "reader = \"lidar\"")).unwrap_err();
    assert_eq!(e.line, 6, "{e}");
    let e = parse(&GOOD.replace("settle_seconds = 5", "settle_seconds = -1")).unwrap_err();
    assert_eq!(e.line, 2, "{e}");
    let e = parse(&GOOD.replace("settle_seconds = 5", "settle_seconds = \"soon\"")).unwrap_err();
    assert_eq!(e.line, 2, "{e}");
    // Moved files must leave the pipeline's folder.
    for dest in ["", ".", "logs/.."] {
        let text = GOOD.replace(
            "settle_seconds = 5",
            &format!("move_archived_to = \"{dest}\""),
        );
        let e = parse(&text).unwrap_err();
        assert_eq!(e.line, 2, "{e}");
        assert!(e.to_string().contains("move_archived_to"), "{e}");
    }
    let p = parse(&GOOD.replace("settle_seconds = 5", "move_archived_to = \"../done\"")).unwrap();
    assert_eq!(
        p.move_archived_to.unwrap(),
        p.folder.parent().unwrap().join("done")
    );
    // Rollups take no keys.
    let with = |extra: &str| GOOD.to_string() + "\n[[derive]]\nname = \"rollups\"\n" + extra;
    assert_eq!(
        parse(&with("")).unwrap().derive,
        vec![crate::derive::Derivation::Rollups]
    );
    let e = parse(&with("window = 3\n")).unwrap_err();
    assert!(
        e.to_string().contains("derive rollups takes no keys"),
        "{e}"
    );
    // The report is an HTML page, relative to the pipeline file, its date left for the run.
    for bad in ["", "reports/", "r.txt", ".html"] {
        let e =
            parse(&GOOD.replace("settle_seconds = 5", &format!("report = \"{bad}\""))).unwrap_err();
        assert_eq!(e.line, 2, "{e}");
        assert!(
            e.to_string().contains("report must name an HTML file"),
            "{e}"
        );
    }
    let p = parse(&GOOD.replace("settle_seconds = 5", "report = \"../r/{date}.html\"")).unwrap();
    assert_eq!(
        p.report.unwrap(),
        p.folder.parent().unwrap().join("r/{date}.html")
    );
}

/// Found by the fuzzer (tests/fuzz, seed 0 case 47: a NUL in a comment): toml gives some
/// errors no message.
#[test]
fn a_control_character_is_an_error_with_a_reason_and_its_line() {
    let text = GOOD.replace("[[source]]", "# a comment\0\n[[source]]");
    let e = parse(&text).unwrap_err();
    assert_eq!(e.line, 4, "{e}");
    assert!(!e.message.trim().is_empty(), "{e:?}");
}
