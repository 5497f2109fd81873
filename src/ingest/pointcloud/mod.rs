//! Point clouds into `points`, `scans` and `scan_images`: E57 (several registered scans per
//! file) and LAS/LAZ/COPC.
//!
//! A file is read in two phases with bounded memory. Decode: scans are decoded in parallel
//! (one reader per scan), world coordinates computed in f64, and points collected into sorted
//! runs of curve keys, spilled to the scratch folder ([`order`]). Merge: the runs stream in
//! key order into `points`, so row groups cover compact boxes. `scans` gets one row per scan
//! with its pose, fields, limits, bounds and the count of every record by state.

pub mod block;
pub mod curve;
pub mod e57_format;
pub mod group;
pub mod las_format;
pub mod order;
mod rows;
mod seek_buffer;
mod spill;

use super::{Chunk, Chunks, IngestError, Reader, SourceContext};
use crate::archive::datafile::{DataFileWriter, WrittenFile};
use crate::schema::SchemaSet;
use arrow::datatypes::SchemaRef;
use block::ScanTally;
use curve::CurveGrid;
use order::{Run, RunBuilder};
use std::path::{Path, PathBuf};

/// Rows per batch of the merge (a batch of all columns stays within a core's 2 MiB cache
/// while it is encoded; 65,536 measured no faster and held 25 MiB more).
const POINTS_BATCH_ROWS: usize = 16_384;

/// Options of `florarch ingest e57|las`.
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloudOptions {
    pub site: String,
    pub timestep: i32,
    /// When the site was scanned (UTC ns), recorded in `scans.captured_at_ns`.
    pub captured_at_ns: Option<i64>,
    /// Decoding threads (default: the machine's cores).
    pub threads: Option<usize>,
}

/// A scan's pose: unit quaternion (w, x, y, z) and translation (m), local to world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub rotation: [f64; 4],
    pub translation: [f64; 3],
}

impl Default for Pose {
    fn default() -> Self {
        Pose {
            rotation: [1.0, 0.0, 0.0, 0.0],
            translation: [0.0; 3],
        }
    }
}

impl Pose {
    /// The rotation as a row-major 3x3 matrix (the quaternion normalised first).
    pub fn matrix(&self) -> [f64; 9] {
        let [w, x, y, z] = self.rotation;
        let n = (w * w + x * x + y * y + z * z).sqrt();
        let (w, x, y, z) = if n > 0.0 {
            (w / n, x / n, y / n, z / n)
        } else {
            (1.0, 0.0, 0.0, 0.0)
        };
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ]
    }
}

/// What `scans` records of a scan besides its tallies.
#[derive(Debug, Clone, Default)]
pub struct ScanInfo {
    pub guid: Option<String>,
    pub name: Option<String>,
    pub records: u64,
    pub coordinates: String,
    pub pose: Pose,
    pub intensity_limits: (Option<f64>, Option<f64>),
    pub color_limits_json: Option<String>,
    pub fields: String,
    pub fields_not_stored: String,
    pub acquisition_start_ns: Option<i64>,
    pub sensor: Option<String>,
    pub header_json: Option<String>,
}

/// One image listed in `scan_images`.
#[derive(Debug, Clone, Default)]
pub struct ImageInfo {
    pub guid: Option<String>,
    pub name: Option<String>,
    pub scan_guid: Option<String>,
    pub kind: String,
    pub format: Option<String>,
    pub size_px: Option<(u32, u32)>,
    pub bytes: Option<u64>,
    pub pose: Option<Pose>,
}

/// The point-cloud formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    E57,
    Las,
}

/// Reads E57 or LAS/LAZ files into the point tables.
pub struct PointCloudReader {
    format: Format,
    opts: PointCloudOptions,
    points_table: crate::schema::TableSchema,
    scans: SchemaRef,
    images: SchemaRef,
}

impl PointCloudReader {
    pub fn new(format: Format, opts: PointCloudOptions, schemas: &SchemaSet) -> Self {
        let s = |t: &str| {
            schemas
                .get(t)
                .expect("point tables are embedded")
                .arrow_schema()
        };
        PointCloudReader {
            format,
            opts,
            points_table: schemas
                .get(crate::schema::tables::POINTS)
                .expect("points is embedded")
                .clone(),
            scans: s(crate::schema::tables::SCANS),
            images: s(crate::schema::tables::SCAN_IMAGES),
        }
    }
}

/// A scratch folder removed when dropped.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The result of the decode phase.
struct Decoded {
    runs: Vec<Run>,
    scans: Vec<(ScanInfo, ScanTally)>,
    images: Vec<ImageInfo>,
    format: String,
}

