//! Sensor logs into the long `sensor_readings` table. One module per log format; they share
//! the row builder and the quality flags defined here.

pub mod csvlog;
pub mod formats;

use super::{IngestError, Reader};
use crate::schema::SchemaSet;
use arrow::array::{
    ArrayRef, Date32Builder, Float64Builder, Int32Builder, Int64Builder, RecordBatch, StringBuilder,
};

/// Quality bit flags of `sensor_readings.quality` (0 = good). Documented in the schema.
pub mod quality {
    pub const MISSING: i32 = 1;
    pub const OUT_OF_RANGE: i32 = 2;
    pub const SENTINEL: i32 = 4;
    pub const CLOCK_JUMP: i32 = 8;
    pub const DUPLICATE: i32 = 16;
    pub const AMBIGUOUS_TIME: i32 = 32;
    pub const NONEXISTENT_TIME: i32 = 64;
    pub const STUCK: i32 = 128;
    pub const FLOATING: i32 = 256;
    pub const SATURATED: i32 = 512;
}

/// Readings per batch handed to the archive.
pub const BATCH_ROWS: usize = 65_536;

/// Options of `florarch ingest sensors` (and of a pipeline's sensor source).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SensorOptions {
    pub kind: String,
    pub device_id: String,
    /// Time zone of loggers that write local times without a zone.
    pub timezone: Option<chrono_tz::Tz>,
    /// Ultrasonic: unit of the logged distances (mm, cm, m); default from the header, else cm.
    pub unit: Option<String>,
    /// Ultrasonic: the configured maximum distance in metres (gpiozero clamps to it).
    pub max_distance_m: Option<f64>,
    /// Photoresistor, IR proximity: ADC bit depth (default: detected from the counts).
    pub adc_bits: Option<u32>,
    /// Photoresistor: ADC reference voltage (default 3.3 V).
    pub vref: Option<f64>,
    /// Force tester: start of the test (UTC ns), when the log does not say.
    pub start_time_ns: Option<i64>,
    /// Column mapping, overriding what the header suggests: the time column, the label
    /// column, columns to leave out, and sensor ids for columns (`column -> sensor id`).
    pub time_column: Option<String>,
    pub label_column: Option<String>,
    pub skip_columns: Vec<String>,
    pub rename: std::collections::BTreeMap<String, String>,
}

/// Sensor kinds with a reader.
pub const KINDS: &[&str] = &[
    "ultrasonic",
    "phytosensor",
    "photoresistor",
    "ir_proximity",
    "force_tester",
];

/// A start time: RFC 3339, or a local date-time in `tz`.
pub fn parse_start_time(text: &str, tz: Option<chrono_tz::Tz>) -> Result<i64, String> {
    if let Ok(t) = chrono::DateTime::parse_from_rfc3339(text.trim()) {
        return t
            .timestamp_nanos_opt()
            .ok_or_else(|| format!("start time '{text}' is out of range"));
    }
    let local = csvlog::parse_local(text)
        .ok_or_else(|| format!("start time '{text}' is not a date-time"))?;
    let tz = tz.ok_or_else(|| {
        format!("start time '{text}' has no zone: give --timezone or an RFC 3339 time")
    })?;
    csvlog::local_to_utc(local, tz, None)
        .map(|(t, _)| t)
        .ok_or_else(|| format!("start time '{text}' is out of range"))
}

/// Parses a time zone name (IANA, e.g. Europe/Copenhagen).
pub fn parse_timezone(name: &str) -> Result<chrono_tz::Tz, String> {
    name.parse::<chrono_tz::Tz>()
        .map_err(|_| format!("'{name}' is not an IANA time zone (e.g. Europe/Copenhagen, UTC)"))
}

/// An error naming the supported kinds unless `kind` is one of them.
pub fn check_kind(kind: &str) -> Result<(), String> {
    if KINDS.contains(&kind) {
        Ok(())
    } else {
        Err(format!(
            "sensor kind '{kind}' is not supported yet (supported: {})",
            KINDS.join(", ")
        ))
    }
}

/// The reader for a sensor kind.
pub fn reader_for(opts: SensorOptions) -> Result<Box<dyn Reader>, String> {
    check_kind(&opts.kind)?;
    if let Some(b) = opts.adc_bits {
        if ![8, 10, 12, 16].contains(&b) {
            return Err(format!("ADC bit depth {b} is not 8, 10, 12 or 16"));
        }
    }
    Ok(Box::new(formats::SensorLogReader::new(opts)))
}

