//! The rows of `sensor_readings` as the format modules produce them, gathered column by
//! column. What repeats (device, source, and a channel's time source, sensor, quantity, unit
//! and conversion) is kept once per channel, and a row holds only the channel's code.
//!
//! Rows are kept channel by channel, and finished they become row groups for the archive
//! ([`ReadingsBuilder::finish_groups`]): one per UTC day (in the table's month partition), the
//! rows channel after channel (times and counters then compress to almost nothing, a sensor's
//! readings are contiguous, and a channel's strings are one run), the string columns as
//! dictionary codes (`archive::coded`), the source's column left to the driver (lineage). Or
//! one Arrow batch ([`ReadingsBuilder::finish`]).

use crate::archive::coded::{CodedStrings, Codes, NULL_CODE};
use crate::archive::datafile::{ColumnGroup, GroupColumn};
use arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array};
use arrow::buffer::NullBuffer;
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

/// The rows of one channel in the current group.
#[derive(Default)]
struct ChannelRows {
    ts_ns: Vec<i64>,
    value: Vec<f64>,
    value_ok: Vec<bool>,
    raw_value: Vec<f64>,
    raw_ok: Vec<bool>,
    quality: Vec<i32>,
    seq: Vec<i64>,
    line: Vec<i64>,
    label: Vec<u32>,
}

impl ChannelRows {
    fn clear(&mut self) {
        self.ts_ns.clear();
        self.value.clear();
        self.value_ok.clear();
        self.raw_value.clear();
        self.raw_ok.clear();
        self.quality.clear();
        self.seq.clear();
        self.line.clear();
        self.label.clear();
    }
}

/// Builds the rows of one source file.
pub struct ReadingsBuilder {
    device_id: String,
    kind: String,
    keys: Vec<ChannelKey>,
    /// Rows of the current group (one UTC day), per channel code.
    channels: Vec<ChannelRows>,
    rows: usize,
    day: Option<i32>,
    /// Groups of earlier days, finished when a reading of another day came.
    ready: Vec<ColumnGroup>,
    /// Labels (codes valid until [`Self::finish_groups`]).
    labels: Vec<String>,
    label_codes: HashMap<String, u32>,
    last_label: u32,
}

fn day_of(ts_ns: i64) -> i32 {
    ts_ns.div_euclid(NS_PER_DAY) as i32
}

/// Concatenates one column of every channel.
fn concat<T: Copy>(chs: &[ChannelRows], f: impl Fn(&ChannelRows) -> &Vec<T>) -> Vec<T> {
    let mut out = Vec::with_capacity(chs.iter().map(|c| f(c).len()).sum());
    for c in chs {
        out.extend_from_slice(f(c));
    }
    out
}

/// A float column with its nulls.
fn floats(values: Vec<f64>, ok: Vec<bool>) -> Float64Array {
    let nulls = ok.contains(&false).then(|| NullBuffer::from(ok));
    Float64Array::new(values.into(), nulls)
}

impl ReadingsBuilder {
    pub fn new(device_id: &str, kind: &str) -> Self {
        ReadingsBuilder {
            device_id: device_id.into(),
            kind: kind.into(),
            keys: Vec::new(),
            channels: Vec::new(),
            rows: 0,
            day: None,
            ready: Vec::new(),
            labels: Vec::new(),
            label_codes: HashMap::new(),
            last_label: NULL_CODE,
        }
    }

