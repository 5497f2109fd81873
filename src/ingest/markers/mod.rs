//! Image sequences of red markers on a braid under load: dots per frame (`detect`), ordered
//! into the braid's polyline (`order`), tracked through the sequence (`track`), joined to the
//! force tester's log by time (`force`), into `marker_frames` and `marker_points`.

pub mod detect;
pub mod force;
pub mod order;
pub mod track;

use crate::archive;
use crate::ingest::frames::{load_rgb, parallel, FrameError};
use crate::ingest::settings::{self, SettingError};
use crate::ingest::{Companion, FrameFile, FrameReader, FrameRows, IngestError, PriorQuery};
use crate::schema::tables;
use arrow::array::{ArrayRef, Float32Array, Float64Array, Int32Array, RecordBatch, StringArray};
use detect::{detect, DetectOptions, Dot};
use force::{ForceLog, Load};
pub use order::{Start, UnknownStart};
use std::path::{Path, PathBuf};

use std::sync::Arc;
use track::Tracker;

/// Options of `florarch ingest markers`.
#[derive(Debug, Clone, Default, PartialEq)]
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

/// The settings of a marker sequence, as `florarch ingest markers` and a pipeline's markers
/// source give them (see `ingest::settings`); the sequence is named apart.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MarkerSettings {
    /// The force tester's log (time_s, displacement_mm, force_N), joined by frame time (in a
    /// pipeline file, relative to the sequence folder).
    #[arg(long)]
    pub force_log: Option<PathBuf>,
    /// Frames per second: frame k at START_OFFSET_S + k / FPS in the force log's time base.
    #[arg(long)]
    pub fps: Option<f64>,
    /// Force-log time of frame 0, in seconds (with --fps).
    #[arg(long, visible_alias = "start-offset", default_value_t = 0.0)]
    pub start_offset_s: f64,
    /// A CSV frame,time_s of frame times in the force log's time base (instead of --fps).
    #[arg(long)]
    pub frame_times: Option<PathBuf>,
    /// Scale for x_mm and y_mm.
    #[arg(long)]
    pub mm_per_px: Option<f64>,
    /// The end of the braid its polyline starts at: top, bottom, left, right.
    #[arg(long, default_value = "top")]
    pub start: String,
    /// Largest gap in seconds between a frame time and the force reading used for it.
    #[arg(long, visible_alias = "tolerance", default_value_t = TOLERANCE_S)]
    pub tolerance_s: f64,
    /// Frames decoded in parallel (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// The default largest gap between a frame's time and its force reading.
pub const TOLERANCE_S: f64 = 0.05;

impl Default for MarkerSettings {
    fn default() -> Self {
        MarkerSettings {
            force_log: None,
            fps: None,
            start_offset_s: 0.0,
            frame_times: None,
            mm_per_px: None,
            start: "top".into(),
            tolerance_s: TOLERANCE_S,
            threads: None,
        }
    }
}

