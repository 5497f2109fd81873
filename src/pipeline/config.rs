//! Pipeline files (`pipelines/*.toml`): the archive, and the sources to ingest.
//!
//! ```toml
//! archive = "../archive"            # relative paths are relative to this file's folder
//! settle_seconds = 60               # files younger than this are left for the next run
//! report = "../reports/{date}.html"  # the morning report, written after every run
//!
//! [[source]]
//! name = "garden-ultrasonic"         # names the source in reports
//! reader = "sensors"                 # sensors | e57 | las | markers | stems | growth
//! glob = "../fixtures/sensors/hcsr04/*.csv"
//! kind = "ultrasonic"                # reader option: sensor kind
//! device = "social-garden-pi"        # reader option: device id
//!
//! [[source]]
//! name = "bonsai-scans"
//! reader = "e57"
//! glob = "../scans/{site}/t{timestep}/*.e57"   # site and timestep from the path
//!
//! [[source]]
//! name = "load-tests"
//! reader = "markers"
//! glob = "../loadtests/{sequence}/"  # a folder per sequence (trailing /)
//! force_log = "force.csv"            # relative to the sequence folder
//! ```
//!
//! Everything is validated before anything runs: an unknown key, a folder that does not
//! exist, an option a reader does not take, or a reader option that is neither a key nor a
//! placeholder of the glob is an error naming the file and line.

use serde::Deserialize;
use std::path::{Path, PathBuf};
use toml::Spanned;

#[derive(Debug, thiserror::Error)]
#[error("{file}:{line}: {message}")]
pub struct ConfigError {
    pub file: String,
    pub line: usize,
    pub message: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPipeline {
    archive: Option<Spanned<String>>,
    settle_seconds: Option<Spanned<f64>>,
    move_archived_to: Option<Spanned<String>>,
    report: Option<Spanned<String>>,
    #[serde(default, rename = "source")]
    sources: Vec<Spanned<super::source::RawSource>>,
    #[serde(default, rename = "derive")]
    derive: Vec<Spanned<toml::Table>>,
}

/// A value given as a key, or taken from the glob's placeholder of the same name.
#[derive(Debug, Clone, PartialEq)]
pub enum FromPath<T> {
    Fixed(T),
    Placeholder,
}

/// What reads a source's files, with its options.
#[derive(Debug, Clone, PartialEq)]
pub enum ReaderSpec {
    Sensors(crate::ingest::sensors::SensorOptions),
    PointCloud {
        format: crate::ingest::pointcloud::Format,
        site: FromPath<String>,
        timestep: FromPath<i32>,
        captured_at_ns: Option<i64>,
        threads: Option<usize>,
    },
    /// `opts.force_log` and `opts.frame_times` relative to each sequence folder.
    Markers {
        sequence: FromPath<String>,
        opts: crate::ingest::markers::MarkerOptions,
    },
    /// `baseline` relative to each sequence folder.
    Stems {
        plant: FromPath<String>,
        baseline: PathBuf,
        threads: Option<usize>,
    },
    /// Growth-event logs (each line names its structure).
    Growth,
}

impl ReaderSpec {
    /// The data table the reader writes (named in reports of inputs it could not open).
    pub fn table(&self) -> &'static str {
        use crate::schema::tables;
        match self {
            ReaderSpec::Sensors(_) => tables::SENSOR_READINGS,
            ReaderSpec::PointCloud { .. } => tables::POINTS,
            ReaderSpec::Markers { .. } => tables::MARKER_FRAMES,
            ReaderSpec::Stems { .. } => tables::STEM_TRACKS,
            ReaderSpec::Growth => tables::GROWTH_EVENTS,
        }
    }

    /// The files a sequence reader reads in folder `dir` besides its frames (frame times, a
    /// force log, a baseline); none for readers of single files.
    pub fn companion_paths(&self, dir: &Path) -> Vec<PathBuf> {
        match self {
            ReaderSpec::Markers { opts, .. } => [&opts.frame_times, &opts.force_log]
                .into_iter()
                .flatten()
                .map(|f| dir.join(f))
                .collect(),
            ReaderSpec::Stems { baseline, .. } => vec![dir.join(baseline)],
            _ => Vec::new(),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct SourceSpec {
    pub name: String,
    /// Absolute glob pattern, placeholders as written.
    pub glob: String,
    pub pattern: super::pattern::Pattern,
    pub reader: ReaderSpec,
}

/// A validated pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct Pipeline {
    pub file: PathBuf,
    pub archive: Option<PathBuf>,
    pub settle_seconds: f64,
    /// The folder the globs are relative to (the pipeline file's).
    pub folder: PathBuf,
    /// Where files and sequence folders go once the archive holds them (`move_archived_to`,
    /// relative to the pipeline file), under their paths relative to `folder`; None: they
    /// stay (see `pipeline::moving`).
    pub move_archived_to: Option<PathBuf>,
    /// The morning report's page (`report`, relative to the pipeline file), `{date}` the run's
    /// UTC date (YYYY-MM-DD); written after every run that is not a dry run.
    pub report: Option<PathBuf>,
    pub sources: Vec<SourceSpec>,
    /// Derivations to run after the ingest when their inputs changed.
    pub derive: Vec<crate::derive::Derivation>,
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())]
        .bytes()
        .filter(|&b| b == b'\n')
        .count()
        + 1
}

