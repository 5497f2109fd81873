//! Pictures of a growth history: a timestep's height map (colour ramp, legend, scale bar),
//! the change between two timesteps (grown red, lost blue over a grey height map), and the
//! timeline of volume, height and change. Each is drawn from the archive's rows alone.

use super::RenderError;
use crate::archive::Snapshot;
use crate::query::{float_values, int_values};
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use serde::Serialize;
use std::path::{Path, PathBuf};

const MAP_SIZE: (u32, u32) = (1000, 820);
const TIMELINE_SIZE: (u32, u32) = (1000, 1000);
const GROWN: RGBColor = RGBColor(215, 35, 35);
const LOST: RGBColor = RGBColor(35, 90, 215);

/// One height-map cell as drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapCell {
    pub x: i32,
    pub y: i32,
    pub z_max_m: f64,
    pub occupied: bool,
}

/// A timestep's height map and what its heights are measured from.
#[derive(Debug, Clone)]
pub struct HeightMap {
    pub timestep: i32,
    pub cell_m: f64,
    pub voxel_m: f64,
    pub base_z_m: f64,
    pub cells: Vec<MapCell>,
}

/// What a render wrote, and from which archive version.
#[derive(Debug, Clone, Serialize)]
pub struct Rendered {
    pub path: PathBuf,
    pub archive_version_read: u64,
    /// Cells, timesteps or core points drawn.
    pub cells: usize,
    /// What `render change` shows.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub change: Option<crate::render::change::ChangeCounts>,
}

fn quoted(s: &str) -> String {
    s.replace('\'', "''")
}

/// The height map of `site` at `timestep` from the snapshot.
pub async fn height_map(
    snapshot: &Snapshot,
    site: &str,
    timestep: i32,
) -> Result<HeightMap, RenderError> {
    let site_q = quoted(site);
    let cells = crate::query::sql(
        snapshot,
        &format!(
            "SELECT cell_x, cell_y, cell_size_m, z_max_m, occupied FROM height_maps \
             WHERE site = '{site_q}' AND timestep = {timestep}"
        ),
    )
    .await?;
    let metrics = crate::query::sql(
        snapshot,
        &format!(
            "SELECT base_z_m, voxel_m FROM growth_metrics WHERE site = '{site_q}' AND timestep = {timestep}"
        ),
    )
    .await?;
    let none = || RenderError::NoRows {
        what: format!("height map of site {site}, timestep {timestep}"),
        site: site.to_string(),
        version: snapshot.version(),
    };
    if cells.height() == 0 || metrics.height() == 0 {
        return Err(none());
    }
    let read = |e: polars::error::PolarsError| RenderError::Read(e.to_string());
    let (xs, ys) = (
        int_values(&cells, "cell_x").map_err(read)?,
        int_values(&cells, "cell_y").map_err(read)?,
    );
    let z = float_values(&cells, "z_max_m").map_err(read)?;
    let occupied: Vec<bool> = cells
        .column("occupied")
        .and_then(|c| {
            c.bool()
                .map(|b| b.iter().map(|v| v.unwrap_or(false)).collect())
        })
        .map_err(read)?;
    let cell_m = float_values(&cells, "cell_size_m").map_err(read)?[0].unwrap_or(f64::NAN);
    let base = float_values(&metrics, "base_z_m").map_err(read)?[0];
    let voxel = float_values(&metrics, "voxel_m").map_err(read)?[0].unwrap_or(cell_m);
    let cells = (0..xs.len())
        .filter_map(|i| {
            Some(MapCell {
                x: xs[i]? as i32,
                y: ys[i]? as i32,
                z_max_m: z[i]?,
                occupied: occupied[i],
            })
        })
        .collect();
    Ok(HeightMap {
        timestep,
        cell_m,
        voxel_m: voxel,
        base_z_m: base.unwrap_or(0.0),
        cells,
    })
}

