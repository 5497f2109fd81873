//! Pipeline files (`pipelines/*.toml`): the archive, and the sources to ingest.
//!
//! ```toml
//! archive = "../archive"            # relative paths are relative to this file's folder
//! settle_seconds = 60               # files younger than this are left for the next run
//!
//! [[source]]
//! name = "garden-ultrasonic"         # names the source in reports
//! reader = "sensors"                 # the ingest reader: sensors
//! glob = "../fixtures/sensors/hcsr04/*.csv"
//! kind = "ultrasonic"                # reader option: sensor kind
//! device = "social-garden-pi"        # reader option: device id
//! ```
//!
//! Everything is validated before anything runs: an unknown key, a folder that does not
//! exist, or an option a reader does not take is an error naming the file and line.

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
}

/// What reads a source's files, with its options.
#[derive(Debug, Clone, PartialEq)]
pub enum ReaderSpec {
    Sensors(crate::ingest::sensors::SensorOptions),
}

#[derive(Debug, Clone, PartialEq)]
pub struct SourceSpec {
    pub name: String,
    /// Absolute glob pattern.
    pub glob: String,
    pub reader: ReaderSpec,
}

/// A validated pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct Pipeline {
    pub file: PathBuf,
    pub archive: Option<PathBuf>,
    pub settle_seconds: f64,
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
            // toml's message repeats the position; keep its first line after ours.
            let msg = e.message().to_string();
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
            let glob_s = glob.to_string_lossy().into_owned();
            if let Err(e) = glob::Pattern::new(&glob_s) {
                return Err(err(
                    src.glob.span().start,
                    format!("bad glob '{}': {e}", src.glob.get_ref()),
                ));
            }
            let folder = literal_prefix_dir(&glob);
            if !folder.is_dir() {
                return Err(err(
                    src.glob.span().start,
                    format!("folder {} does not exist", folder.display()),
                ));
            }
            let reader = match src.reader.get_ref().as_str() {
                "sensors" => {
                    let Some(kind) = &src.kind else {
                        return Err(err(
                            s.span().start,
                            format!(
                                "source '{name}': reader 'sensors' needs kind = \"ultrasonic\""
                            ),
                        ));
                    };
                    use crate::ingest::sensors;
                    if let Err(e) = sensors::check_kind(kind.get_ref()) {
                        return Err(err(kind.span().start, e));
                    }
                    let timezone = match &src.timezone {
                        Some(t) => Some(
                            sensors::parse_timezone(t.get_ref())
                                .map_err(|e| err(t.span().start, e))?,
                        ),
                        None => None,
                    };
                    let start_time_ns = match &src.start_time {
                        Some(t) => Some(
                            sensors::parse_start_time(t.get_ref(), timezone)
                                .map_err(|e| err(t.span().start, e))?,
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
                        return Err(err(s.span().start, format!("source '{name}': {e}")));
                    }
                    ReaderSpec::Sensors(opts)
                }
                other => {
                    return Err(err(
                        src.reader.span().start,
                        format!("unknown reader '{other}' (available: sensors)"),
                    ))
                }
            };
            sources.push(SourceSpec {
                name,
                glob: glob_s,
                reader,
            });
        }
        let mut derive = Vec::new();
        for d in &raw.derive {
            let at = d.span().start;
            let mut table = d.get_ref().clone();
            let name = match table.remove("name") {
                Some(toml::Value::String(n)) => n,
                _ => return Err(err(at, "a [[derive]] needs name = \"occupancy\"".into())),
            };
            let derivation = match name.as_str() {
                "occupancy" => {
                    let params: crate::derive::OccupancyParams = toml::Value::Table(table)
                        .try_into()
                        .map_err(|e: toml::de::Error| {
                            err(at, format!("derive occupancy: {}", e.message()))
                        })?;
                    params
                        .check()
                        .map_err(|e| err(at, format!("derive occupancy: {e}")))?;
                    crate::derive::Derivation::Occupancy(params)
                }
                other => {
                    return Err(err(
                        at,
                        format!("unknown derivation '{other}' (available: occupancy)"),
                    ))
                }
            };
            derive.push(derivation);
        }
        Ok(Pipeline {
            file: file.to_path_buf(),
            archive: raw.archive.map(|a| resolve(a.get_ref())),
            settle_seconds,
            sources,
            derive,
        })
    }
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
mod tests {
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
            p.sources[0].glob.ends_with("logs/*.csv")
                && Path::new(&p.sources[0].glob).is_absolute()
        );
        let ReaderSpec::Sensors(o) = &p.sources[0].reader;
        assert_eq!(
            (o.kind.as_str(), o.device_id.as_str()),
            ("ultrasonic", "pi")
        );
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse(&GOOD.replace("device = \"pi\"", "device = \"pi\"\ncolour = \"red\""))
            .unwrap_err();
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
        let e =
            parse(&GOOD.replace("settle_seconds = 5", "settle_seconds = \"soon\"")).unwrap_err();
        assert_eq!(e.line, 2, "{e}");
    }
}
