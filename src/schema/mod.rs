//! Table schemas: one TOML file per table in `schemas/`, embedded in the binary.
//!
//! A schema is the contract between readers and the archive: readers build Arrow batches
//! that match it, and the archive checks every batch against it before writing. Adding a
//! nullable column is a new schema version that old data still satisfies (see
//! [`TableSchema::added_columns_since`]); anything else needs a migration of its own.

mod check;
pub mod metres;
pub mod tables;

pub use check::check_batch;

use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, OnceLock};

/// Errors in schema files or in batches checked against a schema.
#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    #[error("schema file {file}: {message}")]
    Invalid { file: String, message: String },
    #[error("unknown table '{0}' (known tables: {1})")]
    UnknownTable(String, String),
    #[error("table {table}: column '{column}': {message}")]
    Mismatch {
        table: String,
        column: String,
        message: String,
    },
}

/// The column types a schema may use; each maps to one Arrow and one Delta type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ColumnType {
    String,
    Boolean,
    Int8,
    Int16,
    Int32,
    Int64,
    Float32,
    Float64,
    /// Calendar date (Arrow Date32, Delta date).
    Date,
    Binary,
    /// A length in metres to 0.1 mm, as every engine reads it: Parquet DECIMAL(18,4) on
    /// INT64 (Arrow Decimal128(18, 4), Delta decimal(18,4)); see [`metres`].
    #[serde(rename = "decimal(18,4)")]
    Decimal18x4,
}

impl ColumnType {
    pub fn arrow(self) -> DataType {
        match self {
            ColumnType::String => DataType::Utf8,
            ColumnType::Boolean => DataType::Boolean,
            ColumnType::Int8 => DataType::Int8,
            ColumnType::Int16 => DataType::Int16,
            ColumnType::Int32 => DataType::Int32,
            ColumnType::Int64 => DataType::Int64,
            ColumnType::Float32 => DataType::Float32,
            ColumnType::Float64 => DataType::Float64,
            ColumnType::Date => DataType::Date32,
            ColumnType::Binary => DataType::Binary,
            ColumnType::Decimal18x4 => DataType::Decimal128(metres::PRECISION, metres::SCALE),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ColumnType::String => "string",
            ColumnType::Boolean => "boolean",
            ColumnType::Int8 => "int8",
            ColumnType::Int16 => "int16",
            ColumnType::Int32 => "int32",
            ColumnType::Int64 => "int64",
            ColumnType::Float32 => "float32",
            ColumnType::Float64 => "float64",
            ColumnType::Date => "date",
            ColumnType::Binary => "binary",
            ColumnType::Decimal18x4 => "decimal(18,4)",
        }
    }
}

/// One column: name, type, nullability, unit (UCUM, "1" dimensionless, "-" not a quantity).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColumnSpec {
    pub name: String,
    #[serde(rename = "type")]
    pub ty: ColumnType,
    #[serde(default)]
    pub nullable: bool,
    pub unit: String,
    pub description: String,
}

/// One table: its name, schema version, columns and partition columns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableSchema {
    pub name: String,
    pub version: u32,
    pub description: String,
    #[serde(default)]
    pub partition_by: Vec<String>,
    /// Recomputed from other tables: a schema version that is not only additive replaces the
    /// table's columns (older archive versions keep theirs) instead of needing a migration.
    #[serde(default)]
    pub derived: bool,
    /// The columns whose min/max a data file's Delta statistics hold (all when absent). A
    /// table that gains a file a night keeps every file's statistics in its log: those of a
    /// few columns that queries bound are all it needs (`delta.dataSkippingStatsColumns`).
    #[serde(default)]
    pub stats_columns: Option<Vec<String>>,
    #[serde(rename = "column")]
    pub columns: Vec<ColumnSpec>,
}

impl TableSchema {
    /// Parses and validates one schema file's text.
    pub fn from_toml(file: &str, text: &str) -> Result<Self, SchemaError> {
        let invalid = |message: String| SchemaError::Invalid {
            file: file.to_string(),
            message,
        };
        let schema: TableSchema = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        if schema.version == 0 {
            return Err(invalid("version must be 1 or more".into()));
        }
        let mut seen = std::collections::HashSet::new();
        for c in &schema.columns {
            if !seen.insert(c.name.as_str()) {
                return Err(invalid(format!("column '{}' appears twice", c.name)));
            }
            if c.unit.trim().is_empty() || c.description.trim().is_empty() {
                return Err(invalid(format!(
                    "column '{}' needs a unit and a description",
                    c.name
                )));
            }
        }
        for c in schema.stats_columns.iter().flatten() {
            if schema.column(c).is_none() || schema.partition_by.contains(c) {
                return Err(invalid(format!(
                    "statistics column '{c}' is not a data column"
                )));
            }
        }
        for p in &schema.partition_by {
            let col = schema
                .column(p)
                .ok_or_else(|| invalid(format!("partition column '{p}' is not a column")))?;
            if col.nullable
                || matches!(
                    col.ty,
                    ColumnType::Binary
                        | ColumnType::Float32
                        | ColumnType::Float64
                        | ColumnType::Decimal18x4
                )
            {
                return Err(invalid(format!(
                    "partition column '{p}' must be a non-nullable string, integer, boolean or date"
                )));
            }
        }
        Ok(schema)
    }

