//! The braid calibrations: a load test's marker tracks (`marker_points`, `marker_frames` at a
//! pinned archive version) fitted by the elastic rod (`calibrate braid`), a braid's repeated
//! records fitted by creep laws (`calibrate braid-settling`), each one `calibration_runs` row;
//! and a fit drawn again without committing it (`render braid-fit`).

use crate::archive::{Archive, ArchiveError, AsOf, Snapshot, Txn, TxnOptions};
use crate::models::braid::creep::{self, Settling, SettlingError};
use crate::models::braid::fit::{self, BraidFit, FitError, LoadSetup, Observation};
use arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array, RecordBatch, StringArray};
use polars::prelude::DataFrame;
use serde::Serialize;
use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
pub enum BraidError {
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    #[error(transparent)]
    Query(#[from] crate::query::QueryError),
    /// The sequence cannot be fitted as archived (what to do is in the message).
    #[error("sequence '{sequence}': {message}")]
    Sequence { sequence: String, message: String },
    #[error("sequence '{sequence}': {source}")]
    Fit { sequence: String, source: FitError },
    #[error("sequence '{sequence}': {source}")]
    Settling {
        sequence: String,
        source: SettlingError,
    },
    #[error(transparent)]
    Render(#[from] crate::render::RenderError),
    /// The load setup cannot be fitted as given.
    #[error("{0}")]
    Setup(String),
}

/// A load setup's values checked as a fit needs them, the message naming the option.
pub fn check_setup(setup: &LoadSetup) -> Result<(), BraidError> {
    let bad = |m: &str| Err(BraidError::Setup(m.into()));
    if !setup.pull_angle_deg.is_finite() {
        return bad("--pull-angle-deg must be a number");
    }
    if !(setup.unloaded_n >= 0.0 && setup.unloaded_n.is_finite()) {
        return bad("--unloaded-n must be 0 or more");
    }
    if !(setup.weight_n_per_mm >= 0.0 && setup.weight_n_per_mm.is_finite()) {
        return bad("--weight-n-per-mm must be 0 or more");
    }
    if setup.attach_mm.is_some_and(|a| !(a > 0.0 && a.is_finite())) {
        return bad("--attach-mm must be a positive number");
    }
    if setup.segments == 0 || setup.segments > 100_000 {
        return bad("--segments must be 1 to 100000");
    }
    Ok(())
}

/// One archived frame: its load and time, and its markers (id, order, x_mm, y_mm).
#[derive(Debug, Clone, PartialEq)]
pub struct ArchivedFrame {
    pub frame: i32,
    pub ts_s: Option<f64>,
    pub force_n: Option<f64>,
    pub markers: Vec<(i32, i32, f64, f64)>,
}

/// Every frame of `sequence` in `snapshot`, in frame order, markers in polyline order.
pub async fn frames_of(
    snapshot: &Snapshot,
    sequence: &str,
) -> Result<Vec<ArchivedFrame>, BraidError> {
    let bad = |message: String| BraidError::Sequence {
        sequence: sequence.to_string(),
        message,
    };
    crate::util::check_partition_name(sequence).map_err(|e| bad(format!("--sequence {e}")))?;
    let q = sequence.replace('\'', "''");
    let sql = format!(
        "SELECT f.frame, f.ts_s, f.force_n, p.marker_id, p.\"order\", p.x_mm, p.y_mm \
         FROM marker_frames f LEFT JOIN marker_points p \
         ON p.sequence = f.sequence AND p.frame = f.frame \
         WHERE f.sequence = '{q}' ORDER BY f.frame, p.\"order\""
    );
    let df = crate::query::sql(snapshot, &sql).await?;
    if df.height() == 0 {
        return Err(bad(format!(
            "no frames in archive version {} (ingest it with `florarch ingest markers`)",
            snapshot.version()
        )));
    }
    let frames = collect_frames(&df).map_err(|e| bad(e.to_string()))?;
    if frames
        .iter()
        .flat_map(|f| &f.markers)
        .any(|m| m.2.is_nan() || m.3.is_nan())
    {
        return Err(bad(
            "its markers have no millimetre coordinates (x_mm is null): ingest it again with \
             --mm-per-px"
                .into(),
        ));
    }
    Ok(frames)
}

fn collect_frames(df: &DataFrame) -> polars::prelude::PolarsResult<Vec<ArchivedFrame>> {
    // Frame, id and order are int32 columns: their values fit.
    let ints = |n: &str| -> polars::prelude::PolarsResult<Vec<Option<i32>>> {
        Ok(crate::query::int_values(df, n)?
            .into_iter()
            .map(|v| v.map(|v| v as i32))
            .collect())
    };
    let floats = |n: &str| crate::query::float_values(df, n);
    let (frame, id, order) = (ints("frame")?, ints("marker_id")?, ints("order")?);
    let (ts, force, x, y) = (
        floats("ts_s")?,
        floats("force_n")?,
        floats("x_mm")?,
        floats("y_mm")?,
    );
    let mut out: Vec<ArchivedFrame> = vec![];
    for i in 0..df.height() {
        let f = frame[i].unwrap_or(-1);
        if out.last().is_none_or(|l| l.frame != f) {
            out.push(ArchivedFrame {
                frame: f,
                ts_s: ts[i],
                force_n: force[i],
                markers: vec![],
            });
        }
        if let (Some(id), Some(order)) = (id[i], order[i]) {
            let last = out.last_mut().expect("pushed above");
            last.markers.push((
                id,
                order,
                x[i].unwrap_or(f64::NAN),
                y[i].unwrap_or(f64::NAN),
            ));
        }
    }
    Ok(out)
}

fn observation(f: &ArchivedFrame) -> Observation {
    Observation {
        frame: f.frame,
        force_n: f.force_n.unwrap_or(f64::NAN),
        markers: f.markers.iter().map(|m| (m.0, (m.2, m.3))).collect(),
    }
}

/// A load test as the fit takes it: the reference frame (the first whose load is at most
/// `unloaded_n`) and the frames after it that have a load.
pub fn load_test(
    sequence: &str,
    frames: &[ArchivedFrame],
    unloaded_n: f64,
) -> Result<(Observation, Vec<Observation>), BraidError> {
    let bad = |message: String| BraidError::Sequence {
        sequence: sequence.to_string(),
        message,
    };
    if frames.iter().all(|f| f.force_n.is_none()) {
        return Err(bad(
            "no frame has a load (force_n is null): ingest it with --force-log and --fps or \
             --frame-times"
                .into(),
        ));
    }
    let Some(r) = frames
        .iter()
        .position(|f| f.force_n.is_some_and(|l| l <= unloaded_n))
    else {
        return Err(bad(format!(
            "no unloaded reference frame (load at most {unloaded_n} N): give the load of the \
             braid at rest with --unloaded-n"
        )));
    };
    let reference = observation(&frames[r]);
    let after = frames[r + 1..]
        .iter()
        .filter(|f| f.force_n.is_some_and(f64::is_finite))
        .map(observation)
        .collect();
    Ok((reference, after))
}

/// What `calibrate braid` found and committed.
#[derive(Debug, Clone, Serialize)]
pub struct BraidCalibrated {
    pub sequence: String,
    pub version: u64,
    pub archive_version_read: u64,
    pub tag_read: Option<String>,
    pub setup: LoadSetup,
    #[serde(flatten)]
    pub fit: BraidFit,
    pub seconds: f64,
}

/// Fits the load test `sequence` as of `as_of`; commits one `calibration_runs` row.
pub async fn calibrate(
    archive: &Archive,
    sequence: &str,
    as_of: &AsOf,
    setup: &LoadSetup,
    opts: TxnOptions,
) -> Result<BraidCalibrated, BraidError> {
    check_setup(setup)?;
    let snapshot = archive.snapshot(as_of)?;
    let frames = frames_of(&snapshot, sequence).await?;
    let (reference, after) = load_test(sequence, &frames, setup.unloaded_n)?;
    let started = std::time::Instant::now();
    let fit = fit::fit(&reference, &after, setup).map_err(|source| BraidError::Fit {
        sequence: sequence.to_string(),
        source,
    })?;
    let seconds = started.elapsed().as_secs_f64();
    let (read, tag) = (snapshot.version(), snapshot.tag().map(String::from));
    let parameters = serde_json::json!({
        "ei_n_mm2": fit.ei_n_mm2,
        "ei_ci95_n_mm2": fit.ei_ci95_n_mm2,
        "ei_by_region_n_mm2": fit.ei_by_region_n_mm2,
        "residual_fraction": fit.residual_fraction,
        "residual_tip_mm": fit.residual_tip_mm,
        "rms_mm": fit.rms_mm,
    });
    let setup_json = serde_json::json!({
        "sequence": sequence, "setup": setup, "reference_frame": fit.reference_frame,
        "peak_frame": fit.peak_frame, "frames_used": fit.frames_used,
    });
    let per_frame = serde_json::json!({ "frames": fit.frames });
    let row = Row {
        model: "braid",
        objective: "load_test",
        parameters: parameters.to_string(),
        // Higher is better in calibration_runs, as for every model.
        fitness: -fit.rms_mm,
        evaluations: fit.evaluations as i64,
        setup: setup_json.to_string(),
        trajectory: per_frame.to_string(),
        read,
        tag: tag.as_deref(),
    };
    let version = commit(archive, opts, &row).await?;
    Ok(BraidCalibrated {
        sequence: sequence.to_string(),
        version,
        archive_version_read: read,
        tag_read: tag,
        setup: *setup,
        fit,
        seconds,
    })
}

/// What `calibrate braid-settling` found and committed.
#[derive(Debug, Clone, Serialize)]
pub struct SettlingCalibrated {
    pub sequence: String,
    pub version: u64,
    pub archive_version_read: u64,
    pub tag_read: Option<String>,
    /// The marker whose deflection is fitted (the last along the braid in the first record).
    pub tip_marker: i32,
    /// Records used, and those without a time or without the tip marker.
    pub records_used: usize,
    pub records_skipped: usize,
    #[serde(flatten)]
    pub settling: Settling,
}

/// The tip's deflection through a braid's records.
#[derive(Debug, Clone, PartialEq)]
pub struct TipHistory {
    /// The marker last along the braid in the first record.
    pub tip_marker: i32,
    /// (days since the first record, mm from the tip's place in it).
    pub records: Vec<(f64, f64)>,
    /// Records without a time or without the tip marker.
    pub skipped: usize,
}

/// Tip deflection over time of `frames`.
pub fn tip_history(frames: &[ArchivedFrame]) -> Option<TipHistory> {
    let first = frames
        .iter()
        .find(|f| f.ts_s.is_some() && !f.markers.is_empty())?;
    let tip = *first.markers.iter().max_by_key(|m| m.1)?;
    let t0 = first.ts_s?;
    let mut out = vec![];
    for f in frames {
        let at = f.markers.iter().find(|m| m.0 == tip.0);
        if let (Some(t), Some(m)) = (f.ts_s, at) {
            out.push(((t - t0) / 86_400.0, (m.2 - tip.2).hypot(m.3 - tip.3)));
        }
    }
    Some(TipHistory {
        tip_marker: tip.0,
        skipped: frames.len() - out.len(),
        records: out,
    })
}

/// Fits both creep laws to the tip deflection of `sequence`'s records as of `as_of`; commits
/// one `calibration_runs` row.
pub async fn settling(
    archive: &Archive,
    sequence: &str,
    as_of: &AsOf,
    opts: TxnOptions,
) -> Result<SettlingCalibrated, BraidError> {
    let snapshot = archive.snapshot(as_of)?;
    let frames = frames_of(&snapshot, sequence).await?;
    let Some(TipHistory {
        tip_marker: tip,
        records: history,
        skipped,
    }) = tip_history(&frames)
    else {
        return Err(BraidError::Sequence {
            sequence: sequence.to_string(),
            message: "no record has both a time (ingest with --frame-times) and markers".into(),
        });
    };
    let settling = creep::fit(&history).map_err(|source| BraidError::Settling {
        sequence: sequence.to_string(),
        source,
    })?;
    let (read, tag) = (snapshot.version(), snapshot.tag().map(String::from));
    let law = |l: &creep::LawFit| {
        let mut o: serde_json::Map<String, serde_json::Value> = l
            .params
            .iter()
            .map(|(k, v)| (k.to_string(), (*v).into()))
            .collect();
        o.insert("aic".into(), l.aic.into());
        o.insert("rms_mm".into(), l.rms_mm.into());
        serde_json::Value::Object(o)
    };
    let parameters = serde_json::json!({
        "chosen": settling.chosen, "burgers": law(&settling.burgers), "power": law(&settling.power),
    });
    let chosen = if settling.chosen == "burgers" {
        &settling.burgers
    } else {
        &settling.power
    };
    let row = Row {
        model: "braid",
        objective: "settling",
        parameters: parameters.to_string(),
        fitness: -chosen.rms_mm,
        evaluations: 0,
        setup:
            serde_json::json!({"sequence": sequence, "tip_marker": tip, "records": history.len()})
                .to_string(),
        trajectory: serde_json::json!({"t_days_deflection_mm": history}).to_string(),
        read,
        tag: tag.as_deref(),
    };
    let version = commit(archive, opts, &row).await?;
    Ok(SettlingCalibrated {
        sequence: sequence.to_string(),
        version,
        archive_version_read: read,
        tag_read: tag,
        tip_marker: tip,
        records_used: history.len(),
        records_skipped: skipped,
        settling,
    })
}

/// One `calibration_runs` row of the braid model.
struct Row<'a> {
    model: &'static str,
    objective: &'static str,
    parameters: String,
    fitness: f64,
    evaluations: i64,
    setup: String,
    trajectory: String,
    read: u64,
    tag: Option<&'a str>,
}

async fn commit(archive: &Archive, opts: TxnOptions, r: &Row<'_>) -> Result<u64, BraidError> {
    let table = crate::schema::tables::CALIBRATION_RUNS;
    let version = Txn::commit_derived_rows(archive, opts, table, |schema, run_id| {
        let s = |v: &str| -> ArrayRef { Arc::new(StringArray::from(vec![v])) };
        RecordBatch::try_new(
            schema,
            vec![
                s(r.model),
                s(run_id),
                s(&r.parameters),
                Arc::new(Float64Array::from(vec![r.fitness])),
                // Deterministic fits: no random generator, seed 0.
                Arc::new(Int64Array::from(vec![0i64])),
                Arc::new(Int64Array::from(vec![r.read as i64])),
                s(r.objective),
                s("levenberg-marquardt"),
                Arc::new(Int32Array::from(vec![0])),
                Arc::new(Int64Array::from(vec![r.evaluations])),
                s(&r.setup),
                s(&r.trajectory),
                Arc::new(StringArray::from(vec![r.tag])),
            ],
        )
    })
    .await?;
    Ok(version)
}

/// Draws a fit of `sequence` as of `as_of` (fitted again: the fit is deterministic): into
/// `out` a folder of one picture per frame, or with a `.png` name the force–deflection loop.
/// Returns the pictures drawn.
pub async fn render_fit(
    archive: &Archive,
    sequence: &str,
    as_of: &AsOf,
    setup: &LoadSetup,
    out: &std::path::Path,
) -> Result<usize, BraidError> {
    check_setup(setup)?;
    let snapshot = archive.snapshot(as_of)?;
    let frames = frames_of(&snapshot, sequence).await?;
    let (reference, after) = load_test(sequence, &frames, setup.unloaded_n)?;
    let fitted = |source: FitError| BraidError::Fit {
        sequence: sequence.to_string(),
        source,
    };
    let fit = fit::fit(&reference, &after, setup).map_err(fitted)?;
    let predicted: Vec<_> = fit::predict(&reference, &after, setup, &fit.fitted())
        .map_err(fitted)?
        .into_iter()
        .map(|(shape, markers)| (shape.nodes_mm, markers))
        .collect();
    let is_png = out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if is_png {
        crate::render::braid::force_loop(sequence, &reference, &after, &predicted, &fit, out)?;
        Ok(1)
    } else {
        Ok(crate::render::braid::fit_frames(
            sequence, &after, &predicted, &fit, out,
        )?)
    }
}
