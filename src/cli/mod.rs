//! The command line: argument parsing and output only; every action is a library call.
//!
//! Exit status: 0 success; 1 some inputs rejected (the rest committed) or `verify` found
//! problems; 2 nothing done (bad arguments, archive unusable or busy).

mod archive;
mod braid;
mod calibrate;
mod commands;
mod derive;
mod formation;
mod growth;
mod ingest;
mod markers;
mod read;
mod run;
mod vmc;
pub use calibrate::CalibrateCommand;
pub use formation::{FormationCommand, RuleArgs, SetupArgs};
pub use ingest::{IngestCommand, MarkerArgs, PointCloudArgs, SensorArgs, StemArgs};
pub use vmc::VmcCommand;

use crate::archive::{ArchiveError, AsOf};
use crate::pipeline;
use crate::query::QueryError;
use crate::schema::SchemaError;
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    #[error(transparent)]
    Query(#[from] QueryError),
    #[error(transparent)]
    Schema(#[from] SchemaError),
    #[error("{0}")]
    Usage(String),
    /// An input the command was given cannot be read (a force log, a baseline).
    #[error(transparent)]
    Input(#[from] crate::ingest::IngestError),
    #[error(transparent)]
    Pipeline(#[from] pipeline::ConfigError),
    #[error(transparent)]
    Formation(#[from] crate::formation::FormationError),
    #[error(transparent)]
    Raster(#[from] crate::models::formation::raster::RasterError),
    #[error(transparent)]
    AsOf(#[from] crate::archive::snapshot::ParseAsOfError),
    #[error(transparent)]
    Phase(#[from] crate::models::phase::PhaseError),
    #[error(transparent)]
    Render(#[from] crate::render::RenderError),
    #[error(transparent)]
    Derive(#[from] crate::derive::DeriveError),
    #[error(transparent)]
    Run(#[from] pipeline::RunError),
    #[error(transparent)]
    Vmc(#[from] crate::calibrate::VmcError),
    #[error(transparent)]
    Simulate(#[from] crate::simulate::SimulateError),
    #[error(transparent)]
    Braid(#[from] crate::calibrate::braid::BraidError),
    #[error(transparent)]
    Report(#[from] crate::report::ReportError),
    #[error("cannot start the async runtime: {0}")]
    Runtime(std::io::Error),
}

pub type CliResult = Result<i32, CliError>;

pub fn runtime() -> Result<tokio::runtime::Runtime, CliError> {
    // Two workers: ingest parses on one thread while another encodes and writes.
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(CliError::Runtime)
}

/// A model's choice (`--tie keep`) as the command line parses and lists it: the names and
/// help of the model's enum (the models know nothing of clap).
pub(crate) fn choice<T>() -> impl clap::builder::TypedValueParser<Value = T>
where
    T: strum::VariantArray + strum::EnumMessage + Copy + Into<&'static str>,
    T: std::str::FromStr + Send + Sync + 'static,
    <T as std::str::FromStr>::Err: std::error::Error + Send + Sync + 'static,
{
    let values = T::VARIANTS.iter().map(|&v| {
        let value = clap::builder::PossibleValue::new(v.into());
        match v.get_documentation() {
            // As clap shows a doc comment: one line, without its closing full stop.
            Some(doc) => {
                let help = doc.split_whitespace().collect::<Vec<_>>().join(" ");
                value.help(help.strip_suffix('.').unwrap_or(&help).to_string())
            }
            None => value,
        }
    });
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(values).try_map(|s| s.parse::<T>())
}

/// A model's choice by its command-line name (a default value).
pub(crate) fn name<T: Into<&'static str>>(choice: T) -> &'static str {
    choice.into()
}

pub fn parse_as_of(s: Option<&str>) -> Result<AsOf, CliError> {
    match s {
        None => Ok(AsOf::Head),
        Some(s) => Ok(s.parse()?),
    }
}

/// Exit statuses a nightly job can rely on.
pub const EXIT_OK: i32 = 0;
pub const EXIT_REJECTED: i32 = 1;
pub const EXIT_FAILED: i32 = 2;

#[derive(Debug, Parser)]
#[command(
    name = "florarch",
    version,
    about = "Versioned Delta Lake growth histories for flora robotica: ingest, archive, query.",
    after_help = "Exit status: 0 success; 1 some inputs rejected (the rest committed) or verify found problems; 2 nothing done."
)]
pub struct Cli {
    #[command(flatten)]
    pub global: GlobalArgs,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Args)]
pub struct GlobalArgs {
    /// Archive folder, or s3://BUCKET/PREFIX (default: $FLORARCH_ARCHIVE, else ./archive).
    #[arg(long, global = true, env = "FLORARCH_ARCHIVE", value_name = "DIR")]
    pub archive: Option<PathBuf>,
    /// Machine-readable JSON on stdout.
    #[arg(long, global = true)]
    pub json: bool,
    /// Seconds to wait for another writer to release the archive before giving up
    /// (default 60; `run` does not wait unless given --wait).
    #[arg(long, global = true, value_name = "SECONDS")]
    pub lock_timeout: Option<f64>,
    /// Log more (-v info, -vv debug) on stderr.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
}

impl GlobalArgs {
    pub fn archive_dir(&self) -> PathBuf {
        self.archive
            .clone()
            .unwrap_or_else(|| PathBuf::from("archive"))
    }
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Create an archive with every table empty (archive version 0).
    Init,
    /// Print table schemas (all, or one): columns, types, units, partitions.
    Schema {
        /// Table name.
        table: Option<String>,
    },
    /// Ingest source files into the archive (one archive version per command).
    #[command(subcommand)]
    Ingest(IngestCommand),
    /// Run polars SQL over a snapshot of the archive; tables are named as in `florarch schema`.
    Query(QueryArgs),
    /// Points inside a bounding box; reports how many row groups the box needs (the others
    /// are skipped by their x/y/z statistics).
    #[command(name = "box")]
    Bbox(BoxArgs),
    /// What an archive version holds, on one screen: rows per table, points per scan
    /// timestep, load and markers per load-test frame, stems, sensor readings, quarantine.
    Summary {
        /// Archive version, RFC 3339 time or tag (default: the newest).
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
    },
    /// The morning report: one self-contained HTML page of an archive version (the last run
    /// and its sources, sensor charts of the last days, growth timelines, load tests,
    /// calibrations, the archive's tables).
    Report {
        /// Archive version, RFC 3339 time or tag (default: the newest).
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
        /// Days of sensor readings charted, up to the newest reading.
        #[arg(long, default_value_t = 7, value_parser = clap::value_parser!(u32).range(1..))]
        days: u32,
        /// The page to write.
        #[arg(long, value_name = "F.html")]
        out: PathBuf,
    },
    /// Name an archive version (a paper's data, a calibration's input): an immutable tag,
    /// accepted wherever --as-of is. Without NAME, list the tags.
    Tag {
        /// The tag: a letter, then letters, digits, '.', '_' or '-'.
        name: Option<String>,
        /// The version to name (default: the newest).
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
        /// Why this version is named (stored with the tag).
        #[arg(long, short)]
        message: Option<String>,
    },
    /// Write one archive version as an archive of its own (its data files, Delta logs that
    /// read them, lineage, the version's log entry and tags), to hand a paper's data over.
    Export {
        /// A new or empty folder.
        dest: PathBuf,
        /// The version to export (default: the newest).
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
    },
    /// The exact data files of one archive version, per table, with partition values: for
    /// Spark, Dask, Trino or Athena to read that version (JSON, or Delta's symlink-format
    /// manifests under --out).
    Manifest {
        /// The version (default: the newest).
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
        /// Only this table.
        #[arg(long)]
        table: Option<String>,
        /// json (stdout) or symlink (`<out>/<table>/_symlink_format_manifest/.../manifest`).
        #[arg(long, default_value = "json", value_parser = ["json", "symlink"])]
        format: String,
        /// The file for --format json (default: stdout), the folder for --format symlink.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// List archive versions: time, command, rows per table, sources, tags.
    Log {
        /// Only versions that added rows to this table.
        table: Option<String>,
        /// Only the newest N versions (read from the head back, however long the log).
        #[arg(short = 'n', long = "max-count", value_name = "N")]
        max_count: Option<usize>,
    },
    /// Recompute the sha256 of every data file and compare with the recorded one.
    Verify {
        /// Archive version, RFC 3339 time or tag to verify (default: the newest).
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
    },
    /// Compact small data files (a Delta OPTIMIZE version), keeping time travel to older versions.
    Compact {
        /// Tables to compact (default: all).
        tables: Vec<String>,
        /// Target file size in MiB.
        #[arg(long, default_value_t = 256)]
        target_mib: u64,
    },
    /// Repair what an interrupted writer left (every writing command does this first).
    Repair,
    /// This machine's mirror of an archive in a bucket: its data files, and the limit
    /// (FLORARCH_MIRROR_MAX_SIZE, 20GiB by default) every command keeps them under when it
    /// ends by evicting the least recently used.
    Mirror {
        /// Evict now, down to the limit or --max-size.
        #[arg(long)]
        evict: bool,
        /// The size to evict down to (say 5GiB; 0 empties it of data files).
        #[arg(long, value_name = "SIZE", requires = "evict")]
        max_size: Option<String>,
    },
    /// Run a pipeline file: ingest what is new in its sources, in one archive commit.
    Run(RunArgs),
    /// Cloud-to-cloud distances between two Parquet point files (x, y, z float64): for every
    /// point of COMPARED its exact distance to the nearest point of REFERENCE (k-d tree).
    C2c {
        reference: PathBuf,
        compared: PathBuf,
        /// Threads (default: the machine's cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// M3C2 change between two Parquet point files (x, y, z float64): per core point of
    /// EARLIER (every point, or one per --core-spacing voxel), the signed distance to LATER
    /// along the local normal, its 95 % level of detection and whether it is significant
    /// (py4dgeo's formulas). The summary on stdout; one row per core point with --out.
    M3c2(M3c2Args),
    /// Recompute a derived product from the newest archive version (one archive commit).
    #[command(subcommand)]
    Derive(DeriveCommand),
    /// Formation-space evaluators: majority-rule automata, their attractors and phase spaces.
    #[command(subcommand)]
    Formation(FormationCommand),
    /// The Vascular Morphogenesis Controller growing a 2-D modular robot: simulate, evolve.
    #[command(subcommand)]
    Vmc(VmcCommand),
    /// Fit a model to recorded data at a pinned archive version (into calibration_runs).
    #[command(subcommand)]
    Calibrate(CalibrateCommand),
    /// Pictures (PNG).
    #[command(subcommand)]
    Render(RenderCommand),
}

#[derive(Debug, Subcommand)]
pub enum RenderCommand {
    /// A timestep's height map (`derive growth`): height above the base as a colour ramp,
    /// with a colour bar and a scale bar.
    Heightmap {
        #[arg(long)]
        site: String,
        #[arg(long)]
        timestep: i32,
        #[arg(long, value_name = "FILE.png")]
        out: PathBuf,
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
    },
    /// Change between two timesteps: grown cells red, lost blue, over a grey height map.
    Growth {
        #[arg(long)]
        site: String,
        #[arg(long, value_name = "T1")]
        from: i32,
        #[arg(long, value_name = "T2")]
        to: i32,
        #[arg(long, value_name = "FILE.png")]
        out: PathBuf,
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
    },
    /// A timestep's M3C2 change (`derive growth`) seen from above: core points coloured by
    /// their significant signed distance (receded blue, grown red, a colour bar in mm),
    /// insignificant ones grey.
    Change {
        #[arg(long)]
        site: String,
        /// The later timestep of the pair.
        #[arg(long)]
        timestep: i32,
        #[arg(long, value_name = "FILE.png")]
        out: PathBuf,
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
    },
    /// Volume, height and change of a site over its timesteps.
    Timeline {
        #[arg(long)]
        site: String,
        #[arg(long, value_name = "FILE.png")]
        out: PathBuf,
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
    },
    /// A braid load test's fit (`calibrate braid`): with --out DIR one picture per frame
    /// (observed markers against the predicted rod), with --out F.png the force–deflection
    /// loop.
    BraidFit {
        #[command(flatten)]
        test: braid::LoadTestArgs,
        #[arg(long)]
        out: PathBuf,
    },
    /// Each frame of a marker sequence with its polyline (markers in order) drawn over it.
    Tracks {
        /// The sequence, as given to `ingest markers`.
        #[arg(long)]
        sequence: String,
        /// Folder for the pictures (one PNG per frame).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Archive version or time to read (default: the newest).
        #[arg(long)]
        as_of: Option<String>,
    },
    /// The contact sheet of final grids (D3.1 Fig. 8: rows of states, columns of radii) and
    /// their boundaries (Fig. 9), from the first run of each setup as `formation simulate`
    /// runs it with the same seed.
    Ca {
        #[command(flatten)]
        setups: SetupArgs,
        /// Pixels per cell.
        #[arg(long, default_value_t = 2)]
        scale: u32,
        /// FILE.png for one picture (the contact sheet, or the boundaries with --boundaries),
        /// else a folder for both (ca_contact_sheet.png, ca_boundaries.png).
        #[arg(long)]
        out: PathBuf,
        /// The boundaries (Fig. 9) instead of the final grids, with --out FILE.png.
        #[arg(long)]
        boundaries: bool,
    },
}

#[derive(Debug, Subcommand)]
pub enum DeriveCommand {
    /// Growth histories of a site's scan timesteps (tables growth_metrics, height_maps):
    /// occupancy, hull, height, height map, cloud-to-cloud change, plant traits.
    Growth(growth::GrowthArgs),
    /// Hourly and daily sensor rollups (table sensor_rollups): count, flagged, min, mean, max
    /// and the longest gap per sensor, recomputed only where new or late files touch them.
    Rollups,
    /// Presence per ultrasonic sensor and occupancy per window (tables presence, occupancy).
    Occupancy {
        /// Readings whose label starts with this are the empty scene (the baseline).
        #[arg(long, default_value = "EMPTY")]
        baseline_label: String,
        /// Window length in seconds.
        #[arg(long, default_value_t = 60)]
        window_seconds: u32,
        /// Smallest drop below the baseline that counts as a person, in mm.
        #[arg(long, default_value_t = 100.0)]
        min_drop_mm: f64,
        /// Drops within this many robust standard deviations of the baseline are noise.
        #[arg(long, default_value_t = 3.0)]
        mad_k: f64,
    },
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// The pipeline file (pipelines/*.toml).
    pub pipeline: PathBuf,
    /// Say what would be ingested, skipped or left for later; change nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Wait for a run that holds the archive (default: exit 2 at once). With --lock-timeout,
    /// wait at most that long.
    #[arg(long)]
    pub wait: bool,
    /// Leave files modified less than this many seconds ago for the next run (overrides the
    /// pipeline's settle_seconds).
    #[arg(long, value_name = "SECONDS")]
    pub settle: Option<f64>,
}

#[derive(Debug, Args)]
pub struct BoxArgs {
    /// Lower corner x,y,z (m).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_xyz, allow_hyphen_values = true)]
    pub min: [f64; 3],
    /// Upper corner x,y,z (m).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_xyz, allow_hyphen_values = true)]
    pub max: [f64; 3],
    /// Only this site.
    #[arg(long)]
    pub site: Option<String>,
    /// Only this timestep.
    #[arg(long)]
    pub timestep: Option<i32>,
    /// Archive version (integer), RFC 3339 time or tag to read (default: the newest).
    #[arg(long, value_name = "VERSION|TIME|TAG")]
    pub as_of: Option<String>,
    /// Print only the row-group figures (JSON with --json).
    #[arg(long)]
    pub stats_only: bool,
    /// Output format of the points.
    #[arg(long, value_enum, default_value_t = crate::query::OutputFormat::Table)]
    pub format: crate::query::OutputFormat,
    /// Write the points to FILE instead of stdout.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

fn parse_xyz(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| {
            p.trim()
                .parse::<f64>()
                .map_err(|_| format!("'{p}' is not a number"))
        })
        .collect::<Result<_, _>>()?;
    v.try_into().map_err(|_| format!("'{s}' is not X,Y,Z"))
}

#[derive(Debug, Args)]
pub struct QueryArgs {
    /// SQL (polars dialect).
    pub sql: String,
    /// Archive version (integer), RFC 3339 time or tag to read (default: the newest).
    #[arg(long, value_name = "VERSION|TIME|TAG")]
    pub as_of: Option<String>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = crate::query::OutputFormat::Table)]
    pub format: crate::query::OutputFormat,
    /// Write the result to FILE instead of stdout.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// True when `--out` names one picture (a `.png` file) rather than a folder.
pub fn one_picture(out: &std::path::Path) -> bool {
    out.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
}

/// Parses `args` and runs the command; returns the exit status.
pub fn run(cli: Cli, argv: &[String]) -> i32 {
    // The program as users call it, whatever path it was started from.
    let command_line = std::iter::once("florarch")
        .chain(argv.iter().skip(1).map(String::as_str))
        .collect::<Vec<_>>()
        .join(" ");
    let code = match commands::dispatch(&cli, &command_line) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("florarch: error: {e:#}");
            EXIT_FAILED
        }
    };
    crate::archive::remote::evict_mirrors();
    code
}

/// `florarch m3c2`.
#[derive(Debug, Args)]
pub struct M3c2Args {
    pub earlier: PathBuf,
    pub later: PathBuf,
    /// Radius of the normal's neighbourhood (m); several, comma-separated: the most planar.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0.01",
        allow_hyphen_values = true
    )]
    pub normal_radius: Vec<f64>,
    /// Radius of the projection cylinder (m).
    #[arg(long, default_value_t = 0.005, allow_hyphen_values = true)]
    pub cyl_radius: f64,
    /// How far the cylinder reaches along the normal on each side (m).
    #[arg(long, default_value_t = 0.1, allow_hyphen_values = true)]
    pub max_depth: f64,
    /// Registration error of the two files (m), added to the level of detection.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub registration_error: f64,
    /// One core point per voxel of this size (m) instead of every point of EARLIER.
    #[arg(long, allow_hyphen_values = true)]
    pub core_spacing: Option<f64>,
    /// Normals point along this vector.
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_xyz, default_value = "0,0,1",
          conflicts_with = "towards", allow_hyphen_values = true)]
    pub orientation: [f64; 3],
    /// Normals point towards this point (the scanner's origin).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_xyz, allow_hyphen_values = true)]
    pub towards: Option<[f64; 3]>,
    /// Write one row per core point to this Parquet file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Threads (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
}