/// One reading, as a format module produces it.
#[derive(Debug, Clone, PartialEq)]
pub struct Reading<'a> {
    pub ts_ns: i64,
    pub ts_source: &'a str,
    pub sensor_id: &'a str,
    pub quantity: &'a str,
    pub value: Option<f64>,
    pub unit: &'a str,
    pub raw_value: Option<f64>,
    pub quality: i32,
    pub seq: i64,
    pub label: Option<&'a str>,
    pub source_line: i64,
    /// How value was computed from raw_value, when it was.
    pub conversion: Option<&'a str>,
}

/// Builds `sensor_readings` batches column by column.
pub struct ReadingsBuilder {
    device_id: String,
    kind: String,
    source_sha256: String,
    ts_ns: Int64Builder,
    ts_source: StringBuilder,
    device: StringBuilder,
    sensor_id: StringBuilder,
    kind_col: StringBuilder,
    quantity: StringBuilder,
    value: Float64Builder,
    unit: StringBuilder,
    raw_value: Float64Builder,
    quality: Int32Builder,
    seq: Int64Builder,
    label: StringBuilder,
    sha: StringBuilder,
    line: Int64Builder,
    date: Date32Builder,
    conversion: StringBuilder,
    len: usize,
}

const NS_PER_DAY: i64 = 86_400_000_000_000;

impl ReadingsBuilder {
    pub fn new(device_id: &str, kind: &str, source_sha256: &str) -> Self {
        ReadingsBuilder {
            device_id: device_id.into(),
            kind: kind.into(),
            source_sha256: source_sha256.into(),
            ts_ns: Int64Builder::new(),
            ts_source: StringBuilder::new(),
            device: StringBuilder::new(),
            sensor_id: StringBuilder::new(),
            kind_col: StringBuilder::new(),
            quantity: StringBuilder::new(),
            value: Float64Builder::new(),
            unit: StringBuilder::new(),
            raw_value: Float64Builder::new(),
            quality: Int32Builder::new(),
            seq: Int64Builder::new(),
            label: StringBuilder::new(),
            sha: StringBuilder::new(),
            line: Int64Builder::new(),
            date: Date32Builder::new(),
            conversion: StringBuilder::new(),
            len: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn push(&mut self, r: &Reading<'_>) {
        self.ts_ns.append_value(r.ts_ns);
        self.ts_source.append_value(r.ts_source);
        self.device.append_value(&self.device_id);
        self.sensor_id.append_value(r.sensor_id);
        self.kind_col.append_value(&self.kind);
        self.quantity.append_value(r.quantity);
        self.value.append_option(r.value);
        self.unit.append_value(r.unit);
        self.raw_value.append_option(r.raw_value);
        self.quality.append_value(r.quality);
        self.seq.append_value(r.seq);
        self.label.append_option(r.label);
        self.sha.append_value(&self.source_sha256);
        self.line.append_value(r.source_line);
        self.date
            .append_value(r.ts_ns.div_euclid(NS_PER_DAY) as i32);
        self.conversion.append_option(r.conversion);
        self.len += 1;
    }

    /// The rows pushed so far as one batch; the builder is empty afterwards.
    pub fn finish(&mut self) -> Result<RecordBatch, IngestError> {
        let columns: Vec<ArrayRef> = vec![
            std::sync::Arc::new(self.ts_ns.finish()),
            std::sync::Arc::new(self.ts_source.finish()),
            std::sync::Arc::new(self.device.finish()),
            std::sync::Arc::new(self.sensor_id.finish()),
            std::sync::Arc::new(self.kind_col.finish()),
            std::sync::Arc::new(self.quantity.finish()),
            std::sync::Arc::new(self.value.finish()),
            std::sync::Arc::new(self.unit.finish()),
            std::sync::Arc::new(self.raw_value.finish()),
            std::sync::Arc::new(self.quality.finish()),
            std::sync::Arc::new(self.seq.finish()),
            std::sync::Arc::new(self.label.finish()),
            std::sync::Arc::new(self.sha.finish()),
            std::sync::Arc::new(self.line.finish()),
            std::sync::Arc::new(self.date.finish()),
            std::sync::Arc::new(self.conversion.finish()),
        ];
        self.len = 0;
        let schema = SchemaSet::embedded()
            .get("sensor_readings")
            .map_err(|e| IngestError::new(std::path::Path::new("-"), "schema", e.to_string()))?
            .arrow_schema();
        RecordBatch::try_new(schema, columns)
            .map_err(|e| IngestError::new(std::path::Path::new("-"), "batch", e.to_string()))
    }
}
