//! Sensor logs into the long `sensor_readings` table. One module per log format; they share
//! the row builder and the quality flags defined here.

pub mod csvlog;
pub mod formats;
pub mod times;

use super::{IngestError, Reader};
use crate::schema::SchemaSet;
use arrow::array::{ArrayRef, Float64Builder, RecordBatch};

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

/// What readings of one channel share: written once per channel, not once per reading.
#[derive(Debug, Clone, PartialEq)]
struct ChannelKey {
    ts_source: String,
    sensor_id: String,
    quantity: String,
    unit: String,
    conversion: Option<String>,
}

impl ChannelKey {
    fn matches(&self, r: &Reading<'_>) -> bool {
        self.sensor_id == r.sensor_id
            && self.ts_source == r.ts_source
            && self.quantity == r.quantity
            && self.unit == r.unit
            && self.conversion.as_deref() == r.conversion
    }
}

/// Builds `sensor_readings` batches column by column. The strings that repeat (device, kind,
/// source, and a channel's sensor, quantity, unit, conversion and time source) are kept once
/// and expanded when the batch is finished.
pub struct ReadingsBuilder {
    device_id: String,
    kind: String,
    source_sha256: String,
    keys: Vec<ChannelKey>,
    last_key: usize,
    key_of_row: Vec<u32>,
    labels: Vec<String>,
    label_of_row: Vec<Option<u32>>,
    ts_ns: Vec<i64>,
    value: Float64Builder,
    raw_value: Float64Builder,
    quality: Vec<i32>,
    seq: Vec<i64>,
    line: Vec<i64>,
}

const NS_PER_DAY: i64 = 86_400_000_000_000;

impl ReadingsBuilder {
    pub fn new(device_id: &str, kind: &str, source_sha256: &str) -> Self {
        ReadingsBuilder {
            device_id: device_id.into(),
            kind: kind.into(),
            source_sha256: source_sha256.into(),
            keys: Vec::new(),
            last_key: 0,
            key_of_row: Vec::new(),
            labels: Vec::new(),
            label_of_row: Vec::new(),
            ts_ns: Vec::new(),
            value: Float64Builder::new(),
            raw_value: Float64Builder::new(),
            quality: Vec::new(),
            seq: Vec::new(),
            line: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.ts_ns.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ts_ns.is_empty()
    }

    /// The UTC day of the first reading pushed since the last batch.
    pub fn first_date(&self) -> Option<i32> {
        self.ts_ns.first().map(|t| t.div_euclid(NS_PER_DAY) as i32)
    }

    /// The channel key of a reading: wide logs cycle through their channels, so the one after
    /// the last is tried first.
    fn key(&mut self, r: &Reading<'_>) -> u32 {
        let n = self.keys.len();
        for guess in [self.last_key + 1, self.last_key] {
            if n > 0 && self.keys[guess % n].matches(r) {
                self.last_key = guess % n;
                return self.last_key as u32;
            }
        }
        let i = match self.keys.iter().position(|k| k.matches(r)) {
            Some(i) => i,
            None => {
                self.keys.push(ChannelKey {
                    ts_source: r.ts_source.into(),
                    sensor_id: r.sensor_id.into(),
                    quantity: r.quantity.into(),
                    unit: r.unit.into(),
                    conversion: r.conversion.map(String::from),
                });
                n
            }
        };
        self.last_key = i;
        i as u32
    }

    fn label(&mut self, label: Option<&str>) -> Option<u32> {
        let l = label?;
        if self.labels.last().is_some_and(|x| x == l) {
            return Some(self.labels.len() as u32 - 1);
        }
        match self.labels.iter().rposition(|x| x == l) {
            Some(i) => Some(i as u32),
            None => {
                self.labels.push(l.to_string());
                Some(self.labels.len() as u32 - 1)
            }
        }
    }

    pub fn push(&mut self, r: &Reading<'_>) {
        let k = self.key(r);
        self.key_of_row.push(k);
        let l = self.label(r.label);
        self.label_of_row.push(l);
        self.ts_ns.push(r.ts_ns);
        self.value.append_option(r.value);
        self.raw_value.append_option(r.raw_value);
        self.quality.push(r.quality);
        self.seq.push(r.seq);
        self.line.push(r.source_line);
    }

    /// The rows pushed so far as one batch; the builder is empty afterwards.
    pub fn finish(&mut self) -> Result<RecordBatch, IngestError> {
        use arrow::array::{Date32Array, Int32Array, Int64Array, StringArray, UInt32Array};
        let fail = |e: arrow::error::ArrowError| {
            IngestError::new(std::path::Path::new("-"), "batch", e.to_string())
        };
        let n = self.ts_ns.len();
        let keys = UInt32Array::from(std::mem::take(&mut self.key_of_row));
        let per_key = |f: &dyn Fn(&ChannelKey) -> Option<&str>| -> Result<ArrayRef, IngestError> {
            let values: StringArray = self.keys.iter().map(f).collect();
            arrow::compute::take(&values, &keys, None).map_err(fail)
        };
        let constant = |v: &str| -> ArrayRef {
            std::sync::Arc::new(StringArray::from_iter_values(std::iter::repeat_n(v, n)))
        };
        let labels: ArrayRef = {
            let values: StringArray = self.labels.iter().map(|l| Some(l.as_str())).collect();
            let idx = UInt32Array::from(std::mem::take(&mut self.label_of_row));
            arrow::compute::take(&values, &idx, None).map_err(fail)?
        };
        let ts = std::mem::take(&mut self.ts_ns);
        let dates = Date32Array::from(
            ts.iter()
                .map(|t| t.div_euclid(NS_PER_DAY) as i32)
                .collect::<Vec<_>>(),
        );
        let columns: Vec<ArrayRef> = vec![
            std::sync::Arc::new(Int64Array::from(ts)),
            per_key(&|k| Some(k.ts_source.as_str()))?,
            constant(&self.device_id),
            per_key(&|k| Some(k.sensor_id.as_str()))?,
            constant(&self.kind),
            per_key(&|k| Some(k.quantity.as_str()))?,
            std::sync::Arc::new(self.value.finish()),
            per_key(&|k| Some(k.unit.as_str()))?,
            std::sync::Arc::new(self.raw_value.finish()),
            std::sync::Arc::new(Int32Array::from(std::mem::take(&mut self.quality))),
            std::sync::Arc::new(Int64Array::from(std::mem::take(&mut self.seq))),
            labels,
            constant(&self.source_sha256),
            std::sync::Arc::new(Int64Array::from(std::mem::take(&mut self.line))),
            std::sync::Arc::new(dates),
            per_key(&|k| k.conversion.as_deref())?,
        ];
        let schema = SchemaSet::embedded()
            .get("sensor_readings")
            .map_err(|e| IngestError::new(std::path::Path::new("-"), "schema", e.to_string()))?
            .arrow_schema();
        RecordBatch::try_new(schema, columns)
            .map_err(|e| IngestError::new(std::path::Path::new("-"), "batch", e.to_string()))
    }
}
