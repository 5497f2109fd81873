//! Pipelines: declarative pipeline files and the runner that ingests what is new in their
//! drop folders, for unattended nightly jobs.
//!
//! `florarch run PIPELINE` expands each source's glob, leaves out files already in the
//! archive (same path, size and mtime without reading them; else same sha256), leaves files
//! still being written for the next run, ingests the rest into one archive commit, and
//! reports per file. The report is printed and stored in `runs`. With `move_archived_to`,
//! what the archive then holds leaves the drop folder (`moving`).

pub mod config;
pub mod moving;
pub mod pattern;
mod runner;
mod source;

pub use config::{ConfigError, FromPath, Pipeline, ReaderSpec, SourceSpec};
pub use moving::MoveReport;
pub use pattern::Pattern;
pub use runner::{
    input, open_archive, plan_files, run, PageReport, RunError, RunOptions, RunReport,
};
