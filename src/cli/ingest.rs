//! `florarch ingest sensors|e57|las|markers|stems`: the arguments made into ingest inputs,
//! run by the one ingest driver, the report printed.

use super::{CliError, CliResult, EXIT_OK, EXIT_REJECTED};
use crate::archive::{Archive, TxnOptions};
use crate::ingest::markers::{MarkerReader, MarkerSettings};
use crate::ingest::pointcloud::PointCloudSettings;
use crate::ingest::sensors::SensorSettings;
use crate::ingest::settings::SettingError;
use crate::ingest::stems::{StemReader, StemSettings};
use crate::ingest::Checks;
use crate::ingest::{self, pointcloud, sensors, AnyReader, IngestReport, Input, SourceStatus};
use clap::{Args, Subcommand};
use std::path::PathBuf;

pub fn ingest(
    dir: &std::path::Path,
    cmd: &IngestCommand,
    json: bool,
    opts: TxnOptions,
) -> CliResult {
    let archive = Archive::open(dir)?;
    let inputs = match cmd {
        IngestCommand::Sensors(args) => {
            let opts = args.settings.options().map_err(setting)?;
            let files = args.files.iter().map(|f| {
                let reader = sensors::reader_for(opts.clone())
                    .map_err(|e| CliError::Usage(e.to_string()))?;
                Ok(file_input(f, AnyReader::File(reader)))
            });
            files.collect::<Result<Vec<_>, CliError>>()?
        }
        IngestCommand::E57(args) => points(&archive, args, pointcloud::Format::E57)?,
        IngestCommand::Las(args) => points(&archive, args, pointcloud::Format::Las)?,
        IngestCommand::Markers(args) => {
            check_name("sequence", &args.sequence)?;
            let opts = args.settings.options(&args.sequence).map_err(setting)?;
            let reader = MarkerReader::open(opts, archive.schemas()).map_err(CliError::Input)?;
            vec![file_input(&args.dir, AnyReader::Frames(Box::new(reader)))]
        }
        IngestCommand::Stems(args) => {
            check_name("plant", &args.plant)?;
            let opts = args.settings.options(&args.plant).map_err(setting)?;
            let reader = StemReader::open(&opts, archive.schemas()).map_err(CliError::Input)?;
            vec![file_input(&args.dir, AnyReader::Frames(Box::new(reader)))]
        }
        IngestCommand::Growth { files } => {
            let reader = || -> Result<AnyReader, CliError> {
                let r = ingest::growth_events::GrowthLogReader::new(archive.schemas())?;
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
    check_name("site", &args.site)?;
    let opts = args
        .settings
        .options(&args.site, args.timestep)
        .map_err(setting)?;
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

/// A setting's error as the command line names it: by its flag.
fn setting(e: SettingError) -> CliError {
    CliError::Usage(format!("{} {}", e.flag(), e.message))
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

// The arguments of `florarch ingest`.

#[derive(Debug, Subcommand)]
pub enum IngestCommand {
    /// Sensor logs into sensor_readings (long format).
    Sensors(SensorArgs),
    /// E57 scans (several registered scans per file) into points, scans and scan_images.
    #[command(name = "e57")]
    E57(PointCloudArgs),
    /// LAS, LAZ and COPC files into points and scans.
    Las(PointCloudArgs),
    /// A folder of red-marker frames (a braid under load) into marker_frames and
    /// marker_points: dots found, ordered along the braid, tracked, joined to the force log.
    Markers(MarkerArgs),
    /// A folder of plant frames into stem_tracks: each traced against a background baseline.
    Stems(StemArgs),
    /// Growth-event logs (JSONL: which leaf grew when, with every node's readings) into
    /// growth_events.
    Growth {
        /// Log files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
}

#[derive(Debug, Args)]
pub struct StemArgs {
    /// Folder of frame images (jpg, png); frame k is the number in the file name.
    pub dir: PathBuf,
    /// Name of the plant (a partition of stem_tracks).
    #[arg(long)]
    pub plant: String,
    #[command(flatten)]
    pub settings: StemSettings,
}

#[derive(Debug, Args)]
pub struct MarkerArgs {
    /// Folder of frame images (jpg, png); frame k is the number in the file name.
    pub dir: PathBuf,
    /// Name of the sequence (a partition of the marker tables).
    #[arg(long)]
    pub sequence: String,
    #[command(flatten)]
    pub settings: MarkerSettings,
}

#[derive(Debug, Args)]
pub struct PointCloudArgs {
    /// Point-cloud files.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Site the files scan, e.g. bonsai, poplar (a partition of points).
    #[arg(long)]
    pub site: String,
    /// Recording timestep of the site (a partition of points).
    #[arg(long)]
    pub timestep: i32,
    #[command(flatten)]
    pub settings: PointCloudSettings,
}

#[derive(Debug, Args)]
pub struct SensorArgs {
    /// Log files.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    #[command(flatten)]
    pub settings: SensorSettings,
}
