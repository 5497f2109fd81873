//! Image sequences of red markers on a braid under load: dots per frame (`detect`), ordered
//! into the braid's polyline (`order`), tracked through the sequence (`track`), joined to the
//! force tester's log by time (`force`), into `marker_frames` and `marker_points`.

pub mod detect;
pub mod force;
pub mod order;
pub mod render;
pub mod track;

use crate::archive::{self, Archive, Txn, TxnOptions};
use crate::ingest::frames::{
    frame_files, load_rgb, new_frames, parallel, record, reject_frame, sha256_bytes,
};
use crate::ingest::{IngestReport, SourceReport};
use arrow::array::{ArrayRef, Float32Array, Float64Array, Int32Array, RecordBatch, StringArray};
use detect::{detect, DetectOptions, Dot};
use force::{ForceLog, Load};
use order::Start;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use track::Tracker;

/// Options of `florarch ingest markers`.
#[derive(Debug, Clone, Default)]
pub struct MarkerOptions {
    pub sequence: String,
    pub force_log: Option<PathBuf>,
    /// Frame k at `start_offset_s + k / fps` in the force log's time base.
    pub fps: Option<f64>,
    pub start_offset_s: f64,
    /// A CSV `frame,time_s` instead of fps.
    pub frame_times: Option<PathBuf>,
    pub mm_per_px: Option<f64>,
    /// The end of the braid its polyline starts at.
    pub start: Start,
    /// Largest gap between a frame time and the force reading used for it.
    pub tolerance_s: f64,
    pub threads: Option<usize>,
    pub detect: DetectOptions,
}

/// Quality flags of `marker_frames.quality`.
pub mod quality {
    pub const NO_TIME: i32 = 1;
    pub const OUTSIDE_FORCE_LOG: i32 = 2;
    pub const NO_FORCE_WITHIN: i32 = 4;
}

/// A frame decoded and searched: its size and dots.
struct Found {
    width: u32,
    height: u32,
    dots: Vec<Dot>,
}

/// Decodes a frame file (telling a truncated or unreadable image by name) and finds its dots.
pub fn detect_file(path: &Path, o: &DetectOptions) -> Result<(u32, u32, Vec<Dot>), String> {
    let img = load_rgb(path)?;
    Ok((img.width(), img.height(), detect(&img, o)))
}

/// The markers of a sequence archived earlier, in its last frame before `before`:
/// (id, x_px, y_px), to resume tracking from.
async fn archived_markers(
    txn: &mut Txn<'_>,
    sequence: &str,
    before: i32,
) -> archive::Result<Vec<(i32, f64, f64)>> {
    use polars::prelude::*;
    txn.flush_tables().await?;
    let plan = txn.scan_plan("marker_points").await?;
    if plan.files.is_empty() {
        return Ok(vec![]);
    }
    let seq = sequence.to_string();
    let what = format!("reading the archived markers of sequence {sequence}");
    crate::query::off_runtime(&what, || {
        let df = crate::query::lazy_table(&plan)
            .map_err(|e| e.to_string())?
            .filter(
                col("sequence")
                    .eq(lit(seq))
                    .and(col("frame").lt(lit(before))),
            )
            .select([col("frame"), col("marker_id"), col("x_px"), col("y_px")])
            .collect()
            .map_err(|e| e.to_string())?;
        let get_i = |c: &str| {
            df.column(c)
                .and_then(|c| c.i32().cloned())
                .map_err(|e| e.to_string())
        };
        let get_f = |c: &str| {
            df.column(c)
                .and_then(|c| c.f64().cloned())
                .map_err(|e| e.to_string())
        };
        let (frame, id, x, y) = (
            get_i("frame")?,
            get_i("marker_id")?,
            get_f("x_px")?,
            get_f("y_px")?,
        );
        let last = frame.max().unwrap_or(i32::MIN);
        Ok((0..df.height())
            .filter(|&i| frame.get(i) == Some(last))
            .filter_map(|i| Some((id.get(i)?, x.get(i)?, y.get(i)?)))
            .collect())
    })
}

