//! The `scans` and `scan_images` rows of a point-cloud file.

use super::tally::ScanTally;
use super::{Decoded, ImageInfo, PointCloudOptions, Pose, ScanInfo};
use arrow::array::{ArrayRef, PrimitiveBuilder, RecordBatch, StringBuilder};
use arrow::datatypes::{ArrowPrimitiveType, Float64Type, Int32Type, Int64Type, SchemaRef};
use std::sync::Arc;

/// Builds a batch column by column from per-row values, in the schema's column order.
struct Columns {
    schema: SchemaRef,
    columns: Vec<(String, ArrayRef)>,
}

impl Columns {
    fn new(schema: &SchemaRef) -> Self {
        Columns {
            schema: schema.clone(),
            columns: vec![],
        }
    }
    fn str<T>(&mut self, name: &str, rows: &[T], f: impl Fn(&T) -> Option<String>) {
        let mut b = StringBuilder::new();
        rows.iter().for_each(|r| b.append_option(f(r)));
        self.columns.push((name.into(), Arc::new(b.finish())));
    }
    fn primitive<P: ArrowPrimitiveType, T>(
        &mut self,
        name: &str,
        rows: &[T],
        f: impl Fn(&T) -> Option<P::Native>,
    ) {
        let mut b = PrimitiveBuilder::<P>::new();
        rows.iter().for_each(|r| b.append_option(f(r)));
        self.columns.push((name.into(), Arc::new(b.finish())));
    }
    fn i64<T>(&mut self, name: &str, rows: &[T], f: impl Fn(&T) -> Option<i64>) {
        self.primitive::<Int64Type, T>(name, rows, f)
    }
    fn i32<T>(&mut self, name: &str, rows: &[T], f: impl Fn(&T) -> Option<i32>) {
        self.primitive::<Int32Type, T>(name, rows, f)
    }
    fn f64<T>(&mut self, name: &str, rows: &[T], f: impl Fn(&T) -> Option<f64>) {
        self.primitive::<Float64Type, T>(name, rows, f)
    }
    /// Pose columns (rotation_w .. translation_z).
    fn pose<T>(&mut self, rows: &[T], f: impl Fn(&T) -> Option<Pose>) {
        for (i, n) in ["rotation_w", "rotation_x", "rotation_y", "rotation_z"]
            .iter()
            .enumerate()
        {
            self.f64(n, rows, |r| f(r).map(|p| p.rotation[i]));
        }
        for (i, n) in ["translation_x", "translation_y", "translation_z"]
            .iter()
            .enumerate()
        {
            self.f64(n, rows, |r| f(r).map(|p| p.translation[i]));
        }
    }
    fn finish(self) -> Result<RecordBatch, arrow::error::ArrowError> {
        let mut by_name: std::collections::HashMap<String, ArrayRef> =
            self.columns.into_iter().collect();
        let columns = self
            .schema
            .fields()
            .iter()
            .map(|f| {
                by_name.remove(f.name()).ok_or_else(|| {
                    arrow::error::ArrowError::SchemaError(format!(
                        "no value for column {}",
                        f.name()
                    ))
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        RecordBatch::try_new(self.schema, columns)
    }
}

pub(super) fn scans_batch(
    schema: &SchemaRef,
    d: &Decoded,
    o: &PointCloudOptions,
    sha: &str,
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let rows: Vec<(usize, &ScanInfo, &ScanTally)> = d
        .scans
        .iter()
        .enumerate()
        .map(|(i, (s, t))| (i, s, t))
        .collect();
    let mut c = Columns::new(schema);
    c.str("site", &rows, |_| Some(o.site.clone()));
    c.i32("timestep", &rows, |_| Some(o.timestep));
    c.i32("scan_index", &rows, |r| Some(r.0 as i32));
    c.str("guid", &rows, |r| r.1.guid.clone());
    c.str("name", &rows, |r| r.1.name.clone());
    c.i64("points", &rows, |r| Some(r.2.valid as i64));
    c.str("source_sha256", &rows, |_| Some(sha.to_string()));
    c.str("format", &rows, |_| Some(d.format.clone()));
    c.i64("records", &rows, |r| Some(r.1.records as i64));
    c.i64("direction_only", &rows, |r| Some(r.2.direction_only as i64));
    c.i64("invalid", &rows, |r| Some(r.2.invalid as i64));
    c.str("coordinates", &rows, |r| Some(r.1.coordinates.clone()));
    c.pose(&rows, |r| Some(r.1.pose));
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        c.f64(&format!("{axis}_min"), &rows, |r| {
            r.2.bounds().map(|b| b.0[i])
        });
        c.f64(&format!("{axis}_max"), &rows, |r| {
            r.2.bounds().map(|b| b.1[i])
        });
    }
    c.f64("intensity_limit_min", &rows, |r| r.1.intensity_limits.0);
    c.f64("intensity_limit_max", &rows, |r| r.1.intensity_limits.1);
    c.f64("intensity_min", &rows, |r| r.2.intensity_min);
    c.f64("intensity_max", &rows, |r| r.2.intensity_max);
    c.str("color_limits_json", &rows, |r| {
        r.1.color_limits_json.clone()
    });
    c.str("fields", &rows, |r| Some(r.1.fields.clone()));
    c.str("fields_not_stored", &rows, |r| {
        Some(r.1.fields_not_stored.clone())
    });
    c.i64("acquisition_start_ns", &rows, |r| r.1.acquisition_start_ns);
    c.i64("captured_at_ns", &rows, |_| o.captured_at_ns);
    c.str("sensor", &rows, |r| r.1.sensor.clone());
    c.str("header_json", &rows, |r| r.1.header_json.clone());
    c.f64("source_scale_m", &rows, |r| r.1.source_scale_m);
    c.finish()
}

pub(super) fn images_batch(
    schema: &SchemaRef,
    images: &[ImageInfo],
    o: &PointCloudOptions,
    sha: &str,
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let rows: Vec<(usize, &ImageInfo)> = images.iter().enumerate().collect();
    let mut c = Columns::new(schema);
    c.str("site", &rows, |_| Some(o.site.clone()));
    c.i32("timestep", &rows, |_| Some(o.timestep));
    c.i32("image_index", &rows, |r| Some(r.0 as i32));
    c.str("guid", &rows, |r| r.1.guid.clone());
    c.str("name", &rows, |r| r.1.name.clone());
    c.str("scan_guid", &rows, |r| r.1.scan_guid.clone());
    c.str("kind", &rows, |r| Some(r.1.kind.clone()));
    c.str("format", &rows, |r| r.1.format.clone());
    c.i64("width_px", &rows, |r| r.1.size_px.map(|s| s.0 as i64));
    c.i64("height_px", &rows, |r| r.1.size_px.map(|s| s.1 as i64));
    c.i64("bytes", &rows, |r| r.1.bytes.map(|b| b as i64));
    c.pose(&rows, |r| r.1.pose);
    c.str("source_sha256", &rows, |_| Some(sha.to_string()));
    c.finish()
}
