//! A frame with its polyline drawn over it.

use image::Rgb;
use imageproc::drawing::{draw_hollow_circle_mut, draw_line_segment_mut};
use std::path::Path;

/// Draws `points` (in polyline order) over the image at `frame` into the PNG `out`: the
/// polyline in green, each marker ringed, the start marker in yellow.
pub fn draw_tracks(frame: &Path, points: &[(f32, f32)], out: &Path) -> Result<(), String> {
    let mut img = image::open(frame)
        .map_err(|e| format!("cannot read the frame: {e}"))?
        .to_rgb8();
    let green = Rgb([40u8, 230, 60]);
    for w in points.windows(2) {
        draw_line_segment_mut(&mut img, w[0], w[1], green);
    }
    for (k, &(x, y)) in points.iter().enumerate() {
        let colour = if k == 0 { Rgb([255, 230, 0]) } else { green };
        draw_hollow_circle_mut(&mut img, (x.round() as i32, y.round() as i32), 9, colour);
    }
    img.save_with_format(out, image::ImageFormat::Png)
        .map_err(|e| format!("cannot write {}: {e}", out.display()))
}