impl PointCloudReader {
    fn threads(&self) -> usize {
        self.opts.threads.unwrap_or_else(crate::util::cores).max(1)
    }

    fn decode(&self, path: &Path, scratch: &Path) -> Result<Decoded, IngestError> {
        match self.format {
            Format::E57 => self.decode_e57(path, scratch),
            Format::Las => {
                let mut file = las_format::open(path)?;
                let info = las_format::describe(&file);
                let (min, max) = las_format::bounds(&file);
                let grid = CurveGrid::over(min, max)
                    .unwrap_or_else(|| CurveGrid::around(las_format::centre(&file)));
                let layout = block::RunLayout::new(
                    &las_format::stored_columns(&file),
                    &las_format::DECLARED_RANGES,
                );
                let mut runs = RunBuilder::new(scratch, "las", &layout);
                let tally = las_format::decode(path, &mut file, &grid, &mut runs)?;
                let runs = runs
                    .finish()
                    .map_err(|e| IngestError::new(path, "sort", e.to_string()))?;
                Ok(Decoded {
                    runs,
                    scans: vec![(info, tally)],
                    images: vec![],
                    format: file.format.to_string(),
                })
            }
        }
    }

    fn decode_e57(&self, path: &Path, scratch: &Path) -> Result<Decoded, IngestError> {
        let reader = e57_format::open(path)?;
        let clouds = reader.pointclouds();
        let images = reader.images().iter().map(image_info).collect();
        drop(reader);
        let infos: Vec<ScanInfo> = clouds.iter().map(e57_format::describe).collect();
        let anchor = infos
            .iter()
            .zip(&clouds)
            .find(|(_, c)| c.records > 0)
            .map(|(i, _)| i.pose.translation)
            .unwrap_or([0.0; 3]);
        let grid = e57_format::world_bounds(&clouds)
            .and_then(|(min, max)| CurveGrid::over(min, max))
            .unwrap_or_else(|| CurveGrid::around(anchor));
        let present: Vec<&str> = clouds.iter().flat_map(e57_format::stored_columns).collect();
        let layout = block::RunLayout::new(&present, &e57_format::declared_ranges(&clouds));
        let next = std::sync::atomic::AtomicUsize::new(0);
        // One thread per scan, even beyond the cores: a scan cannot be split, and 3 scans on 2
        // cores would otherwise leave one idle for a third of the time.
        let threads = clouds.len().clamp(1, 2 * self.threads());
        let results: Vec<Result<(Vec<Run>, Vec<(usize, ScanTally)>), IngestError>> =
            std::thread::scope(|s| {
                let handles: Vec<_> = (0..threads)
                    .map(|t| {
                        let (clouds, next, grid, layout) = (&clouds, &next, &grid, &layout);
                        s.spawn(move || {
                            let mut runs = RunBuilder::new(scratch, &format!("t{t}"), layout);
                            let mut tallies = Vec::new();
                            loop {
                                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                                let Some(pc) = clouds.get(i) else { break };
                                tallies.push((
                                    i,
                                    e57_format::decode_scan(path, i, pc, grid, &mut runs)?,
                                ));
                            }
                            let runs = runs
                                .finish()
                                .map_err(|e| IngestError::new(path, "sort", e.to_string()))?;
                            Ok((runs, tallies))
                        })
                    })
                    .collect();
                join_all(handles, path, "decoding")
            });
        let mut runs = Vec::new();
        let mut tallies: Vec<Option<ScanTally>> = vec![None; clouds.len()];
        for r in results {
            let (r, t) = r?;
            runs.extend(r);
            for (i, tally) in t {
                tallies[i] = Some(tally);
            }
        }
        let scans = infos
            .into_iter()
            .zip(tallies)
            .map(|(i, t)| (i, t.unwrap_or_else(ScanTally::new)))
            .collect();
        Ok(Decoded {
            runs,
            scans,
            images,
            format: "e57".into(),
        })
    }
}

