//! Column buffers for decoded points, shared by the E57 and LAS readers, and the conversion of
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
/// only once a null arrives.
struct Optional<T: arrow::datatypes::ArrowPrimitiveType> {
    values: Option<Vec<T::Native>>,
    valid: Option<arrow::array::BooleanBufferBuilder>,
}

impl<T: arrow::datatypes::ArrowPrimitiveType> Optional<T> {
    fn new() -> Self {
        Optional {
            values: None,
            valid: None,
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
                let mut values = Vec::with_capacity(RUN_CAPACITY_HINT.max(len + 1));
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

    fn finish(self, len: usize, dt: &DataType) -> ArrayRef {
        match self.values {
            Some(values) => {
                let nulls = self
                    .valid
                    .map(|mut v| arrow::buffer::NullBuffer::new(v.finish()));
                Arc::new(arrow::array::PrimitiveArray::<T>::new(values.into(), nulls))
            }
            None => arrow::array::new_null_array(dt, len),
        }
    }

    /// `finish` for later: a column of a block is only built if the block's file has it.
    fn into_any(self) -> Box<dyn FnOnce(usize, &DataType) -> ArrayRef>
    where
        T: 'static,
    {
        Box::new(move |len, dt| self.finish(len, dt))
    }
}

/// `len` rows of one validity.
fn validity(len: usize, valid: bool) -> arrow::array::BooleanBufferBuilder {
    let mut b = arrow::array::BooleanBufferBuilder::new(RUN_CAPACITY_HINT.max(len + 1));
    b.append_n(len, valid);
    b
}

/// Initial capacity of an optional column (it grows as needed).
const RUN_CAPACITY_HINT: usize = 1 << 16;

/// Positions in [`run_schema`] of the key and coordinates plus the optional `present`
/// columns: what a file's runs carry.
pub fn run_columns(present: &[&str]) -> Vec<usize> {
    let schema = run_schema();
    (0..schema.fields().len())
        .filter(|&i| i < 5 || present.contains(&schema.field(i).name().as_str()))
        .collect()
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
            intensity: Optional::new(),
            rgb: [Optional::new(), Optional::new(), Optional::new()],
            rc: [Optional::new(), Optional::new()],
            ret: [Optional::new(), Optional::new()],
            class: Optional::new(),
            gps: Optional::new(),
            toff: Optional::new(),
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

    /// The block as a batch of the run-schema `columns` (see [`run_columns`]); the others
    /// are not built at all.
    pub fn finish(self, columns: &[usize]) -> Result<RecordBatch, arrow::error::ArrowError> {
        let n = self.len;
        let schema = run_schema();
        let dt = |i: usize| schema.field(i).data_type().clone();
        let [r, g, b] = self.rgb;
        let [row, col] = self.rc;
        let [rn, rcnt] = self.ret;
        let mut required = [
            Some(Arc::new(arrow::array::UInt64Array::from(self.key)) as ArrayRef),
            Some(Arc::new(arrow::array::Int32Array::from(self.scan))),
            Some(Arc::new(arrow::array::Float64Array::from(self.x))),
            Some(Arc::new(arrow::array::Float64Array::from(self.y))),
            Some(Arc::new(arrow::array::Float64Array::from(self.z))),
        ];
        let mut optional = [
            Some(self.intensity.into_any()),
            Some(r.into_any()),
            Some(g.into_any()),
            Some(b.into_any()),
            Some(row.into_any()),
            Some(col.into_any()),
            Some(rn.into_any()),
            Some(rcnt.into_any()),
            Some(self.class.into_any()),
            Some(self.gps.into_any()),
            Some(self.toff.into_any()),
        ];
        let arrays: Vec<ArrayRef> = columns
            .iter()
            .map(|&i| -> ArrayRef {
                match i {
                    0..5 => required[i].take().expect("each column once"),
                    i => optional[i - 5].take().expect("each column once")(n, &dt(i)),
                }
            })
            .collect();
        RecordBatch::try_new(Arc::new(schema.project(columns)?), arrays)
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
        .map(|f| -> ArrayRef {
            match f.name().as_str() {
                "source_sha256" => shared
                    .sha(n)
                    .unwrap_or_else(|| crate::archive::datafile::constant_string(source_sha256, n)),
                name => merged
                    .column_by_name(name)
                    .cloned()
                    .unwrap_or_else(|| shared.nulls(name, f.data_type(), n)),
            }
        })
        .collect::<Vec<_>>();
    RecordBatch::try_new(file_schema.clone(), columns)
}

/// Per-scan tallies kept while decoding.
#[derive(Debug, Clone, Default)]
pub struct ScanTally {
    pub valid: u64,
    pub direction_only: u64,
    pub invalid: u64,
    pub min: [f64; 3],
    pub max: [f64; 3],
    pub intensity_min: Option<f64>,
    pub intensity_max: Option<f64>,
}

impl ScanTally {
    pub fn new() -> Self {
        ScanTally {
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
            ..Default::default()
        }
    }

    #[inline]
    pub fn add(&mut self, p: [f64; 3], intensity: Option<f32>) {
        self.valid += 1;
        for i in 0..3 {
            self.min[i] = self.min[i].min(p[i]);
            self.max[i] = self.max[i].max(p[i]);
        }
        if let Some(v) = intensity {
            let v = v as f64;
            self.intensity_min = Some(self.intensity_min.map_or(v, |m| m.min(v)));
            self.intensity_max = Some(self.intensity_max.map_or(v, |m| m.max(v)));
        }
    }

    /// World bounds, or none without points.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        (self.valid > 0).then_some((self.min, self.max))
    }
}
