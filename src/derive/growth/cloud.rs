//! The points of one site and timestep as a derivation reads them: the data files of its
//! `points` partition, x/y/z only, row group by row group (never the whole cloud as Arrow
//! tables), optionally moved into the aligned frame and cut to a box in that frame.

use crate::archive::snapshot::TableFiles;
use crate::query::bbox::{row_groups_within, BoundingBox};
use nalgebra::{Matrix3, Matrix4, Vector3};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;
use std::path::{Path, PathBuf};

/// Rows per decoded batch.
const BATCH_ROWS: usize = 1 << 16;

/// A point cloud that cannot be read: the file and what failed.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct CloudError {
    pub path: PathBuf,
    pub message: String,
}

fn cloud_err(path: &Path, e: impl std::fmt::Display) -> CloudError {
    CloudError {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// A rigid motion p ↦ R p + t (world to aligned frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
}

impl Rigid {
    pub fn identity() -> Rigid {
        Rigid {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    #[inline]
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.r * Vector3::new(p[0], p[1], p[2]) + self.t;
        [q.x, q.y, q.z]
    }

    /// The axis-aligned box holding `b` moved by this transform (its 8 corners moved).
    pub fn apply_box(&self, b: &BoundingBox) -> BoundingBox {
        let corners = b.corners().map(|c| self.apply(c));
        BoundingBox {
            min: std::array::from_fn(|i| corners.iter().map(|c| c[i]).fold(f64::MAX, f64::min)),
            max: std::array::from_fn(|i| corners.iter().map(|c| c[i]).fold(f64::MIN, f64::max)),
        }
    }

    pub fn inverse(&self) -> Rigid {
        let rt = self.r.transpose();
        Rigid {
            r: rt,
            t: -(rt * self.t),
        }
    }

    /// `self` after `first`.
    pub fn after(&self, first: &Rigid) -> Rigid {
        Rigid {
            r: self.r * first.r,
            t: self.r * first.t + self.t,
        }
    }

    /// The homogeneous 4×4 matrix, rows first.
    pub fn matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.t);
        m
    }

    pub fn is_identity(&self) -> bool {
        *self == Rigid::identity()
    }

    /// The rotation angle (degrees).
    pub fn angle_deg(&self) -> f64 {
        (((self.r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0))
            .acos()
            .to_degrees()
    }
}

/// One partition's files and how its points are seen.
#[derive(Debug, Clone)]
pub struct Cloud {
    pub site: String,
    pub timestep: i32,
    pub files: Vec<PathBuf>,
    /// World to the aligned frame.
    pub transform: Rigid,
    /// Only points inside, in the aligned frame.
    pub crop: Option<BoundingBox>,
}

/// Whether a data file's path lies in partition `key=value`.
fn in_partition(path: &Path, key: &str, value: &str) -> bool {
    path.components().any(|c| {
        c.as_os_str()
            .to_string_lossy()
            .strip_prefix(&format!("{key}="))
            .is_some_and(|v| percent_encoding::percent_decode_str(v).decode_utf8_lossy() == value)
    })
}

/// The timesteps with data files for `site`, in order.
pub fn timesteps(points: &TableFiles, site: &str) -> Vec<i32> {
    let mut ts: Vec<i32> = points
        .files
        .iter()
        .filter(|f| in_partition(f, "site", site))
        .filter_map(|f| {
            f.components().find_map(|c| {
                c.as_os_str()
                    .to_string_lossy()
                    .strip_prefix("timestep=")
                    .and_then(|v| v.parse().ok())
            })
        })
        .collect();
    ts.sort_unstable();
    ts.dedup();
    ts
}

impl Cloud {
    pub fn of(points: &TableFiles, site: &str, timestep: i32) -> Cloud {
        let t = timestep.to_string();
        let mut files: Vec<PathBuf> = points
            .files
            .iter()
            .filter(|f| in_partition(f, "site", site) && in_partition(f, "timestep", &t))
            .cloned()
            .collect();
        files.sort();
        Cloud {
            site: site.to_string(),
            timestep,
            files,
            transform: Rigid::identity(),
            crop: None,
        }
    }

    /// A fingerprint of the partition's content: data files are never rewritten in place
    /// (Delta adds new names), so their sorted names change exactly when the points do.
    pub fn fingerprint(&self) -> String {
        use sha2::Digest;
        let mut h = sha2::Sha256::new();
        for f in &self.files {
            h.update(f.file_name().unwrap_or_default().as_encoded_bytes());
            h.update(b"\n");
        }
        hex::encode(h.finalize())
    }

    /// Rows stored (from the footers) and the world bounds of the row groups' statistics.
    pub fn footprint(&self) -> Result<(u64, Option<BoundingBox>), CloudError> {
        let mut rows = 0u64;
        let mut bounds: Option<BoundingBox> = None;
        for f in &self.files {
            let meta = footer(f)?;
            rows += meta.file_metadata().num_rows() as u64;
            if let Some(b) = stats_bounds(&meta) {
                bounds = Some(match bounds {
                    None => b,
                    Some(a) => BoundingBox {
                        min: std::array::from_fn(|i| a.min[i].min(b.min[i])),
                        max: std::array::from_fn(|i| a.max[i].max(b.max[i])),
                    },
                });
            }
        }
        Ok((rows, bounds))
    }

    /// The world-frame box that holds every aligned-frame point of `b`.
    fn world_box(&self, b: &BoundingBox) -> BoundingBox {
        let world = self.transform.inverse().apply_box(b);
        // A hair wider: the inverse rotation rounds.
        let pad = 1e-9
            * (1.0
                + b.max
                    .iter()
                    .chain(&b.min)
                    .fold(0.0f64, |m, v| m.max(v.abs())));
        BoundingBox {
            min: world.min.map(|v| v - pad),
            max: world.max.map(|v| v + pad),
        }
    }

    /// Calls `f` with the points (aligned frame, cropped) inside `within` (aligned frame; all
    /// when None), a batch at a time; `threads` files are decoded at once. Row groups whose
    /// statistics cannot hold such points are not read.
    pub fn for_each_batch(
        &self,
        within: Option<&BoundingBox>,
        threads: usize,
        mut f: impl FnMut(&[[f64; 3]]) -> Result<(), CloudError>,
    ) -> Result<(), CloudError> {
        let want = match (within, &self.crop) {
            (Some(a), Some(c)) => match intersect(a, c) {
                Some(b) => Some(b),
                None => return Ok(()),
            },
            (Some(a), None) => Some(*a),
            (None, c) => *c,
        };
        let world = want.as_ref().map(|b| self.world_box(b));
        let threads = threads.max(1);
        for wave in self.files.chunks(threads) {
            let decoded = crate::util::parallel(wave.len(), threads, |i| {
                self.read_file(&wave[i], world.as_ref(), want.as_ref())
            });
            for batches in decoded {
                for b in batches? {
                    f(&b)?;
                }
            }
        }
        Ok(())
    }

    fn read_file(
        &self,
        path: &Path,
        world: Option<&BoundingBox>,
        want: Option<&BoundingBox>,
    ) -> Result<Vec<Vec<[f64; 3]>>, CloudError> {
        let file = std::fs::File::open(path).map_err(|e| cloud_err(path, e))?;
        let builder = coordinates_reader(file).map_err(|e| cloud_err(path, e))?;
        let groups = match world {
            Some(b) => row_groups_within(builder.metadata(), b),
            None => (0..builder.metadata().num_row_groups()).collect(),
        };
        if groups.is_empty() {
            return Ok(vec![]);
        }
        let mask = ProjectionMask::columns(builder.parquet_schema(), ["x", "y", "z"]);
        let reader = builder
            .with_projection(mask)
            .with_row_groups(groups)
            .with_batch_size(BATCH_ROWS)
            .build()
            .map_err(|e| cloud_err(path, e))?;
        let identity = self.transform.is_identity();
        let mut out = Vec::new();
        for batch in reader {
            let batch = batch.map_err(|e| cloud_err(path, e))?;
            let axis = |name: &str| -> Result<crate::schema::metres::Column<'_>, CloudError> {
                let c = batch
                    .column_by_name(name)
                    .ok_or_else(|| cloud_err(path, format!("no column {name}")))?;
                crate::schema::metres::Column::of(c.as_ref()).map_err(|e| cloud_err(path, e))
            };
            let (x, y, z) = (axis("x")?, axis("y")?, axis("z")?);
            if x.null_count() + y.null_count() + z.null_count() > 0 {
                return Err(cloud_err(path, "null coordinates in points"));
            }
            let mut pts = Vec::with_capacity(batch.num_rows());
            for i in 0..batch.num_rows() {
                let mut p = [x.value(i), y.value(i), z.value(i)];
                if !identity {
                    p = self.transform.apply(p);
                }
                if want.is_none_or(|b| b.contains(p)) {
                    pts.push(p);
                }
            }
            out.push(pts);
        }
        Ok(out)
    }

    /// Every point (aligned frame, cropped) inside `within`, in one vector.
    pub fn collect(
        &self,
        within: Option<&BoundingBox>,
        threads: usize,
    ) -> Result<Vec<[f64; 3]>, CloudError> {
        self.collect_into(within, threads, Vec::new())
    }

    /// [`Cloud::collect`] into `all`, allocated by the caller: a vector grown by doubling
    /// would briefly hold its old and its new buffer, up to three times the points.
    pub fn collect_into(
        &self,
        within: Option<&BoundingBox>,
        threads: usize,
        mut all: Vec<[f64; 3]>,
    ) -> Result<Vec<[f64; 3]>, CloudError> {
        self.for_each_batch(within, threads, |b| {
            all.extend_from_slice(b);
            Ok(())
        })?;
        Ok(all)
    }
}