/// A nice length near a fifth of `span` (1, 2 or 5 times a power of ten).
fn scale_bar_m(span: f64) -> f64 {
    let raw = span / 5.0;
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .rfind(|&v| v <= raw)
        .unwrap_or(p)
}

/// The plot ranges around the cells, widened so a cell is square in a `w` × `h` area.
fn map_ranges(
    cells: &[MapCell],
    cell_m: f64,
    w: f64,
    h: f64,
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (x0, x1) = cells
        .iter()
        .fold((i32::MAX, i32::MIN), |a, c| (a.0.min(c.x), a.1.max(c.x)));
    let (y0, y1) = cells
        .iter()
        .fold((i32::MAX, i32::MIN), |a, c| (a.0.min(c.y), a.1.max(c.y)));
    let (xr, yr) = (
        x0 as f64 * cell_m..(x1 + 1) as f64 * cell_m,
        y0 as f64 * cell_m..(y1 + 1) as f64 * cell_m,
    );
    let per_px = ((xr.end - xr.start) / w).max((yr.end - yr.start) / h) * 1.04;
    let widen = |r: std::ops::Range<f64>, px: f64| {
        let mid = 0.5 * (r.start + r.end);
        mid - 0.5 * per_px * px..mid + 0.5 * per_px * px
    };
    (widen(xr, w), widen(yr, h))
}

type Fill<'a> = &'a dyn Fn(&MapCell) -> RGBColor;

/// A plan view: x and y in metres.
pub(crate) type Plan<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    plotters::coord::cartesian::Cartesian2d<
        plotters::coord::types::RangedCoordf64,
        plotters::coord::types::RangedCoordf64,
    >,
>;
type DrawResult<T> = Result<T, Box<dyn std::error::Error>>;

/// The plan view of `plot` over `xr` × `yr` (m), titled, its axes labelled.
pub(crate) fn plan_view<'a, 'b>(
    plot: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    title: &str,
    title_px: u32,
    xr: std::ops::Range<f64>,
    yr: std::ops::Range<f64>,
) -> DrawResult<Plan<'a, 'b>> {
    let mut c = ChartBuilder::on(plot)
        .caption(title, ("sans-serif", title_px))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(60)
        .build_cartesian_2d(xr, yr)?;
    c.configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 15))
        .draw()?;
    Ok(c)
}

/// A scale bar of a round length in the plan view's lower left.
pub(crate) fn scale_bar(c: &mut Plan<'_, '_>) -> DrawResult<()> {
    let (xr, yr) = (c.x_range(), c.y_range());
    let bar = scale_bar_m(xr.end - xr.start);
    let (bx, by) = (
        xr.start + 0.04 * (xr.end - xr.start),
        yr.start + 0.04 * (yr.end - yr.start),
    );
    c.draw_series(std::iter::once(Rectangle::new(
        [(bx, by), (bx + bar, by + 0.008 * (yr.end - yr.start))],
        BLACK.filled(),
    )))?;
    c.draw_series(std::iter::once(Text::new(
        format!("{bar} m"),
        (bx, by + 0.05 * (yr.end - yr.start)),
        ("sans-serif", 16),
    )))?;
    Ok(())
}