impl Pipeline {
    pub fn load(file: &Path) -> Result<Pipeline, ConfigError> {
        let text = std::fs::read_to_string(file).map_err(|e| ConfigError {
            file: file.display().to_string(),
            line: 0,
            message: format!("cannot read the pipeline file: {e}"),
        })?;
        Self::parse(file, &text)
    }

    pub fn parse(file: &Path, text: &str) -> Result<Pipeline, ConfigError> {
        let shown = file.display().to_string();
        let err = |offset: usize, message: String| ConfigError {
            file: shown.clone(),
            line: line_of(text, offset),
            message,
        };
        let raw: RawPipeline = toml::from_str(text).map_err(|e| {
            let offset = e.span().map(|s| s.start).unwrap_or(0);
            // toml's message repeats the position; keep its first line after ours. Some of
            // its errors (a control character in a string, say) have an empty message.
            let msg = match e.message().trim() {
                "" => "not valid TOML here (a control character or a broken string?)".to_string(),
                m => m.to_string(),
            };
            err(offset, msg)
        })?;
        let base = std::path::absolute(file)
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .unwrap_or_default();
        let resolve = |p: &str| -> PathBuf { crate::util::normalize_path(&base.join(p)) };
        let settle_seconds = match &raw.settle_seconds {
            Some(s) if !(s.get_ref().is_finite() && *s.get_ref() >= 0.0) => {
                return Err(err(
                    s.span().start,
                    "settle_seconds must be a number of seconds, 0 or more".into(),
                ))
            }
            Some(s) => *s.get_ref(),
            None => 0.0,
        };
        if raw.sources.is_empty() {
            return Err(err(0, "the pipeline has no [[source]]".into()));
        }
        let mut sources = Vec::new();
        let mut names = std::collections::HashSet::new();
        for s in &raw.sources {
            sources.push(super::source::parse(s, &mut names, &resolve, &err)?);
        }
        let mut derive = Vec::new();
        for d in &raw.derive {
            derive.push(derivation(d, &err)?);
        }
        let move_archived_to = match &raw.move_archived_to {
            None => None,
            Some(m) => {
                let dir = resolve(m.get_ref());
                // Moved files must leave the drop folder, not land where a glob finds them.
                if m.get_ref().trim().is_empty() || dir == crate::util::normalize_path(&base) {
                    return Err(err(
                        m.span().start,
                        "move_archived_to must name a folder other than the pipeline's own (\"../archived\", say)".into(),
                    ));
                }
                Some(dir)
            }
        };
        let report = match &raw.report {
            None => None,
            Some(r) if !r.get_ref().ends_with(".html") || r.get_ref().trim() == ".html" => {
                return Err(err(
                    r.span().start,
                    "report must name an HTML file (\"../reports/{date}.html\", say)".into(),
                ))
            }
            Some(r) => Some(resolve(r.get_ref())),
        };
        Ok(Pipeline {
            file: file.to_path_buf(),
            report,
            // A bucket URL (`s3://...`) is taken as it is; a folder, relative to this file.
            archive: raw
                .archive
                .map(|a| match crate::archive::remote::scheme_of(a.get_ref()) {
                    Some(_) => PathBuf::from(a.get_ref()),
                    None => resolve(a.get_ref()),
                }),
            settle_seconds,
            folder: crate::util::normalize_path(&base),
            move_archived_to,
            sources,
            derive,
        })
    }
}

/// A `[[derive]]`: the derivation it names, with its keys checked as its command checks them.
fn derivation(
    d: &Spanned<toml::Table>,
    err: &dyn Fn(usize, String) -> ConfigError,
) -> Result<crate::derive::Derivation, ConfigError> {
    let at = d.span().start;
    let mut table = d.get_ref().clone();
    let name = match table.remove("name") {
        Some(toml::Value::String(n)) => n,
        _ => {
            return Err(err(
                at,
                "a [[derive]] needs name = \"occupancy\", \"growth\" or \"rollups\"".into(),
            ))
        }
    };
    // A derivation's keys, parsed and checked as its command checks them.
    fn params<T: serde::de::DeserializeOwned, E: std::fmt::Display>(
        name: &str,
        table: toml::Table,
        check: impl FnOnce(&T) -> Result<(), E>,
    ) -> Result<T, String> {
        let p: T = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| format!("derive {name}: {}", e.message()))?;
        check(&p).map_err(|e| format!("derive {name}: {e}"))?;
        Ok(p)
    }
    let derivation = match name.as_str() {
        "occupancy" => crate::derive::Derivation::Occupancy(
            params("occupancy", table, crate::derive::OccupancyParams::check)
                .map_err(|m| err(at, m))?,
        ),
        "growth" => crate::derive::Derivation::Growth(
            params("growth", table, crate::derive::growth::GrowthParams::check)
                .map_err(|m| err(at, m))?,
        ),
        "rollups" if table.is_empty() => crate::derive::Derivation::Rollups,
        "rollups" => {
            return Err(err(at, "derive rollups takes no keys".into()));
        }
        other => {
            return Err(err(
                at,
                format!("unknown derivation '{other}' (available: occupancy, growth, rollups)"),
            ))
        }
    };
    Ok(derivation)
}

#[cfg(test)]
#[path = "config_tests.rs"]
mod tests;