    pub fn column(&self, name: &str) -> Option<&ColumnSpec> {
        self.columns.iter().find(|c| c.name == name)
    }

    /// The Arrow schema a batch for this table must have (column order as in the file).
    /// Each field carries its description as Delta's `comment` and its unit.
    pub fn arrow_schema(&self) -> SchemaRef {
        let fields: Vec<Field> = self
            .columns
            .iter()
            .map(|c| {
                Field::new(&c.name, c.ty.arrow(), c.nullable).with_metadata(HashMap::from([
                    ("comment".to_string(), c.description.clone()),
                    ("unit".to_string(), c.unit.clone()),
                ]))
            })
            .collect();
        Arc::new(Schema::new(fields))
    }

    /// Columns of `older` whose type `self` changed in a way florarch migrates by rewriting
    /// the table's files (float64 metres to decimal(18,4): `points` version 3).
    pub fn migrated_columns_since(&self, older: &[(String, DataType)]) -> Vec<String> {
        older
            .iter()
            .filter(|(name, ty)| {
                self.column(name)
                    .is_some_and(|c| c.ty == ColumnType::Decimal18x4 && *ty == DataType::Float64)
            })
            .map(|(name, _)| name.clone())
            .collect()
    }

    /// Columns of `self` missing from `older`, if the change from `older` to `self` only adds
    /// nullable columns; an error naming the first column that changed otherwise.
    pub fn added_columns_since(
        &self,
        older_names: &[(String, DataType)],
    ) -> Result<Vec<ColumnSpec>, SchemaError> {
        let migrated = self.migrated_columns_since(older_names);
        for (name, ty) in older_names {
            match self.column(name) {
                Some(_) if migrated.contains(name) => {}
                None => {
                    return Err(self.mismatch(name, "column was removed: needs a migration".into()))
                }
                Some(c) if &c.ty.arrow() != ty => {
                    return Err(self.mismatch(
                        name,
                        format!(
                            "type changed from {ty} to {}: needs a migration",
                            c.ty.name()
                        ),
                    ))
                }
                _ => {}
            }
        }
        let mut added = Vec::new();
        for c in &self.columns {
            if !older_names.iter().any(|(n, _)| n == &c.name) {
                if !c.nullable {
                    return Err(self.mismatch(
                        &c.name,
                        "an added column must be nullable (old files do not have it)".into(),
                    ));
                }
                added.push(c.clone());
            }
        }
        Ok(added)
    }

    pub(crate) fn mismatch(&self, column: &str, message: String) -> SchemaError {
        SchemaError::Mismatch {
            table: self.name.clone(),
            column: column.to_string(),
            message,
        }
    }
}

/// A set of table schemas, keyed by table name.
#[derive(Debug, Clone)]
pub struct SchemaSet {
    tables: BTreeMap<String, TableSchema>,
}

/// The schema files compiled into the binary: (file name, text).
const EMBEDDED: &[(&str, &str)] = &[
    ("sources.toml", include_str!("../../schemas/sources.toml")),
    ("runs.toml", include_str!("../../schemas/runs.toml")),
    (
        "quarantine.toml",
        include_str!("../../schemas/quarantine.toml"),
    ),
    ("scans.toml", include_str!("../../schemas/scans.toml")),
    ("points.toml", include_str!("../../schemas/points.toml")),
    (
        "scan_images.toml",
        include_str!("../../schemas/scan_images.toml"),
    ),
    (
        "sensor_readings.toml",
        include_str!("../../schemas/sensor_readings.toml"),
    ),
    (
        "sensor_rollups.toml",
        include_str!("../../schemas/sensor_rollups.toml"),
    ),
    (
        "marker_frames.toml",
        include_str!("../../schemas/marker_frames.toml"),
    ),
    (
        "marker_points.toml",
        include_str!("../../schemas/marker_points.toml"),
    ),
    (
        "stem_tracks.toml",
        include_str!("../../schemas/stem_tracks.toml"),
    ),
    (
        "growth_metrics.toml",
        include_str!("../../schemas/growth_metrics.toml"),
    ),
    (
        "height_maps.toml",
        include_str!("../../schemas/height_maps.toml"),
    ),
    (
        "growth_change.toml",
        include_str!("../../schemas/growth_change.toml"),
    ),
    (
        "skeletons.toml",
        include_str!("../../schemas/skeletons.toml"),
    ),
    ("shoots.toml", include_str!("../../schemas/shoots.toml")),
    (
        "growth_placements.toml",
        include_str!("../../schemas/growth_placements.toml"),
    ),
    (
        "calibration_runs.toml",
        include_str!("../../schemas/calibration_runs.toml"),
    ),
    (
        "formation_runs.toml",
        include_str!("../../schemas/formation_runs.toml"),
    ),
    ("presence.toml", include_str!("../../schemas/presence.toml")),
    (
        "growth_events.toml",
        include_str!("../../schemas/growth_events.toml"),
    ),
    (
        "occupancy.toml",
        include_str!("../../schemas/occupancy.toml"),
    ),
];

