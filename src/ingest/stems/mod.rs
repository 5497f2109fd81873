//! Plant stem sequences: each frame traced against a background baseline (`trace`) into
//! `stem_tracks`, one row per point of the smoothed stem from base to tip.

pub mod trace;

use crate::archive::{self, Archive, SourceOutcome, Txn, TxnOptions};
use crate::ingest::frames::{
    frame_files, load_rgb, new_frames, parallel, record, reject_frame, sha256_bytes,
};
use crate::ingest::{IngestReport, SourceReport};
use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int32Array, RecordBatch, StringArray};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use trace::{trace, Stem, STEP_PX};

/// Options of `florarch ingest stems`.
#[derive(Debug, Clone, Default)]
pub struct StemOptions {
    pub plant: String,
    /// The background without the plant (same framing and size).
    pub baseline: PathBuf,
    pub threads: Option<usize>,
}

fn rows(
    schemas: &crate::schema::SchemaSet,
    plant: &str,
    frame: i32,
    stem: &Stem,
    sha256: &str,
    baseline_sha256: &str,
) -> archive::Result<RecordBatch> {
    let n = stem.points.len();
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![plant; n])),
        Arc::new(Int32Array::from(vec![frame; n])),
        Arc::new(Int32Array::from((0..n as i32).collect::<Vec<_>>())),
        Arc::new(Float64Array::from(
            stem.points.iter().map(|p| p.0).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            stem.points.iter().map(|p| p.1).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            stem.curvature
                .iter()
                .map(|k| (!k.is_nan()).then_some(*k))
                .collect::<Vec<_>>(),
        )),
        Arc::new(BooleanArray::from(
            (0..n).map(|i| i + 1 == n).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(vec![sha256; n])),
        Arc::new(Float64Array::from(
            (0..n).map(|i| Some(i as f64 * STEP_PX)).collect::<Vec<_>>(),
        )),
        Arc::new(BooleanArray::from(
            (0..n).map(|i| Some(i == stem.apex)).collect::<Vec<_>>(),
        )),
        Arc::new(BooleanArray::from(
            (0..n)
                .map(|i| Some(stem.inflections.contains(&i)))
                .collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(vec![Some(baseline_sha256); n])),
    ];
    let schema = schemas.get("stem_tracks")?.arrow_schema();
    RecordBatch::try_new(schema, columns)
        .map_err(|e| archive::ArchiveError::Invalid(format!("stem_tracks: {e}")))
}

/// Ingests the frames of `dir` as plant `opts.plant`: every new frame a source with its
/// stem's points in `stem_tracks`; frames already archived are skipped.
pub async fn ingest_stems(
    archive: &Archive,
    dir: &Path,
    opts: &StemOptions,
    txn_opts: TxnOptions,
) -> archive::Result<IngestReport> {
    let invalid = archive::ArchiveError::Invalid;
    let baseline_path = crate::util::normalize_path(&opts.baseline);
    let files: Vec<(i32, PathBuf)> = frame_files(dir)
        .map_err(invalid)?
        .into_iter()
        .filter(|(_, p)| crate::util::normalize_path(p) != baseline_path)
        .collect();
    if files.is_empty() {
        return Err(invalid(format!(
            "{}: no frame images (jpg, png)",
            dir.display()
        )));
    }
    let baseline = load_rgb(&opts.baseline)
        .map_err(|e| invalid(format!("{}: baseline: {e}", opts.baseline.display())))?;
    let (baseline_sha, baseline_bytes) = sha256_bytes(&opts.baseline)
        .map_err(|e| invalid(format!("{}: {e}", opts.baseline.display())))?;
    let threads = opts.threads.unwrap_or_else(crate::util::cores);
    let mut txn = Txn::begin(archive, txn_opts).await?;
    let mut reports = Vec::new();
    let new_frames = new_frames(&mut txn, &files, threads, &mut reports).await?;
    if !new_frames.is_empty() && txn.known_source(&baseline_sha).await?.is_none() {
        let rec = record(
            &opts.baseline,
            &baseline_sha,
            baseline_bytes,
            "image",
            "stem_baseline",
        );
        txn.accept(txn.stage(), rec).await?;
    }
    let (bw, bh) = baseline.dimensions();
    let traced: Vec<Result<Option<Stem>, String>> = parallel(&new_frames, threads, |f| {
        let img = load_rgb(&f.path)?;
        if img.dimensions() != (bw, bh) {
            return Err(format!(
                "the frame is {}x{} px, the baseline {bw}x{bh} px",
                img.width(),
                img.height()
            ));
        }
        Ok(trace(&img, &baseline))
    });
    let schemas = archive.schemas().clone();
    for (f, result) in new_frames.iter().zip(traced) {
        let mut report = SourceReport::new(None, &f.path);
        report.sha256 = Some(f.sha256.clone());
        let mut rec = record(&f.path, &f.sha256, f.bytes, "image", "stems");
        match result {
            Ok(stem) => {
                let mut stage = txn.stage();
                match &stem {
                    Some(s) => {
                        let batch =
                            rows(&schemas, &opts.plant, f.frame, s, &f.sha256, &baseline_sha)?;
                        txn.write(&mut stage, "stem_tracks", batch).await?;
                    }
                    // No plant against the baseline: recorded, with nothing traced.
                    None => rec.outcome = SourceOutcome::Empty,
                }
                txn.accept(stage, rec).await?;
                let accepted = txn.last_source().expect("accept pushed a source");
                report.status = accepted.outcome.as_str().into();
                report.rows = accepted.rows;
                report.format = Some(match &stem {
                    Some(s) => format!("image; stem of {} points", s.points.len()),
                    None => "image; no plant found".into(),
                });
            }
            Err(reason) => {
                reject_frame(&mut txn, f, rec, "stem_tracks", &reason, &mut report).await?;
            }
        }
        reports.push(report);
    }
    crate::ingest::finish_ingest(txn, reports).await
}
