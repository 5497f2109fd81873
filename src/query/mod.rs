//! Query: polars SQL over a snapshot. Every table is registered under its name as a lazy scan
//! of exactly the Parquet files of its pinned Delta version, so projections and predicates
//! (row-group statistics, hive partitions) are pushed down into the scan.

pub mod bbox;
mod names;
pub mod prune;
pub mod summary;

use crate::archive::snapshot::TableFiles;
use crate::archive::{ArchiveError, Snapshot};
use polars::prelude::*;
use polars::sql::SQLContext;
use std::io::Write;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    #[error("query failed: {message}{hint}")]
    Sql { message: String, hint: String },
    #[error("table {table}: {message}")]
    Scan { table: String, message: String },
    #[error("{path}: {message}")]
    Output { path: String, message: String },
}

/// Output formats of `florarch query`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OutputFormat {
    Table,
    Csv,
    Json,
    Parquet,
}

/// The wide view of `sensor_readings`: one row per device, kind and time, one column per
/// sensor id with its value.
pub const WIDE_VIEW: &str = "sensor_readings_wide";

fn wide_view(readings: LazyFrame) -> PolarsResult<LazyFrame> {
    let ids = readings
        .clone()
        .select([col("sensor_id")])
        .unique(None, UniqueKeepStrategy::Any)
        .sort(["sensor_id"], Default::default())
        .collect()?;
    let ids: Vec<String> = ids
        .column("sensor_id")?
        .str()?
        .iter()
        .flatten()
        .map(String::from)
        .collect();
    let per_sensor: Vec<Expr> = ids
        .iter()
        .map(|id| {
            col("value")
                .filter(col("sensor_id").eq(lit(id.clone())))
                .first()
                .alias(id.as_str())
        })
        .collect();
    Ok(readings
        .group_by([col("device_id"), col("kind"), col("ts_ns")])
        .agg(per_sensor)
        .sort(["device_id", "kind", "ts_ns"], Default::default()))
}

/// The view of per-frame stem features: one row per plant and frame of `stem_tracks`.
pub const STEM_VIEW: &str = "stem_frames";

fn stem_view(tracks: LazyFrame) -> LazyFrame {
    let at = |flag: &str, c: &str, name: &str| {
        col(c).filter(col(flag).eq(lit(true))).first().alias(name)
    };
    tracks
        .group_by([col("plant"), col("frame")])
        .agg([
            col("point_index").count().alias("points"),
            col("arc_length_px").max().alias("length_px"),
            at("is_tip", "x_px", "tip_x_px"),
            at("is_tip", "y_px", "tip_y_px"),
            at("is_apex", "x_px", "apex_x_px"),
            at("is_apex", "y_px", "apex_y_px"),
            col("is_inflection")
                .cast(DataType::Int32)
                .sum()
                .alias("inflections"),
            col("curvature_per_px")
                .abs()
                .max()
                .alias("max_abs_curvature_per_px"),
            col("source_sha256").first(),
        ])
        .sort(["plant", "frame"], Default::default())
}

/// A table resolved to what polars needs to scan it.
pub type ScanPlan = TableFiles;

/// Tables of the snapshot that `sql` mentions (whole-word, case-insensitive), resolved to
/// their files. Resolving only those keeps a query from loading every table's log.
pub async fn plan(snapshot: &Snapshot, sql: &str) -> Result<Vec<ScanPlan>, QueryError> {
    let words: std::collections::HashSet<String> = sql
        .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .filter(|w| !w.is_empty())
        .map(|w| w.to_ascii_lowercase())
        .collect();
    let names: Vec<String> = snapshot
        .table_names()
        .filter(|n| {
            words.contains(*n)
                || (*n == crate::schema::tables::SENSOR_READINGS && words.contains(WIDE_VIEW))
                || (*n == crate::schema::tables::STEM_TRACKS && words.contains(STEM_VIEW))
        })
        .map(String::from)
        .collect();
    // The table a simple query reads alone is opened only where its WHERE can match.
    let bounded = prune::int_bounds(sql);
    let mut plans = Vec::new();
    for name in names {
        let bounds: Vec<(&str, i64, i64)> = match &bounded {
            Some((table, bounds)) if *table == name => bounds
                .iter()
                .map(|b| (b.column.as_str(), b.lo, b.hi))
                .collect(),
            _ => vec![],
        };
        plans.push(snapshot.table_files_within(&name, &bounds).await?);
    }
    Ok(plans)
}

