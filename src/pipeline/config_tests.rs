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

/// A source's keys are the flags of `florarch ingest`: the same names, defaults and checks.
#[test]
fn a_source_takes_the_flags_of_its_ingest_command_by_the_same_names() {
    use crate::cli::{Cli, Command, IngestCommand};
    use clap::Parser;
    let markers = |keys: &str| {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("loads/b1")).unwrap();
        let file = dir.path().join("p.toml");
        let text = format!("[[source]]\nname = \"m\"\nreader = \"markers\"\nglob = \"loads/{{sequence}}/\"\n{keys}");
        std::fs::write(&file, text).unwrap();
        Pipeline::load(&file)
    };
    let cli = |flags: &[&str]| {
        let args = ["florarch", "ingest", "markers", "d", "--sequence", "b1"];
        let cli = Cli::try_parse_from(args.iter().chain(flags)).unwrap();
        let Command::Ingest(IngestCommand::Markers(m)) = cli.command else {
            panic!("ingest markers")
        };
        m.settings
            .options("")
            .map_err(|e| format!("{} {}", e.flag(), e.message))
    };
    // Every default and every given value alike.
    for (keys, flags) in [
        ("", vec![]),
        (
            "fps = 5.0\nstart_offset_s = 1.5\ntolerance_s = 0.2\nstart = \"left\"\nforce_log = \"f.csv\"\n",
            vec!["--fps", "5", "--start-offset-s", "1.5", "--tolerance-s", "0.2", "--start", "left", "--force-log", "f.csv"],
        ),
    ] {
        let p = markers(keys).unwrap();
        let ReaderSpec::Markers { opts, .. } = &p.sources[0].reader else {
            panic!("a markers source")
        };
        assert_eq!(opts, &cli(&flags).unwrap(), "{keys}");
    }
    // The older flag names stay aliases.
    assert_eq!(
        cli(&["--fps", "5", "--start-offset", "1.5", "--tolerance", "0.2"]).unwrap(),
        cli(&[
            "--fps",
            "5",
            "--start-offset-s",
            "1.5",
            "--tolerance-s",
            "0.2"
        ])
        .unwrap()
    );
    // One check, one message: named by the flag on the command line, by the key and its line
    // in a file.
    assert_eq!(
        cli(&["--fps", "0"]).unwrap_err(),
        "--fps 0 must be a positive number"
    );
    let e = markers("tolerance_s = 0.1\nfps = 0.0\n").unwrap_err();
    assert_eq!(e.line, 6, "{e}");
    assert!(
        e.message.ends_with("fps: 0 must be a positive number"),
        "{e}"
    );
    // A key of the wrong type is an error at its line.
    let e = markers("start = \"top\"\nfps = \"fast\"\n").unwrap_err();
    assert_eq!(e.line, 6, "{e}");
    assert!(e.message.contains("fps"), "{e}");
    // The keys are the flags' names.
    let flags: Vec<String> =
        crate::ingest::settings::keys::<crate::ingest::markers::MarkerSettings>();
    assert_eq!(
        flags,
        [
            "force_log",
            "fps",
            "start_offset_s",
            "frame_times",
            "mm_per_px",
            "start",
            "tolerance_s",
            "threads"
        ]
    );
}
