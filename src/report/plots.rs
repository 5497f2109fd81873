//! The report's charts, drawn by plotters into inline SVG (text as `<text>`, so no font file
//! travels with the page; the charts' font only measures it): every chart has a title, both axes labelled with their units, and
//! a legend when it holds more than one series.

use plotters::prelude::*;

/// One line of a chart: its name and its points (a `None` y breaks the line: a gap).
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, Option<f64>)>,
}

/// Points of one kind marked by one symbol (the readings of one quality flag).
pub struct Marks {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// What a chart shows.
pub struct Chart<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub series: Vec<Series>,
    /// Marked points (flagged readings), a symbol per kind, each named in the legend.
    pub marks: Vec<Marks>,
    /// Spans of x shaded grey (gaps with no record).
    pub shaded: Vec<(f64, f64)>,
    /// The x axis's range, when it is not the data's (a year, whatever part of it was read).
    pub x_range: Option<(f64, f64)>,
}

impl<'a> Chart<'a> {
    /// A chart of lines alone (no marks, no shading).
    pub fn lines(
        title: &'a str,
        x_label: &'a str,
        y_label: &'a str,
        series: Vec<Series>,
    ) -> Chart<'a> {
        Chart {
            title,
            x_label,
            y_label,
            series,
            marks: vec![],
            shaded: vec![],
            x_range: None,
        }
    }
}

const SIZE: (u32, u32) = (760, 280);

/// Fixed colours, told apart in print as on screen (plotters' palette99 order).
fn colour(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(23, 190, 207),
    ];
    C[i % C.len()]
}

/// The ink of the `i`th kind of mark: its symbol is `i % 4` (a cross, a triangle, a square, a
/// ring), its colour red, black or magenta, so that the ten quality flags are told apart in
/// print as on screen.
fn ink(i: usize) -> ShapeStyle {
    const INK: [RGBColor; 3] = [
        RGBColor(214, 39, 40),
        RGBColor(0, 0, 0),
        RGBColor(180, 0, 180),
    ];
    INK[(i / 4) % INK.len()].stroke_width(2)
}

/// The range of `values`, widened when it is a single value.
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * (1.0 + lo.abs()) {
        let pad = 0.5 * lo.abs().max(1.0);
        return (lo - pad, hi + pad);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// The chart as an SVG element.
pub fn svg(c: &Chart<'_>) -> Result<String, String> {
    // The text is laid out with the charts' font (and drawn by the browser's sans-serif).
    crate::render::register_plot_font()?;
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, SIZE).into_drawing_area();
        draw(&root, c).map_err(|e| format!("chart {:?}: {e}", c.title))?;
        root.present()
            .map_err(|e| format!("chart {:?}: {e}", c.title))?;
    }
    Ok(out)
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    c: &Chart<'_>,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let xs = c
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .chain(c.marks.iter().flat_map(|m| m.points.iter().map(|p| p.0)));
    let ys = c
        .series
        .iter()
        .flat_map(|s| s.points.iter().filter_map(|p| p.1))
        .chain(c.marks.iter().flat_map(|m| m.points.iter().map(|p| p.1)));
    let ((x0, x1), (y0, y1)) = (c.x_range.unwrap_or_else(|| span(xs)), span(ys));
    let mut chart = ChartBuilder::on(root)
        .caption(c.title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(c.x_label)
        .y_desc(c.y_label)
        .x_labels(8)
        .y_labels(6)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for &(a, b) in &c.shaded {
        chart.draw_series(std::iter::once(Rectangle::new(
            [(a, y0), (b, y1)],
            RGBColor(220, 220, 220).mix(0.6).filled(),
        )))?;
    }
    let legend = c.series.len() + c.marks.len() > 1;
    for (i, s) in c.series.iter().enumerate() {
        let style = colour(i).stroke_width(2);
        // A line per run of defined points.
        let mut runs: Vec<Vec<(f64, f64)>> = vec![vec![]];
        for &(x, y) in &s.points {
            match y {
                Some(y) if y.is_finite() => runs.last_mut().expect("one run").push((x, y)),
                _ => runs.push(vec![]),
            }
        }
        let mut first = true;
        for run in runs.into_iter().filter(|r| !r.is_empty()) {
            let drawn = if run.len() == 1 {
                chart.draw_series(run.iter().map(|&p| Circle::new(p, 3, style.filled())))?
            } else {
                chart.draw_series(LineSeries::new(run, style))?
            };
            if first && legend {
                drawn.label(s.name.as_str()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour(i).stroke_width(2))
                });
            }
            first = false;
        }
    }
    for (i, m) in c.marks.iter().enumerate() {
        let (style, name, at) = (ink(i), m.name.as_str(), m.points.iter().copied());
        // A legend entry only where the chart has one (several series or kinds).
        let name = if legend { name } else { "" };
        let square = |p| EmptyElement::at(p) + Rectangle::new([(-4, -4), (4, 4)], style);
        match i % 4 {
            0 => chart
                .draw_series(at.map(|p| Cross::new(p, 4, style)))?
                .label(name)
                .legend(move |(x, y)| Cross::new((x + 9, y), 4, style)),
            1 => chart
                .draw_series(at.map(|p| TriangleMarker::new(p, 5, style)))?
                .label(name)
                .legend(move |(x, y)| TriangleMarker::new((x + 9, y), 5, style)),
            2 => chart
                .draw_series(at.map(square))?
                .label(name)
                .legend(move |(x, y)| {
                    EmptyElement::at((x + 9, y)) + Rectangle::new([(-4, -4), (4, 4)], style)
                }),
            _ => chart
                .draw_series(at.map(|p| Circle::new(p, 4, style)))?
                .label(name)
                .legend(move |(x, y)| Circle::new((x + 9, y), 4, style)),
        };
    }
    if legend {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_names_its_axes_and_its_series() {
        let c = Chart {
            title: "distance, hallway-pi",
            x_label: "hours since 2016-11-08 10:00 UTC",
            y_label: "distance (mm)",
            series: vec![
                Series {
                    name: "US0".into(),
                    points: vec![
                        (0.0, Some(1.0)),
                        (1.0, None),
                        (2.0, Some(3.0)),
                        (3.0, Some(2.0)),
                    ],
                },
                Series {
                    name: "US1".into(),
                    points: vec![(0.0, Some(2.0)), (3.0, Some(2.5))],
                },
            ],
            marks: vec![
                Marks {
                    name: "out of range".into(),
                    points: vec![(2.0, 3.0)],
                },
                Marks {
                    name: "sentinel".into(),
                    points: vec![(3.0, 2.0)],
                },
            ],
            shaded: vec![(0.5, 1.5)],
            x_range: None,
        };
        let s = svg(&c).unwrap();
        assert!(s.starts_with("<svg"), "{}", &s[..60.min(s.len())]);
        for text in [
            "distance, hallway-pi",
            "hours since 2016-11-08 10:00 UTC",
            "distance (mm)",
            "US0",
            "US1",
            "out of range",
            "sentinel",
        ] {
            assert!(s.contains(text), "{text} is missing");
        }
        // One series alone has no legend.
        let one = Chart {
            series: vec![Series {
                name: "only".into(),
                points: vec![(0.0, Some(1.0)), (1.0, Some(1.0))],
            }],
            marks: vec![],
            shaded: vec![],
            ..c
        };
        assert!(!svg(&one).unwrap().contains(">only<"));
    }
}
