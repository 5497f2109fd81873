//! Calibration: a model's parameters fitted to what the archive recorded, each run one
//! `calibration_runs` row naming the archive version it read.
//!
//! - [`vmc`]: a structure's recorded growth replayed through the VMC (`calibrate vmc`);
//! - [`evolve`]: VMC parameters evolved against an objective (`vmc evolve`);
//! - [`braid`]: a load test's marker tracks fitted by the elastic rod (`calibrate braid`), a
//!   braid's repeated records by creep laws (`calibrate braid-settling`);
//! - [`braid_loops`]: a load test as its committed calibration predicts it (the morning report).
//!
//! The models themselves are in `models`; this room feeds them archive rows and commits their
//! fits. It may import `models`, `query`, `archive`, `schema` and `render`.

pub mod braid;
pub mod braid_loops;
pub mod evolve;
pub mod vmc;

use crate::archive::{Archive, ArchiveError, Txn, TxnOptions};
use crate::models::vmc::params::ParamError;
use crate::schema::tables;
use arrow::array::RecordBatch;
use serde::Serialize;

#[derive(Debug, thiserror::Error)]
pub enum VmcError {
    #[error(transparent)]
    Params(#[from] ParamError),
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    /// The command cannot run as given.
    #[error("{0}")]
    Invalid(String),
}

/// Commits the `calibration_runs` rows `rows` builds (given the table's schema and the run's
/// id) as one archive version; returns it.
pub(crate) async fn commit_calibration_runs(
    archive: &Archive,
    opts: TxnOptions,
    rows: impl FnOnce(
        arrow::datatypes::SchemaRef,
        &str,
    ) -> Result<RecordBatch, arrow::error::ArrowError>,
) -> Result<u64, ArchiveError> {
    Txn::commit_derived_rows(archive, opts, tables::CALIBRATION_RUNS, rows).await
}

/// The `q` quantile with linear interpolation (numpy's default).
pub fn quantile(xs: &mut [f64], q: f64) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.sort_by(f64::total_cmp);
    let h = q * (xs.len() - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    xs[lo] + (h - lo as f64) * (xs[hi] - xs[lo])
}

/// The serde name of a unit enum value (`tall`, `cmaes`).
pub(crate) fn serde_name<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(String::from))
        .unwrap_or_default()
}