fn polars_type(t: &arrow::datatypes::DataType) -> Option<DataType> {
    use arrow::datatypes::DataType as A;
    Some(match t {
        A::Utf8 | A::LargeUtf8 | A::Utf8View => DataType::String,
        A::Boolean => DataType::Boolean,
        A::Int8 => DataType::Int8,
        A::Int16 => DataType::Int16,
        A::Int32 => DataType::Int32,
        A::Int64 => DataType::Int64,
        A::Float32 => DataType::Float32,
        A::Float64 => DataType::Float64,
        A::Date32 => DataType::Date,
        A::Binary | A::LargeBinary | A::BinaryView => DataType::Binary,
        A::Decimal128(p, s) if *s >= 0 => DataType::Decimal(*p as usize, *s as usize),
        // The schema types (src/schema) map to the types above only.
        _ => return None,
    })
}

/// A lazy frame over one table's snapshot files (an empty frame for a table with no files).
pub fn lazy_table(plan: &ScanPlan) -> Result<LazyFrame, QueryError> {
    let scan_err = |e: PolarsError| QueryError::Scan {
        table: plan.table.clone(),
        message: e.to_string(),
    };
    let mut full = Schema::with_capacity(plan.columns.len());
    for (n, t) in &plan.columns {
        let dtype = polars_type(t).ok_or_else(|| QueryError::Scan {
            table: plan.table.clone(),
            message: format!("column {n} has type {t}, which florarch schemas do not use"),
        })?;
        full.insert(n.as_str().into(), dtype);
    }
    if plan.files.is_empty() {
        return Ok(DataFrame::empty_with_schema(&full).lazy());
    }
    let file_schema: Schema = full
        .iter_fields()
        .filter(|f| {
            !plan
                .partition_by
                .iter()
                .any(|p| p.as_str() == f.name().as_str())
        })
        .collect();
    let hive_schema: Schema = full
        .iter_fields()
        .filter(|f| {
            plan.partition_by
                .iter()
                .any(|p| p.as_str() == f.name().as_str())
        })
        .collect();
    let mut args = ScanArgsParquet {
        schema: Some(Arc::new(file_schema)),
        allow_missing_columns: true,
        glob: false,
        ..Default::default()
    };
    args.hive_options = if plan.partition_by.is_empty() {
        HiveOptions::new_disabled()
    } else {
        let mut h = HiveOptions::new_enabled();
        h.schema = Some(Arc::new(hive_schema));
        h
    };
    let paths: Vec<PlRefPath> = plan
        .files
        .iter()
        .map(|p| PlRefPath::new(p.to_string_lossy().as_ref()))
        .collect();
    let lf = LazyFrame::scan_parquet_files(paths.into_iter().collect(), args).map_err(scan_err)?;
    // Coordinates are decimals in the files (every engine reads metres); queries here see
    // them as the metres they are, in f64, as they did before schema version 3.
    let order: Vec<Expr> = plan
        .columns
        .iter()
        .map(|(n, t)| match t {
            arrow::datatypes::DataType::Decimal128(..) => col(n.as_str()).cast(DataType::Float64),
            _ => col(n.as_str()),
        })
        .collect();
    Ok(lf.select(order))
}