/// Draws cells coloured by `fill` with axes in metres, a scale bar, and `legend` on the
/// right; the plot area is about 760 × 700 pixels.
fn draw_map(
    path: &Path,
    title: &str,
    map: &HeightMap,
    fill: Fill<'_>,
    legend: &dyn Fn(
        &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    ) -> crate::render::ChartResult<'static>,
) -> Result<(), RenderError> {
    let out_err = |message: String| RenderError::Output {
        path: path.to_path_buf(),
        message,
    };
    let (xr, yr) = map_ranges(&map.cells, map.cell_m, 760.0, 700.0);
    crate::render::chart_png(path, MAP_SIZE, |buf| {
        let root = BitMapBackend::with_buffer(buf, MAP_SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        let (plot, side) = root.split_horizontally(850);
        let mut c = plan_view(&plot, title, 22, xr, yr).map_err(|e| e.to_string())?;
        let s = map.cell_m;
        c.draw_series(map.cells.iter().map(|cell| {
            let (x, y) = (cell.x as f64 * s, cell.y as f64 * s);
            Rectangle::new([(x, y), (x + s, y + s)], fill(cell).filled())
        }))?;
        scale_bar(&mut c).map_err(|e| e.to_string())?;
        legend(&side).map_err(|e| e.to_string())?;
        Ok(())
    })
    .map_err(out_err)
}

/// The height map: cells coloured by their highest point above the base (viridis), with a
/// colour bar and a scale bar.
pub fn render_height_map(site: &str, map: &HeightMap, path: &Path) -> Result<(), RenderError> {
    let hs: Vec<f64> = map.cells.iter().map(|c| c.z_max_m - map.base_z_m).collect();
    let lo = hs.iter().copied().fold(f64::MAX, f64::min).min(0.0);
    let hi = hs.iter().copied().fold(f64::MIN, f64::max).max(lo + 1e-6);
    let colour = move |h: f64| ViridisRGB.get_color_normalized(h as f32, lo as f32, hi as f32);
    let fill = |c: &MapCell| colour(c.z_max_m - map.base_z_m);
    let legend = move |area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>| -> crate::render::ChartResult<'static> {
        let mut c = ChartBuilder::on(area)
            .margin_top(60)
            .margin_bottom(60)
            .margin_right(70)
            .y_label_area_size(10)
            .right_y_label_area_size(60)
            .build_cartesian_2d(0.0..1.0, lo..hi)
            .map_err(|e| e.to_string())?
            .set_secondary_coord(0.0..1.0, lo..hi);
        c.configure_secondary_axes()
            .y_desc("height above base (m)")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| e.to_string())?;
        let steps = 100;
        c.draw_series((0..steps).map(|i| {
            let (a, b) = (
                lo + (hi - lo) * i as f64 / steps as f64,
                lo + (hi - lo) * (i + 1) as f64 / steps as f64,
            );
            Rectangle::new([(0.0, a), (1.0, b)], colour(0.5 * (a + b)).filled())
        }))
        .map_err(|e| e.to_string())?;
        Ok(())
    };
    let title = format!(
        "{site}, timestep {}: height map ({} cells of {} m)",
        map.timestep,
        map.cells.len(),
        map.cell_m
    );
    draw_map(path, &title, map, &fill, &legend)
}

