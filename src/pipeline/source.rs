//! One `[[source]]` of a pipeline file: its name, glob and reader checked, its partitions
//! taken from keys or the glob's placeholders, and its settings read into the reader's
//! settings struct (`ingest::settings`), which checks them as the command line does.

use super::config::{ConfigError, FromPath, ReaderSpec, SourceSpec};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// A `[[source]]` as written: every key with where its value is.
pub(super) type RawSource = std::collections::BTreeMap<String, Spanned<toml::Value>>;

/// The readers a source can name.
const READERS: &[&str] = &["sensors", "e57", "las", "markers", "stems", "growth"];

/// The keys a reader takes besides name, reader and glob: what names its partitions (a key
/// or the glob's placeholder), and its settings (`ingest::settings`), in that order.
fn reader_keys(reader: &str) -> (&'static [&'static str], Vec<String>) {
    use crate::ingest::settings::keys;
    use crate::ingest::{markers, pointcloud, sensors, stems};
    match reader {
        // `rename` is a table only a pipeline file gives.
        "sensors" => (
            &[],
            [keys::<sensors::SensorSettings>(), vec!["rename".into()]].concat(),
        ),
        "e57" | "las" => (
            &["site", "timestep"],
            keys::<pointcloud::PointCloudSettings>(),
        ),
        "markers" => (&["sequence"], keys::<markers::MarkerSettings>()),
        "stems" => (&["plant"], keys::<stems::StemSettings>()),
        _ => (&[], Vec::new()),
    }
}

