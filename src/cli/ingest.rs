//! `florarch ingest sensors|e57|las|markers|stems`: the arguments made into ingest inputs,
//! run by the one ingest driver, the report printed.

use super::{CliError, CliResult, EXIT_OK, EXIT_REJECTED};
use crate::archive::{Archive, TxnOptions};
use crate::ingest::markers::{MarkerOptions, MarkerReader};
use crate::ingest::stems::{StemOptions, StemReader};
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
    /// The background without the plant, same framing and size as the frames.
    #[arg(long)]
    pub baseline: PathBuf,
    /// Frames traced in parallel (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Debug, Args)]
pub struct MarkerArgs {
    /// Folder of frame images (jpg, png); frame k is the number in the file name.
    pub dir: PathBuf,
    /// Name of the sequence (a partition of the marker tables).
    #[arg(long)]
    pub sequence: String,
    /// The force tester's log (time_s, displacement_mm, force_N), joined by frame time.
    #[arg(long)]
    pub force_log: Option<PathBuf>,
    /// Frames per second: frame k at START_OFFSET + k / FPS in the force log's time base.
    #[arg(long, conflicts_with = "frame_times")]
    pub fps: Option<f64>,
    /// Force-log time of frame 0, in seconds (with --fps).
    #[arg(long, default_value_t = 0.0, requires = "fps")]
    pub start_offset: f64,
    /// A CSV frame,time_s of frame times in the force log's time base.
    #[arg(long)]
    pub frame_times: Option<PathBuf>,
    /// Scale for x_mm and y_mm.
    #[arg(long)]
    pub mm_per_px: Option<f64>,
    /// The end of the braid its polyline starts at: top, bottom, left, right.
    #[arg(long, default_value = "top")]
    pub start: String,
    /// Largest gap in seconds between a frame time and the force reading used for it.
    #[arg(long, default_value_t = 0.05)]
    pub tolerance: f64,
    /// Frames decoded in parallel (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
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
    /// When the site was scanned (RFC 3339), stored in scans.captured_at_ns.
    #[arg(long, value_name = "TIME")]
    pub captured_at: Option<String>,
    /// Scans decoded in parallel (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

impl PointCloudArgs {
    pub fn options(&self) -> Result<crate::ingest::pointcloud::PointCloudOptions, CliError> {
        crate::util::check_partition_name(&self.site)
            .map_err(|e| CliError::Usage(format!("--site {e}")))?;
        let captured_at_ns = self
            .captured_at
            .as_deref()
            .map(|t| {
                chrono::DateTime::parse_from_rfc3339(t)
                    .ok()
                    .and_then(|d| d.timestamp_nanos_opt())
                    .ok_or_else(|| {
                        CliError::Usage(format!("--captured-at '{t}' is not an RFC 3339 time"))
                    })
            })
            .transpose()?;
        Ok(crate::ingest::pointcloud::PointCloudOptions {
            site: self.site.clone(),
            timestep: self.timestep,
            captured_at_ns,
            threads: self.threads,
        })
    }
}

#[derive(Debug, Args)]
pub struct SensorArgs {
    /// Log files.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Kind of sensor: ultrasonic, phytosensor, photoresistor, ir_proximity, force_tester.
    #[arg(long)]
    pub kind: String,
    /// Logging device id.
    #[arg(long, default_value = "unknown")]
    pub device: String,
    /// Time zone of local times in the logs (IANA name, e.g. Europe/Copenhagen).
    #[arg(long)]
    pub timezone: Option<String>,
    /// Ultrasonic: unit of the logged distances (mm, cm, m; default from the header, else cm).
    #[arg(long)]
    pub unit: Option<String>,
    /// Ultrasonic: the configured maximum distance in metres; readings equal to it are clamps.
    #[arg(long)]
    pub max_distance_m: Option<f64>,
    /// Photoresistor, IR proximity: ADC bit depth (8, 10, 12, 16; default detected).
    #[arg(long)]
    pub adc_bits: Option<u32>,
    /// Photoresistor: ADC reference voltage in volts (default 3.3).
    #[arg(long)]
    pub vref: Option<f64>,
    /// Force tester: start of the test (RFC 3339, or local with --timezone).
    #[arg(long)]
    pub start_time: Option<String>,
    /// The time column, when the header does not name it Time, timestamp or datetime.
    #[arg(long)]
    pub time_column: Option<String>,
    /// The label column (kept as `label`, not read as a sensor).
    #[arg(long)]
    pub label_column: Option<String>,
    /// Columns to leave out (neither time nor sensor); repeat the option for several.
    #[arg(long = "skip-column")]
    pub skip_columns: Vec<String>,
}

impl SensorArgs {
    pub fn options(
        &self,
    ) -> Result<crate::ingest::sensors::SensorOptions, crate::ingest::sensors::OptionError> {
        use crate::ingest::sensors;
        let timezone = self
            .timezone
            .as_deref()
            .map(sensors::parse_timezone)
            .transpose()?;
        Ok(sensors::SensorOptions {
            kind: self.kind.clone(),
            device_id: self.device.clone(),
            timezone,
            unit: self.unit.clone(),
            max_distance_m: self.max_distance_m,
            adc_bits: self.adc_bits,
            vref: self.vref,
            start_time_ns: self
                .start_time
                .as_deref()
                .map(|t| sensors::parse_start_time(t, timezone))
                .transpose()?,
            time_column: self.time_column.clone(),
            label_column: self.label_column.clone(),
            skip_columns: self.skip_columns.clone(),
            rename: Default::default(),
        })
    }
}