/// Ingests the frames of `dir` as sequence `opts.sequence`: every new frame a source, with
/// one `marker_frames` row and its `marker_points`; frames already archived are skipped and
/// tracking resumes from them. One archive version for the whole command.
pub async fn ingest_sequence(
    archive: &Archive,
    dir: &Path,
    opts: &MarkerOptions,
    txn_opts: TxnOptions,
) -> archive::Result<IngestReport> {
    let invalid = archive::ArchiveError::Invalid;
    let files = frame_files(dir).map_err(invalid)?;
    if files.is_empty() {
        return Err(invalid(format!(
            "{}: no frame images (jpg, png)",
            dir.display()
        )));
    }
    let times: std::collections::HashMap<i32, f64> = match (&opts.frame_times, opts.fps) {
        (Some(p), _) => force::read_frame_times(p)
            .map_err(|e| invalid(e.to_string()))?
            .into_iter()
            .collect(),
        (None, Some(fps)) => files
            .iter()
            .map(|(f, _)| (*f, opts.start_offset_s + *f as f64 / fps))
            .collect(),
        (None, None) => Default::default(),
    };
    let force = match &opts.force_log {
        Some(p) => Some((
            p.clone(),
            ForceLog::read(p).map_err(|e| invalid(e.to_string()))?,
        )),
        None => None,
    };
    let threads = opts.threads.unwrap_or_else(crate::util::cores);
    let mut txn = Txn::begin(archive, txn_opts).await?;
    let mut reports = Vec::new();

    // Hash every frame first (a cheap pass): frames already archived are skipped, not decoded.
    let new_frames = new_frames(&mut txn, &files, threads, &mut reports).await?;
    let force_sha = match &force {
        Some((p, _)) => {
            let (sha, bytes) =
                sha256_bytes(p).map_err(|e| invalid(format!("{}: {e}", p.display())))?;
            if !new_frames.is_empty() && txn.known_source(&sha).await?.is_none() {
                let rec = record(p, &sha, bytes, "force-tester-csv", "force_tester");
                txn.accept(txn.stage(), rec).await?;
                let mut r = SourceReport::new(None, p);
                r.sha256 = Some(sha.clone());
                r.status = "ingested".into();
                r.format = Some("force log (joined to the frames)".into());
                reports.push(r);
            }
            Some(sha)
        }
        None => None,
    };

    // Decode and search the new frames in parallel.
    let found: Vec<Result<Found, String>> = parallel(&new_frames, threads, |f| {
        detect_file(&f.path, &opts.detect).map(|(width, height, dots)| Found {
            width,
            height,
            dots,
        })
    });
    let size = found.iter().flatten().map(|f| (f.width, f.height)).next();
    let mut tracker = match new_frames.first() {
        Some(first) => {
            let earlier = archived_markers(&mut txn, &opts.sequence, first.frame).await?;
            if earlier.is_empty() {
                Tracker::new(opts.start)
            } else {
                Tracker::resume(opts.start, &earlier)
            }
        }
        None => Tracker::new(opts.start),
    };
    let schemas = archive.schemas().clone();
    for (f, result) in new_frames.iter().zip(found) {
        let mut report = SourceReport::new(None, &f.path);
        report.sha256 = Some(f.sha256.clone());
        let result = result.and_then(|found| match size {
            Some((w, h)) if (found.width, found.height) != (w, h) => Err(format!(
                "the frame is {}x{} px, the sequence's frames {w}x{h} px",
                found.width, found.height
            )),
            _ => Ok(found),
        });
        let mut rec = record(&f.path, &f.sha256, f.bytes, "image", "markers");
        match result {
            Ok(found) => {
                rec.format = format!("image {}x{}", found.width, found.height);
                let points: Vec<(f64, f64)> = found.dots.iter().map(|d| (d.x_px, d.y_px)).collect();
                let tracked = tracker.frame(&points);
                let ts_s = times.get(&f.frame).copied();
                let (load, q) = match (ts_s, &force) {
                    (None, _) => (None, quality::NO_TIME),
                    (Some(_), None) => (None, 0),
                    (Some(t), Some((_, log))) => match log.at(t, opts.tolerance_s) {
                        Load::At {
                            force_n,
                            displacement_mm,
                        } => (Some((force_n, displacement_mm)), 0),
                        Load::OutsideLog => (None, quality::OUTSIDE_FORCE_LOG),
                        Load::NoneWithin => (None, quality::NO_FORCE_WITHIN),
                    },
                };
                let name = f.path.file_name().map(|n| n.to_string_lossy().into_owned());
                let frame_row = FrameRow {
                    sequence: &opts.sequence,
                    frame: f.frame,
                    ts_s,
                    sha256: &f.sha256,
                    width: found.width,
                    height: found.height,
                    load,
                    quality: q,
                    force_sha: force_sha.as_deref(),
                    file: name.as_deref(),
                };
                let mut stage = txn.stage();
                txn.write(
                    &mut stage,
                    "marker_frames",
                    frame_batch(&schemas, &frame_row, found.dots.len())?,
                )
                .await?;
                if !found.dots.is_empty() {
                    let batch =
                        points_batch(&schemas, &frame_row, &found.dots, &tracked, opts.mm_per_px)?;
                    txn.write(&mut stage, "marker_points", batch).await?;
                }
                txn.accept(stage, rec).await?;
                let accepted = txn.last_source().expect("accept pushed a source");
                report.status = "ingested".into();
                report.rows = accepted.rows;
                report.format = Some(accepted.format.clone());
            }
            Err(reason) => {
                reject_frame(&mut txn, f, rec, "marker_frames", &reason, &mut report).await?;
            }
        }
        reports.push(report);
    }
    crate::ingest::finish_ingest(txn, reports).await
}

