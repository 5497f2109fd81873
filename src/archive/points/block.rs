//! Column buffers for the points a sink collects (from any point reader), and the conversion of
//! ordered blocks into `points` rows.

use arrow::array::{ArrayRef, RecordBatch};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use std::sync::{Arc, OnceLock};

/// Rows per batch of a spilled run (small, because a merge holds one batch of every run).
pub const SPILL_BATCH_ROWS: usize = 2048;

/// The optional attributes of a point; absent ones are null.
#[derive(Debug, Clone, Copy, Default)]
pub struct Attributes {
    pub intensity: Option<f32>,
    pub rgb: Option<[i32; 3]>,
    pub row_column: Option<[i32; 2]>,
    pub return_number: Option<i16>,
    pub return_count: Option<i16>,
    pub classification: Option<i16>,
    pub gps_time: Option<f64>,
    pub time_offset_s: Option<f64>,
}

/// The columns of a run: the curve key first, then the point columns of `points` except the
/// constant ones (site, timestep, source).
pub fn run_schema() -> SchemaRef {
    static S: OnceLock<SchemaRef> = OnceLock::new();
    S.get_or_init(|| {
        let f = |n: &str, t: DataType, null: bool| Field::new(n, t, null);
        Arc::new(Schema::new(vec![
            f("curve_key", DataType::UInt64, false),
            f("scan_index", DataType::Int32, false),
            f("x", DataType::Float64, false),
            f("y", DataType::Float64, false),
            f("z", DataType::Float64, false),
            f("intensity", DataType::Float32, true),
            f("red", DataType::Int32, true),
            f("green", DataType::Int32, true),
            f("blue", DataType::Int32, true),
            f("row_index", DataType::Int32, true),
            f("column_index", DataType::Int32, true),
            f("return_number", DataType::Int16, true),
            f("return_count", DataType::Int16, true),
            f("classification", DataType::Int16, true),
            f("gps_time", DataType::Float64, true),
            f("time_offset_s", DataType::Float64, true),
        ]))
    })
    .clone()
}

/// An optional column: no buffer until a first value arrives (then earlier rows are null),
/// and a column that never gets a value costs nothing per point. Values go to a plain vector
/// (arrow's builders are calls in the decoding loop, a vector's push is inlined), validity
/// only once a null arrives; the vector is kept for the next run.
struct Optional<T: arrow::datatypes::ArrowPrimitiveType> {
    values: Option<Vec<T::Native>>,
    valid: Option<arrow::array::BooleanBufferBuilder>,
    spare: Vec<T::Native>,
    capacity: usize,
}

impl<T: arrow::datatypes::ArrowPrimitiveType> Optional<T> {
    fn new(capacity: usize) -> Self {
        Optional {
            values: None,
            valid: None,
            spare: Vec::new(),
            capacity,
        }
    }

    /// Adds row `len` (the rows so far).
    #[inline]
    fn push(&mut self, len: usize, v: Option<T::Native>) {
        match (v, &mut self.values) {
            (Some(v), Some(values)) => {
                values.push(v);
                if let Some(valid) = &mut self.valid {
                    valid.append(true);
                }
            }
            (None, Some(values)) => {
                values.push(T::Native::default());
                self.valid
                    .get_or_insert_with(|| validity(len, true))
                    .append(false);
            }
            (Some(v), None) => {
                let mut values = std::mem::take(&mut self.spare);
                values.reserve(self.capacity.max(len + 1));
                values.resize(len, T::Native::default());
                values.push(v);
                if len > 0 {
                    let mut valid = validity(len, false);
                    valid.append(true);
                    self.valid = Some(valid);
                }
                self.values = Some(values);
            }
            (None, None) => {}
        }
    }

