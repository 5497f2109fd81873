//! Point clouds into `points`, `scans` and `scan_images`: E57 (several registered scans per
//! file) and LAS/LAZ/COPC.
//!
//! Scans are decoded in parallel (one reader per scan), world coordinates computed in f64,
//! and the points handed to the archive's [`PointSink`] (which keeps them in curve order with
//! bounded memory: see `archive::points`). `scans` gets one row per scan with its pose,
//! fields, limits, bounds and the count of every record by state.

pub mod e57_format;
pub mod las_format;
mod rows;
mod seek_buffer;
mod tally;

use super::{Chunk, Chunks, IngestError, Reader, SourceContext};
use crate::archive::points::{Collected, PointSink, SortedPoints};
use crate::schema::SchemaSet;
use arrow::datatypes::SchemaRef;
use std::path::Path;
use tally::ScanTally;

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

/// The settings of a point-cloud source, as `florarch ingest e57|las` and a pipeline's e57 or
/// las source give them (see `ingest::settings`); the site and timestep are named apart.
#[derive(Debug, Clone, Default, PartialEq, clap::Args, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PointCloudSettings {
    /// When the site was scanned (RFC 3339), stored in scans.captured_at_ns.
    #[arg(long, value_name = "TIME")]
    pub captured_at: Option<String>,
    /// Scans decoded in parallel (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

impl PointCloudSettings {
    /// The options of the site's timestep (the site checked as a partition name by the caller).
    pub fn options(
        &self,
        site: &str,
        timestep: i32,
    ) -> Result<PointCloudOptions, crate::ingest::settings::SettingError> {
        Ok(PointCloudOptions {
            site: site.into(),
            timestep,
            captured_at_ns: crate::ingest::settings::rfc3339_ns(
                "captured_at",
                self.captured_at.as_deref(),
            )?,
            threads: self.threads,
        })
    }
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
    /// The quantum of the stored coordinates (m), for integer coordinates.
    pub source_scale_m: Option<f64>,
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
            scans: s(crate::schema::tables::SCANS),
            images: s(crate::schema::tables::SCAN_IMAGES),
        }
    }
}

/// What a file decoded to.
struct Decoded {
    points: SortedPoints,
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
                let sink = PointSink::new(
                    scratch,
                    Some(las_format::bounds(&file)),
                    las_format::centre(&file),
                    &las_format::stored_columns(&file),
                    &las_format::DECLARED_RANGES,
                )
                .map_err(|e| scratch_error(path, scratch, e))?;
                let mut points = sink.collector("las");
                let tally = las_format::decode(path, &mut file, &mut points)?;
                let collected = points.finish().map_err(|e| sort_error(path, e))?;
                Ok(Decoded {
                    points: sink.sorted(vec![collected], self.threads()),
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
        let present: Vec<&str> = clouds.iter().flat_map(e57_format::stored_columns).collect();
        let sink = PointSink::new(
            scratch,
            e57_format::world_bounds(&clouds),
            anchor,
            &present,
            &e57_format::declared_ranges(&clouds),
        )
        .map_err(|e| scratch_error(path, scratch, e))?;
        let next = std::sync::atomic::AtomicUsize::new(0);
        // One thread per scan, even beyond the cores: a scan cannot be split, and 3 scans on 2
        // cores would otherwise leave one idle for a third of the time.
        let threads = clouds.len().clamp(1, 2 * self.threads());
        let results: Vec<Result<(Collected, Vec<(usize, ScanTally)>), IngestError>> =
            std::thread::scope(|s| {
                let handles: Vec<_> = (0..threads)
                    .map(|t| {
                        let (clouds, next, sink) = (&clouds, &next, &sink);
                        s.spawn(move || {
                            let mut points = sink.collector(&format!("t{t}"));
                            let mut tallies = Vec::new();
                            loop {
                                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                                let Some(pc) = clouds.get(i) else { break };
                                tallies
                                    .push((i, e57_format::decode_scan(path, i, pc, &mut points)?));
                            }
                            let collected = points.finish().map_err(|e| sort_error(path, e))?;
                            Ok((collected, tallies))
                        })
                    })
                    .collect();
                join_all(handles, path, "decoding")
            });
        let mut collected = Vec::new();
        let mut tallies: Vec<Option<ScanTally>> = vec![None; clouds.len()];
        for r in results {
            let (c, t) = r?;
            collected.push(c);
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
            points: sink.sorted(collected, self.threads()),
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
        let scratch = self.ctx.scratch.clone().unwrap_or_else(std::env::temp_dir);
        let started = std::time::Instant::now();
        let d = self.reader.decode(path, &scratch)?;
        let r = self.reader;
        tracing::info!(
            "{}: decoded {} scans ({} points) in {:.2} s; {} sorted runs",
            path.display(),
            d.scans.len(),
            d.scans.iter().map(|s| s.1.valid).sum::<u64>(),
            started.elapsed().as_secs_f64(),
            d.points.runs()
        );
        // Rows name their source: the hash computed alongside the decode is needed now.
        let sha = self.ctx.sha256()?;
        let o = &r.opts;
        let scans = rows::scans_batch(&r.scans, &d, o, &sha)
            .map_err(|e| IngestError::new(path, "scans", e.to_string()))?;
        let images = if d.images.is_empty() {
            None
        } else {
            Some(
                rows::images_batch(&r.images, &d.images, o, &sha)
                    .map_err(|e| IngestError::new(path, "images", e.to_string()))?,
            )
        };
        self.ready.push_back(Chunk::Points {
            table: crate::schema::tables::POINTS,
            partition: vec![
                ("site".to_string(), o.site.clone()),
                ("timestep".to_string(), o.timestep.to_string()),
            ],
            points: d.points,
        });
        self.ready.push_back(Chunk::Rows {
            table: crate::schema::tables::SCANS,
            batch: scans,
        });
        if let Some(batch) = images {
            self.ready.push_back(Chunk::Rows {
                table: crate::schema::tables::SCAN_IMAGES,
                batch,
            });
        }
        Ok(())
    }
}

fn scratch_error(path: &Path, scratch: &Path, e: std::io::Error) -> IngestError {
    IngestError::new(
        path,
        "scratch",
        format!("cannot create a folder in {}: {e}", scratch.display()),
    )
}

fn sort_error(path: &Path, e: std::io::Error) -> IngestError {
    IngestError::new(path, "sort", format!("spilling sorted points: {e}"))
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

#[cfg(test)]
#[path = "crafted_tests.rs"]
mod crafted_tests;
