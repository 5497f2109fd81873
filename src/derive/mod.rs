//! Derived products: computed from tables of the archive as one transaction sees them, and
//! written back through the same transaction, each row naming the archive version it read.
//!
//! A derivation is recomputed whole and replaces its tables' content (earlier archive
//! versions keep theirs). Its computation is pure (a polars frame in, frames out); this
//! module only feeds it the files and writes its results.

pub mod growth;
pub mod occupancy;
pub mod rollups;

use crate::archive::{ArchiveError, Txn};

/// Errors of a derivation: the archive's, or a derivation that cannot run as asked.
#[derive(Debug, thiserror::Error)]
pub enum DeriveError {
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    #[error(transparent)]
    Schema(#[from] crate::schema::SchemaError),
    #[error("{derivation}: {source}")]
    Params {
        derivation: &'static str,
        #[source]
        source: occupancy::ParamError,
    },
    #[error(transparent)]
    Growth(#[from] growth::GrowthError),
    /// A table the derivation reads could not be read.
    #[error("{derivation}: {message}")]
    Read {
        derivation: &'static str,
        message: String,
    },
    /// The archive holds no version of the table the derivation reads.
    #[error("{derivation} needs an archive version of {table} to read")]
    NothingToRead {
        derivation: &'static str,
        table: &'static str,
    },
}

pub type Result<T, E = DeriveError> = std::result::Result<T, E>;
use crate::query;
use serde::Serialize;

pub use occupancy::OccupancyParams;

/// A derivation a pipeline can run after its ingest, with its parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum Derivation {
    Occupancy(OccupancyParams),
    Growth(growth::GrowthParams),
    /// Hourly and daily sensor rollups, recomputed where new files touch them.
    Rollups,
}

impl Derivation {
    pub fn name(&self) -> &'static str {
        match self {
            Derivation::Occupancy(_) => "occupancy",
            Derivation::Growth(_) => "growth",
            Derivation::Rollups => "rollups",
        }
    }

    /// The tables whose change makes the derivation stale.
    pub fn inputs(&self) -> &'static [&'static str] {
        match self {
            Derivation::Occupancy(_) => &[crate::schema::tables::SENSOR_READINGS],
            Derivation::Growth(_) => &[crate::schema::tables::POINTS, crate::schema::tables::SCANS],
            Derivation::Rollups => &[crate::schema::tables::SENSOR_READINGS],
        }
    }

    pub async fn run(&self, txn: &mut Txn<'_>) -> Result<DeriveReport> {
        match self {
            Derivation::Occupancy(p) => run_occupancy(txn, p).await,
            Derivation::Growth(p) => growth::run_growth(txn, p).await,
            Derivation::Rollups => rollups::run_rollups(txn).await,
        }
    }
}

/// What a derivation wrote.
#[derive(Debug, Clone, Serialize)]
pub struct DeriveReport {
    pub derivation: String,
    pub archive_version_read: u64,
    /// Rows written per table (each table's whole new content).
    pub rows: std::collections::BTreeMap<String, u64>,
    pub seconds: f64,
    /// Growth: timesteps recomputed and kept as derived before.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timesteps_computed: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timesteps_kept: Option<usize>,
    /// Rollups: hour and day buckets recomputed (the others kept).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub buckets_computed: Option<usize>,
}

impl DeriveReport {
    /// "table: N rows, ..." for people.
    pub fn rows_text(&self) -> String {
        self.rows
            .iter()
            .map(|(t, n)| format!("{t}: {n} rows"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl From<crate::query::Panicked> for DeriveError {
    fn from(p: crate::query::Panicked) -> Self {
        DeriveError::Archive(p.into())
    }
}

/// Presence and occupancy from the ultrasonic readings (see [`occupancy`]).
pub async fn run_occupancy(txn: &mut Txn<'_>, p: &OccupancyParams) -> Result<DeriveReport> {
    let start = std::time::Instant::now();
    p.check().map_err(|source| DeriveError::Params {
        derivation: "occupancy",
        source,
    })?;
    txn.flush_tables().await?;
    let version_read = txn
        .version_read(crate::schema::tables::SENSOR_READINGS)
        .ok_or(DeriveError::NothingToRead {
            derivation: "occupancy",
            table: crate::schema::tables::SENSOR_READINGS,
        })?;
    let input = txn
        .scan_plan(crate::schema::tables::SENSOR_READINGS)
        .await?;
    let presence_schema = txn
        .schemas()
        .get(crate::schema::tables::PRESENCE)?
        .arrow_schema();
    let occupancy_schema = txn
        .schemas()
        .get(crate::schema::tables::OCCUPANCY)?
        .arrow_schema();
    let params = p.clone();
    let read = |e: &dyn std::fmt::Display| DeriveError::Read {
        derivation: "occupancy",
        message: e.to_string(),
    };
    let (presence, occupancy) = query::off_runtime("occupancy", || {
        let lf = query::lazy_table(&input).map_err(|e| read(&e))?;
        let (presence, occupancy) = occupancy::compute(lf, &params).map_err(|e| read(&e))?;
        let pb = occupancy::presence_batches(&presence, presence_schema, &params, version_read)
            .map_err(|e| read(&e))?;
        let ob = occupancy::occupancy_batches(&occupancy, occupancy_schema, &params, version_read)
            .map_err(|e| read(&e))?;
        Ok::<_, DeriveError>((pb, ob))
    })?;
    let mut rows = std::collections::BTreeMap::new();
    rows.insert(
        crate::schema::tables::PRESENCE.to_string(),
        txn.replace(crate::schema::tables::PRESENCE, presence)
            .await?,
    );
    rows.insert(
        crate::schema::tables::OCCUPANCY.to_string(),
        txn.replace(crate::schema::tables::OCCUPANCY, occupancy)
            .await?,
    );
    Ok(DeriveReport {
        derivation: "occupancy".into(),
        archive_version_read: version_read,
        rows,
        seconds: start.elapsed().as_secs_f64(),
        timesteps_computed: None,
        timesteps_kept: None,
        buckets_computed: None,
    })
}

/// Runs `d` over the newest archive version and commits its outputs: the report and the
/// archive version written (the version read when it wrote nothing).
pub async fn derive(
    archive: &crate::archive::Archive,
    d: &Derivation,
    opts: crate::archive::TxnOptions,
) -> Result<(DeriveReport, u64)> {
    let mut txn = Txn::begin(archive, opts).await?;
    let report = d.run(&mut txn).await?;
    // Nothing stale (growth kept every row): no new version.
    if !txn.has_table_writes() {
        return Ok((report, txn.parent().unwrap_or(0)));
    }
    let entry = txn.commit().await?;
    Ok((report, entry.version))
}