/// A reader of a points file that gives its decimal coordinates as Decimal64 (see
/// `metres::narrow_decimal`).
fn coordinates_reader(
    file: std::fs::File,
) -> parquet::errors::Result<ParquetRecordBatchReaderBuilder<std::fs::File>> {
    crate::util::parquet_reader_as(file, |f| {
        crate::schema::metres::narrow_decimal(f.data_type())
    })
}

fn footer(
    path: &Path,
) -> Result<std::sync::Arc<parquet::file::metadata::ParquetMetaData>, CloudError> {
    let file = std::fs::File::open(path).map_err(|e| cloud_err(path, e))?;
    let b = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| cloud_err(path, e))?;
    Ok(b.metadata().clone())
}

/// The bounds the x/y/z statistics of a file's row groups give.
fn stats_bounds(meta: &parquet::file::metadata::ParquetMetaData) -> Option<BoundingBox> {
    let schema = meta.file_metadata().schema_descr();
    let mut b = BoundingBox {
        min: [f64::MAX; 3],
        max: [f64::MIN; 3],
    };
    for (i, name) in ["x", "y", "z"].iter().enumerate() {
        let c = (0..schema.num_columns()).find(|&c| schema.column(c).name() == *name)?;
        for rg in meta.row_groups() {
            let (lo, hi) = crate::schema::metres::chunk_range(rg.column(c))?;
            b.min[i] = b.min[i].min(lo);
            b.max[i] = b.max[i].max(hi);
        }
    }
    (b.min[0] <= b.max[0]).then_some(b)
}

/// The common part of two boxes.
pub fn intersect(a: &BoundingBox, b: &BoundingBox) -> Option<BoundingBox> {
    let r = BoundingBox {
        min: std::array::from_fn(|i| a.min[i].max(b.min[i])),
        max: std::array::from_fn(|i| a.max[i].min(b.max[i])),
    };
    (0..3).all(|i| r.min[i] <= r.max[i]).then_some(r)
}
