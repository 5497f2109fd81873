//! `florarch report`: the morning report, one self-contained HTML page of one archive version
//! that a researcher opens after the nightly run: the night's run (each source, what was
//! quarantined and why), the sensors' last days as charts (quiet devices named), each site's
//! growth timeline, each load test's loop, the calibrations and the archive's tables.
//!
//! Everything is read through `query` at one pinned version, which the page names with the
//! archive and the time it was made. Sensor charts are aggregated in the query (a bucket's
//! mean, its flagged readings), so a year of readings is never held; the window is the last
//! `days` days up to the newest reading in the archive, so a device that went quiet shows as
//! quiet rather than as its own last week. Layering: report → query → archive.

mod load_tests;
pub mod page;
pub mod plots;
mod sections;
mod sensors;

use crate::archive::Snapshot;
use crate::query::QueryError;
use page::Section;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// What the page covers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReportOptions {
    /// Days of sensor readings charted, up to the newest reading.
    pub days: u32,
}

/// The page written.
#[derive(Debug, Clone, Serialize)]
pub struct Made {
    pub out: PathBuf,
    pub archive_version: u64,
    /// The sections' ids, in the page's order.
    pub sections: Vec<&'static str>,
    pub charts: usize,
    pub bytes: u64,
    /// Devices with no reading in the charted window (and their last reading, UTC).
    pub quiet_devices: Vec<(String, String)>,
}

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Query(#[from] QueryError),
    #[error(transparent)]
    Archive(#[from] crate::archive::ArchiveError),
    #[error("{0}")]
    Chart(String),
    #[error("{path}: {message}")]
    Write { path: String, message: String },
    #[error("{0}")]
    Invalid(String),
}

/// Writes the report of `snapshot` (archive `name`) to `out`, whole or not at all.
pub async fn report(
    snapshot: &Snapshot,
    name: &str,
    opts: &ReportOptions,
    out: &Path,
) -> Result<Made, ReportError> {
    if opts.days == 0 {
        return Err(ReportError::Invalid(
            "--days must be 1 or more (days of sensor readings charted)".into(),
        ));
    }
    let mut charts = 0usize;
    let mut quiet = Vec::new();
    let mut sections: Vec<Section> = Vec::new();
    let tables: Vec<&str> = snapshot.table_names().collect();
    let has = |t: &str| tables.contains(&t);
    if let Some(s) = sections::night(snapshot).await? {
        sections.push(s);
    }
    if has("sensor_readings") {
        if let Some((s, n, q)) = sensors::sensors(snapshot, opts.days).await? {
            sections.push(s);
            charts += n;
            quiet = q;
        }
    }
    if has("growth_metrics") {
        if let Some((s, n)) = sections::growth(snapshot).await? {
            sections.push(s);
            charts += n;
        }
    }
    if has("marker_frames") {
        if let Some((s, n)) = load_tests::load_tests(snapshot).await? {
            sections.push(s);
            charts += n;
        }
    }
    if has("calibration_runs") {
        if let Some((s, n)) = sections::calibrations(snapshot).await? {
            sections.push(s);
            charts += n;
        }
    }
    sections.push(sections::archive(snapshot).await?);
    let made_at = chrono::Utc::now().format("%Y-%m-%d %H:%M UTC");
    let entry = snapshot.entry();
    let header = format!(
        "<p>Archive <b>{}</b> at version <b>{}</b> (committed {} by <code>{}</code>); report made {made_at} by florarch {}.</p>",
        page::escape(name),
        snapshot.version(),
        page::escape(&entry.time.to_string()),
        page::escape(&entry.command),
        env!("CARGO_PKG_VERSION"),
    );
    let html = page::document(
        &format!("florarch report: {name}, version {}", snapshot.version()),
        &header,
        &sections,
    );
    write_whole(out, html.as_bytes())?;
    Ok(Made {
        out: out.to_path_buf(),
        archive_version: snapshot.version(),
        sections: sections.iter().map(|s| s.id).collect(),
        charts,
        bytes: html.len() as u64,
        quiet_devices: quiet,
    })
}

/// Writes `bytes` to a temporary file beside `out`, then renames it: a reader never sees half
/// a page.
fn write_whole(out: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    let err = |e: std::io::Error| ReportError::Write {
        path: out.display().to_string(),
        message: e.to_string(),
    };
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(err)?;
    }
    let tmp = out.with_extension("html.partial");
    std::fs::write(&tmp, bytes).map_err(err)?;
    std::fs::rename(&tmp, out).map_err(err)
}
