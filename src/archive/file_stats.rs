//! The Delta statistics of a data file written here (min, max and null count per column, as
//! engines that skip by file statistics read them), from its Parquet footer: of every
//! column, or of the table's statistics columns (`stats_columns` in its schema).

use parquet::file::metadata::RowGroupMetaData;
use parquet::file::statistics::Statistics;

/// Delta file statistics from the row-group statistics of a Parquet footer.
pub(super) fn stats_json(
    row_groups: &[RowGroupMetaData],
    rows: u64,
    columns: Option<&[String]>,
) -> String {
    use serde_json::{json, Map, Value};
    let (mut mins, mut maxs, mut nulls) = (Map::new(), Map::new(), Map::new());
    let Some(first) = row_groups.first() else {
        return json!({"numRecords": rows}).to_string();
    };
    let schema = first.schema_descr();
    for c in 0..schema.num_columns() {
        let name = schema.column(c).name().to_string();
        if columns.is_some_and(|only| !only.contains(&name)) {
            continue;
        }
        let is_date = matches!(
            schema.column(c).logical_type_ref(),
            Some(parquet::basic::LogicalType::Date)
        );
        // Delta writes a decimal's statistics as its number (metres for coordinates).
        let scale = match schema.column(c).logical_type_ref() {
            Some(parquet::basic::LogicalType::Decimal(d)) => Some(d.scale),
            _ => None,
        };
        let decimal = |v: i64| {
            json!(crate::schema::metres::decimal_value(
                v as i128,
                scale.unwrap_or_default()
            ))
        };
        let (mut lo, mut hi, mut null_count, mut complete) =
            (None::<Value>, None::<Value>, 0u64, true);
        for rg in row_groups {
            let Some(s) = rg.column(c).statistics() else {
                complete = false;
                continue;
            };
            null_count += s.null_count_opt().unwrap_or(0);
            let (a, b) = match s {
                // Delta writes a date's statistics as its ISO day, not Parquet's day number.
                Statistics::Int32(s) if is_date => (
                    s.min_opt().and_then(|&v| iso_day(v)),
                    s.max_opt().and_then(|&v| iso_day(v)),
                ),
                Statistics::Int32(s) => {
                    (s.min_opt().map(|v| json!(v)), s.max_opt().map(|v| json!(v)))
                }
                Statistics::Int64(s) if scale.is_some() => (
                    s.min_opt().map(|&v| decimal(v)),
                    s.max_opt().map(|&v| decimal(v)),
                ),
                Statistics::Int64(s) => {
                    (s.min_opt().map(|v| json!(v)), s.max_opt().map(|v| json!(v)))
                }
                Statistics::Float(s) => {
                    (s.min_opt().map(|v| json!(v)), s.max_opt().map(|v| json!(v)))
                }
                Statistics::Double(s) => {
                    (s.min_opt().map(|v| json!(v)), s.max_opt().map(|v| json!(v)))
                }
                Statistics::ByteArray(s) => (
                    s.min_opt().and_then(|v| v.as_utf8().ok()).map(|v| json!(v)),
                    s.max_opt().and_then(|v| v.as_utf8().ok()).map(|v| json!(v)),
                ),
                _ => (None, None),
            };
            let cmp = |x: &Value, y: &Value| match (x.as_f64(), y.as_f64(), x.as_str(), y.as_str())
            {
                (Some(x), Some(y), _, _) => x.partial_cmp(&y),
                (_, _, Some(x), Some(y)) => Some(x.cmp(y)),
                _ => None,
            };
            match (a, b) {
                (Some(a), Some(b)) => {
                    if lo
                        .as_ref()
                        .is_none_or(|l| cmp(&a, l) == Some(std::cmp::Ordering::Less))
                    {
                        lo = Some(a);
                    }
                    if hi
                        .as_ref()
                        .is_none_or(|h| cmp(&b, h) == Some(std::cmp::Ordering::Greater))
                    {
                        hi = Some(b);
                    }
                }
                // A row group of nulls only has no min/max; the others still bound the file.
                _ if s.null_count_opt() == Some(rg.num_rows() as u64) => {}
                _ => complete = false,
            }
        }
        if complete {
            if let (Some(lo), Some(hi)) = (lo, hi) {
                mins.insert(name.clone(), lo);
                maxs.insert(name.clone(), hi);
            }
        }
        nulls.insert(name, json!(null_count));
    }
    json!({"numRecords": rows, "minValues": mins, "maxValues": maxs, "nullCount": nulls})
        .to_string()
}

/// A Parquet date (days since 1970-01-01) as Delta's statistics write it.
fn iso_day(days: i32) -> Option<serde_json::Value> {
    chrono::DateTime::from_timestamp(days as i64 * 86_400, 0)
        .map(|t| serde_json::json!(t.format("%Y-%m-%d").to_string()))
}
