//! The evolution's pictures, drawn by plotters into buffers saved by `image`: Fig. 15 (the
//! best fitness of each generation, median and quartiles over the runs, one panel per
//! objective) and Fig. 16 (the parameters of every run's best genome, per objective).

use plotters::prelude::*;
use std::path::Path;

fn save(path: &Path, buf: Vec<u8>, size: (u32, u32)) {
    image::RgbImage::from_raw(size.0, size.1, buf)
        .expect("a full buffer")
        .save(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
}

/// One panel per (objective, optimizer), an objective per row and an optimizer per column:
/// median, q1 and q3 of the best fitness per generation.
pub struct Curves {
    pub title: String,
    pub median: Vec<f64>,
    pub q1: Vec<f64>,
    pub q3: Vec<f64>,
}

pub fn fitness(path: &Path, panels: &[Curves]) {
    crate::common::register_plot_font();
    let rows = panels.len().div_ceil(2);
    let size = (2 * 480, 300 * rows as u32);
    let mut buf = vec![0u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).unwrap();
        for (area, p) in root.split_evenly((rows, 2)).iter().zip(panels) {
            let n = p.median.len() as f64;
            let top = p.q3.iter().copied().fold(0.0, f64::max) * 1.1 + 1e-9;
            let mut chart = ChartBuilder::on(area)
                .caption(&p.title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(48)
                .build_cartesian_2d(0f64..n, 0f64..top)
                .unwrap();
            chart
                .configure_mesh()
                .x_desc("generation")
                .y_desc("best fitness")
                .draw()
                .unwrap();
            let band: Vec<(f64, f64)> =
                p.q3.iter()
                    .enumerate()
                    .map(|(g, &y)| (g as f64 + 1.0, y))
                    .chain(
                        p.q1.iter()
                            .enumerate()
                            .rev()
                            .map(|(g, &y)| (g as f64 + 1.0, y)),
                    )
                    .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(band, BLUE.mix(0.2))))
                .unwrap();
            chart
                .draw_series(LineSeries::new(
                    p.median
                        .iter()
                        .enumerate()
                        .map(|(g, &y)| (g as f64 + 1.0, y)),
                    BLUE.stroke_width(2),
                ))
                .unwrap();
        }
    }
    save(path, buf, size);
}

/// Per objective: every run's best genome, a dot per parameter (x: the parameter).
pub fn parameters(path: &Path, names: &[&str], objectives: &[(String, Vec<Vec<f64>>)]) {
    crate::common::register_plot_font();
    let size = (420 * objectives.len() as u32, 360);
    let mut buf = vec![0u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).unwrap();
        for (area, (title, genomes)) in root
            .split_evenly((1, objectives.len()))
            .iter()
            .zip(objectives)
        {
            let mut chart = ChartBuilder::on(area)
                .caption(title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(60)
                .y_label_area_size(40)
                .build_cartesian_2d(-0.5f64..names.len() as f64 - 0.5, -1.05f64..1.05)
                .unwrap();
            chart
                .configure_mesh()
                .x_labels(names.len())
                .x_label_formatter(&|x| {
                    let i = x.round();
                    if (x - i).abs() < 1e-6 && i >= 0.0 {
                        names.get(i as usize).copied().unwrap_or("").to_string()
                    } else {
                        String::new()
                    }
                })
                .y_desc("value")
                .draw()
                .unwrap();
            for (k, g) in genomes.iter().enumerate() {
                // Runs side by side within each parameter's slot, so that dots do not hide.
                let dx = (k as f64 / genomes.len().max(1) as f64 - 0.5) * 0.6;
                chart
                    .draw_series(
                        g.iter()
                            .enumerate()
                            .map(|(i, &v)| Circle::new((i as f64 + dx, v), 3, RED.filled())),
                    )
                    .unwrap();
            }
        }
    }
    save(path, buf, size);
}
