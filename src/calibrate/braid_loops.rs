//! A load test's loop as its committed braid calibration predicts it (the morning report's
//! load tests): the newest `calibration_runs` row of model `braid` per sequence, its EI and
//! set solved again for each frame's load (no fit again), beside the tip deflection observed.

use super::braid::{frames_of, load_test, BraidError};
use crate::archive::Snapshot;
use crate::models::braid::fit::{self, Fitted, LoadSetup};
use crate::query::{int_values, sql, string_values};
use crate::render::braid::tip_deflection;

/// One frame of a fitted loop.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopFrame {
    pub frame: i32,
    pub force_n: f64,
    /// The tip's deflection from the reference frame (the last marker in polyline order,
    /// whatever id tracking gave it), observed and predicted.
    pub observed_mm: Option<f64>,
    pub predicted_mm: Option<f64>,
    /// After the peak load.
    pub unloading: bool,
}

/// A sequence's loop under its newest braid calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct FittedLoop {
    pub sequence: String,
    /// The archive version the calibration read.
    pub archive_version_read: i64,
    pub ei_n_mm2: f64,
    pub residual_fraction: Option<f64>,
    pub rms_mm: f64,
    pub frames: Vec<LoopFrame>,
}

fn bad(sequence: &str, message: String) -> BraidError {
    BraidError::Sequence {
        sequence: sequence.to_string(),
        message,
    }
}

/// The newest braid calibration of each sequence in `s`, as (sequence, version read,
/// parameters, setup) JSON.
async fn newest(s: &Snapshot) -> Result<Vec<(String, i64, String, String)>, BraidError> {
    let rows = sql(
        s,
        "SELECT parameters_json, setup_json, archive_version_read FROM calibration_runs \
         WHERE model = 'braid' AND objective = 'load_test' ORDER BY archive_version_read",
    )
    .await?;
    let polars = |e: polars::prelude::PolarsError| crate::query::QueryError::Sql {
        message: e.to_string(),
        hint: String::new(),
    };
    let params = string_values(&rows, "parameters_json").map_err(polars)?;
    let setups = string_values(&rows, "setup_json").map_err(polars)?;
    let read = int_values(&rows, "archive_version_read").map_err(polars)?;
    let mut by_sequence = std::collections::BTreeMap::new();
    for i in 0..rows.height() {
        let (Some(p), Some(setup)) = (&params[i], &setups[i]) else {
            continue;
        };
        let sequence = serde_json::from_str::<serde_json::Value>(setup)
            .ok()
            .and_then(|v| v["sequence"].as_str().map(String::from));
        if let Some(sequence) = sequence {
            by_sequence.insert(sequence, (read[i].unwrap_or(0), p.clone(), setup.clone()));
        }
    }
    Ok(by_sequence
        .into_iter()
        .map(|(q, (v, p, setup))| (q, v, p, setup))
        .collect())
}

/// Every sequence's loop under its newest braid calibration in `s`, by sequence; a
/// calibration whose frames are gone or whose rod has no equilibrium is its sequence's
/// error, the others stand.
pub async fn loops(
    s: &Snapshot,
) -> Result<Vec<(String, Result<FittedLoop, BraidError>)>, BraidError> {
    let mut out = Vec::new();
    for (sequence, read, params, setup) in newest(s).await? {
        let fitted = one(s, &sequence, read, &params, &setup).await;
        out.push((sequence, fitted));
    }
    Ok(out)
}

async fn one(
    s: &Snapshot,
    sequence: &str,
    read: i64,
    params: &str,
    setup_json: &str,
) -> Result<FittedLoop, BraidError> {
    let json = |text: &str| {
        serde_json::from_str::<serde_json::Value>(text)
            .map_err(|e| bad(sequence, format!("its calibration row does not parse: {e}")))
    };
    let (p, row) = (json(params)?, json(setup_json)?);
    let setup: LoadSetup = serde_json::from_value(row["setup"].clone()).map_err(|e| {
        bad(
            sequence,
            format!("its calibration's setup does not parse: {e}"),
        )
    })?;
    let ei: Vec<f64> = serde_json::from_value(p["ei_by_region_n_mm2"].clone()).map_err(|e| {
        bad(
            sequence,
            format!("its calibration has no EI by region: {e}"),
        )
    })?;
    let peak_frame = row["peak_frame"].as_i64().unwrap_or(-1) as i32;
    let frames = frames_of(s, sequence).await?;
    let (reference, after) = load_test(sequence, &frames, setup.unloaded_n)?;
    let peak_force_n = after
        .iter()
        .find(|o| o.frame == peak_frame)
        .map(|o| o.force_n)
        .ok_or_else(|| {
            bad(
                sequence,
                format!("the calibration's peak frame {peak_frame} is not in the archive"),
            )
        })?;
    let fitted = Fitted {
        ei_by_region_n_mm2: &ei,
        residual_fraction: p["residual_fraction"].as_f64(),
        peak_frame,
        peak_force_n,
    };
    let predicted =
        fit::predict(&reference, &after, &setup, &fitted).map_err(|source| BraidError::Fit {
            sequence: sequence.to_string(),
            source,
        })?;
    let mut unloading = false;
    let frames = after
        .iter()
        .zip(&predicted)
        .map(|(o, (_, markers))| {
            let f = LoopFrame {
                frame: o.frame,
                force_n: o.force_n,
                observed_mm: tip_deflection(&reference, &o.markers),
                predicted_mm: tip_deflection(&reference, markers),
                unloading,
            };
            unloading |= o.frame == peak_frame;
            f
        })
        .collect();
    Ok(FittedLoop {
        sequence: sequence.to_string(),
        archive_version_read: read,
        ei_n_mm2: p["ei_n_mm2"].as_f64().unwrap_or(f64::NAN),
        residual_fraction: fitted.residual_fraction,
        rms_mm: p["rms_mm"].as_f64().unwrap_or(f64::NAN),
        frames,
    })
}
