//! The image sequences: `florarch ingest markers`, `florarch ingest stems` and
//! `florarch render tracks`.

use super::commands::{ingest_outcome, parse_as_of, runtime, CliError, CliResult};
use super::{MarkerArgs, StemArgs, EXIT_OK};
use crate::archive::{Archive, TxnOptions};
use crate::ingest::markers::{self, MarkerOptions};
use crate::query;
use std::path::Path;

pub fn ingest(dir: &Path, args: &MarkerArgs, json: bool, txn_opts: TxnOptions) -> CliResult {
    if args.sequence.trim().is_empty() || args.sequence.contains(['/', '\\', '=']) {
        return Err(CliError::Usage(format!(
            "--sequence '{}' must be a non-empty name without / \\ or =",
            args.sequence
        )));
    }
    if let Some(f) = args.fps.filter(|f| !(*f > 0.0 && f.is_finite())) {
        return Err(CliError::Usage(format!(
            "--fps {f} must be a positive number"
        )));
    }
    let opts = MarkerOptions {
        sequence: args.sequence.clone(),
        force_log: args.force_log.clone(),
        fps: args.fps,
        start_offset_s: args.start_offset,
        frame_times: args.frame_times.clone(),
        mm_per_px: args.mm_per_px,
        start: args.start.parse().map_err(CliError::Usage)?,
        tolerance_s: args.tolerance,
        threads: args.threads,
        detect: Default::default(),
    };
    let archive = Archive::open(dir)?;
    let report = runtime()?.block_on(markers::ingest_sequence(
        &archive, &args.dir, &opts, txn_opts,
    ))?;
    ingest_outcome(&report, json)
}

pub fn ingest_stems(dir: &Path, args: &StemArgs, json: bool, txn_opts: TxnOptions) -> CliResult {
    if args.plant.trim().is_empty() || args.plant.contains(['/', '\\', '=']) {
        return Err(CliError::Usage(format!(
            "--plant '{}' must be a non-empty name without / \\ or =",
            args.plant
        )));
    }
    let opts = crate::ingest::stems::StemOptions {
        plant: args.plant.clone(),
        baseline: args.baseline.clone(),
        threads: args.threads,
    };
    let archive = Archive::open(dir)?;
    let report = runtime()?.block_on(crate::ingest::stems::ingest_stems(
        &archive, &args.dir, &opts, txn_opts,
    ))?;
    ingest_outcome(&report, json)
}

/// Draws each archived frame of `sequence` with its markers joined in order.
pub fn render_tracks(dir: &Path, sequence: &str, out: &Path, as_of: Option<&str>) -> CliResult {
    let archive = Archive::open(dir)?;
    let snapshot = archive.snapshot(&parse_as_of(as_of)?)?;
    let quoted = sequence.replace('\'', "''");
    let sql = format!(
        "SELECT p.frame, p.\"order\", p.x_px, p.y_px, s.path FROM marker_points p \
         JOIN marker_frames f ON p.sequence = f.sequence AND p.frame = f.frame \
         JOIN sources s ON f.image_sha256 = s.sha256 \
         WHERE p.sequence = '{quoted}' ORDER BY p.frame, p.\"order\""
    );
    let plans = runtime()?.block_on(query::plan(&snapshot, &sql))?;
    let known: Vec<String> = snapshot.table_names().map(String::from).collect();
    let df = query::execute(&plans, &sql, &known)?;
    if df.height() == 0 {
        return Err(CliError::Usage(format!(
            "no markers of sequence '{sequence}' in archive version {}",
            snapshot.version()
        )));
    }
    let bad = |e: polars::prelude::PolarsError| CliError::Usage(e.to_string());
    let col = |c: &str| df.column(c).map_err(bad);
    let frames = col("frame")?.i32().map_err(bad)?.clone();
    let xs = col("x_px")?.f64().map_err(bad)?.clone();
    let ys = col("y_px")?.f64().map_err(bad)?.clone();
    let paths = col("path")?.str().map_err(bad)?.clone();
    std::fs::create_dir_all(out).map_err(|e| CliError::Usage(format!("{}: {e}", out.display())))?;
    let mut written = 0;
    let mut i = 0;
    while i < df.height() {
        let frame = frames.get(i).unwrap_or_default();
        let mut j = i;
        while j < df.height() && frames.get(j) == Some(frame) {
            j += 1;
        }
        let path = paths.get(i).unwrap_or_default();
        let pts: Vec<(f32, f32)> = (i..j)
            .filter_map(|k| Some((xs.get(k)? as f32, ys.get(k)? as f32)))
            .collect();
        let png = out.join(format!("{sequence}_frame_{frame:04}.png"));
        markers::render::draw_tracks(Path::new(path), &pts, &png)
            .map_err(|e| CliError::Usage(format!("frame {frame} ({path}): {e}")))?;
        written += 1;
        i = j;
    }
    println!(
        "{written} frames of sequence {sequence} drawn into {} (archive version {})",
        out.display(),
        snapshot.version()
    );
    Ok(EXIT_OK)
}
