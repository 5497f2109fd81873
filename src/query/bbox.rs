//! Bounding-box queries over `points`: which row groups a box needs, from the x/y/z min/max
//! statistics in the Parquet footers — what polars, DuckDB, Spark and Trino use to skip the
//! others. Points are written in Hilbert-curve order, so a small box needs few row groups.

use super::QueryError;
use crate::archive::snapshot::TableFiles;
use parquet::file::reader::{FileReader, SerializedFileReader};
use serde::Serialize;

/// An axis-aligned box in world coordinates (m), bounds included.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoundingBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// A box that cannot be parsed or is empty.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("'{text}' is not a box MINX,MINY,MINZ:MAXX,MAXY,MAXZ (m): {why}")]
pub struct BoxError {
    pub text: String,
    pub why: String,
}

impl std::str::FromStr for BoundingBox {
    type Err = BoxError;

    /// `MINX,MINY,MINZ:MAXX,MAXY,MAXZ` in metres, each minimum at most its maximum.
    fn from_str(text: &str) -> Result<Self, BoxError> {
        let err = |why: &str| BoxError {
            text: text.to_string(),
            why: why.to_string(),
        };
        let corner = |part: &str| -> Result<[f64; 3], BoxError> {
            let v: Vec<f64> = part
                .split(',')
                .map(|t| t.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| err("a corner is three numbers x,y,z"))?;
            match v.as_slice() {
                [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([*x, *y, *z]),
                _ => Err(err("a corner is three finite numbers x,y,z")),
            }
        };
        let (lo, hi) = text
            .split_once(':')
            .ok_or_else(|| err("no ':' between the corners"))?;
        let b = BoundingBox {
            min: corner(lo)?,
            max: corner(hi)?,
        };
        if (0..3).any(|i| b.min[i] > b.max[i]) {
            return Err(err("a minimum is above its maximum"));
        }
        Ok(b)
    }
}

impl BoundingBox {
    /// The 8 corners.
    pub fn corners(&self) -> [[f64; 3]; 8] {
        std::array::from_fn(|k| {
            std::array::from_fn(|i| {
                if k >> i & 1 == 1 {
                    self.max[i]
                } else {
                    self.min[i]
                }
            })
        })
    }

    /// Whether `p` lies inside (bounds included).
    #[inline]
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }

    /// The box grown by `m` on every side.
    pub fn grown(&self, m: f64) -> BoundingBox {
        BoundingBox {
            min: self.min.map(|v| v - m),
            max: self.max.map(|v| v + m),
        }
    }

    /// The SQL condition selecting the box's points.
    pub fn sql_condition(&self) -> String {
        ["x", "y", "z"]
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{c} >= {:?} AND {c} <= {:?}", self.min[i], self.max[i]))
            .collect::<Vec<_>>()
            .join(" AND ")
    }
}

/// How many row groups a box needs.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Pruning {
    pub files: usize,
    pub row_groups: usize,
    pub row_groups_needed: usize,
    pub rows: u64,
    pub rows_in_needed_groups: u64,
}

fn partition_matches(path: &std::path::Path, key: &str, want: Option<&str>) -> bool {
    let Some(want) = want else { return true };
    path.components().any(|c| {
        let c = c.as_os_str().to_string_lossy();
        c.strip_prefix(&format!("{key}="))
            .map(|v| percent_encoding::percent_decode_str(v).decode_utf8_lossy() == want)
            .unwrap_or(false)
    })
}

/// The row groups of the points files of `site`/`timestep` (all when None) that `b` needs.
pub fn pruning(
    points: &TableFiles,
    site: Option<&str>,
    timestep: Option<i32>,
    b: &BoundingBox,
) -> Result<Pruning, QueryError> {
    let timestep = timestep.map(|t| t.to_string());
    let mut p = Pruning::default();
    for path in &points.files {
        if !partition_matches(path, "site", site)
            || !partition_matches(path, "timestep", timestep.as_deref())
        {
            continue;
        }
        let err = |e: String| QueryError::Scan {
            table: crate::schema::tables::POINTS.into(),
            message: format!("{}: {e}", path.display()),
        };
        let file = std::fs::File::open(path).map_err(|e| err(e.to_string()))?;
        let reader = SerializedFileReader::new(file).map_err(|e| err(e.to_string()))?;
        let meta = reader.metadata();
        let needed = row_groups_within(meta, b);
        p.files += 1;
        for (i, rg) in meta.row_groups().iter().enumerate() {
            p.row_groups += 1;
            p.rows += rg.num_rows() as u64;
            if needed.contains(&i) {
                p.row_groups_needed += 1;
                p.rows_in_needed_groups += rg.num_rows() as u64;
            }
        }
    }
    Ok(p)
}

/// The row groups of a points file whose x/y/z statistics can hold points of `b` (a group
/// without statistics is needed).
pub fn row_groups_within(
    meta: &parquet::file::metadata::ParquetMetaData,
    b: &BoundingBox,
) -> Vec<usize> {
    let schema = meta.file_metadata().schema_descr();
    let index = |name: &str| (0..schema.num_columns()).find(|&i| schema.column(i).name() == name);
    let axes = [index("x"), index("y"), index("z")];
    (0..meta.num_row_groups())
        .filter(|&g| {
            let rg = meta.row_group(g);
            axes.iter().enumerate().all(|(i, col)| {
                match col.and_then(|c| crate::schema::metres::chunk_range(rg.column(c))) {
                    Some((lo, hi)) => hi >= b.min[i] && lo <= b.max[i],
                    None => true,
                }
            })
        })
        .collect()
}

/// A box query: where, and which partitions (all sites or timesteps when None).
#[derive(Debug, Clone)]
pub struct BoxQuery {
    pub bbox: BoundingBox,
    pub site: Option<String>,
    pub timestep: Option<i32>,
}

impl BoxQuery {
    /// The SQL selecting the box's points.
    pub fn sql(&self) -> String {
        let mut sql = format!("SELECT * FROM points WHERE {}", self.bbox.sql_condition());
        if let Some(site) = &self.site {
            sql.push_str(&format!(" AND site = '{}'", site.replace('\'', "''")));
        }
        if let Some(t) = self.timestep {
            sql.push_str(&format!(" AND timestep = {t}"));
        }
        sql
    }

    /// How many row groups of the snapshot's points the box needs.
    pub async fn pruning(
        &self,
        snapshot: &crate::archive::Snapshot,
    ) -> Result<Pruning, QueryError> {
        let points = snapshot.table_files(crate::schema::tables::POINTS).await?;
        pruning(&points, self.site.as_deref(), self.timestep, &self.bbox)
    }

    /// The points inside the box, with the pruning figures.
    pub async fn points(
        &self,
        snapshot: &crate::archive::Snapshot,
    ) -> Result<(polars::prelude::DataFrame, Pruning), QueryError> {
        let pruning = self.pruning(snapshot).await?;
        Ok((super::sql(snapshot, &self.sql()).await?, pruning))
    }
}
