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
    sources: Vec<Spanned<RawSource>>,
    #[serde(default, rename = "derive")]
    derive: Vec<Spanned<toml::Table>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSource {
    name: Spanned<String>,
    reader: Spanned<String>,
    glob: Spanned<String>,
    kind: Option<Spanned<String>>,
    device: Option<Spanned<String>>,
    timezone: Option<Spanned<String>>,
    unit: Option<Spanned<String>>,
    max_distance_m: Option<Spanned<f64>>,
    adc_bits: Option<Spanned<u32>>,
    vref: Option<Spanned<f64>>,
    start_time: Option<Spanned<String>>,
    time_column: Option<Spanned<String>>,
    label_column: Option<Spanned<String>>,
    #[serde(default)]
    skip_columns: Vec<String>,
    #[serde(default)]
    rename: std::collections::BTreeMap<String, String>,
    // Point clouds (e57, las).
    site: Option<Spanned<String>>,
    timestep: Option<Spanned<i32>>,
    captured_at: Option<Spanned<String>>,
    threads: Option<Spanned<usize>>,
    // Image sequences (markers, stems); files relative to the sequence folder.
    sequence: Option<Spanned<String>>,
    force_log: Option<Spanned<String>>,
    fps: Option<Spanned<f64>>,
    start_offset_s: Option<Spanned<f64>>,
    frame_times: Option<Spanned<String>>,
    mm_per_px: Option<Spanned<f64>>,
    start: Option<Spanned<String>>,
    tolerance_s: Option<Spanned<f64>>,
    plant: Option<Spanned<String>>,
    baseline: Option<Spanned<String>>,
}