/// The source `s`, its name added to `names` (which it must not be in yet).
pub(super) fn parse(
    s: &Spanned<RawSource>,
    names: &mut HashSet<String>,
    resolve: &dyn Fn(&str) -> PathBuf,
    err: &dyn Fn(usize, String) -> ConfigError,
) -> Result<SourceSpec, ConfigError> {
    let src = s.get_ref();
    let at_source = s.span().start;
    // name, reader and glob: strings every source gives.
    let text_key = |key: &str| -> Result<(String, usize), ConfigError> {
        match src.get(key) {
            Some(v) => match v.get_ref() {
                toml::Value::String(t) => Ok((t.clone(), v.span().start)),
                _ => Err(err(v.span().start, format!("{key} must be a string"))),
            },
            None => Err(err(
                at_source,
                format!("a [[source]] needs {key} = \"...\""),
            )),
        }
    };
    let (name, at_name) = text_key("name")?;
    if name.trim().is_empty() || !names.insert(name.clone()) {
        return Err(err(
            at_name,
            format!("source name '{name}' is empty or used twice"),
        ));
    }
    let (glob_given, at_glob) = text_key("glob")?;
    let glob = resolve(&glob_given);
    let mut glob_s = glob.to_string_lossy().into_owned();
    if glob_given.ends_with('/') {
        glob_s.push('/');
    }
    let pattern =
        super::pattern::Pattern::parse(&glob_s).map_err(|e| err(at_glob, e.to_string()))?;
    if let Err(e) = glob::Pattern::new(&pattern.glob) {
        return Err(err(at_glob, format!("bad glob '{glob_given}': {e}")));
    }
    let folder = literal_prefix_dir(Path::new(&pattern.glob));
    if !folder.is_dir() {
        return Err(err(
            at_glob,
            format!("folder {} does not exist", folder.display()),
        ));
    }
    let (reader_name, at_reader) = text_key("reader")?;
    let reader_name = reader_name.as_str();
    if !READERS.contains(&reader_name) {
        return Err(err(
            at_reader,
            format!(
                "unknown reader '{reader_name}' (available: {})",
                READERS.join(", ")
            ),
        ));
    }
    let (identity, settings_keys) = reader_keys(reader_name);
    let allowed: Vec<&str> = identity
        .iter()
        .copied()
        .chain(settings_keys.iter().map(String::as_str))
        .collect();
    let given = src
        .iter()
        .filter(|(k, _)| !matches!(k.as_str(), "name" | "reader" | "glob"));
    for (key, v) in given.clone() {
        if !allowed.contains(&key.as_str()) {
            return Err(err(
                v.span().start,
                format!(
                    "source '{name}': reader '{reader_name}' does not take '{key}' (it takes: {})",
                    allowed.join(", ")
                ),
            ));
        }
    }
    for p in &pattern.names {
        if !identity.contains(&p.as_str()) {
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
    // A partition's value from a key, else from the glob's placeholder, else an error.
    let placeholder = |key: &str| pattern.names.iter().any(|n| n == key);
    let needs = |key: &str, example: &str| {
        err(at_source, format!("source '{name}': reader '{reader_name}' needs {key} = {example} or {{{key}}} in the glob"))
    };
    let twice = |key: &str, at: usize| {
        err(
            at,
            format!("source '{name}': {key} is given both as a key and as {{{key}}} in the glob"),
        )
    };
    let from_path = |key: &'static str| -> Result<FromPath<String>, ConfigError> {
        match (src.get(key), placeholder(key)) {
            (Some(v), true) => Err(twice(key, v.span().start)),
            (Some(v), false) => {
                let at = v.span().start;
                let toml::Value::String(value) = v.get_ref() else {
                    return Err(err(at, format!("source '{name}': {key} must be a string")));
                };
                crate::util::check_partition_name(value.as_str())
                    .map_err(|e| err(at, format!("source '{name}': {key}: {e}")))?;
                Ok(FromPath::Fixed(value.clone()))
            }
            (None, true) => Ok(FromPath::Placeholder),
            (None, false) => Err(needs(key, "\"...\"")),
        }
    };
    // The reader's settings, as its command-line flags take them; an error names the
    // key it is about.
    let setting_at = |key: &str| src.get(key).map_or(at_source, |v| v.span().start);
    let setting = |e: crate::ingest::settings::SettingError| {
        err(setting_at(e.key), format!("source '{name}': {e}"))
    };
    let settings = |skip: &[&str]| -> toml::Table {
        given
            .clone()
            .filter(|(k, _)| !skip.contains(&k.as_str()))
            .map(|(k, v)| (k.clone(), v.get_ref().clone()))
            .collect()
    };
    let reader = match reader_name {
        "sensors" => {
            let given: crate::ingest::sensors::SensorSettings =
                settings_of(settings(&[]), &name, &setting_at, &err)?;
            ReaderSpec::Sensors(given.options().map_err(setting)?)
        }
        "e57" | "las" => {
            let timestep = match (src.get("timestep"), placeholder("timestep")) {
                (Some(t), true) => return Err(twice("timestep", t.span().start)),
                (Some(t), false) => match t.get_ref() {
                    &toml::Value::Integer(v) => {
                        FromPath::Fixed(i32::try_from(v).map_err(|_| {
                            err(
                                t.span().start,
                                format!("source '{name}': timestep {v} is out of range"),
                            )
                        })?)
                    }
                    _ => {
                        return Err(err(
                            t.span().start,
                            format!("source '{name}': timestep must be an integer"),
                        ))
                    }
                },
                (None, true) => FromPath::Placeholder,
                (None, false) => return Err(needs("timestep", "N")),
            };
            let given: crate::ingest::pointcloud::PointCloudSettings =
                settings_of(settings(identity), &name, &setting_at, &err)?;
            let opts = given.options("", 0).map_err(setting)?;
            ReaderSpec::PointCloud {
                format: if reader_name == "e57" {
                    crate::ingest::pointcloud::Format::E57
                } else {
                    crate::ingest::pointcloud::Format::Las
                },
                site: from_path("site")?,
                timestep,
                captured_at_ns: opts.captured_at_ns,
                threads: opts.threads,
            }
        }
        "markers" => {
            let given: crate::ingest::markers::MarkerSettings =
                settings_of(settings(identity), &name, &setting_at, &err)?;
            ReaderSpec::Markers {
                sequence: from_path("sequence")?,
                // The sequence is each folder's, named when it is read.
                opts: given.options("").map_err(setting)?,
            }
        }
        "stems" => {
            let given: crate::ingest::stems::StemSettings =
                settings_of(settings(identity), &name, &setting_at, &err)?;
            let opts = given.options("").map_err(setting)?;
            ReaderSpec::Stems {
                plant: from_path("plant")?,
                baseline: opts.baseline,
                threads: opts.threads,
            }
        }
        _ => ReaderSpec::Growth,
    };
    Ok(SourceSpec {
        name,
        glob: glob_s,
        pattern,
        reader,
    })
}

/// A source's settings (`table`, without name, reader, glob and partitions) as the reader's
/// settings struct: a key of the wrong type is an error at its line.
fn settings_of<T: serde::de::DeserializeOwned>(
    table: toml::Table,
    name: &str,
    at: &dyn Fn(&str) -> usize,
    err: &dyn Fn(usize, String) -> ConfigError,
) -> Result<T, ConfigError> {
    let whole = toml::Value::Table(table.clone()).try_into::<T>();
    whole.map_err(|e| {
        // The key at fault: the first that fails alone (every setting has a default).
        let alone = |k: &String, v: &toml::Value| {
            let one: toml::Table = std::iter::once((k.clone(), v.clone())).collect();
            toml::Value::Table(one).try_into::<T>().err()
        };
        match table.iter().find_map(|(k, v)| alone(k, v).map(|e| (k, e))) {
            Some((k, e)) => err(at(k), format!("source '{name}': {k}: {}", e.message())),
            None => err(at(""), format!("source '{name}': {}", e.message())),
        }
    })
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