/// Runs `sql` over the planned tables.
pub fn execute(
    plans: &[ScanPlan],
    sql: &str,
    known_tables: &[String],
) -> Result<DataFrame, QueryError> {
    let mut ctx = SQLContext::new();
    for p in plans {
        let lf = lazy_table(p)?;
        if p.table == crate::schema::tables::SENSOR_READINGS
            && sql.to_ascii_lowercase().contains(WIDE_VIEW)
        {
            let wide = wide_view(lf.clone()).map_err(|e| QueryError::Scan {
                table: WIDE_VIEW.into(),
                message: e.to_string(),
            })?;
            ctx.register(WIDE_VIEW, wide);
        }
        if p.table == crate::schema::tables::STEM_TRACKS
            && sql.to_ascii_lowercase().contains(STEM_VIEW)
        {
            ctx.register(STEM_VIEW, stem_view(lf.clone()));
        }
        ctx.register(&p.table, lf);
    }
    let sql_err = |e: PolarsError| {
        let message = e.to_string();
        let hint = if message.contains("not found") || message.contains("relation") {
            format!(" (tables: {})", known_tables.join(", "))
        } else {
            String::new()
        };
        QueryError::Sql { message, hint }
    };
    ctx.execute(&names::name_outputs(sql))
        .and_then(|lf| lf.collect())
        .map_err(sql_err)
}

/// Writes a result: `table` for people, `csv` with a header row, `json` as one array of
/// objects, `parquet` (to `out`, or to stdout when it is not a terminal).
pub fn write_output(
    df: &mut DataFrame,
    format: OutputFormat,
    out: Option<&Path>,
) -> Result<(), QueryError> {
    let shown = out
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| "stdout".into());
    let out_err = |e: String| QueryError::Output {
        path: shown.clone(),
        message: e,
    };
    let mut sink: Box<dyn Write> = match out {
        Some(p) => Box::new(std::io::BufWriter::new(
            std::fs::File::create(p).map_err(|e| out_err(e.to_string()))?,
        )),
        None => Box::new(std::io::BufWriter::new(std::io::stdout().lock())),
    };
    match format {
        OutputFormat::Table => writeln!(sink, "{df}").map_err(|e| out_err(e.to_string()))?,
        OutputFormat::Csv => CsvWriter::new(&mut sink)
            .include_header(true)
            .finish(df)
            .map_err(|e| out_err(e.to_string()))?,
        OutputFormat::Json => {
            JsonWriter::new(&mut sink)
                .with_json_format(JsonFormat::Json)
                .finish(df)
                .map_err(|e| out_err(e.to_string()))?;
            writeln!(sink).map_err(|e| out_err(e.to_string()))?;
        }
        OutputFormat::Parquet => {
            if out.is_none() && std::io::IsTerminal::is_terminal(&std::io::stdout()) {
                return Err(out_err(
                    "refusing to write Parquet to a terminal; give --out FILE".into(),
                ));
            }
            ParquetWriter::new(&mut sink)
                .with_compression(ParquetCompression::Zstd(None))
                .finish(df)
                .map_err(|e| out_err(e.to_string()))?;
        }
    }
    sink.flush().map_err(|e| out_err(e.to_string()))
}

/// A worker thread that panicked, named by what it was doing.
#[derive(Debug, thiserror::Error)]
#[error("{0} panicked")]
pub struct Panicked(pub String);

impl From<Panicked> for ArchiveError {
    fn from(p: Panicked) -> Self {
        ArchiveError::Worker(p.to_string())
    }
}

/// Runs `f` — polars work, which drives an async runtime of its own — on a thread outside
/// the caller's runtime: its error as it is, a panic as [`Panicked`] naming `what`.
pub fn off_runtime<T: Send, E: Send + From<Panicked>>(
    what: &str,
    f: impl FnOnce() -> Result<T, E> + Send,
) -> Result<T, E> {
    match std::thread::scope(|s| s.spawn(f).join()) {
        Ok(done) => done,
        Err(_) => Err(Panicked(what.into()).into()),
    }
}

