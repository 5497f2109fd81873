//! The rows of `sensor_readings` as the format modules produce them, gathered column by
//! column. What repeats (device, source, and a channel's time source, sensor, quantity, unit
//! and conversion) is kept once per channel, and a row holds only the channel's code.
//!
//! Finished, the rows become row groups for the archive ([`ReadingsBuilder::finish_groups`]):
//! one per UTC day (the table's date partition), rows ordered channel by channel (times and
//! counters then compress to almost nothing and a sensor's readings are contiguous), the
//! string columns as dictionary codes (`archive::coded`). Or one Arrow batch in arrival order
//! ([`ReadingsBuilder::finish`]) for callers that want the rows themselves.

use crate::archive::coded::{CodedStrings, NULL_CODE};
use crate::archive::datafile::{ColumnGroup, FileColumns, GroupColumn};
use crate::ingest::IngestError;
use crate::schema::SchemaSet;
use arrow::array::{ArrayRef, Float64Array, Float64Builder, Int32Array, Int64Array, RecordBatch};
use std::collections::HashMap;
use std::sync::Arc;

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

/// What readings of one channel share.
#[derive(Debug, Clone, PartialEq)]
struct ChannelKey {
    ts_source: String,
    sensor_id: String,
    quantity: String,
    unit: String,
    conversion: Option<String>,
}

/// The values of one reading besides its channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Values {
    pub ts_ns: i64,
    pub value: Option<f64>,
    pub raw_value: Option<f64>,
    pub quality: i32,
    pub seq: i64,
    pub source_line: i64,
}

const NS_PER_DAY: i64 = 86_400_000_000_000;

/// How `sensor_readings` files are encoded: times, counters and flags as deltas (a channel's
/// times step evenly, lines count up, flags are nearly all 0), values byte-stream split and
/// LZ4. LZ4 rather than zstd: a day of readings is a file of its own, and the parquet crate
/// makes a zstd compressor (and decompressor) per column chunk, which with the compression
/// itself took a fifth of the ingest (measured on the 5 M-line benchmark log: 4.6 s with zstd,
/// 3.7 s with LZ4; 8.2 against 11 bytes per reading).
pub const FILE_COLUMNS: FileColumns<'static> = FileColumns {
    dictionary: &[],
    encodings: &[
        ("ts_ns", parquet::basic::Encoding::DELTA_BINARY_PACKED),
        ("quality", parquet::basic::Encoding::DELTA_BINARY_PACKED),
        ("seq", parquet::basic::Encoding::DELTA_BINARY_PACKED),
        ("source_line", parquet::basic::Encoding::DELTA_BINARY_PACKED),
    ],
    types: &[],
    uncompressed: &["seq", "source_line", "quality"],
    compression: Some(parquet::basic::Compression::LZ4_RAW),
};

/// Builds the rows of one source file.
pub struct ReadingsBuilder {
    device_id: String,
    kind: String,
    source_sha256: String,
    keys: Vec<ChannelKey>,
    key_of_row: Vec<u32>,
    /// Labels of the rows since the last finish, and each row's code.
    labels: Vec<String>,
    label_codes: HashMap<String, u32>,
    last_label: u32,
    label_of_row: Vec<u32>,
    ts_ns: Vec<i64>,
    value: Float64Builder,
    raw_value: Float64Builder,
    quality: Vec<i32>,
    seq: Vec<i64>,
    line: Vec<i64>,
}

/// The columns taken out of the builder.
struct Taken {
    ts_ns: Vec<i64>,
    value: Float64Array,
    raw_value: Float64Array,
    quality: Vec<i32>,
    seq: Vec<i64>,
    line: Vec<i64>,
    key_of_row: Vec<u32>,
    labels: CodedStrings,
}

