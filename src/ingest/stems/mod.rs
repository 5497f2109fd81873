//! Plant stem sequences: each frame traced against a background baseline (`trace`) into
//! `stem_tracks`, one row per point of the smoothed stem from base to tip.

pub mod trace;

use crate::archive;
use crate::ingest::frames::{load_rgb, parallel, FrameError};
use crate::ingest::{Companion, FrameFile, FrameReader, FrameRows, IngestError};
use crate::schema::tables;
use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int32Array, RecordBatch, StringArray};
use std::path::PathBuf;
use std::sync::Arc;
use trace::{trace, Stem, STEP_PX};

use crate::ingest::settings::SettingError;

/// Options of `florarch ingest stems`.
#[derive(Debug, Clone, Default)]
pub struct StemOptions {
    pub plant: String,
    /// The background without the plant (same framing and size).
    pub baseline: PathBuf,
    pub threads: Option<usize>,
}

/// The settings of a plant's frames, as `florarch ingest stems` and a pipeline's stems source
/// give them (see `ingest::settings`); the plant is named apart.
#[derive(Debug, Clone, Default, PartialEq, clap::Args, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StemSettings {
    /// The background without the plant, same framing and size as the frames (in a pipeline
    /// file, relative to the sequence folder).
    #[arg(long, required = true)]
    pub baseline: Option<PathBuf>,
    /// Frames traced in parallel (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

impl StemSettings {
    /// The options of the plant `plant` (checked as a partition name by the caller).
    pub fn options(&self, plant: &str) -> Result<StemOptions, SettingError> {
        let baseline = crate::ingest::settings::file("baseline", &self.baseline)?.ok_or_else(|| {
            SettingError::new("baseline", "needed: the background without the plant (\"background.png\", relative to the sequence folder)")
        })?;
        Ok(StemOptions {
            plant: plant.into(),
            baseline,
            threads: self.threads,
        })
    }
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
    let schema = schemas.get(tables::STEM_TRACKS)?.arrow_schema();
    RecordBatch::try_new(schema, columns).map_err(|e| archive::ArchiveError::Rows {
        table: tables::STEM_TRACKS.into(),
        message: e.to_string(),
    })
}

/// The reader of one plant's stem sequence, its baseline loaded.
pub struct StemReader {
    plant: String,
    baseline: image::RgbImage,
    companions: Vec<Companion>,
    threads: Option<usize>,
    schemas: crate::schema::SchemaSet,
}

impl StemReader {
    /// Loads the baseline (an error names it).
    pub fn open(
        opts: &StemOptions,
        schemas: &crate::schema::SchemaSet,
    ) -> Result<Self, IngestError> {
        let baseline = load_rgb(&opts.baseline)
            .map_err(|e| IngestError::new(&opts.baseline, "baseline", e.to_string()))?;
        let companion = Companion::hash(&opts.baseline, "image", "stem_baseline")?;
        Ok(StemReader {
            plant: opts.plant.clone(),
            baseline,
            companions: vec![companion],
            threads: opts.threads,
            schemas: schemas.clone(),
        })
    }
}

impl FrameReader for StemReader {
    fn kind(&self) -> &'static str {
        "stems"
    }

    fn table(&self) -> &'static str {
        tables::STEM_TRACKS
    }

    fn companions(&self) -> &[Companion] {
        &self.companions
    }

    fn threads(&self) -> Option<usize> {
        self.threads
    }

    fn read_frames(
        &self,
        frames: &[FrameFile],
        _resume: Option<polars::prelude::DataFrame>,
        threads: usize,
    ) -> Vec<Result<FrameRows, FrameError>> {
        let (bw, bh) = self.baseline.dimensions();
        let baseline_sha = &self.companions[0].sha256;
        parallel(frames, threads, |f| {
            let img = load_rgb(&f.path)?;
            if img.dimensions() != (bw, bh) {
                return Err(FrameError::Size {
                    got: img.dimensions(),
                    want: (bw, bh),
                    of: "the baseline",
                });
            }
            Ok(match trace(&img, &self.baseline) {
                Some(stem) => FrameRows {
                    batches: vec![(
                        tables::STEM_TRACKS,
                        rows(
                            &self.schemas,
                            &self.plant,
                            f.frame,
                            &stem,
                            &f.sha256,
                            baseline_sha,
                        )?,
                    )],
                    format: format!("image; stem of {} points", stem.points.len()),
                },
                // No plant against the baseline: recorded, with nothing traced.
                None => FrameRows {
                    batches: vec![],
                    format: "image; no plant found".into(),
                },
            })
        })
    }
}