fn image_info(img: &::e57::Image) -> ImageInfo {
    use ::e57::{ImageFormat, Projection};
    let fmt = |f: &ImageFormat| match f {
        ImageFormat::Jpeg => "jpeg".to_string(),
        ImageFormat::Png => "png".to_string(),
    };
    let (kind, format, size, bytes) = match (&img.projection, &img.visual_reference) {
        (Some(Projection::Pinhole(p)), _) => (
            "pinhole",
            fmt(&p.blob.format),
            (p.properties.width, p.properties.height),
            p.blob.data.length,
        ),
        (Some(Projection::Spherical(p)), _) => (
            "spherical",
            fmt(&p.blob.format),
            (p.properties.width, p.properties.height),
            p.blob.data.length,
        ),
        (Some(Projection::Cylindrical(p)), _) => (
            "cylindrical",
            fmt(&p.blob.format),
            (p.properties.width, p.properties.height),
            p.blob.data.length,
        ),
        (None, Some(v)) => (
            "visual_reference",
            fmt(&v.blob.format),
            (v.properties.width, v.properties.height),
            v.blob.data.length,
        ),
        (None, None) => {
            return ImageInfo {
                guid: img.guid.clone(),
                name: img.name.clone(),
                scan_guid: img.pointcloud_guid.clone(),
                kind: "none".into(),
                ..Default::default()
            }
        }
    };
    ImageInfo {
        guid: img.guid.clone(),
        name: img.name.clone(),
        scan_guid: img.pointcloud_guid.clone(),
        kind: kind.into(),
        format: Some(format),
        size_px: Some(size),
        bytes: Some(bytes),
        pose: img.transform.as_ref().map(|t| Pose {
            rotation: [t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z],
            translation: [t.translation.x, t.translation.y, t.translation.z],
        }),
    }
}

impl Reader for PointCloudReader {
    fn kind(&self) -> &str {
        match self.format {
            Format::E57 => "e57",
            Format::Las => "las",
        }
    }

    fn table(&self) -> &'static str {
        crate::schema::tables::POINTS
    }

    fn hashes_alongside(&self) -> bool {
        true
    }

    fn detect(&self, ctx: &SourceContext) -> Result<String, IngestError> {
        match self.format {
            Format::E57 => {
                let r = e57_format::open(&ctx.path)?;
                let h = r.header();
                Ok(format!("e57-{}.{}", h.major, h.minor))
            }
            Format::Las => {
                let f = las_format::open(&ctx.path)?;
                Ok(format!("{}-{}.{}", f.format, f.version.0, f.version.1))
            }
        }
    }

    fn read<'a>(&'a self, ctx: &'a SourceContext) -> Result<Chunks<'a>, IngestError> {
        Ok(Box::new(PointChunks {
            reader: self,
            ctx,
            started: false,
            ready: Default::default(),
        }))
    }
}

/// The chunks of one file: everything is done on the first call (decode, sort, write the
/// data files), then the chunks are handed out.
struct PointChunks<'a> {
    reader: &'a PointCloudReader,
    ctx: &'a SourceContext,
    started: bool,
    ready: std::collections::VecDeque<Chunk>,
}

impl PointChunks<'_> {
    fn start(&mut self) -> Result<(), IngestError> {
        let path = &self.ctx.path;
        let base = self.ctx.scratch.clone().unwrap_or_else(std::env::temp_dir);
        let dir = base.join(format!("points-{}", uuid::Uuid::new_v4()));
        std::fs::create_dir_all(&dir).map_err(|e| {
            IngestError::new(
                path,
                "scratch",
                format!("cannot create {}: {e}", dir.display()),
            )
        })?;
        let scratch = Scratch(dir);
        let started = std::time::Instant::now();
        let mut d = self.reader.decode(path, &scratch.0)?;
        let r = self.reader;
        let threads = r.threads();
        tracing::info!(
            "{}: decoded {} scans ({} points) in {:.2} s; merging {} sorted runs",
            path.display(),
            d.scans.len(),
            d.scans.iter().map(|s| s.1.valid).sum::<u64>(),
            started.elapsed().as_secs_f64(),
            d.runs.len()
        );
        crate::util::release_free_memory();
        let sort_err = |e: std::io::Error| IngestError::new(path, "sort", e.to_string());
        // Rows name their source: the hash computed alongside the decode is needed now.
        let sha = self.ctx.sha256()?;
        let runs = std::mem::take(&mut d.runs);
        let runs = order::reduce(runs, &scratch.0, threads).map_err(sort_err)?;
        // The key space cut in parts of about equal rows, merged and written in parallel.
        crate::util::release_free_memory();
        let ranges = order::split(&runs, threads);
        let encoders = (threads / ranges.len()).max(1);
        let written: Vec<Result<Vec<WrittenFile>, IngestError>> = std::thread::scope(|s| {
            let handles: Vec<_> = ranges
                .iter()
                .map(|range| {
                    let (runs, ctx, sha) = (&runs, self.ctx, sha.as_str());
                    s.spawn(move || write_range(r, ctx, sha, runs, *range, encoders))
                })
                .collect();
            join_all(handles, path, "writing")
        });
        for w in written {
            for file in w? {
                self.ready.push_back(Chunk::File {
                    table: crate::schema::tables::POINTS,
                    file,
                });
            }
        }
        tracing::info!("{}: points written", path.display());
        let o = &r.opts;
        let scans = rows::scans_batch(&r.scans, &d, o, &sha)
            .map_err(|e| IngestError::new(path, "scans", e.to_string()))?;
        self.ready.push_back(Chunk::Rows {
            table: crate::schema::tables::SCANS,
            batch: scans,
        });
        if !d.images.is_empty() {
            let batch = rows::images_batch(&r.images, &d.images, o, &sha)
                .map_err(|e| IngestError::new(path, "images", e.to_string()))?;
            self.ready.push_back(Chunk::Rows {
                table: crate::schema::tables::SCAN_IMAGES,
                batch,
            });
        }
        Ok(())
    }
}