impl MarkerSettings {
    /// The options of the sequence `sequence` (checked as a partition name by the caller).
    pub fn options(&self, sequence: &str) -> Result<MarkerOptions, SettingError> {
        let fps = settings::positive("fps", self.fps)?;
        if fps.is_some() && self.frame_times.is_some() {
            return Err(SettingError::new(
                "frame_times",
                "give fps or frame_times, not both",
            ));
        }
        if self.start_offset_s != 0.0 && fps.is_none() {
            return Err(SettingError::new(
                "start_offset_s",
                "is for fps: give fps too",
            ));
        }
        let start = self
            .start
            .parse()
            .map_err(|e: UnknownStart| SettingError::new("start", e.to_string()))?;
        Ok(MarkerOptions {
            sequence: sequence.into(),
            force_log: settings::file("force_log", &self.force_log)?,
            fps,
            start_offset_s: self.start_offset_s,
            frame_times: settings::file("frame_times", &self.frame_times)?,
            mm_per_px: self.mm_per_px,
            start,
            tolerance_s: self.tolerance_s,
            threads: self.threads,
            detect: Default::default(),
        })
    }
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
pub fn detect_file(path: &Path, o: &DetectOptions) -> Result<(u32, u32, Vec<Dot>), FrameError> {
    let img = load_rgb(path)?;
    Ok((img.width(), img.height(), detect(&img, o)))
}

/// The reader of one marker sequence: its folder's frames with the force log and frame times
/// loaded (a missing or unreadable one is an error naming it).
pub struct MarkerReader {
    opts: MarkerOptions,
    /// Frame times from a frame-times file (else from fps).
    times: Option<std::collections::HashMap<i32, f64>>,
    force: Option<ForceLog>,
    force_sha: Option<String>,
    companions: Vec<Companion>,
    schemas: crate::schema::SchemaSet,
}

impl MarkerReader {
    /// Loads the sequence's force log and frame times.
    pub fn open(
        opts: MarkerOptions,
        schemas: &crate::schema::SchemaSet,
    ) -> Result<Self, IngestError> {
        let mut companions = Vec::new();
        let times = match &opts.frame_times {
            Some(p) => {
                let t = force::read_frame_times(p)?;
                companions.push(Companion::hash(p, "frame-times-csv", "frame_times")?);
                Some(t.into_iter().collect())
            }
            None => None,
        };
        let (force, force_sha) = match &opts.force_log {
            Some(p) => {
                let log = ForceLog::read(p)?;
                let c = Companion::hash(p, "force-tester-csv", "force_tester")?;
                let sha = c.sha256.clone();
                companions.push(c);
                (Some(log), Some(sha))
            }
            None => (None, None),
        };
        Ok(MarkerReader {
            opts,
            times,
            force,
            force_sha,
            companions,
            schemas: schemas.clone(),
        })
    }

    fn time_of(&self, frame: i32) -> Option<f64> {
        match (&self.times, self.opts.fps) {
            (Some(t), _) => t.get(&frame).copied(),
            (None, Some(fps)) => Some(self.opts.start_offset_s + frame as f64 / fps),
            (None, None) => None,
        }
    }
}

impl FrameReader for MarkerReader {
    fn kind(&self) -> &'static str {
        "markers"
    }

    fn table(&self) -> &'static str {
        tables::MARKER_FRAMES
    }

    fn companions(&self) -> &[Companion] {
        &self.companions
    }

    fn threads(&self) -> Option<usize> {
        self.opts.threads
    }

    /// Tracking resumes from the markers of the sequence's archived frames before the first
    /// new one.
    fn resume(&self, first_new: i32) -> Option<PriorQuery> {
        use polars::prelude::*;
        Some(PriorQuery {
            table: tables::MARKER_POINTS,
            filter: col("sequence")
                .eq(lit(self.opts.sequence.clone()))
                .and(col("frame").lt(lit(first_new))),
            columns: vec!["frame", "marker_id", "x_px", "y_px"],
            within: None,
        })
    }

    fn read_frames(
        &self,
        frames: &[FrameFile],
        resume: Option<polars::prelude::DataFrame>,
        threads: usize,
    ) -> Vec<Result<FrameRows, FrameError>> {
        // Decode and search the frames in parallel; track them in order.
        let found: Vec<Result<Found, FrameError>> = parallel(frames, threads, |f| {
            detect_file(&f.path, &self.opts.detect).map(|(width, height, dots)| Found {
                width,
                height,
                dots,
            })
        });
        let earlier = resume.map(|df| last_frame_markers(&df)).unwrap_or_default();
        let mut tracker = if earlier.is_empty() {
            Tracker::new(self.opts.start)
        } else {
            Tracker::resume(self.opts.start, &earlier)
        };
        let size = found.iter().flatten().map(|f| (f.width, f.height)).next();
        frames
            .iter()
            .zip(found)
            .map(|(f, result)| {
                let found = result.and_then(|found| match size {
                    Some((w, h)) if (found.width, found.height) != (w, h) => {
                        Err(FrameError::Size {
                            got: (found.width, found.height),
                            want: (w, h),
                            of: "the sequence's frames",
                        })
                    }
                    _ => Ok(found),
                })?;
                Ok(self.frame_rows(f, &found, &mut tracker)?)
            })
            .collect()
    }
}

