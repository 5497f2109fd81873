//! Reader settings as people give them, on the command line or in a pipeline file: one
//! struct per reader whose fields are both its flags (clap) and its keys (serde), so an
//! option has one name (`--tolerance-s`, `tolerance_s`), one default and one check, which
//! makes the reader's options and names the option in its error.
//!
//! What names a partition (a site and timestep, a sequence, a plant) is not a setting: the
//! command line takes it as a flag, a pipeline as a key or from a path's placeholder.

use std::path::PathBuf;

/// A setting that cannot be used, by its key (the flag is [`SettingError::flag`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct SettingError {
    pub key: &'static str,
    pub message: String,
}

impl SettingError {
    pub fn new(key: &'static str, message: impl Into<String>) -> Self {
        SettingError {
            key,
            message: message.into(),
        }
    }

    /// The command-line flag of the setting (`--tolerance-s`).
    pub fn flag(&self) -> String {
        format!("--{}", self.key.replace('_', "-"))
    }
}

/// The keys a settings struct takes: its fields, as clap names its arguments (fields marked
/// `#[arg(skip)]`, which only a pipeline file gives, are not among them).
pub fn keys<T: clap::Args>() -> Vec<String> {
    T::augment_args(clap::Command::new("settings"))
        .get_arguments()
        .map(|a| a.get_id().to_string())
        .collect()
}

/// A positive, finite number, if given.
pub fn positive(key: &'static str, v: Option<f64>) -> Result<Option<f64>, SettingError> {
    match v {
        Some(x) if !(x > 0.0 && x.is_finite()) => Err(SettingError::new(
            key,
            format!("{x} must be a positive number"),
        )),
        v => Ok(v),
    }
}

/// A file name, if given: not empty.
pub fn file(key: &'static str, p: &Option<PathBuf>) -> Result<Option<PathBuf>, SettingError> {
    match p {
        Some(p) if p.as_os_str().to_string_lossy().trim().is_empty() => {
            Err(SettingError::new(key, "an empty file name"))
        }
        p => Ok(p.clone()),
    }
}

/// An RFC 3339 time as UTC nanoseconds, if given.
pub fn rfc3339_ns(key: &'static str, t: Option<&str>) -> Result<Option<i64>, SettingError> {
    t.map(|t| {
        chrono::DateTime::parse_from_rfc3339(t)
            .ok()
            .and_then(|d| d.timestamp_nanos_opt())
            .ok_or_else(|| SettingError::new(key, format!("'{t}' is not an RFC 3339 time")))
    })
    .transpose()
}