impl ReadingsBuilder {
    pub fn new(device_id: &str, kind: &str, source_sha256: &str) -> Self {
        ReadingsBuilder {
            device_id: device_id.into(),
            kind: kind.into(),
            source_sha256: source_sha256.into(),
            keys: Vec::new(),
            key_of_row: Vec::new(),
            labels: Vec::new(),
            label_codes: HashMap::new(),
            last_label: NULL_CODE,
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

    /// The UTC day of the first reading pushed since the last finish.
    pub fn first_date(&self) -> Option<i32> {
        self.ts_ns.first().map(|t| t.div_euclid(NS_PER_DAY) as i32)
    }

    /// The code of a channel (its readings' shared strings); the same strings, the same code.
    pub fn channel(
        &mut self,
        ts_source: &str,
        sensor_id: &str,
        quantity: &str,
        unit: &str,
        conversion: Option<&str>,
    ) -> u32 {
        let found = self.keys.iter().position(|k| {
            k.sensor_id == sensor_id
                && k.ts_source == ts_source
                && k.quantity == quantity
                && k.unit == unit
                && k.conversion.as_deref() == conversion
        });
        found.unwrap_or_else(|| {
            self.keys.push(ChannelKey {
                ts_source: ts_source.into(),
                sensor_id: sensor_id.into(),
                quantity: quantity.into(),
                unit: unit.into(),
                conversion: conversion.map(String::from),
            });
            self.keys.len() - 1
        }) as u32
    }

    /// The code of a label, valid until the next finish.
    pub fn label(&mut self, label: Option<&str>) -> u32 {
        let Some(l) = label else { return NULL_CODE };
        if self.last_label != NULL_CODE && self.labels[self.last_label as usize] == l {
            return self.last_label;
        }
        let code = match self.label_codes.get(l) {
            Some(&c) => c,
            None => {
                self.labels.push(l.to_string());
                let c = self.labels.len() as u32 - 1;
                self.label_codes.insert(l.to_string(), c);
                c
            }
        };
        self.last_label = code;
        code
    }

    /// Adds a reading of channel `channel` with label code `label` (see [`Self::channel`],
    /// [`Self::label`]).
    pub fn push_coded(&mut self, channel: u32, label: u32, v: Values) {
        self.key_of_row.push(channel);
        self.label_of_row.push(label);
        self.ts_ns.push(v.ts_ns);
        self.value.append_option(v.value);
        self.raw_value.append_option(v.raw_value);
        self.quality.push(v.quality);
        self.seq.push(v.seq);
        self.line.push(v.source_line);
    }

    pub fn push(&mut self, r: &Reading<'_>) {
        let ch = self.channel(r.ts_source, r.sensor_id, r.quantity, r.unit, r.conversion);
        let label = self.label(r.label);
        self.push_coded(
            ch,
            label,
            Values {
                ts_ns: r.ts_ns,
                value: r.value,
                raw_value: r.raw_value,
                quality: r.quality,
                seq: r.seq,
                source_line: r.source_line,
            },
        );
    }

    fn take(&mut self) -> Taken {
        self.label_codes.clear();
        self.last_label = NULL_CODE;
        Taken {
            ts_ns: std::mem::take(&mut self.ts_ns),
            value: self.value.finish(),
            raw_value: self.raw_value.finish(),
            quality: std::mem::take(&mut self.quality),
            seq: std::mem::take(&mut self.seq),
            line: std::mem::take(&mut self.line),
            key_of_row: std::mem::take(&mut self.key_of_row),
            labels: CodedStrings {
                values: std::mem::take(&mut self.labels),
                codes: std::mem::take(&mut self.label_of_row),
            },
        }
    }

    /// A channel column: one value per channel, deduplicated, coded per row.
    fn per_channel(&self, keys: &[u32], f: impl Fn(&ChannelKey) -> Option<&str>) -> CodedStrings {
        let mut values: Vec<String> = Vec::new();
        let remap: Vec<u32> = self
            .keys
            .iter()
            .map(|k| match f(k) {
                None => NULL_CODE,
                Some(v) => match values.iter().position(|x| x == v) {
                    Some(i) => i as u32,
                    None => {
                        values.push(v.to_string());
                        values.len() as u32 - 1
                    }
                },
            })
            .collect();
        CodedStrings {
            values,
            codes: keys.iter().map(|&k| remap[k as usize]).collect(),
        }
    }

    /// The file columns of `sensor_readings` (the table's, less its partition columns).
    fn file_columns(&self, t: Taken) -> Vec<GroupColumn> {
        let n = t.ts_ns.len();
        let k = &t.key_of_row;
        let coded = GroupColumn::Coded;
        vec![
            GroupColumn::Array(Arc::new(Int64Array::from(t.ts_ns))),
            coded(self.per_channel(k, |c| Some(&c.ts_source))),
            coded(CodedStrings::constant(&self.device_id, n)),
            coded(self.per_channel(k, |c| Some(&c.sensor_id))),
            coded(self.per_channel(k, |c| Some(&c.quantity))),
            GroupColumn::Array(Arc::new(t.value)),
            coded(self.per_channel(k, |c| Some(&c.unit))),
            GroupColumn::Array(Arc::new(t.raw_value)),
            GroupColumn::Array(Arc::new(Int32Array::from(t.quality))),
            GroupColumn::Array(Arc::new(Int64Array::from(t.seq))),
            coded(t.labels),
            coded(CodedStrings::constant(&self.source_sha256, n)),
            GroupColumn::Array(Arc::new(Int64Array::from(t.line))),
            coded(self.per_channel(k, |c| c.conversion.as_deref())),
        ]
    }

    /// The rows since the last finish as row groups, one per UTC day, each in channel order;
    /// the builder is empty afterwards.
    pub fn finish_groups(&mut self) -> Vec<ColumnGroup> {
        let t = self.take();
        let n = t.ts_ns.len();
        if n == 0 {
            return vec![];
        }
        // Sort by (day, channel), keeping arrival order within: a counting sort on the
        // channel code inside each day (days are nearly always one).
        let day = |x: &i64| x.div_euclid(NS_PER_DAY) as i32;
        let first_day = day(&t.ts_ns[0]);
        let one_day = t.ts_ns.iter().all(|x| day(x) == first_day);
        let days: Vec<i32> = if one_day {
            vec![]
        } else {
            t.ts_ns.iter().map(day).collect()
        };
        let in_day = |i: usize, d: i32| one_day || days[i] == d;
        let mut day_list: Vec<i32> = if one_day {
            vec![first_day]
        } else {
            days.clone()
        };
        day_list.sort_unstable();
        day_list.dedup();
        let channels = self.keys.len();
        let mut groups = Vec::new();
        let orders: Vec<(i32, Vec<u32>)> = day_list
            .iter()
            .map(|&day| {
                let mut counts = vec![0usize; channels + 1];
                for (i, &k) in t.key_of_row.iter().enumerate() {
                    if in_day(i, day) {
                        counts[k as usize + 1] += 1;
                    }
                }
                for c in 1..counts.len() {
                    counts[c] += counts[c - 1];
                }
                let mut order = vec![0u32; counts[channels]];
                for (i, &k) in t.key_of_row.iter().enumerate() {
                    if in_day(i, day) {
                        order[counts[k as usize]] = i as u32;
                        counts[k as usize] += 1;
                    }
                }
                (day, order)
            })
            .collect();
        let mut columns = Some(self.file_columns(t));
        let last = orders.len() - 1;
        for (n, (day, order)) in orders.into_iter().enumerate() {
            let date = chrono::DateTime::from_timestamp(day as i64 * 86_400, 0)
                .map(|d| d.format("%Y-%m-%d").to_string())
                .unwrap_or_default();
            groups.push(ColumnGroup {
                partition_values: vec![("kind".into(), self.kind.clone()), ("date".into(), date)],
                // The days' groups share the columns (each writes its own rows).
                columns: if n == last {
                    columns.take().unwrap_or_default()
                } else {
                    columns.clone().unwrap_or_default()
                },
                rows: order.len(),
                order: Some(order),
            });
        }
        groups
    }

    /// The rows since the last finish as one batch, in the order pushed; the builder is
    /// empty afterwards.
    pub fn finish(&mut self) -> Result<RecordBatch, IngestError> {
        let schema = SchemaSet::embedded()
            .get("sensor_readings")
            .map_err(|e| IngestError::new(std::path::Path::new("-"), "schema", e.to_string()))?;
        let t = self.take();
        let n = t.ts_ns.len();
        let dates: Vec<i32> = t
            .ts_ns
            .iter()
            .map(|x| x.div_euclid(NS_PER_DAY) as i32)
            .collect();
        let group = ColumnGroup {
            partition_values: vec![],
            columns: self.file_columns(t),
            rows: n,
            order: None,
        };
        let extra: Vec<(&str, ArrayRef)> = vec![
            (
                "kind",
                Arc::new(arrow::array::StringArray::from_iter_values(
                    std::iter::repeat_n(&self.kind, n),
                )),
            ),
            ("date", Arc::new(arrow::array::Date32Array::from(dates))),
        ];
        group
            .to_batch(schema, &extra)
            .map_err(|e| IngestError::new(std::path::Path::new("-"), "batch", e.to_string()))
    }
}
