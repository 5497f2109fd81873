//! Coordinates stored as decimals: a length in metres to 0.1 mm (Parquet DECIMAL(18,4) on
//! INT64), so that Spark, DuckDB, polars and Trino read metres with no convention to apply,
//! while the file holds integers that delta-encode to a byte or so per coordinate.
//!
//! Why 0.1 mm for every source: a Delta column has one type, so the quantum is the table's,
//! not a file's. A terrestrial scanner's ranging noise is about a millimetre and LAS writers
//! use 1 mm or finer; 0.1 mm is below both, and a source with a coarser quantum (LAS at
//! 1 mm) is stored exactly (its offset a multiple of 0.1 mm, no pose). Why 64-bit storage:
//! a georeferenced LAS (UTM eastings of 600 km) does not fit 32 bits at 0.1 mm, and
//! DELTA_BINARY_PACKED stores the differences of neighbouring points, whose bit width is
//! the same at either width (measured: the same bytes per point).

use arrow::array::{Array, ArrayRef, Decimal128Array, Decimal64Array, Float64Array};
use arrow::datatypes::DataType;
use std::sync::Arc;

/// Decimal digits of a coordinate (Parquet INT64 storage holds up to 18).
pub const PRECISION: u8 = 18;
/// Digits after the point: 4, a quantum of 0.1 mm.
pub const SCALE: i8 = 4;
/// Units of the stored integer per metre.
const UNITS_PER_M: f64 = 10_000.0;
/// The largest coordinate a column holds: ±(10^14 - 10^-4) m, far beyond any site.
const MAX_UNITS: f64 = 999_999_999_999_999_999.0;

/// The largest error of a stored coordinate: half the quantum, 0.05 mm (see [`max_error_m`]).
pub const MAX_ERROR_M: f64 = 0.5 / UNITS_PER_M;

/// The largest difference between a coordinate of `m` metres and its stored value: half the
/// quantum, plus the last bits of a double of that size (a value a hair from a tie is
/// rounded by its double, which may be the tie itself).
pub fn max_error_m(m: f64) -> f64 {
    MAX_ERROR_M + 4.0 * f64::EPSILON * m.abs().max(1.0)
}

/// The Arrow type a `points` data file holds coordinates in: Decimal64, the Parquet INT64
/// it is written as (the table's type is Decimal128(18, 4), what readers get back).
pub fn file_type() -> DataType {
    DataType::Decimal64(PRECISION, SCALE)
}

/// The stored integer of `m` metres: the nearest multiple of 0.1 mm (ties away from zero,
/// as `f64::round`, without its libm call in the loop of every point); None for a value that
/// is not finite or beyond the column's range.
#[inline]
pub fn units(m: f64) -> Option<i64> {
    let t = m * UNITS_PER_M;
    // Also false for NaN.
    if !(t.abs() <= MAX_UNITS) {
        return None;
    }
    let whole = t as i64;
    let frac = t - whole as f64;
    Some(whole + (frac >= 0.5) as i64 - (frac <= -0.5) as i64)
}

/// Metres of a stored integer: the double nearest to the decimal (one correctly rounded
/// division of two exact doubles).
#[inline]
pub fn of_units(u: i64) -> f64 {
    u as f64 / UNITS_PER_M
}

/// The value of a decimal's integer `u` with `scale` digits after the point (as
/// [`of_units`], for a decimal of any scale).
#[inline]
pub fn decimal_value(u: i128, scale: i32) -> f64 {
    if scale >= 0 {
        u as f64 / 10f64.powi(scale)
    } else {
        u as f64 * 10f64.powi(-scale)
    }
}

/// The stored integers of `values` (m); an error names the first value it cannot hold.
fn all_units(values: &[f64]) -> Result<Vec<i64>, arrow::error::ArrowError> {
    let mut out = Vec::with_capacity(values.len());
    for (row, &m) in values.iter().enumerate() {
        out.push(units(m).ok_or_else(|| {
            arrow::error::ArrowError::InvalidArgumentError(format!(
                "coordinate {m} m at row {row} is not a finite length within ±10^14 m"
            ))
        })?);
    }
    Ok(out)
}

/// The file column ([`file_type`]) of `values` in metres.
pub fn to_file_decimal(values: &[f64]) -> Result<ArrayRef, arrow::error::ArrowError> {
    Ok(Arc::new(
        Decimal64Array::from(all_units(values)?).with_precision_and_scale(PRECISION, SCALE)?,
    ))
}

/// The table's decimal column of `values` in metres.
pub fn to_decimal(values: &[f64]) -> Result<ArrayRef, arrow::error::ArrowError> {
    let units = all_units(values)?;
    Ok(Arc::new(
        Decimal128Array::from_iter_values(units.into_iter().map(i128::from))
            .with_precision_and_scale(PRECISION, SCALE)?,
    ))
}

/// A Float64 column of metres as the table's decimal column (the migration of schema version
/// 2's coordinates); nulls stay null.
pub fn decimal_of_float(a: &Float64Array) -> Result<ArrayRef, arrow::error::ArrowError> {
    if a.null_count() == 0 {
        return to_decimal(a.values());
    }
    let values = a.iter().map(|v| v.unwrap_or(0.0)).collect::<Vec<_>>();
    let d = to_decimal(&values)?;
    let d = d
        .as_any()
        .downcast_ref::<Decimal128Array>()
        .expect("decimal");
    Ok(Arc::new(
        Decimal128Array::new(d.values().clone(), a.nulls().cloned())
            .with_precision_and_scale(PRECISION, SCALE)?,
    ))
}