/// Joins threads; a thread that panicked is an error of the file.
fn join_all<T>(
    handles: Vec<std::thread::ScopedJoinHandle<'_, Result<T, IngestError>>>,
    path: &Path,
    what: &str,
) -> Vec<Result<T, IngestError>> {
    handles
        .into_iter()
        .map(|h| {
            h.join().unwrap_or_else(|_| {
                Err(IngestError::new(
                    path,
                    what,
                    format!("a {what} thread panicked"),
                ))
            })
        })
        .collect()
}

/// Merges the rows of `runs` in `range` and writes them as `points` data files, one per
/// row group.
fn write_range(
    r: &PointCloudReader,
    ctx: &SourceContext,
    sha: &str,
    runs: &[Run],
    range: order::KeyRange,
    encoders: usize,
) -> Result<Vec<WrittenFile>, IngestError> {
    let sort_err = |e: std::io::Error| IngestError::new(&ctx.path, "sort", e.to_string());
    let mut sink = PointsSink {
        r,
        ctx,
        sha,
        shared: block::SharedColumns::new(sha, POINTS_BATCH_ROWS),
        encoders,
        file: None,
        files: vec![],
    };
    let mut groups = group::Grouper::new(crate::archive::row_group_rows());
    let mut out = vec![];
    for rows in order::merge(runs, range, POINTS_BATCH_ROWS).map_err(sort_err)? {
        groups.push(rows.map_err(sort_err)?, &mut out);
        sink.take(out.drain(..))?;
    }
    groups.finish(&mut out);
    sink.take(out.drain(..))?;
    Ok(sink.files)
}

/// Grouped rows into data files: a new file per group (one row group each).
struct PointsSink<'a> {
    r: &'a PointCloudReader,
    ctx: &'a SourceContext,
    sha: &'a str,
    shared: block::SharedColumns,
    encoders: usize,
    file: Option<DataFileWriter>,
    files: Vec<WrittenFile>,
}

impl PointsSink<'_> {
    fn take(&mut self, out: impl Iterator<Item = group::Out>) -> Result<(), IngestError> {
        let fail = |e: String| IngestError::new(&self.ctx.path, "points", e);
        for o in out {
            match o {
                group::Out::Rows(rows) => {
                    if self.file.is_none() {
                        let files =
                            self.ctx.files.as_ref().ok_or_else(|| {
                                fail("no archive to write data files into".into())
                            })?;
                        let partition = [
                            ("site".to_string(), self.r.opts.site.clone()),
                            ("timestep".to_string(), self.r.opts.timestep.to_string()),
                        ];
                        let mut w = files
                            .create(&self.r.points_table, &partition)
                            .map_err(|e| fail(e.to_string()))?;
                        w.set_constant("source_sha256", self.sha)
                            .map_err(|e| fail(e.to_string()))?;
                        w.begin_group(self.encoders)
                            .map_err(|e| fail(e.to_string()))?;
                        self.file = Some(w);
                    }
                    let w = self.file.as_mut().expect("created above");
                    let batch = block::file_batch(w.schema(), &rows, self.sha, &mut self.shared)
                        .map_err(|e| fail(e.to_string()))?;
                    w.write(&batch).map_err(|e| fail(e.to_string()))?;
                }
                group::Out::EndGroup => {
                    if let Some(w) = self.file.take() {
                        self.files
                            .push(w.finish().map_err(|e| fail(e.to_string()))?);
                    }
                }
            }
        }
        Ok(())
    }
}

impl Iterator for PointChunks<'_> {
    type Item = Result<Chunk, IngestError>;

    fn next(&mut self) -> Option<Self::Item> {
        if !self.started {
            self.started = true;
            if let Err(e) = self.start() {
                self.ready.clear();
                return Some(Err(e));
            }
        }
        self.ready.pop_front().map(Ok)
    }
}
