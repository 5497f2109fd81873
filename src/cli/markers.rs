//! `florarch render tracks`: the frames of a marker sequence with their polylines.

use super::{parse_as_of, runtime, CliError, CliResult, EXIT_OK};
use crate::archive::Archive;
use crate::ingest::markers;
use crate::query;
use std::path::Path;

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
