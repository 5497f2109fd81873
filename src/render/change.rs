//! The picture of one timestep's M3C2 change (`render change`): its core points seen from
//! above, coloured by the signed distance where the change is significant (receded blue
//! through white to grown red, a colour bar in mm) and grey where it is not, the highest
//! points drawn last. Drawn from the archive's `growth_change` rows alone.

use super::growth::{plan_view, scale_bar};
use super::RenderError;
use crate::archive::Snapshot;
use crate::query::{float_values, int_values};
use plotters::prelude::*;
use serde::Serialize;
use std::path::Path;

const SIZE: (u32, u32) = (1000, 820);
const NOT_SIGNIFICANT: RGBColor = RGBColor(190, 190, 190);

/// One core point as drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChangePoint {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    /// The signed distance (m) where the change is significant.
    pub significant_m: Option<f64>,
}

/// A timestep's change as drawn, and what it was read from.
#[derive(Debug, Clone)]
pub struct ChangeMap {
    pub timestep: i32,
    /// The timestep the core points are of.
    pub previous: Option<i32>,
    pub archive_version_read: u64,
    pub points: Vec<ChangePoint>,
}

/// What the picture shows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ChangeCounts {
    pub core_points: usize,
    pub grown: usize,
    pub receded: usize,
    /// The colour bar's reach (mm): distances beyond it take its end colour.
    pub colour_bar_mm: f64,
}

/// The `growth_change` rows of `site` at `timestep` (the later of the pair).
pub async fn change_map(
    snapshot: &Snapshot,
    site: &str,
    timestep: i32,
) -> Result<ChangeMap, RenderError> {
    let site_q = site.replace('\'', "''");
    let rows = crate::query::sql(
        snapshot,
        &format!(
            "SELECT x, y, z, distance_m, significant FROM growth_change \
             WHERE site = '{site_q}' AND timestep = {timestep}"
        ),
    )
    .await?;
    if rows.height() == 0 {
        return Err(RenderError::NoRows {
            what: format!("M3C2 change of site {site}, timestep {timestep}"),
            site: site.to_string(),
            version: snapshot.version(),
        });
    }
    let before = crate::query::sql(
        snapshot,
        &format!(
            "SELECT max(timestep) AS t FROM growth_metrics WHERE site = '{site_q}' AND timestep < {timestep}"
        ),
    )
    .await?;
    let read = |e: polars::error::PolarsError| RenderError::Read(e.to_string());
    let f = |n: &str| float_values(&rows, n).map_err(read);
    let (x, y, z, d) = (f("x")?, f("y")?, f("z")?, f("distance_m")?);
    let significant: Vec<bool> = rows
        .column("significant")
        .and_then(|c| {
            c.bool()
                .map(|b| b.iter().map(|v| v.unwrap_or(false)).collect())
        })
        .map_err(read)?;
    let points = (0..rows.height())
        .filter_map(|i| {
            Some(ChangePoint {
                x: x[i]?,
                y: y[i]?,
                z: z[i]?,
                significant_m: d[i].filter(|_| significant[i]),
            })
        })
        .collect();
    let previous = int_values(&before, "t")
        .map_err(read)?
        .first()
        .copied()
        .flatten();
    Ok(ChangeMap {
        timestep,
        previous: previous.map(|t| t as i32),
        archive_version_read: snapshot.version(),
        points,
    })
}

/// Receded blue, white at 0, grown red (ColorBrewer's RdBu ends), for `v` in −1..1.
fn diverging(v: f64) -> RGBColor {
    let (blue, white, red) = (
        [33.0, 102.0, 172.0],
        [247.0, 247.0, 247.0],
        [178.0, 24.0, 43.0],
    );
    let v = v.clamp(-1.0, 1.0);
    let (end, w) = if v < 0.0 { (blue, -v) } else { (red, v) };
    let c: [f64; 3] = std::array::from_fn(|i| white[i] + (end[i] - white[i]) * w);
    RGBColor(c[0] as u8, c[1] as u8, c[2] as u8)
}

/// A round reach for the colour bar (mm): the 98th percentile of the significant |distance|.
fn colour_bar_mm(points: &[ChangePoint]) -> f64 {
    let mut mm: Vec<f64> = points
        .iter()
        .filter_map(|p| p.significant_m.map(|d| d.abs() * 1000.0))
        .collect();
    if mm.is_empty() {
        return 1.0;
    }
    mm.sort_by(f64::total_cmp);
    let p98 = mm[((mm.len() - 1) as f64 * 0.98).round() as usize].max(0.01);
    // 1, 2 or 5 times a power of ten, at least the percentile.
    let p = 10f64.powf(p98.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|&v| v >= p98)
        .unwrap_or(10.0 * p)
}

