//! A frame with its polyline drawn over it.

use super::RenderError;
use image::Rgb;
use imageproc::drawing::{draw_hollow_circle_mut, draw_line_segment_mut};
use std::path::Path;

/// Draws `points` (in polyline order) over the image at `frame` into the PNG `out`: the
/// polyline in green, each marker ringed, the start marker in yellow.
pub fn draw_tracks(frame: &Path, points: &[(f32, f32)], out: &Path) -> Result<(), RenderError> {
    let frame_err = |e: image::ImageError| RenderError::Frame {
        path: frame.display().to_string(),
        message: format!("cannot read the frame: {e}"),
    };
    let mut img = image::open(frame).map_err(frame_err)?.to_rgb8();
    let green = Rgb([40u8, 230, 60]);
    for w in points.windows(2) {
        draw_line_segment_mut(&mut img, w[0], w[1], green);
    }
    for (k, &(x, y)) in points.iter().enumerate() {
        let colour = if k == 0 { Rgb([255, 230, 0]) } else { green };
        draw_hollow_circle_mut(&mut img, (x.round() as i32, y.round() as i32), 9, colour);
    }
    img.save_with_format(out, image::ImageFormat::Png)
        .map_err(|e| RenderError::output(out, e))
}

/// Draws every archived frame of `sequence` with its markers joined in order into the folder
/// `out` (one PNG per frame, `<sequence>_frame_<frame>.png`): the number of frames drawn.
pub async fn render_sequence(
    snapshot: &crate::archive::Snapshot,
    sequence: &str,
    out: &Path,
) -> Result<usize, RenderError> {
    let quoted = sequence.replace('\'', "''");
    let sql = format!(
        "SELECT p.frame, p.\"order\", p.x_px, p.y_px, s.path FROM marker_points p \
         JOIN marker_frames f ON p.sequence = f.sequence AND p.frame = f.frame \
         JOIN sources s ON f.image_sha256 = s.sha256 \
         WHERE p.sequence = '{quoted}' ORDER BY p.frame, p.\"order\""
    );
    let df = crate::query::sql(snapshot, &sql).await?;
    if df.height() == 0 {
        return Err(RenderError::NoMarkers {
            sequence: sequence.into(),
            version: snapshot.version(),
        });
    }
    let bad = |e: polars::prelude::PolarsError| {
        RenderError::Query(crate::query::QueryError::Sql {
            message: e.to_string(),
            hint: String::new(),
        })
    };
    let frames = df
        .column("frame")
        .and_then(|c| c.i32().cloned())
        .map_err(bad)?;
    let xs = df
        .column("x_px")
        .and_then(|c| c.f64().cloned())
        .map_err(bad)?;
    let ys = df
        .column("y_px")
        .and_then(|c| c.f64().cloned())
        .map_err(bad)?;
    let paths = df
        .column("path")
        .and_then(|c| c.str().cloned())
        .map_err(bad)?;
    std::fs::create_dir_all(out).map_err(|e| RenderError::output(out, e))?;
    let (mut written, mut i) = (0, 0);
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
        draw_tracks(Path::new(path), &pts, &png)?;
        written += 1;
        i = j;
    }
    Ok(written)
}