/// A column of a query's result as integers (cast, nulls kept): what models read rows into.
pub fn int_values(df: &DataFrame, name: &str) -> PolarsResult<Vec<Option<i64>>> {
    Ok(df
        .column(name)?
        .cast(&DataType::Int64)?
        .i64()?
        .iter()
        .collect())
}

/// A column of a query's result as strings (cast, nulls kept).
pub fn string_values(df: &DataFrame, name: &str) -> PolarsResult<Vec<Option<String>>> {
    Ok(df
        .column(name)?
        .cast(&DataType::String)?
        .str()?
        .iter()
        .map(|s| s.map(String::from))
        .collect())
}

/// A column of a query's result as floats (cast, nulls kept).
pub fn float_values(df: &DataFrame, name: &str) -> PolarsResult<Vec<Option<f64>>> {
    Ok(df
        .column(name)?
        .cast(&DataType::Float64)?
        .f64()?
        .iter()
        .collect())
}

/// Runs `sql` over `snapshot`: the tables it names resolved, the query run off the async
/// runtime (polars drives one of its own).
pub async fn sql(snapshot: &Snapshot, sql: &str) -> Result<DataFrame, QueryError> {
    let plans = plan(snapshot, sql).await?;
    let known: Vec<String> = snapshot.table_names().map(String::from).collect();
    let sql = sql.to_string();
    let found = std::thread::scope(|s| s.spawn(|| execute(&plans, &sql, &known)).join());
    found.unwrap_or_else(|_| {
        Err(QueryError::Sql {
            message: "the query panicked".into(),
            hint: String::new(),
        })
    })
}

/// A frame as plain text: a header and one line per row, columns padded to their widest
/// cell, numbers right-aligned (for summaries read in a terminal or a mail).
pub fn plain_table(df: &DataFrame) -> String {
    let names: Vec<String> = df
        .get_column_names()
        .iter()
        .map(|n| n.to_string())
        .collect();
    let numeric: Vec<bool> = df
        .columns()
        .iter()
        .map(|c| c.dtype().is_primitive_numeric())
        .collect();
    let mut cells: Vec<Vec<String>> = vec![names];
    for i in 0..df.height() {
        cells.push(
            df.columns()
                .iter()
                .map(|c| match c.get(i) {
                    Ok(AnyValue::Null) | Err(_) => "-".to_string(),
                    Ok(AnyValue::String(s)) => s.to_string(),
                    Ok(AnyValue::StringOwned(s)) => s.to_string(),
                    Ok(AnyValue::Float64(v)) => format_number(v),
                    Ok(AnyValue::Float32(v)) => format_number(v as f64),
                    Ok(v) => v.to_string(),
                })
                .collect(),
        );
    }
    let widths: Vec<usize> = (0..numeric.len())
        .map(|j| {
            cells
                .iter()
                .map(|r| r[j].chars().count())
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut out = String::new();
    for row in &cells {
        let line: Vec<String> = row
            .iter()
            .enumerate()
            .map(|(j, c)| {
                if numeric[j] {
                    format!("{c:>w$}", w = widths[j])
                } else {
                    format!("{c:<w$}", w = widths[j])
                }
            })
            .collect();
        out.push_str(line.join("  ").trim_end());
        out.push('\n');
    }
    out
}

/// A float with at most 4 decimals, trailing zeros dropped.
fn format_number(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.into()
    }
}

/// A frame as JSON rows (objects keyed by column).
pub fn to_json_rows(df: &DataFrame) -> Result<serde_json::Value, QueryError> {
    let mut buf = Vec::new();
    JsonWriter::new(&mut buf)
        .with_json_format(JsonFormat::Json)
        .finish(&mut df.clone())
        .map_err(|e| QueryError::Output {
            path: "json".into(),
            message: e.to_string(),
        })?;
    serde_json::from_slice(&buf).map_err(|e| QueryError::Output {
        path: "json".into(),
        message: e.to_string(),
    })
}