    /// The rows in `order` (all null without a value); the column is emptied.
    fn take_in(&mut self, order: &[u32], dt: &DataType) -> ArrayRef {
        let valid = self.valid.take();
        match self.values.take() {
            Some(mut values) => {
                let nulls = valid.map(|v| {
                    let mut b = arrow::array::BooleanBufferBuilder::new(order.len());
                    for &r in order {
                        b.append(v.get_bit(r as usize));
                    }
                    arrow::buffer::NullBuffer::new(b.finish())
                });
                let gathered = gather(&values, order);
                values.clear();
                self.spare = values;
                Arc::new(arrow::array::PrimitiveArray::<T>::new(
                    gathered.into(),
                    nulls,
                ))
            }
            None => arrow::array::new_null_array(dt, order.len()),
        }
    }
}

/// `values` in `order`.
fn gather<T: Copy>(values: &[T], order: &[u32]) -> Vec<T> {
    order.iter().map(|&r| values[r as usize]).collect()
}

/// `len` rows of one validity.
fn validity(len: usize, valid: bool) -> arrow::array::BooleanBufferBuilder {
    let mut b = arrow::array::BooleanBufferBuilder::new(RUN_CAPACITY_HINT.max(len + 1));
    b.append_n(len, valid);
    b
}

/// The keys sorted, and the rows they came from. Key and row are packed in one u64 (keys
/// have at most 3 x 15 bits, rows 18): sorting those beats sorting (key, row) pairs, which
/// beats sorting rows through their keys.
fn sort_rows(keys: &[u64]) -> (Vec<u64>, Vec<u32>) {
    const ROW_BITS: u32 = super::order::RUN_ROWS.trailing_zeros();
    assert!(keys.len() <= 1 << ROW_BITS, "a block holds at most one run");
    debug_assert!(keys.iter().all(|&k| k >> (64 - ROW_BITS) == 0));
    let mut packed: Vec<u64> = keys
        .iter()
        .zip(0u64..)
        .map(|(&k, i)| k << ROW_BITS | i)
        .collect();
    packed.sort_unstable();
    let row_mask = (1u64 << ROW_BITS) - 1;
    let order = packed.iter().map(|&p| (p & row_mask) as u32).collect();
    for p in &mut packed {
        *p >>= ROW_BITS;
    }
    (packed, order)
}

/// Initial capacity of a validity buffer (it grows as needed; most columns never need one).
const RUN_CAPACITY_HINT: usize = 1 << 16;

/// What a file's runs carry: the key, the coordinates and the optional columns the file has
/// values for, integer columns as the narrowest type their declared range allows (the spill
/// is written and read back once, a third of an ingest's I/O; FARO-like scans carry 43 bytes
/// a point instead of 60). They are cast back to the table's types when written.
#[derive(Debug, Clone)]
pub struct RunLayout {
    columns: Vec<usize>,
    schema: SchemaRef,
}

/// A declared integer range of a column (None: not known, the column stays Int32).
pub type DeclaredRange<'a> = (&'a str, Option<(i64, i64)>);

