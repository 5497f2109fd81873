//! Column buffers for decoded points, shared by the E57 and LAS readers, and the conversion of
//! ordered blocks into `points` rows.

use arrow::array::{
    ArrayRef, Float32Builder, Float64Builder, Int16Builder, Int32Builder, RecordBatch,
    UInt64Builder,
};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use std::sync::{Arc, OnceLock};

/// Rows per batch of a spilled run (small, because a merge holds one batch of every run).
pub const SPILL_BATCH_ROWS: usize = 4096;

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

/// Column buffers for up to one run of points.
pub struct PointBlock {
    key: UInt64Builder,
    scan: Int32Builder,
    x: Float64Builder,
    y: Float64Builder,
    z: Float64Builder,
    intensity: Float32Builder,
    rgb: [Int32Builder; 3],
    rc: [Int32Builder; 2],
    ret: [Int16Builder; 2],
    class: Int16Builder,
    gps: Float64Builder,
    toff: Float64Builder,
    len: usize,
}

impl PointBlock {
    pub fn with_capacity(n: usize) -> Self {
        let i32s = || Int32Builder::with_capacity(n);
        PointBlock {
            key: UInt64Builder::with_capacity(n),
            scan: i32s(),
            x: Float64Builder::with_capacity(n),
            y: Float64Builder::with_capacity(n),
            z: Float64Builder::with_capacity(n),
            intensity: Float32Builder::with_capacity(n),
            rgb: [i32s(), i32s(), i32s()],
            rc: [i32s(), i32s()],
            ret: [Int16Builder::new(), Int16Builder::new()],
            class: Int16Builder::new(),
            gps: Float64Builder::new(),
            toff: Float64Builder::new(),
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
        self.key.append_value(key);
        self.scan.append_value(scan);
        self.x.append_value(p[0]);
        self.y.append_value(p[1]);
        self.z.append_value(p[2]);
        self.intensity.append_option(a.intensity);
        match a.rgb {
            Some(c) => (0..3).for_each(|i| self.rgb[i].append_value(c[i])),
            None => self.rgb.iter_mut().for_each(|b| b.append_null()),
        }
        match a.row_column {
            Some(c) => (0..2).for_each(|i| self.rc[i].append_value(c[i])),
            None => self.rc.iter_mut().for_each(|b| b.append_null()),
        }
        self.ret[0].append_option(a.return_number);
        self.ret[1].append_option(a.return_count);
        self.class.append_option(a.classification);
        self.gps.append_option(a.gps_time);
        self.toff.append_option(a.time_offset_s);
        self.len += 1;
    }

    pub fn finish(mut self) -> Result<RecordBatch, arrow::error::ArrowError> {
        let [r, g, b] = &mut self.rgb;
        let [row, col] = &mut self.rc;
        let [rn, rcnt] = &mut self.ret;
        let columns: Vec<ArrayRef> = vec![
            Arc::new(self.key.finish()),
            Arc::new(self.scan.finish()),
            Arc::new(self.x.finish()),
            Arc::new(self.y.finish()),
            Arc::new(self.z.finish()),
            Arc::new(self.intensity.finish()),
            Arc::new(r.finish()),
            Arc::new(g.finish()),
            Arc::new(b.finish()),
            Arc::new(row.finish()),
            Arc::new(col.finish()),
            Arc::new(rn.finish()),
            Arc::new(rcnt.finish()),
            Arc::new(self.class.finish()),
            Arc::new(self.gps.finish()),
            Arc::new(self.toff.finish()),
        ];
        RecordBatch::try_new(run_schema(), columns)
    }
}

/// Turns merged run rows into a batch of a `points` data file (the table's columns without
/// the partition columns): the source as a one-value dictionary, the rest by name.
pub fn file_batch(
    file_schema: &SchemaRef,
    merged: &RecordBatch,
    source_sha256: &str,
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let n = merged.num_rows();
    let columns = file_schema
        .fields()
        .iter()
        .map(|f| -> Result<ArrayRef, arrow::error::ArrowError> {
            match f.name().as_str() {
                "source_sha256" => Ok(crate::archive::datafile::constant_string(source_sha256, n)),
                name => merged.column_by_name(name).cloned().ok_or_else(|| {
                    arrow::error::ArrowError::SchemaError(format!(
                        "points column {name} has no source"
                    ))
                }),
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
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