impl RawSource {
    /// The reader options present, with where they are.
    fn options(&self) -> Vec<(&'static str, usize)> {
        fn at<T>(o: &Option<Spanned<T>>) -> Option<usize> {
            o.as_ref().map(|s| s.span().start)
        }
        let all = [
            ("kind", at(&self.kind)),
            ("device", at(&self.device)),
            ("timezone", at(&self.timezone)),
            ("unit", at(&self.unit)),
            ("max_distance_m", at(&self.max_distance_m)),
            ("adc_bits", at(&self.adc_bits)),
            ("vref", at(&self.vref)),
            ("start_time", at(&self.start_time)),
            ("time_column", at(&self.time_column)),
            ("label_column", at(&self.label_column)),
            ("site", at(&self.site)),
            ("timestep", at(&self.timestep)),
            ("captured_at", at(&self.captured_at)),
            ("threads", at(&self.threads)),
            ("sequence", at(&self.sequence)),
            ("force_log", at(&self.force_log)),
            ("fps", at(&self.fps)),
            ("start_offset_s", at(&self.start_offset_s)),
            ("frame_times", at(&self.frame_times)),
            ("mm_per_px", at(&self.mm_per_px)),
            ("start", at(&self.start)),
            ("tolerance_s", at(&self.tolerance_s)),
            ("plant", at(&self.plant)),
            ("baseline", at(&self.baseline)),
        ];
        let mut out: Vec<(&'static str, usize)> =
            all.into_iter().filter_map(|(k, a)| Some((k, a?))).collect();
        if !self.skip_columns.is_empty() {
            out.push(("skip_columns", 0));
        }
        if !self.rename.is_empty() {
            out.push(("rename", 0));
        }
        out
    }
}

/// The options each reader takes.
const READER_OPTIONS: &[(&str, &[&str])] = &[
    (
        "sensors",
        &[
            "kind",
            "device",
            "timezone",
            "unit",
            "max_distance_m",
            "adc_bits",
            "vref",
            "start_time",
            "time_column",
            "label_column",
            "skip_columns",
            "rename",
        ],
    ),
    ("e57", &["site", "timestep", "captured_at", "threads"]),
    ("las", &["site", "timestep", "captured_at", "threads"]),
    (
        "markers",
        &[
            "sequence",
            "force_log",
            "fps",
            "start_offset_s",
            "frame_times",
            "mm_per_px",
            "start",
            "tolerance_s",
            "threads",
        ],
    ),
    ("stems", &["plant", "baseline", "threads"]),
    ("growth", &[]),
];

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
            let src = s.get_ref();
            let name = src.name.get_ref().clone();
            if name.trim().is_empty() || !names.insert(name.clone()) {
                return Err(err(
                    src.name.span().start,
                    format!("source name '{name}' is empty or used twice"),
                ));
            }
            let glob = resolve(src.glob.get_ref());
            let mut glob_s = glob.to_string_lossy().into_owned();
            if src.glob.get_ref().ends_with('/') {
                glob_s.push('/');
            }
            let at_glob = src.glob.span().start;
            let pattern =
                super::pattern::Pattern::parse(&glob_s).map_err(|e| err(at_glob, e.to_string()))?;
            if let Err(e) = glob::Pattern::new(&pattern.glob) {
                return Err(err(
                    at_glob,
                    format!("bad glob '{}': {e}", src.glob.get_ref()),
                ));
            }
            let folder = literal_prefix_dir(Path::new(&pattern.glob));
            if !folder.is_dir() {
                return Err(err(
                    at_glob,
                    format!("folder {} does not exist", folder.display()),
                ));
            }
            let reader_name = src.reader.get_ref().as_str();
            let Some((_, allowed)) = READER_OPTIONS.iter().find(|(r, _)| *r == reader_name) else {
                let names: Vec<&str> = READER_OPTIONS.iter().map(|r| r.0).collect();
                return Err(err(
                    src.reader.span().start,
                    format!(
                        "unknown reader '{reader_name}' (available: {})",
                        names.join(", ")
                    ),
                ));
            };
            for (key, at) in src.options() {
                if !allowed.contains(&key) {
                    let at = if at == 0 { s.span().start } else { at };
                    return Err(err(
                        at,
                        format!(
                            "source '{name}': reader '{reader_name}' does not take '{key}' (it takes: {})",
                            allowed.join(", ")
                        ),
                    ));
                }
            }
            for p in &pattern.names {
                if !allowed.contains(&p.as_str())
                    || !matches!(p.as_str(), "site" | "timestep" | "sequence" | "plant")
                {
                    return Err(err(
                        at_glob,
                        format!("source '{name}': placeholder {{{p}}} is not an option of reader '{reader_name}' taken from paths"),
                    ));
                }
            }
            let folders = matches!(reader_name, "markers" | "stems");
            if folders != pattern.folders {
                return Err(err(
                    at_glob,
                    if folders {
                        format!("source '{name}': reader '{reader_name}' reads sequence folders: end the glob with '/' (e.g. \"loadtests/{{sequence}}/\")")
                    } else {
                        format!("source '{name}': reader '{reader_name}' reads files, not folders: drop the trailing '/'")
                    },
                ));
            }
            // A value from a key, else from the glob's placeholder, else an error.
            let from_path = |key: &'static str,
                             given: Option<(String, usize)>|
             -> Result<FromPath<String>, ConfigError> {
                let placeholder = pattern.names.iter().any(|n| n == key);
                match (given, placeholder) {
                    (Some((_, at)), true) => Err(err(at, format!("source '{name}': {key} is given both as a key and as {{{key}}} in the glob"))),
                    (Some((v, at)), false) => {
                        crate::util::check_partition_name(&v).map_err(|e| err(at, format!("source '{name}': {key}: {e}")))?;
                        Ok(FromPath::Fixed(v))
                    }
                    (None, true) => Ok(FromPath::Placeholder),
                    (None, false) => Err(err(s.span().start, format!("source '{name}': reader '{reader_name}' needs {key} = \"...\" or {{{key}}} in the glob"))),
                }
            };
            let spanned = |o: &Option<Spanned<String>>| {
                o.as_ref().map(|v| (v.get_ref().clone(), v.span().start))
            };
            let threads = src.threads.as_ref().map(|t| *t.get_ref());
            let relative = |o: &Option<Spanned<String>>| -> Result<Option<PathBuf>, ConfigError> {
                match o {
                    Some(v) if v.get_ref().trim().is_empty() => Err(err(
                        v.span().start,
                        format!("source '{name}': an empty file name"),
                    )),
                    Some(v) => Ok(Some(PathBuf::from(v.get_ref()))),
                    None => Ok(None),
                }
            };
            let reader = match reader_name {
                "sensors" => sensor_spec(src, &name, s.span().start, &err)?,
                "e57" | "las" => {
                    let timestep = match (&src.timestep, pattern.names.iter().any(|n| n == "timestep")) {
                        (Some(t), true) => return Err(err(t.span().start, format!("source '{name}': timestep is given both as a key and as {{timestep}} in the glob"))),
                        (Some(t), false) => FromPath::Fixed(*t.get_ref()),
                        (None, true) => FromPath::Placeholder,
                        (None, false) => return Err(err(s.span().start, format!("source '{name}': reader '{reader_name}' needs timestep = N or {{timestep}} in the glob"))),
                    };
                    let captured_at_ns = match &src.captured_at {
                        Some(t) => Some(
                            chrono::DateTime::parse_from_rfc3339(t.get_ref())
                                .ok()
                                .and_then(|d| d.timestamp_nanos_opt())
                                .ok_or_else(|| err(t.span().start, format!("captured_at '{}' is not an RFC 3339 time", t.get_ref())))?,
                        ),
                        None => None,
                    };
                    ReaderSpec::PointCloud {
                        format: if reader_name == "e57" {
                            crate::ingest::pointcloud::Format::E57
                        } else {
                            crate::ingest::pointcloud::Format::Las
                        },
                        site: from_path("site", spanned(&src.site))?,
                        timestep,
                        captured_at_ns,
                        threads,
                    }
                }
                "markers" => {
                    if let Some(f) = src.fps.as_ref().filter(|f| !(*f.get_ref() > 0.0 && f.get_ref().is_finite())) {
                        return Err(err(f.span().start, format!("source '{name}': fps must be a positive number")));
                    }
                    if let (Some(_), Some(t)) = (&src.fps, &src.frame_times) {
                        return Err(err(t.span().start, format!("source '{name}': give fps or frame_times, not both")));
                    }
                    let start = match &src.start {
                        Some(v) => v.get_ref().parse().map_err(|e: crate::ingest::markers::UnknownStart| err(v.span().start, e.to_string()))?,
                        None => Default::default(),
                    };
                    ReaderSpec::Markers {
                        sequence: from_path("sequence", spanned(&src.sequence))?,
                        opts: crate::ingest::markers::MarkerOptions {
                            sequence: String::new(),
                            force_log: relative(&src.force_log)?,
                            fps: src.fps.as_ref().map(|f| *f.get_ref()),
                            start_offset_s: src.start_offset_s.as_ref().map_or(0.0, |v| *v.get_ref()),
                            frame_times: relative(&src.frame_times)?,
                            mm_per_px: src.mm_per_px.as_ref().map(|v| *v.get_ref()),
                            start,
                            tolerance_s: src.tolerance_s.as_ref().map_or(0.05, |v| *v.get_ref()),
                            threads,
                            detect: Default::default(),
                        },
                    }
                }
                "stems" => ReaderSpec::Stems {
                    plant: from_path("plant", spanned(&src.plant))?,
                    baseline: relative(&src.baseline)?.ok_or_else(|| {
                        err(s.span().start, format!("source '{name}': reader 'stems' needs baseline = \"background.png\" (relative to the sequence folder)"))
                    })?,
                    threads,
                },
                "growth" => ReaderSpec::Growth,
                _ => unreachable!("readers are listed in READER_OPTIONS"),
            };
            sources.push(SourceSpec {
                name,
                glob: glob_s,
                pattern,
                reader,
            });
        }
        let mut derive = Vec::new();
        for d in &raw.derive {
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
                        format!(
                            "unknown derivation '{other}' (available: occupancy, growth, rollups)"
                        ),
                    ))
                }
            };
            derive.push(derivation);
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