/// Change from `from` to `to`: cells that grew (occupied now and not before, or higher by
/// more than a voxel) red, that lost blue, the rest grey by `to`'s height.
pub fn render_change(
    site: &str,
    from: &HeightMap,
    to: &HeightMap,
    path: &Path,
) -> Result<(usize, usize), RenderError> {
    let before: std::collections::HashMap<(i32, i32), MapCell> =
        from.cells.iter().map(|c| ((c.x, c.y), *c)).collect();
    let after: std::collections::HashMap<(i32, i32), MapCell> =
        to.cells.iter().map(|c| ((c.x, c.y), *c)).collect();
    let tol = to.voxel_m;
    let state = |k: (i32, i32)| -> u8 {
        let (b, a) = (before.get(&k), after.get(&k));
        let occ = |c: Option<&MapCell>| c.is_some_and(|c| c.occupied);
        let z = |c: Option<&MapCell>| c.map_or(f64::NEG_INFINITY, |c| c.z_max_m);
        if occ(a) && (!occ(b) || z(a) - z(b) > tol) {
            1
        } else if occ(b) && (!occ(a) || z(b) - z(a) > tol) {
            2
        } else {
            0
        }
    };
    // Every cell of either map, drawn on `to`'s base.
    let mut cells: Vec<MapCell> = to.cells.clone();
    cells.extend(
        from.cells
            .iter()
            .filter(|c| !after.contains_key(&(c.x, c.y))),
    );
    let union = HeightMap {
        cells,
        ..to.clone()
    };
    let (lo, hi) = union.cells.iter().fold((f64::MAX, f64::MIN), |a, c| {
        (a.0.min(c.z_max_m), a.1.max(c.z_max_m))
    });
    let grown = union
        .cells
        .iter()
        .filter(|c| state((c.x, c.y)) == 1)
        .count();
    let lost = union
        .cells
        .iter()
        .filter(|c| state((c.x, c.y)) == 2)
        .count();
    let fill = |c: &MapCell| match state((c.x, c.y)) {
        1 => GROWN,
        2 => LOST,
        _ => {
            let v = (215.0 - 150.0 * (c.z_max_m - lo) / (hi - lo).max(1e-9)) as u8;
            RGBColor(v, v, v)
        }
    };
    let legend = move |area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>| -> crate::render::ChartResult<'static> {
        for (i, (colour, text)) in [
            (GROWN, format!("grown ({grown} cells)")),
            (LOST, format!("lost ({lost} cells)")),
            (RGBColor(150, 150, 150), "unchanged (grey: height)".to_string()),
        ]
        .into_iter()
        .enumerate()
        {
            let y = 80 + 36 * i as i32;
            area.draw(&Rectangle::new([(4, y), (22, y + 18)], colour.filled()))
                .map_err(|e| e.to_string())?;
            area.draw(&Text::new(text, (4, y + 22), ("sans-serif", 13)))
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    };
    let title = format!(
        "{site}: timestep {} to {} (cells of {} m)",
        from.timestep, to.timestep, to.cell_m
    );
    draw_map(path, &title, &union, &fill, &legend)?;
    Ok((grown, lost))
}

/// One timestep of the timeline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimelinePoint {
    pub timestep: i32,
    pub occupied_volume_m3: f64,
    pub hull_volume_m3: Option<f64>,
    pub max_height_m: Option<f64>,
    pub grown_volume_m3: Option<f64>,
    pub lost_volume_m3: Option<f64>,
    pub c2c_mean_m: Option<f64>,
    pub c2c_p95_m: Option<f64>,
    /// Share of M3C2's core points whose change is significant.
    pub m3c2_significant_share: Option<f64>,
}

/// The site's rows of `growth_metrics`, in timestep order.
pub async fn timeline(snapshot: &Snapshot, site: &str) -> Result<Vec<TimelinePoint>, RenderError> {
    let df = crate::query::sql(
        snapshot,
        &format!(
            "SELECT timestep, occupied_volume_m3, hull_volume_m3, max_height_m, grown_volume_m3, \
             lost_volume_m3, c2c_mean_m, c2c_p95_m, m3c2_significant_share FROM growth_metrics WHERE site = '{}' ORDER BY timestep",
            quoted(site)
        ),
    )
    .await?;
    if df.height() == 0 {
        return Err(RenderError::NoRows {
            what: format!("growth metrics of site {site}"),
            site: site.to_string(),
            version: snapshot.version(),
        });
    }
    let read = |e: polars::error::PolarsError| RenderError::Read(e.to_string());
    let ts = int_values(&df, "timestep").map_err(read)?;
    let f = |n: &str| float_values(&df, n).map_err(read);
    let (occ, hull, height, grown, lost, mean, p95, share) = (
        f("occupied_volume_m3")?,
        f("hull_volume_m3")?,
        f("max_height_m")?,
        f("grown_volume_m3")?,
        f("lost_volume_m3")?,
        f("c2c_mean_m")?,
        f("c2c_p95_m")?,
        f("m3c2_significant_share")?,
    );
    Ok((0..ts.len())
        .map(|i| TimelinePoint {
            timestep: ts[i].unwrap_or_default() as i32,
            occupied_volume_m3: occ[i].unwrap_or(0.0),
            hull_volume_m3: hull[i],
            max_height_m: height[i],
            grown_volume_m3: grown[i],
            lost_volume_m3: lost[i],
            c2c_mean_m: mean[i],
            c2c_p95_m: p95[i],
            m3c2_significant_share: share[i],
        })
        .collect())
}

