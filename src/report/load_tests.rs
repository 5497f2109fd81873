//! The report's load-test section: per sequence the force–deflection loop and the markers
//! found per frame, and the loop against its newest braid calibration where one exists.

use super::page::{escape, Section};
use super::plots::{Chart, Marks, Series};
use super::sections::{figure, polars_err, strings};
use super::ReportError;
use crate::archive::Snapshot;
use crate::query::{float_values, int_values, sql};
use std::collections::BTreeMap;
use std::fmt::Write;

/// Per load-test sequence, the force–deflection loop and the markers found per frame.
pub async fn load_tests(s: &Snapshot) -> Result<Option<(Section, usize)>, ReportError> {
    let rows = sql(
        s,
        "SELECT sequence, frame, force_n, displacement_mm, marker_count FROM marker_frames ORDER BY sequence, frame",
    )
    .await?;
    if rows.height() == 0 {
        return Ok(None);
    }
    let seq = strings(&rows, "sequence")?;
    let frame = int_values(&rows, "frame").map_err(polars_err)?;
    let force = float_values(&rows, "force_n").map_err(polars_err)?;
    let disp = float_values(&rows, "displacement_mm").map_err(polars_err)?;
    let markers = float_values(&rows, "marker_count").map_err(polars_err)?;
    let names: std::collections::BTreeSet<String> = seq.iter().flatten().cloned().collect();
    let (mut body, mut n) = (String::new(), 0);
    // The newest braid calibration of each sequence, its loop solved again.
    let mut fits = BTreeMap::new();
    if s.table_names().any(|t| t == "calibration_runs") {
        for (sequence, f) in crate::calibrate::braid_loops::loops(s)
            .await
            .map_err(braid_err)?
        {
            use crate::calibrate::braid::BraidError::{Fit, Sequence};
            let drawn = match f {
                Ok(f) => Ok(f),
                // The sequence's own trouble is shown in its place; the archive's fails the page.
                Err(e @ (Sequence { .. } | Fit { .. })) => Err(e.to_string()),
                Err(e) => return Err(braid_err(e)),
            };
            fits.insert(sequence, drawn);
        }
    }
    for name in &names {
        let idx: Vec<usize> = (0..rows.height())
            .filter(|&i| seq[i].as_deref() == Some(name))
            .collect();
        let loop_points: Vec<(f64, Option<f64>)> = idx
            .iter()
            .filter_map(|&i| disp[i].map(|d| (d, force[i])))
            .collect();
        let _ = write!(body, "<h3>{}</h3>", escape(name));
        if !loop_points.is_empty() {
            let title = format!("{name}: force against deflection, frame by frame");
            let load = Series {
                name: "load".into(),
                points: loop_points,
            };
            body.push_str(&figure(&Chart::lines(
                &title,
                "displacement (mm)",
                "force (N)",
                vec![load],
            ))?);
            n += 1;
        }
        match fits.remove(name) {
            Some(Ok(f)) => {
                let title = fit_title(&f);
                body.push_str(&figure(&fit_chart(&f, &title))?);
                n += 1;
            }
            Some(Err(e)) => {
                let _ = write!(
                    body,
                    "<p class=\"bad\">Its braid calibration could not be drawn: {}</p>",
                    escape(&e)
                );
            }
            None => {}
        }
        let title = format!("{name}: markers found per frame");
        let found = Series {
            name: "markers".into(),
            points: idx
                .iter()
                .map(|&i| (frame[i].unwrap_or(0) as f64, markers[i]))
                .collect(),
        };
        body.push_str(&figure(&Chart::lines(
            &title,
            "frame",
            "markers (1)",
            vec![found],
        ))?);
        n += 1;
    }
    Ok(Some((
        Section {
            id: "load-tests",
            title: "Load tests",
            body,
        },
        n,
    )))
}

fn braid_err(e: crate::calibrate::braid::BraidError) -> ReportError {
    match e {
        crate::calibrate::braid::BraidError::Query(e) => ReportError::Query(e),
        crate::calibrate::braid::BraidError::Archive(e) => ReportError::Archive(e),
        e => ReportError::Chart(e.to_string()),
    }
}

/// A load test's loop against its braid calibration: force against the tip's deflection,
/// the frames observed as symbols, the fit's prediction as lines (loading and unloading).
fn fit_chart<'a>(f: &crate::calibrate::braid_loops::FittedLoop, title: &'a str) -> Chart<'a> {
    let part = |unloading: bool, predicted: bool| {
        f.frames
            .iter()
            .filter(move |p| p.unloading == unloading)
            .filter_map(move |p| {
                let mm = if predicted {
                    p.predicted_mm
                } else {
                    p.observed_mm
                };
                Some((mm?, p.force_n))
            })
    };
    let mut series = Vec::new();
    let mut marks = Vec::new();
    for (unloading, phase) in [(false, "loading"), (true, "unloading")] {
        let line: Vec<(f64, Option<f64>)> =
            part(unloading, true).map(|(x, y)| (x, Some(y))).collect();
        if !line.is_empty() {
            series.push(Series {
                name: format!("{phase}, fit"),
                points: line,
            });
            marks.push(Marks {
                name: format!("{phase}, observed"),
                points: part(unloading, false).collect(),
            });
        }
    }
    Chart {
        marks,
        ..Chart::lines(title, "tip deflection (mm)", "force (N)", series)
    }
}

fn fit_title(f: &crate::calibrate::braid_loops::FittedLoop) -> String {
    let set = f
        .residual_fraction
        .map_or("no unloading".into(), |r| format!("set {:.1} %", 100.0 * r));
    format!(
        "{}: force against tip deflection, braid fit EI {:.3e} N·mm², {set}, rms {:.3} mm (version {})",
        f.sequence, f.ei_n_mm2, f.rms_mm, f.archive_version_read
    )
}