    /// Rows pushed since the last finish.
    pub fn len(&self) -> usize {
        self.rows + self.ready.iter().map(|g| g.rows).sum::<usize>()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The UTC day of the readings of the current group.
    pub fn first_date(&self) -> Option<i32> {
        self.day.filter(|_| self.rows > 0)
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
            self.channels.push(ChannelRows::default());
            self.keys.len() - 1
        }) as u32
    }

    /// The code of a label, valid until the next [`Self::finish_groups`].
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
    /// [`Self::label`]). A reading of another UTC day than the ones before ends the group.
    pub fn push_coded(&mut self, channel: u32, label: u32, v: Values) {
        let day = day_of(v.ts_ns);
        if self.day != Some(day) {
            if self.rows > 0 {
                let g = self.take_group();
                self.ready.push(g);
            }
            self.day = Some(day);
        }
        let c = &mut self.channels[channel as usize];
        c.ts_ns.push(v.ts_ns);
        c.value.push(v.value.unwrap_or(0.0));
        c.value_ok.push(v.value.is_some());
        c.raw_value.push(v.raw_value.unwrap_or(0.0));
        c.raw_ok.push(v.raw_value.is_some());
        c.quality.push(v.quality);
        c.seq.push(v.seq);
        c.line.push(v.source_line);
        c.label.push(label);
        self.rows += 1;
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

    /// A column with one value per channel: runs of the channels' row counts.
    fn per_channel(&self, f: impl Fn(&ChannelKey) -> Option<&str>) -> CodedStrings {
        let mut values: Vec<String> = Vec::new();
        let runs = self
            .keys
            .iter()
            .zip(&self.channels)
            .map(|(k, c)| {
                let code = match f(k) {
                    None => NULL_CODE,
                    Some(v) => match values.iter().position(|x| x == v) {
                        Some(i) => i as u32,
                        None => {
                            values.push(v.to_string());
                            values.len() as u32 - 1
                        }
                    },
                };
                (code, c.ts_ns.len())
            })
            .collect();
        CodedStrings {
            values,
            codes: Codes::Runs(runs),
        }
    }

    /// The current group (the file columns of `sensor_readings`: the table's, less its
    /// partition columns); the channels are empty afterwards.
    fn take_group(&mut self) -> ColumnGroup {
        let n = self.rows;
        let month = self
            .day
            .and_then(|d| chrono::DateTime::from_timestamp(d as i64 * 86_400, 0))
            .map(|d| d.format("%Y-%m").to_string())
            .unwrap_or_default();
        let date = arrow::array::Date32Array::from(vec![self.day.unwrap_or_default(); n]);
        let chs = &self.channels;
        let coded = GroupColumn::Coded;
        let array = |a: ArrayRef| GroupColumn::Array(a);
        let columns = vec![
            array(Arc::new(Int64Array::from(concat(chs, |c| &c.ts_ns)))),
            coded(self.per_channel(|c| Some(&c.ts_source))),
            coded(CodedStrings::constant(&self.device_id, n)),
            coded(self.per_channel(|c| Some(&c.sensor_id))),
            coded(self.per_channel(|c| Some(&c.quantity))),
            array(Arc::new(floats(
                concat(chs, |c| &c.value),
                concat(chs, |c| &c.value_ok),
            ))),
            coded(self.per_channel(|c| Some(&c.unit))),
            array(Arc::new(floats(
                concat(chs, |c| &c.raw_value),
                concat(chs, |c| &c.raw_ok),
            ))),
            array(Arc::new(Int32Array::from(concat(chs, |c| &c.quality)))),
            array(Arc::new(Int64Array::from(concat(chs, |c| &c.seq)))),
            coded(CodedStrings {
                values: self.labels.clone(),
                codes: Codes::Rows(concat(chs, |c| &c.label)),
            }),
            // Lineage: the driver fills in the source.
            GroupColumn::Source { rows: n },
            array(Arc::new(Int64Array::from(concat(chs, |c| &c.line)))),
            array(Arc::new(date)),
            coded(self.per_channel(|c| c.conversion.as_deref())),
        ];
        // Kept with their capacity: the next day's rows need no new memory.
        self.channels.iter_mut().for_each(ChannelRows::clear);
        self.rows = 0;
        ColumnGroup {
            partition_values: vec![("kind".into(), self.kind.clone()), ("month".into(), month)],
            columns,
            rows: n,
        }
    }

    /// The rows since the last finish as one batch of `sensor_readings` naming
    /// `source_sha256` (channel after channel within each day): for callers that write rows
    /// through the Delta writer; the builder is empty afterwards.
    pub fn finish(
        &mut self,
        source_sha256: &str,
    ) -> Result<arrow::array::RecordBatch, arrow::error::ArrowError> {
        let schema = crate::schema::SchemaSet::embedded()
            .get(crate::schema::tables::SENSOR_READINGS)
            .map_err(|e| arrow::error::ArrowError::SchemaError(e.to_string()))?
            .clone();
        let source = crate::archive::datafile::SourceSha::Known(source_sha256.to_string());
        let batches = self
            .finish_groups()
            .into_iter()
            .map(|g| g.with_source(&source).to_batch(&schema, &[]))
            .collect::<Result<Vec<_>, _>>()?;
        arrow::compute::concat_batches(&schema.arrow_schema(), &batches)
    }

    /// The rows since the last finish as row groups, one per UTC day; the builder is empty
    /// afterwards.
    pub fn finish_groups(&mut self) -> Vec<ColumnGroup> {
        let mut groups = std::mem::take(&mut self.ready);
        if self.rows > 0 {
            groups.push(self.take_group());
        }
        self.labels.clear();
        self.label_codes.clear();
        self.last_label = NULL_CODE;
        groups
    }
}