impl RunLayout {
    /// `present`: the optional columns with values; `ranges`: declared ranges, several per
    /// column allowed (one per scan: their union is used).
    pub fn new(present: &[&str], ranges: &[DeclaredRange<'_>]) -> Self {
        let full = run_schema();
        let columns: Vec<usize> = (0..full.fields().len())
            .filter(|&i| i < 5 || present.contains(&full.field(i).name().as_str()))
            .collect();
        let fields: Vec<Field> = columns
            .iter()
            .map(|&i| {
                let f = full.field(i);
                let mut union: Option<Option<(i64, i64)>> = None;
                for (_, r) in ranges.iter().filter(|(n, _)| n == f.name()) {
                    union = Some(match (union, r) {
                        (None, r) => *r,
                        (Some(Some((a, b))), Some((c, d))) => Some((a.min(*c), b.max(*d))),
                        _ => None,
                    });
                }
                match union.flatten() {
                    Some((lo, hi)) if f.data_type() == &DataType::Int32 => {
                        f.clone().with_data_type(narrowest(lo, hi))
                    }
                    _ => f.clone(),
                }
            })
            .collect();
        RunLayout {
            columns,
            schema: Arc::new(Schema::new(fields)),
        }
    }

    pub fn schema(&self) -> &SchemaRef {
        &self.schema
    }
}

/// The narrowest integer type holding `lo..=hi` (Int32 beyond 16 bits).
fn narrowest(lo: i64, hi: i64) -> DataType {
    if lo >= 0 && hi <= u8::MAX as i64 {
        DataType::UInt8
    } else if lo >= 0 && hi <= u16::MAX as i64 {
        DataType::UInt16
    } else if lo >= i16::MIN as i64 && hi <= i16::MAX as i64 {
        DataType::Int16
    } else {
        DataType::Int32
    }
}

/// `a` as `to`; a value that does not fit is an error, never a null.
pub fn cast_exact(a: &ArrayRef, to: &DataType) -> Result<ArrayRef, arrow::error::ArrowError> {
    if a.data_type() == to {
        return Ok(a.clone());
    }
    let options = arrow::compute::CastOptions {
        safe: false,
        ..Default::default()
    };
    arrow::compute::cast_with_options(a, to, &options)
}

/// Column buffers for up to one run of points.
pub struct PointBlock {
    key: Vec<u64>,
    scan: Vec<i32>,
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    intensity: Optional<arrow::datatypes::Float32Type>,
    rgb: [Optional<arrow::datatypes::Int32Type>; 3],
    rc: [Optional<arrow::datatypes::Int32Type>; 2],
    ret: [Optional<arrow::datatypes::Int16Type>; 2],
    class: Optional<arrow::datatypes::Int16Type>,
    gps: Optional<arrow::datatypes::Float64Type>,
    toff: Optional<arrow::datatypes::Float64Type>,
    len: usize,
}

impl PointBlock {
    pub fn with_capacity(n: usize) -> Self {
        PointBlock {
            key: Vec::with_capacity(n),
            scan: Vec::with_capacity(n),
            x: Vec::with_capacity(n),
            y: Vec::with_capacity(n),
            z: Vec::with_capacity(n),
            intensity: Optional::new(n),
            rgb: [Optional::new(n), Optional::new(n), Optional::new(n)],
            rc: [Optional::new(n), Optional::new(n)],
            ret: [Optional::new(n), Optional::new(n)],
            class: Optional::new(n),
            gps: Optional::new(n),
            toff: Optional::new(n),
            len: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    #[inline]
    pub fn push(&mut self, key: u64, scan: i32, p: [f64; 3], a: &Attributes) {
        let n = self.len;
        self.key.push(key);
        self.scan.push(scan);
        self.x.push(p[0]);
        self.y.push(p[1]);
        self.z.push(p[2]);
        self.intensity.push(n, a.intensity);
        for i in 0..3 {
            self.rgb[i].push(n, a.rgb.map(|c| c[i]));
        }
        for i in 0..2 {
            self.rc[i].push(n, a.row_column.map(|c| c[i]));
        }
        self.ret[0].push(n, a.return_number);
        self.ret[1].push(n, a.return_count);
        self.class.push(n, a.classification);
        self.gps.push(n, a.gps_time);
        self.toff.push(n, a.time_offset_s);
        self.len += 1;
    }

    /// The block's rows in key order as a batch of `layout` (the columns it lacks are not
    /// built at all). The block is emptied and keeps its buffers for the next run.
    pub fn take_sorted(
        &mut self,
        layout: &RunLayout,
    ) -> Result<RecordBatch, arrow::error::ArrowError> {
        let (keys, order) = sort_rows(&self.key);
        let mut keys = Some(keys);
        let schema = run_schema();
        let mut arrays = Vec::with_capacity(layout.columns.len());
        for (&i, f) in layout.columns.iter().zip(layout.schema.fields()) {
            let dt = schema.field(i).data_type();
            let a: ArrayRef = match i {
                0 => Arc::new(arrow::array::UInt64Array::from(
                    keys.take().expect("the key once"),
                )),
                1 => Arc::new(arrow::array::Int32Array::from(gather(&self.scan, &order))),
                2 => Arc::new(arrow::array::Float64Array::from(gather(&self.x, &order))),
                3 => Arc::new(arrow::array::Float64Array::from(gather(&self.y, &order))),
                4 => Arc::new(arrow::array::Float64Array::from(gather(&self.z, &order))),
                5 => self.intensity.take_in(&order, dt),
                6..=8 => self.rgb[i - 6].take_in(&order, dt),
                9 | 10 => self.rc[i - 9].take_in(&order, dt),
                11 | 12 => self.ret[i - 11].take_in(&order, dt),
                13 => self.class.take_in(&order, dt),
                14 => self.gps.take_in(&order, dt),
                _ => self.toff.take_in(&order, dt),
            };
            arrays.push(cast_exact(&a, f.data_type())?);
        }
        // Columns outside the layout never had a value; empty them all the same.
        let none: [u32; 0] = [];
        self.intensity.take_in(&none, &DataType::Float32);
        for c in &mut self.rgb {
            c.take_in(&none, &DataType::Int32);
        }
        for c in &mut self.rc {
            c.take_in(&none, &DataType::Int32);
        }
        for c in &mut self.ret {
            c.take_in(&none, &DataType::Int16);
        }
        self.class.take_in(&none, &DataType::Int16);
        self.gps.take_in(&none, &DataType::Float64);
        self.toff.take_in(&none, &DataType::Float64);
        self.key.clear();
        self.scan.clear();
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.len = 0;
        RecordBatch::try_new(layout.schema.clone(), arrays)
    }
}

/// Columns every `points` batch of a file shares (its source, the nulls of the fields it
/// lacks), built once and sliced: building them per batch zeroed hundreds of MB.
pub struct SharedColumns {
    rows: usize,
    sha: ArrayRef,
    nulls: std::collections::HashMap<String, ArrayRef>,
}

impl SharedColumns {
    pub fn new(source_sha256: &str, rows: usize) -> Self {
        SharedColumns {
            rows,
            sha: crate::archive::datafile::constant_string(source_sha256, rows),
            nulls: Default::default(),
        }
    }

    fn sha(&self, n: usize) -> Option<ArrayRef> {
        (n <= self.rows).then(|| self.sha.slice(0, n))
    }

    fn nulls(&mut self, name: &str, dt: &DataType, n: usize) -> ArrayRef {
        if n > self.rows {
            return arrow::array::new_null_array(dt, n);
        }
        let rows = self.rows;
        self.nulls
            .entry(name.to_string())
            .or_insert_with(|| arrow::array::new_null_array(dt, rows))
            .slice(0, n)
    }
}

/// Turns merged run rows into a batch of a `points` data file (the table's columns without
/// the partition columns): the source as a one-value dictionary, the rest by name, nulls
/// for the columns the file has no values for (not carried through the sort).
pub fn file_batch(
    file_schema: &SchemaRef,
    merged: &RecordBatch,
    source_sha256: &str,
    shared: &mut SharedColumns,
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let n = merged.num_rows();
    let columns = file_schema
        .fields()
        .iter()
        .map(|f| -> Result<ArrayRef, arrow::error::ArrowError> {
            Ok(match f.name().as_str() {
                "source_sha256" => shared
                    .sha(n)
                    .unwrap_or_else(|| crate::archive::datafile::constant_string(source_sha256, n)),
                name => match merged.column_by_name(name) {
                    // Carried as f64 through the sort; stored to 0.1 mm.
                    Some(c) if matches!(f.data_type(), DataType::Decimal64(..)) => {
                        let m = c.as_any().downcast_ref::<arrow::array::Float64Array>();
                        let m = m.ok_or_else(|| {
                            arrow::error::ArrowError::CastError(format!("{name} is not f64"))
                        })?;
                        crate::schema::metres::to_file_decimal(m.values())?
                    }
                    // Carried narrow through the sort (see `RunLayout`).
                    Some(c) => cast_exact(c, f.data_type())?,
                    None => shared.nulls(name, f.data_type(), n),
                },
            })
        })
        .collect::<Result<Vec<_>, arrow::error::ArrowError>>()?;
    RecordBatch::try_new(file_schema.clone(), columns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_block_sorts_its_rows_with_their_nulls_and_starts_the_next_run_empty() {
        use arrow::array::{Float32Array, Float64Array, UInt8Array};
        let layout = RunLayout::new(
            &["intensity", "red", "green", "blue"],
            &[
                ("scan_index", Some((0, 0))),
                ("red", Some((0, 255))),
                ("green", Some((0, 255))),
                ("blue", Some((0, 255))),
            ],
        );
        let mut block = PointBlock::with_capacity(8);
        let point = |i: Option<f32>, c: Option<i32>| Attributes {
            intensity: i,
            rgb: c.map(|c| [c, c + 1, c + 2]),
            ..Default::default()
        };
        // Keys out of order; colour arrives late, intensity has a null.
        for (key, i, c) in [
            (5, Some(0.5), None),
            (1, None, None),
            (3, Some(0.3), Some(30)),
            (2, Some(0.2), Some(20)),
            (4, Some(0.4), None),
        ] {
            block.push(key, 0, [key as f64, 0.0, 0.0], &point(i, c));
        }
        let b = block.take_sorted(&layout).unwrap();
        let col = |n: &str| b.column_by_name(n).unwrap().clone();
        let x = col("x");
        let x = x.as_any().downcast_ref::<Float64Array>().unwrap();
        assert_eq!(x.values().to_vec(), vec![1.0, 2.0, 3.0, 4.0, 5.0]);
        let i = col("intensity");
        let i = i.as_any().downcast_ref::<Float32Array>().unwrap();
        let i: Vec<Option<f32>> = i.iter().collect();
        assert_eq!(i, vec![None, Some(0.2), Some(0.3), Some(0.4), Some(0.5)]);
        let g = col("green");
        let g = g.as_any().downcast_ref::<UInt8Array>().unwrap();
        let g: Vec<Option<u8>> = g.iter().collect();
        assert_eq!(g, vec![None, Some(21), Some(31), None, None]);
        // The next run reuses the buffers and holds only its own rows.
        block.push(7, 0, [7.0, 0.0, 0.0], &point(None, None));
        assert_eq!(block.len(), 1);
        let b = block.take_sorted(&layout).unwrap();
        assert_eq!(b.num_rows(), 1);
        assert_eq!(b.column_by_name("red").unwrap().null_count(), 1);
        assert_eq!(b.column_by_name("intensity").unwrap().null_count(), 1);
    }

    #[test]
    fn runs_carry_integers_narrow_and_never_lose_a_value() {
        let layout = RunLayout::new(
            &["red", "green", "blue", "row_index", "column_index"],
            &[
                ("scan_index", Some((0, 2))),
                ("red", Some((0, 255))),
                ("green", Some((0, 255))),
                // Two scans: the union of their ranges.
                ("blue", Some((0, 255))),
                ("blue", Some((0, 4095))),
                ("row_index", Some((-1, 1665))),
                // A scan whose range is not known keeps the column at Int32.
                ("column_index", Some((-1, 4001))),
                ("column_index", None),
            ],
        );
        let ty = |n: &str| {
            layout
                .schema()
                .field_with_name(n)
                .unwrap()
                .data_type()
                .clone()
        };
        assert_eq!(ty("scan_index"), DataType::UInt8);
        assert_eq!(ty("red"), DataType::UInt8);
        assert_eq!(ty("blue"), DataType::UInt16);
        assert_eq!(ty("row_index"), DataType::Int16);
        assert_eq!(ty("column_index"), DataType::Int32);
        assert_eq!(ty("x"), DataType::Float64);
        assert!(layout.schema().field_with_name("intensity").is_err());
        // A value beyond the declared range is an error, not a null.
        let a: ArrayRef = Arc::new(arrow::array::Int32Array::from(vec![Some(255), None]));
        let narrow = cast_exact(&a, &DataType::UInt8).unwrap();
        assert_eq!(narrow.null_count(), 1);
        assert_eq!(&cast_exact(&narrow, &DataType::Int32).unwrap(), &a);
        let over: ArrayRef = Arc::new(arrow::array::Int32Array::from(vec![256]));
        assert!(cast_exact(&over, &DataType::UInt8).is_err());
    }
}