/// Volume, height and change over the timesteps: three panels sharing the timestep axis.
pub fn render_timeline(
    site: &str,
    points: &[TimelinePoint],
    path: &Path,
) -> Result<(), RenderError> {
    let t0 = points.first().map_or(0, |p| p.timestep) as f64;
    let t1 = (points.last().map_or(1, |p| p.timestep) as f64).max(t0 + 1.0);
    let xr = t0 - 0.5..t1 + 0.5;
    let top = |v: &mut dyn Iterator<Item = f64>| v.fold(0.0f64, f64::max).max(1e-9) * 1.1;
    type Series<'a> = (&'a str, RGBColor, &'a dyn Fn(&TimelinePoint) -> Option<f64>);
    let panels: [(&str, Vec<Series<'_>>); 3] = [
        (
            "volume (m³)",
            vec![
                ("occupied voxels", RGBColor(30, 120, 60), &|p| {
                    Some(p.occupied_volume_m3)
                }),
                ("convex hull", RGBColor(120, 120, 120), &|p| {
                    p.hull_volume_m3
                }),
            ],
        ),
        (
            "max height (m)",
            vec![("height above base", RGBColor(40, 40, 160), &|p| {
                p.max_height_m
            })],
        ),
        (
            "change",
            vec![
                ("grown (m³ ×1000)", GROWN, &|p| {
                    p.grown_volume_m3.map(|v| v * 1000.0)
                }),
                ("lost (m³ ×1000)", LOST, &|p| {
                    p.lost_volume_m3.map(|v| v * 1000.0)
                }),
                ("C2C mean (mm)", RGBColor(230, 140, 20), &|p| {
                    p.c2c_mean_m.map(|v| v * 1000.0)
                }),
                ("C2C p95 (mm)", RGBColor(140, 60, 160), &|p| {
                    p.c2c_p95_m.map(|v| v * 1000.0)
                }),
                (
                    "M3C2 significant (% of core points with a LoD)",
                    RGBColor(20, 150, 150),
                    &|p| p.m3c2_significant_share.map(|v| v * 100.0),
                ),
            ],
        ),
    ];
    crate::render::chart_png(path, TIMELINE_SIZE, |buf| {
        let root = BitMapBackend::with_buffer(buf, TIMELINE_SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(
            &format!("{site}: growth over {} timesteps", points.len()),
            ("sans-serif", 24),
        )?;
        let areas = root.split_evenly((3, 1));
        for (area, (ylabel, series)) in areas.iter().zip(&panels) {
            let ymax = top(&mut series.iter().flat_map(|s| points.iter().filter_map(s.2)));
            let mut c = ChartBuilder::on(area)
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(xr.clone(), 0.0..ymax)?;
            c.configure_mesh()
                .x_desc("timestep")
                .x_labels(points.len().clamp(2, 25) + 2)
                // Timesteps are whole numbers: no label between them.
                .x_label_formatter(&|v| {
                    if (v - v.round()).abs() < 1e-6 {
                        format!("{}", v.round())
                    } else {
                        String::new()
                    }
                })
                .y_desc(*ylabel)
                .label_style(("sans-serif", 14))
                .draw()?;
            for (name, colour, value) in series {
                let pts: Vec<(f64, f64)> = points
                    .iter()
                    .filter_map(|p| value(p).map(|v| (p.timestep as f64, v)))
                    .collect();
                let colour = *colour;
                c.draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))?
                    .label(*name)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                    });
                c.draw_series(pts.into_iter().map(|p| Circle::new(p, 3, colour.filled())))?;
            }
            c.configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 13))
                .position(SeriesLabelPosition::UpperLeft)
                .draw()?;
        }
        Ok(())
    })
    .map_err(|message| RenderError::Output {
        path: path.to_path_buf(),
        message,
    })
}