/// The options of a sensor source.
fn sensor_spec(
    src: &RawSource,
    name: &str,
    at: usize,
    err: &dyn Fn(usize, String) -> ConfigError,
) -> Result<ReaderSpec, ConfigError> {
    use crate::ingest::sensors;
    let Some(kind) = &src.kind else {
        return Err(err(
            at,
            format!("source '{name}': reader 'sensors' needs kind = \"ultrasonic\""),
        ));
    };
    if let Err(e) = sensors::check_kind(kind.get_ref()) {
        return Err(err(kind.span().start, e.to_string()));
    }
    let timezone = match &src.timezone {
        Some(t) => Some(
            sensors::parse_timezone(t.get_ref()).map_err(|e| err(t.span().start, e.to_string()))?,
        ),
        None => None,
    };
    let start_time_ns = match &src.start_time {
        Some(t) => Some(
            sensors::parse_start_time(t.get_ref(), timezone)
                .map_err(|e| err(t.span().start, e.to_string()))?,
        ),
        None => None,
    };
    let opts = sensors::SensorOptions {
        kind: kind.get_ref().clone(),
        device_id: src
            .device
            .as_ref()
            .map(|d| d.get_ref().clone())
            .unwrap_or_else(|| "unknown".into()),
        timezone,
        unit: src.unit.as_ref().map(|u| u.get_ref().clone()),
        max_distance_m: src.max_distance_m.as_ref().map(|m| *m.get_ref()),
        adc_bits: src.adc_bits.as_ref().map(|b| *b.get_ref()),
        vref: src.vref.as_ref().map(|v| *v.get_ref()),
        start_time_ns,
        time_column: src.time_column.as_ref().map(|c| c.get_ref().clone()),
        label_column: src.label_column.as_ref().map(|c| c.get_ref().clone()),
        skip_columns: src.skip_columns.clone(),
        rename: src.rename.clone(),
    };
    // The reader checks its own options (bit depth, ...) once here.
    if let Err(e) = sensors::reader_for(opts.clone()) {
        return Err(err(at, format!("source '{name}': {e}")));
    }
    Ok(ReaderSpec::Sensors(opts))
}

/// The folder part of a glob before its first wildcard.
fn literal_prefix_dir(glob: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in glob.components() {
        let s = c.as_os_str().to_string_lossy();
        if s.contains(['*', '?', '[']) {
            return out;
        }
        out.push(c);
    }
    out.parent().map(Path::to_path_buf).unwrap_or(out)
}

#[cfg(test)]
#[path = "config_tests.rs"]
mod tests;