/// What a frame's rows share.
struct FrameRow<'a> {
    sequence: &'a str,
    frame: i32,
    ts_s: Option<f64>,
    sha256: &'a str,
    width: u32,
    height: u32,
    load: Option<(f64, f64)>,
    quality: i32,
    force_sha: Option<&'a str>,
    file: Option<&'a str>,
}

fn batch(
    schemas: &crate::schema::SchemaSet,
    table: &str,
    columns: Vec<ArrayRef>,
) -> archive::Result<RecordBatch> {
    let schema = schemas.get(table)?.arrow_schema();
    RecordBatch::try_new(schema, columns)
        .map_err(|e| archive::ArchiveError::Invalid(format!("{table}: {e}")))
}

fn frame_batch(
    schemas: &crate::schema::SchemaSet,
    r: &FrameRow<'_>,
    markers: usize,
) -> archive::Result<RecordBatch> {
    let s = |v: Option<&str>| -> ArrayRef { Arc::new(StringArray::from(vec![v])) };
    let i = |v: i32| -> ArrayRef { Arc::new(Int32Array::from(vec![v])) };
    let f = |v: Option<f64>| -> ArrayRef { Arc::new(Float64Array::from(vec![v])) };
    batch(
        schemas,
        "marker_frames",
        vec![
            s(Some(r.sequence)),
            i(r.frame),
            f(r.ts_s),
            s(Some(r.sha256)),
            i(r.width as i32),
            i(r.height as i32),
            i(markers as i32),
            f(r.load.map(|l| l.0)),
            f(r.load.map(|l| l.1)),
            s(Some(r.sha256)),
            Arc::new(Int32Array::from(vec![Some(r.quality)])),
            s(r.force_sha),
            s(r.file),
        ],
    )
}

fn points_batch(
    schemas: &crate::schema::SchemaSet,
    r: &FrameRow<'_>,
    dots: &[Dot],
    tracked: &track::Tracked,
    mm_per_px: Option<f64>,
) -> archive::Result<RecordBatch> {
    let n = dots.len();
    let mm = |v: f64| mm_per_px.map(|s| v * s);
    batch(
        schemas,
        "marker_points",
        vec![
            Arc::new(StringArray::from(vec![r.sequence; n])),
            Arc::new(Int32Array::from(vec![r.frame; n])),
            Arc::new(Int32Array::from(tracked.ids.clone())),
            Arc::new(Int32Array::from(tracked.order.clone())),
            Arc::new(Float64Array::from(
                dots.iter().map(|d| d.x_px).collect::<Vec<_>>(),
            )),
            Arc::new(Float64Array::from(
                dots.iter().map(|d| d.y_px).collect::<Vec<_>>(),
            )),
            Arc::new(Float64Array::from(
                dots.iter().map(|d| mm(d.x_px)).collect::<Vec<_>>(),
            )),
            Arc::new(Float64Array::from(
                dots.iter().map(|d| mm(d.y_px)).collect::<Vec<_>>(),
            )),
            Arc::new(Int32Array::from(
                dots.iter().map(|d| d.area_px as i32).collect::<Vec<_>>(),
            )),
            Arc::new(Float32Array::from(
                dots.iter().map(|d| d.redness).collect::<Vec<_>>(),
            )),
            Arc::new(StringArray::from(vec![r.sha256; n])),
        ],
    )
}
