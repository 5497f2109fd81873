//! The soak's curve as a PNG: per night the run's and the query's wall time (left axis) and
//! the run's peak RSS (right axis), drawn by plotters into a buffer saved by `image`.

use plotters::prelude::*;
use std::path::Path;

const SIZE: (u32, u32) = (1200, 600);

/// `nights`: (day, run seconds, query seconds, peak RSS MiB); NaN for the killed run.
pub fn curve(path: &Path, nights: &[(usize, f64, f64, f64)]) {
    crate::common::register_plot_font();
    let mut buf = vec![0u8; (SIZE.0 * SIZE.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
        root.fill(&WHITE).unwrap();
        let ok = nights.iter().filter(|n| n.1.is_finite());
        let days = nights.last().map_or(1, |n| n.0) as f64;
        let top_s = ok.clone().map(|n| n.1.max(n.2)).fold(0.0, f64::max) * 1.1;
        let top_mib = ok.clone().map(|n| n.3).fold(0.0, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "florarch soak: one nightly run per day on one archive",
                ("sans-serif", 24),
            )
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .right_y_label_area_size(60)
            .build_cartesian_2d(0f64..days, 0f64..top_s)
            .unwrap()
            .set_secondary_coord(0f64..days, 0f64..top_mib);
        chart
            .configure_mesh()
            .x_desc("day")
            .y_desc("wall seconds")
            .draw()
            .unwrap();
        chart
            .configure_secondary_axes()
            .y_desc("peak RSS of the run, MiB")
            .draw()
            .unwrap();
        let series = |pick: fn(&(usize, f64, f64, f64)) -> f64| {
            nights
                .iter()
                .filter(|n| n.1.is_finite())
                .map(move |n| (n.0 as f64, pick(n)))
                .collect::<Vec<_>>()
        };
        let times: [(fn(&(usize, f64, f64, f64)) -> f64, &str, RGBColor); 2] = [
            (|n| n.1, "run (file to committed version)", BLUE),
            (|n| n.2, "fixed query (last week per kind)", GREEN),
        ];
        for (pick, label, colour) in times {
            chart
                .draw_series(LineSeries::new(series(pick), &colour))
                .unwrap()
                .label(label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour));
        }
        chart
            .draw_secondary_series(LineSeries::new(series(|n| n.3), &RED))
            .unwrap()
            .label("peak RSS (right axis)")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .unwrap();
        root.present().unwrap();
    }
    image::RgbImage::from_raw(SIZE.0, SIZE.1, buf)
        .unwrap()
        .save(path)
        .unwrap();
}