impl MarkerReader {
    fn frame_rows(
        &self,
        f: &FrameFile,
        found: &Found,
        tracker: &mut Tracker,
    ) -> archive::Result<FrameRows> {
        let points: Vec<(f64, f64)> = found.dots.iter().map(|d| (d.x_px, d.y_px)).collect();
        let cuts: Vec<_> = found.dots.iter().map(|d| d.cut).collect();
        let tracked = tracker.frame_with_cuts(&points, &cuts);
        let ts_s = self.time_of(f.frame);
        let (load, q) = match (ts_s, &self.force) {
            (None, _) => (None, quality::NO_TIME),
            (Some(_), None) => (None, 0),
            (Some(t), Some(log)) => match log.at(t, self.opts.tolerance_s) {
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
            sequence: &self.opts.sequence,
            frame: f.frame,
            ts_s,
            sha256: &f.sha256,
            width: found.width,
            height: found.height,
            load,
            quality: q,
            force_sha: self.force_sha.as_deref(),
            file: name.as_deref(),
        };
        let mut batches = vec![(
            tables::MARKER_FRAMES,
            frame_batch(&self.schemas, &frame_row, found.dots.len())?,
        )];
        if !found.dots.is_empty() {
            let batch = points_batch(
                &self.schemas,
                &frame_row,
                &found.dots,
                &tracked,
                self.opts.mm_per_px,
            )?;
            batches.push((tables::MARKER_POINTS, batch));
        }
        Ok(FrameRows {
            batches,
            format: format!("image {}x{}", found.width, found.height),
        })
    }
}

/// The markers of the last archived frame: (id, x_px, y_px), to resume tracking from.
fn last_frame_markers(df: &polars::prelude::DataFrame) -> Vec<(i32, f64, f64)> {
    use polars::prelude::ChunkAgg;
    let get_i = |c: &str| df.column(c).ok().and_then(|c| c.i32().ok().cloned());
    let get_f = |c: &str| df.column(c).ok().and_then(|c| c.f64().ok().cloned());
    let (Some(frame), Some(id), Some(x), Some(y)) = (
        get_i("frame"),
        get_i("marker_id"),
        get_f("x_px"),
        get_f("y_px"),
    ) else {
        return vec![];
    };
    let last = frame.max().unwrap_or(i32::MIN);
    (0..df.height())
        .filter(|&i| frame.get(i) == Some(last))
        .filter_map(|i| Some((id.get(i)?, x.get(i)?, y.get(i)?)))
        .collect()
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
    RecordBatch::try_new(schema, columns).map_err(|e| archive::ArchiveError::Rows {
        table: table.into(),
        message: e.to_string(),
    })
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
        tables::MARKER_FRAMES,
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
        tables::MARKER_POINTS,
        vec![
            Arc::new(StringArray::from(vec![r.sequence; n])),
            Arc::new(Int32Array::from(vec![r.frame; n])),
            Arc::new(Int32Array::from(tracked.ids.clone())),
            Arc::new(Int32Array::from(tracked.order.clone())),
            Arc::new(Float64Array::from(
                tracked.positions.iter().map(|p| p.0).collect::<Vec<_>>(),
            )),
            Arc::new(Float64Array::from(
                tracked.positions.iter().map(|p| p.1).collect::<Vec<_>>(),
            )),
            Arc::new(Float64Array::from(
                tracked
                    .positions
                    .iter()
                    .map(|p| mm(p.0))
                    .collect::<Vec<_>>(),
            )),
            Arc::new(Float64Array::from(
                tracked
                    .positions
                    .iter()
                    .map(|p| mm(p.1))
                    .collect::<Vec<_>>(),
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