/// Draws the change map of `site` into `path`.
pub fn render_change_map(
    site: &str,
    map: &ChangeMap,
    path: &Path,
) -> Result<ChangeCounts, RenderError> {
    let reach_mm = colour_bar_mm(&map.points);
    let counts = ChangeCounts {
        core_points: map.points.len(),
        grown: map
            .points
            .iter()
            .filter(|p| p.significant_m > Some(0.0))
            .count(),
        receded: map
            .points
            .iter()
            .filter(|p| p.significant_m.is_some_and(|d| d < 0.0))
            .count(),
        colour_bar_mm: reach_mm,
    };
    let mut order: Vec<&ChangePoint> = map.points.iter().collect();
    order.sort_by(|a, b| a.z.total_cmp(&b.z));
    let (x0, x1, y0, y1) = map
        .points
        .iter()
        .fold((f64::MAX, f64::MIN, f64::MAX, f64::MIN), |a, p| {
            (a.0.min(p.x), a.1.max(p.x), a.2.min(p.y), a.3.max(p.y))
        });
    // Square metres: the wider span sets the scale of both axes.
    let per_px = ((x1 - x0) / 760.0).max((y1 - y0) / 700.0).max(1e-6) * 1.08;
    let widen = |lo: f64, hi: f64, px: f64| {
        let mid = 0.5 * (lo + hi);
        mid - 0.5 * per_px * px..mid + 0.5 * per_px * px
    };
    let (xr, yr) = (widen(x0, x1, 760.0), widen(y0, y1, 700.0));
    let significant = counts.grown + counts.receded;
    let title = format!(
        "{site}: M3C2 change, timestep {} to {} (archive version {})",
        map.previous.map_or("?".to_string(), |t| t.to_string()),
        map.timestep,
        map.archive_version_read
    );
    crate::render::chart_png(path, SIZE, |buf| {
        let root = BitMapBackend::with_buffer(buf, SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        let (plot, side) = root.split_horizontally(850);
        let mut c = plan_view(&plot, &title, 20, xr, yr).map_err(|e| e.to_string())?;
        c.draw_series(order.iter().map(|p| {
            let colour = p
                .significant_m
                .map_or(NOT_SIGNIFICANT, |d| diverging(d * 1000.0 / reach_mm));
            Circle::new((p.x, p.y), 2, colour.filled())
        }))?;
        scale_bar(&mut c).map_err(|e| e.to_string())?;
        // The colour bar (mm), and the grey of the insignificant below it.
        let (side_bar, side_key) = side.split_vertically(640);
        let mut cb = ChartBuilder::on(&side_bar)
            .margin_top(60)
            .margin_bottom(20)
            .margin_right(70)
            .y_label_area_size(10)
            .right_y_label_area_size(60)
            .build_cartesian_2d(0.0..1.0, -reach_mm..reach_mm)?
            .set_secondary_coord(0.0..1.0, -reach_mm..reach_mm);
        cb.configure_secondary_axes()
            .y_desc("significant change (mm)")
            .label_style(("sans-serif", 14))
            .draw()?;
        let steps = 100;
        cb.draw_series((0..steps).map(|i| {
            let a = -reach_mm + 2.0 * reach_mm * i as f64 / steps as f64;
            let b = a + 2.0 * reach_mm / steps as f64;
            Rectangle::new(
                [(0.0, a), (1.0, b)],
                diverging(0.5 * (a + b) / reach_mm).filled(),
            )
        }))?;
        for (i, text) in [
            format!("{significant} of {} significant", counts.core_points),
            format!("grown {}, receded {}", counts.grown, counts.receded),
        ]
        .into_iter()
        .enumerate()
        {
            side_key.draw(&Text::new(
                text,
                (4, 10 + 20 * i as i32),
                ("sans-serif", 13),
            ))?;
        }
        side_key.draw(&Rectangle::new(
            [(4, 56), (22, 74)],
            NOT_SIGNIFICANT.filled(),
        ))?;
        side_key.draw(&Text::new("not significant", (28, 58), ("sans-serif", 13)))?;
        Ok(())
    })
    .map_err(|message| RenderError::Output {
        path: path.to_path_buf(),
        message,
    })?;
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_colours_run_from_blue_through_white_to_red_and_the_bar_is_round() {
        assert_eq!(diverging(-1.0), RGBColor(33, 102, 172));
        assert_eq!(diverging(0.0), RGBColor(247, 247, 247));
        assert_eq!(diverging(2.0), RGBColor(178, 24, 43));
        let p = |d: Option<f64>| ChangePoint {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            significant_m: d,
        };
        let points: Vec<ChangePoint> = (1..=100)
            .map(|i| p(Some(i as f64 * 3e-5)))
            .chain([p(None)])
            .collect();
        // The 98th percentile is 2.94 mm: the bar reaches 5 mm.
        assert_eq!(colour_bar_mm(&points), 5.0);
        assert_eq!(colour_bar_mm(&[p(None)]), 1.0);
    }
}
