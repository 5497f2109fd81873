//! Pictures of a braid fit: each frame's observed markers against the predicted rod, and the
//! force–deflection loop of the whole test (loading and unloading, observed and predicted).

use super::RenderError;
use crate::models::braid::fit::{BraidFit, Observation};
use crate::models::braid::rod::Xy;
use plotters::prelude::*;
use std::path::Path;

const SIZE: (u32, u32) = (900, 760);
const OBSERVED: RGBColor = RGBColor(210, 30, 40);
const PREDICTED: RGBColor = RGBColor(30, 80, 200);
const UNLOADING: RGBColor = RGBColor(230, 140, 20);

type Chart<'a> = crate::render::ChartResult<'a>;

/// A frame's predicted rod (its nodes) and markers (id, position).
pub type Drawn = (Vec<Xy>, Vec<(i32, Xy)>);

fn draw(path: &Path, f: impl FnOnce(&mut [u8]) -> Chart<'_>) -> Result<(), RenderError> {
    crate::render::chart_png(path, SIZE, f).map_err(|message| RenderError::output(path, message))
}

/// The range of `xs` widened by a margin.
fn span(xs: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |a, x| {
        (a.0.min(x), a.1.max(x))
    });
    let m = ((hi - lo) * 0.06).max(1.0);
    lo - m..hi + m
}

/// The ranges widened so that a mm is as long across as down (the plot area is about
/// 816 × 640 pixels): shapes are drawn undistorted.
fn equal_scale(
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (w, h) = (816.0, 640.0);
    let per_px = ((x.end - x.start) / w).max((y.end - y.start) / h);
    let widen = |r: std::ops::Range<f64>, px: f64| {
        let mid = 0.5 * (r.start + r.end);
        mid - 0.5 * per_px * px..mid + 0.5 * per_px * px
    };
    (widen(x, w), widen(y, h))
}

/// One PNG per frame in `out`: `<sequence>_fit_<frame>.png`, the observed markers (red) over
/// the predicted rod and its markers (blue), in the markers' mm coordinates (y down, as in
/// the images). Returns the frames drawn.
pub fn fit_frames(
    sequence: &str,
    frames: &[Observation],
    predicted: &[Drawn],
    fit: &BraidFit,
    out: &Path,
) -> Result<usize, RenderError> {
    std::fs::create_dir_all(out).map_err(|e| RenderError::output(out, e))?;
    let all = frames
        .iter()
        .flat_map(|o| o.markers.iter().map(|m| m.1))
        .chain(predicted.iter().flat_map(|p| p.0.iter().copied()));
    let pts: Vec<Xy> = all.collect();
    let (xr, yr) = equal_scale(span(pts.iter().map(|p| p.0)), span(pts.iter().map(|p| p.1)));
    for (o, (rod, markers)) in frames.iter().zip(predicted) {
        let rms = fit
            .frames
            .iter()
            .find(|f| f.frame == o.frame)
            .map_or(String::new(), |f| {
                format!(", rms {:.2} mm ({})", f.rms_mm, f.phase)
            });
        let path = out.join(format!("{sequence}_fit_{:04}.png", o.frame));
        draw(&path, |buf| {
            let root = BitMapBackend::with_buffer(buf, SIZE).into_drawing_area();
            root.fill(&WHITE)?;
            let mut c = ChartBuilder::on(&root)
                .caption(
                    format!("{sequence} frame {}: {:.3} N{rms}", o.frame, o.force_n),
                    ("sans-serif", 22),
                )
                .margin(14)
                .x_label_area_size(44)
                .y_label_area_size(56)
                // y grows downwards, as in the images.
                .build_cartesian_2d(xr.clone(), yr.end..yr.start)?;
            c.configure_mesh()
                .x_desc("x (mm)")
                .y_desc("y (mm)")
                .label_style(("sans-serif", 15))
                .draw()?;
            c.draw_series(LineSeries::new(
                rod.iter().copied(),
                PREDICTED.stroke_width(2),
            ))?
            .label("predicted rod")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], PREDICTED));
            c.draw_series(
                markers
                    .iter()
                    .map(|m| Cross::new(m.1, 5, PREDICTED.stroke_width(2))),
            )?;
            c.draw_series(
                o.markers
                    .iter()
                    .map(|m| Circle::new(m.1, 6, OBSERVED.stroke_width(2))),
            )?
            .label("observed markers")
            .legend(|(x, y)| Circle::new((x + 9, y), 5, OBSERVED.stroke_width(2)));
            c.configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 15))
                .draw()?;
            root.present()?;
            Ok(())
        })?;
    }
    Ok(frames.len())
}

/// Tip deflection (mm) of observed or predicted markers from the reference's tip: the last
/// marker in polyline order of each, whatever id tracking gave it (the same loop here and in
/// the morning report).
pub fn tip_deflection(reference: &Observation, markers: &[(i32, Xy)]) -> Option<f64> {
    let (a, b) = (reference.markers.last()?.1, markers.last()?.1);
    Some((b.0 - a.0).hypot(b.1 - a.1))
}

/// The force–deflection loop into `out`: the tip marker's deflection against the load, the
/// observed frames as points (loading red, unloading orange) and the fit as lines.
pub fn force_loop(
    sequence: &str,
    reference: &Observation,
    frames: &[Observation],
    predicted: &[Drawn],
    fit: &BraidFit,
    out: &Path,
) -> Result<(), RenderError> {
    let peak = frames
        .iter()
        .position(|o| o.frame == fit.peak_frame)
        .unwrap_or(0);
    let obs: Vec<(f64, f64, bool)> = frames
        .iter()
        .enumerate()
        .filter_map(|(i, o)| Some((tip_deflection(reference, &o.markers)?, o.force_n, i > peak)))
        .collect();
    let model: Vec<(f64, f64, bool)> = frames
        .iter()
        .zip(predicted)
        .enumerate()
        .filter_map(|(i, (o, p))| Some((tip_deflection(reference, &p.1)?, o.force_n, i > peak)))
        .collect();
    let xr = span(obs.iter().chain(&model).map(|p| p.0));
    let yr = span(obs.iter().chain(&model).map(|p| p.1));
    let yr = yr.start.max(-0.05 * yr.end)..yr.end;
    draw(out, |buf| {
        let root = BitMapBackend::with_buffer(buf, SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        let mut c = ChartBuilder::on(&root)
            .caption(
                format!(
                    "{sequence}: EI {:.4e} N·mm², set {} ",
                    fit.ei_n_mm2,
                    fit.residual_fraction
                        .map_or("-".into(), |r| format!("{:.1} %", 100.0 * r))
                ),
                ("sans-serif", 22),
            )
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(xr, yr)?;
        c.configure_mesh()
            .x_desc("tip deflection (mm)")
            .y_desc("force (N)")
            .label_style(("sans-serif", 15))
            .draw()?;
        for (after, colour, name) in [(false, OBSERVED, "loading"), (true, UNLOADING, "unloading")]
        {
            let line: Vec<(f64, f64)> = model
                .iter()
                .filter(|p| p.2 == after)
                .map(|p| (p.0, p.1))
                .collect();
            c.draw_series(LineSeries::new(line, colour.stroke_width(2)))?
                .label(format!("{name}, fit"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour));
            c.draw_series(
                obs.iter()
                    .filter(|p| p.2 == after)
                    .map(|p| Circle::new((p.0, p.1), 4, colour.filled())),
            )?
            .label(format!("{name}, observed"))
            .legend(move |(x, y)| Circle::new((x + 9, y), 4, colour.filled()));
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()?;
        root.present()?;
        Ok(())
    })
}
