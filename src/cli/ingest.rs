//! `florarch ingest sensors|e57|las|markers|stems`: the arguments made into ingest inputs,
//! run by the one ingest driver, the report printed.

use super::{
    CliError, CliResult, IngestCommand, MarkerArgs, PointCloudArgs, StemArgs, EXIT_OK,
    EXIT_REJECTED,
};
use crate::archive::{Archive, TxnOptions};
use crate::ingest::driver::Checks;
use crate::ingest::markers::{MarkerOptions, MarkerReader};
use crate::ingest::stems::{StemOptions, StemReader};
use crate::ingest::{self, pointcloud, sensors, AnyReader, IngestReport, Input, SourceStatus};

pub fn ingest(
    dir: &std::path::Path,
    cmd: &IngestCommand,
    json: bool,
    opts: TxnOptions,
) -> CliResult {
    let archive = Archive::open(dir)?;
    let inputs = match cmd {
        IngestCommand::Sensors(args) => {
            let opts = args.options()?;
            let files = args.files.iter().map(|f| {
                let reader = sensors::reader_for(opts.clone())?;
                Ok(file_input(f, AnyReader::File(reader)))
            });
            files.collect::<Result<Vec<_>, CliError>>()?
        }
        IngestCommand::E57(args) => points(&archive, args, pointcloud::Format::E57)?,
        IngestCommand::Las(args) => points(&archive, args, pointcloud::Format::Las)?,
        IngestCommand::Markers(args) => {
            let reader = MarkerReader::open(marker_options(args)?, archive.schemas())
                .map_err(CliError::Input)?;
            vec![file_input(&args.dir, AnyReader::Frames(Box::new(reader)))]
        }
        IngestCommand::Stems(args) => {
            let reader = StemReader::open(&stem_options(args)?, archive.schemas())
                .map_err(CliError::Input)?;
            vec![file_input(&args.dir, AnyReader::Frames(Box::new(reader)))]
        }
        IngestCommand::Growth { files } => {
            let reader = || -> Result<AnyReader, CliError> {
                let r = ingest::growth::GrowthLogReader::new(archive.schemas())?;
                Ok(AnyReader::File(Box::new(r)))
            };
            let inputs = files.iter().map(|f| Ok(file_input(f, reader()?)));
            inputs.collect::<Result<Vec<_>, CliError>>()?
        }
    };
    // The command line reads what it is given: no settle time, no path-and-mtime shortcut.
    let checks = Checks {
        settle_seconds: None,
    };
    let report =
        super::runtime()?.block_on(ingest::ingest_inputs(&archive, &inputs, checks, opts))?;
    print_ingest(&report, json);
    Ok(if report.has_rejections() {
        EXIT_REJECTED
    } else {
        EXIT_OK
    })
}

fn file_input(path: &std::path::Path, reader: AnyReader) -> Input {
    Input {
        source: None,
        path: path.to_path_buf(),
        table: reader.table(),
        reader: Ok(reader),
    }
}

fn points(
    archive: &Archive,
    args: &PointCloudArgs,
    format: pointcloud::Format,
) -> Result<Vec<Input>, CliError> {
    let opts = args.options()?;
    Ok(args
        .files
        .iter()
        .map(|f| {
            let reader = pointcloud::PointCloudReader::new(format, opts.clone(), archive.schemas());
            file_input(f, AnyReader::File(Box::new(reader)))
        })
        .collect())
}

/// A partition name given on the command line: non-empty, no path or partition separators.
fn check_name(flag: &str, name: &str) -> Result<(), CliError> {
    crate::util::check_partition_name(name).map_err(|e| CliError::Usage(format!("--{flag} {e}")))
}

fn marker_options(args: &MarkerArgs) -> Result<MarkerOptions, CliError> {
    check_name("sequence", &args.sequence)?;
    if let Some(f) = args.fps.filter(|f| !(*f > 0.0 && f.is_finite())) {
        return Err(CliError::Usage(format!(
            "--fps {f} must be a positive number"
        )));
    }
    Ok(MarkerOptions {
        sequence: args.sequence.clone(),
        force_log: args.force_log.clone(),
        fps: args.fps,
        start_offset_s: args.start_offset,
        frame_times: args.frame_times.clone(),
        mm_per_px: args.mm_per_px,
        start: args
            .start
            .parse()
            .map_err(|e: ingest::markers::UnknownStart| CliError::Usage(e.to_string()))?,
        tolerance_s: args.tolerance,
        threads: args.threads,
        detect: Default::default(),
    })
}

fn stem_options(args: &StemArgs) -> Result<StemOptions, CliError> {
    check_name("plant", &args.plant)?;
    Ok(StemOptions {
        plant: args.plant.clone(),
        baseline: args.baseline.clone(),
        threads: args.threads,
    })
}

fn print_ingest(report: &IngestReport, json: bool) {
    if json {
        println!(
            "{}",
            serde_json::to_string(report).expect("report serialises")
        );
        return;
    }
    for r in &report.repaired {
        eprintln!("florarch: repaired: {r}");
    }
    for s in &report.sources {
        match s.status {
            SourceStatus::Skipped => println!(
                "{}: already in the archive ({}), nothing to do",
                s.path,
                s.already_in.as_deref().unwrap_or("")
            ),
            SourceStatus::Rejected => {
                println!("{}: rejected: {}", s.path, s.error.as_deref().unwrap_or(""))
            }
            SourceStatus::Ignored => {
                println!("{}: ignored: {}", s.path, s.error.as_deref().unwrap_or(""))
            }
            st => println!(
                "{}: {st}, {} rows, {} quarantined ({})",
                s.path,
                s.rows,
                s.quarantined,
                s.format.as_deref().unwrap_or("?")
            ),
        }
    }
    match report.archive_version {
        Some(v) => println!("committed archive version {v}"),
        None => println!("nothing new; the archive is unchanged"),
    }
}