/// The values of a coordinate column in metres, whichever way its file stores them: the
/// decimal of schema version 3 or the Float64 of earlier versions (old archive versions keep
/// reading their files). Nulls read as NaN.
pub fn values_m(a: &dyn Array) -> Result<Vec<f64>, arrow::error::ArrowError> {
    let c = Column::of(a)?;
    Ok((0..a.len())
        .map(|i| if a.is_null(i) { f64::NAN } else { c.value(i) })
        .collect())
}

/// A coordinate column read as metres in place, whichever way its file stores it (see
/// [`values_m`]); for loops that read three axes row by row.
pub enum Column<'a> {
    Float(&'a Float64Array),
    /// Values and the divisor of their scale (10^scale).
    Decimal(&'a Decimal128Array, f64),
    Decimal64(&'a Decimal64Array, f64),
}

impl<'a> Column<'a> {
    /// The column `a` as metres; an error for a type that is not a coordinate's.
    pub fn of(a: &'a dyn Array) -> Result<Column<'a>, arrow::error::ArrowError> {
        let any = a.as_any();
        let per = |s: &i8| 10f64.powi(*s as i32);
        match a.data_type() {
            DataType::Float64 => any.downcast_ref().map(Column::Float),
            DataType::Decimal128(p, s) if *p <= PRECISION && *s >= 0 => {
                any.downcast_ref().map(|d| Column::Decimal(d, per(s)))
            }
            DataType::Decimal64(_, s) if *s >= 0 => {
                any.downcast_ref().map(|d| Column::Decimal64(d, per(s)))
            }
            _ => None,
        }
        .ok_or_else(|| {
            arrow::error::ArrowError::CastError(format!(
                "a coordinate column of type {}: expected decimal(18,4) or float64",
                a.data_type()
            ))
        })
    }

    /// Row `i` in metres (whatever its validity): the double nearest the decimal, as
    /// [`decimal_value`] (an integer of at most 18 digits converts to i64, then exactly
    /// enough to f64 for one correctly rounded division; i128 to f64 is a slow routine).
    #[inline]
    pub fn value(&self, i: usize) -> f64 {
        match self {
            Column::Float(f) => f.value(i),
            Column::Decimal(d, per) => d.value(i) as i64 as f64 / per,
            Column::Decimal64(d, per) => d.value(i) as f64 / per,
        }
    }

    pub fn null_count(&self) -> usize {
        match self {
            Column::Float(f) => f.null_count(),
            Column::Decimal(d, _) => d.null_count(),
            Column::Decimal64(d, _) => d.null_count(),
        }
    }
}

/// A decimal of up to 18 digits as Decimal64, the INT64 it is stored as (None for any other
/// type): given to a reader as its schema, it skips widening every coordinate to 16 bytes.
pub fn narrow_decimal(t: &DataType) -> Option<DataType> {
    match t {
        DataType::Decimal128(p, s) if *p <= PRECISION => Some(DataType::Decimal64(*p, *s)),
        _ => None,
    }
}

/// The min and max (m) a coordinate column chunk's statistics give: decimals (schema
/// version 3) or doubles (earlier); None without both.
pub fn chunk_range(chunk: &parquet::file::metadata::ColumnChunkMetaData) -> Option<(f64, f64)> {
    use parquet::file::statistics::Statistics;
    match (chunk.statistics()?, chunk.column_descr().logical_type_ref()) {
        (Statistics::Double(s), _) => Some((*s.min_opt()?, *s.max_opt()?)),
        (Statistics::Int64(s), Some(parquet::basic::LogicalType::Decimal(d))) => Some((
            decimal_value(*s.min_opt()? as i128, d.scale),
            decimal_value(*s.max_opt()? as i128, d.scale),
        )),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coordinates_round_to_the_nearest_tenth_of_a_millimetre_and_read_back_as_metres() {
        let m = [
            0.0,
            0.12,
            -0.119998,
            635616.31,
            1.23456,
            -1.23455,
            4_999_999.99995,
        ];
        let d = to_decimal(&m).unwrap();
        assert_eq!(d.data_type(), &DataType::Decimal128(18, 4));
        let back = values_m(d.as_ref()).unwrap();
        for (a, b) in m.iter().zip(&back) {
            assert!((a - b).abs() <= max_error_m(*a), "{a} -> {b}");
        }
        // Exact where the value is a multiple of the quantum: the double nearest the decimal.
        assert_eq!(back[1], 0.12);
        assert_eq!(back[3], 635616.31);
        assert_eq!(back[2], -0.12);
        assert!(to_decimal(&[f64::NAN])
            .unwrap_err()
            .to_string()
            .contains("row 0"));
        assert_eq!(units(2.5e-4), Some(3));
        assert_eq!(units(-2.5e-4), Some(-3));
        assert_eq!(units(-0.00014999), Some(-1));
        let file = to_file_decimal(&m).unwrap();
        assert_eq!(file.data_type(), &file_type());
        assert_eq!(values_m(file.as_ref()).unwrap(), back);
        assert!(to_decimal(&[0.0, 1e15])
            .unwrap_err()
            .to_string()
            .contains("row 1"));
    }

    #[test]
    fn old_float_columns_read_as_they_are_and_convert_exactly_as_new_ones_are_written() {
        let f = Float64Array::from(vec![Some(1.00004), None, Some(-2.5)]);
        let d = decimal_of_float(&f).unwrap();
        assert_eq!(d.null_count(), 1);
        let back = values_m(d.as_ref()).unwrap();
        assert_eq!(back[0], 1.0);
        assert!(back[1].is_nan());
        assert_eq!(back[2], -2.5);
        assert_eq!(values_m(&f).unwrap()[2], -2.5);
    }
}