impl SchemaSet {
    /// The schemas embedded in this binary. They are validated by a unit test, so a broken
    /// schema file fails the build's tests rather than a user's run.
    pub fn embedded() -> &'static SchemaSet {
        static SET: OnceLock<SchemaSet> = OnceLock::new();
        SET.get_or_init(|| {
            SchemaSet::from_texts(EMBEDDED.iter().map(|(f, t)| (f.to_string(), t.to_string())))
                .expect("embedded schemas are validated by the schema tests")
        })
    }

    /// Builds a set from (file name, TOML text) pairs; the file stem must equal the table name.
    pub fn from_texts(
        files: impl IntoIterator<Item = (String, String)>,
    ) -> Result<SchemaSet, SchemaError> {
        let mut tables = BTreeMap::new();
        for (file, text) in files {
            let schema = TableSchema::from_toml(&file, &text)?;
            let stem = file.trim_end_matches(".toml");
            if stem != schema.name {
                return Err(SchemaError::Invalid {
                    file,
                    message: format!("table name '{}' differs from the file name", schema.name),
                });
            }
            tables.insert(schema.name.clone(), schema);
        }
        Ok(SchemaSet { tables })
    }

    pub fn get(&self, table: &str) -> Result<&TableSchema, SchemaError> {
        self.tables.get(table).ok_or_else(|| {
            SchemaError::UnknownTable(
                table.to_string(),
                self.names().collect::<Vec<_>>().join(", "),
            )
        })
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tables.keys().map(|s| s.as_str())
    }

    pub fn iter(&self) -> impl Iterator<Item = &TableSchema> {
        self.tables.values()
    }

    /// Replaces or adds one table's schema (used to evolve schemas in tests and migrations).
    pub fn with_table(mut self, schema: TableSchema) -> SchemaSet {
        self.tables.insert(schema.name.clone(), schema);
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_file_is_embedded_and_valid() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas");
        let mut on_disk: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".toml"))
            .collect();
        on_disk.sort();
        let mut embedded: Vec<String> = EMBEDDED.iter().map(|(f, _)| f.to_string()).collect();
        embedded.sort();
        assert_eq!(on_disk, embedded, "schemas/ and the EMBEDDED list differ");
        let set = SchemaSet::embedded();
        assert_eq!(set.names().count(), EMBEDDED.len());
        for t in set.iter() {
            assert!(t.arrow_schema().fields().len() == t.columns.len());
        }
    }

    #[test]
    fn rejects_bad_schema_files() {
        let base = "name='t'\nversion=1\ndescription='d'\n";
        let col = |n: &str, extra: &str| {
            format!("[[column]]\nname='{n}'\ntype='int64'\nunit='1'\ndescription='x'\n{extra}\n")
        };
        let dup = format!("{base}{}{}", col("a", ""), col("a", ""));
        assert!(TableSchema::from_toml("t.toml", &dup)
            .unwrap_err()
            .to_string()
            .contains("twice"));
        let part = format!("{base}partition_by=['b']\n{}", col("a", ""));
        assert!(TableSchema::from_toml("t.toml", &part).is_err());
        let unknown = format!("{base}{}", col("a", "colour='red'"));
        let err = TableSchema::from_toml("t.toml", &unknown)
            .unwrap_err()
            .to_string();
        assert!(err.contains("t.toml") && err.contains("colour"), "{err}");
        let nullable_part = format!("{base}partition_by=['a']\n{}", col("a", "nullable=true"));
        assert!(TableSchema::from_toml("t.toml", &nullable_part).is_err());
    }

    #[test]
    fn added_columns_must_be_nullable() {
        let set = SchemaSet::embedded();
        let runs = set.get("runs").unwrap().clone();
        let old: Vec<(String, DataType)> = runs
            .columns
            .iter()
            .filter(|c| c.name != "host")
            .map(|c| (c.name.clone(), c.ty.arrow()))
            .collect();
        let added = runs.added_columns_since(&old).unwrap();
        assert_eq!(added.len(), 1);
        assert_eq!(added[0].name, "host");
        let old_all: Vec<(String, DataType)> = runs
            .columns
            .iter()
            .filter(|c| c.name != "command")
            .map(|c| (c.name.clone(), c.ty.arrow()))
            .collect();
        let err = runs.added_columns_since(&old_all).unwrap_err().to_string();
        assert!(err.contains("command") && err.contains("nullable"), "{err}");
        let mut changed = old.clone();
        changed[0].1 = DataType::Int32;
        assert!(runs
            .added_columns_since(&changed)
            .unwrap_err()
            .to_string()
            .contains("type changed"));
    }
}
