//! The engine shared by the CSV sensor logs: lines with their number and byte offset, times
//! (Unix seconds, local date-times in an explicit time zone, seconds since a start), cells to
//! readings through a [`Layout`], and the faults found along the way (quality flags).
//!
//! A format module only says how a header maps to a [`Layout`] (see `formats.rs`).

pub use super::layout::{Channel, Conversion, Layout, Shape};
use super::readings::Values;
use super::times::time_and_flags;
pub use super::times::{local_to_utc, parse_local, parse_unix_seconds, time_of, Times};
use super::{quality, Reading, ReadingsBuilder, BATCH_ROWS};
use crate::archive::coded::NULL_CODE;
pub use crate::ingest::lines::{Lines, MAX_LINE_BYTES};
use crate::ingest::{Chunk, IngestError, Rejected, SourceContext};
use std::collections::{HashMap, VecDeque};

/// Why a data line is rejected (its reason in quarantine).
#[derive(Debug, thiserror::Error)]
pub enum LineError {
    #[error("expected {expected} fields as in the header, found {found}")]
    Fields { expected: usize, found: usize },
    #[error("time '{cell}' is not a {expected}")]
    Time {
        cell: String,
        expected: &'static str,
    },
    #[error("empty sensor id")]
    EmptySensorId,
    #[error("{sensor}: '{cell}' is not {what}")]
    NotANumber {
        sensor: String,
        cell: String,
        what: &'static str,
    },
}

const NS_PER_DAY: i64 = 86_400_000_000_000;

fn day_of(ts_ns: i64) -> i32 {
    ts_ns.div_euclid(NS_PER_DAY) as i32
}

/// Per-channel state of the ADC checks.
#[derive(Default)]
struct ChannelState {
    prev: Option<f64>,
    prev_diff: f64,
    run: u32,
}

/// Consecutive equal raw readings from which an ADC channel counts as stuck.
const STUCK_RUN: u32 = 20;
/// Readings remembered for duplicate detection: a restarted logger repeats recent lines.
const DUP_WINDOW: usize = 65_536;

/// Flags of the ADC checks for one raw reading of a channel.
fn adc_flags(st: &mut ChannelState, raw: f64, full: f64) -> i32 {
    let mut q = 0;
    if raw <= 0.0 || raw >= full {
        q |= quality::SATURATED;
    }
    if let Some(p) = st.prev {
        let d = raw - p;
        st.run = if d == 0.0 { st.run + 1 } else { 1 };
        // Noise swinging by a quarter of full scale each way: an unconnected input.
        if d.abs() > 0.25 * full
            && st.prev_diff.abs() > 0.25 * full
            && d.signum() != st.prev_diff.signum()
        {
            q |= quality::FLOATING;
        }
        st.prev_diff = d;
    } else {
        st.run = 1;
    }
    // A channel held at 0 or full scale is saturated; only one stuck elsewhere is stuck.
    if st.run >= STUCK_RUN && q & quality::SATURATED == 0 {
        q |= quality::STUCK;
    }
    st.prev = Some(raw);
    q
}

/// A channel of this file with what is worked out once for it.
struct FileChannel {
    spec: Channel,
    conversion_text: Option<String>,
    state: ChannelState,
    /// Its code in the builder (readings with the layout's time source).
    code: Option<u32>,
}

impl FileChannel {
    fn new(spec: Channel) -> Self {
        FileChannel {
            conversion_text: spec.conversion.describe(),
            spec,
            state: ChannelState::default(),
            code: None,
        }
    }

    fn code(&mut self, builder: &mut ReadingsBuilder, ts_source: &str) -> u32 {
        *self.code.get_or_insert_with(|| {
            builder.channel(
                ts_source,
                &self.spec.sensor_id,
                &self.spec.quantity,
                &self.spec.unit,
                self.conversion_text.as_deref(),
            )
        })
    }
}

/// A reading held back while its time is suspect: after a logger restart a Pi without a
/// real-time clock runs from its last shutdown time until NTP corrects it.
struct Held {
    ch: usize,
    ts_ns: i64,
    raw: Option<f64>,
    value: Option<f64>,
    quality: i32,
    seq: i64,
    label: Option<String>,
    line: i64,
}

/// Readings held at most after a restart; beyond, they are written with their logged times.
const HOLD_MAX: usize = 200_000;

/// The archived readings a file may repeat (sensor_id, ts_ns, raw_value rows) as (sensor,
/// time, raw value bits); a missing raw value is all bits set, as in the duplicate check.
pub fn prior_set(df: &polars::prelude::DataFrame) -> std::collections::HashSet<(String, i64, u64)> {
    let (Ok(ids), Ok(ts), Ok(raw)) = (
        df.column("sensor_id").and_then(|c| c.str().cloned()),
        df.column("ts_ns").and_then(|c| c.i64().cloned()),
        df.column("raw_value").and_then(|c| c.f64().cloned()),
    ) else {
        return Default::default();
    };
    ids.iter()
        .zip(ts.iter())
        .zip(raw.iter())
        .filter_map(|((i, t), r)| {
            Some((i?.to_string(), t?, r.map(f64::to_bits).unwrap_or(u64::MAX)))
        })
        .collect()
}

/// Streams the readings of a log with a known layout.
pub struct LogRows<'a> {
    ctx: &'a SourceContext,
    layout: Layout,
    lines: Lines,
    builder: ReadingsBuilder,
    out: VecDeque<Chunk>,
    seq: i64,
    done: bool,
    max_ts: Option<i64>,
    prev_ts: Option<i64>,
    channels: Vec<FileChannel>,
    /// Long logs: sensor id to its index in `channels`.
    by_sensor: HashMap<String, usize>,
    /// (channel, time, raw value bits) of the last readings, for duplicate detection.
    recent: VecDeque<(usize, i64, u64)>,
    /// (sensor, time, raw value bits) of the archived readings this file may repeat.
    prior: std::collections::HashSet<(String, i64, u64)>,
    line_channels: Vec<usize>,
    raws: Vec<Option<f64>>,
    /// Since a restart (a repeated header, or time going back): readings held until an NTP
    /// jump dates them, or the file ends.
    held: Option<Vec<Held>>,
    /// The last regular step between two times of the file.
    step_ns: i64,
    /// The current line, and where its cells are in it (reused from line to line).
    text: String,
    cells: Vec<(usize, usize)>,
    /// A quoted line's cells, unquoted one after another (see `csvcells::split_quoted`).
    unquoted: String,
}

impl<'a> LogRows<'a> {
    pub fn new(
        ctx: &'a SourceContext,
        layout: Layout,
        lines: Lines,
        device_id: &str,
        kind: &str,
    ) -> Self {
        let channels = match &layout.shape {
            Shape::Wide(chs) => chs.iter().cloned().map(FileChannel::new).collect(),
            Shape::Long { .. } => Vec::new(),
        };
        LogRows {
            builder: ReadingsBuilder::new(device_id, kind),
            ctx,
            layout,
            lines,
            out: VecDeque::new(),
            seq: 0,
            done: false,
            max_ts: None,
            prev_ts: None,
            channels,
            by_sensor: HashMap::new(),
            recent: VecDeque::new(),
            prior: ctx.prior_rows.as_deref().map(prior_set).unwrap_or_default(),
            line_channels: Vec::new(),
            raws: Vec::new(),
            held: None,
            step_ns: 0,
            text: String::new(),
            cells: Vec::new(),
            unquoted: String::new(),
        }
    }

    /// A restart: hold readings until their clock is known to be right.
    fn begin_hold(&mut self) {
        if self.held.is_none() {
            self.held = Some(Vec::new());
        }
    }

    /// Writes the held readings; with `shift_ns`, dated that much later (the clock ran from a
    /// stale time: NTP moved it by the jump less one regular step), as `inferred` times.
    fn release_held(&mut self, shift_ns: Option<i64>) {
        let Some(held) = self.held.take() else { return };
        for h in held {
            let dup = h.quality & quality::DUPLICATE != 0;
            let (ts_ns, ts_source, q) = match shift_ns {
                Some(d) if !dup => (h.ts_ns + d, "inferred", h.quality | quality::CLOCK_JUMP),
                _ => (h.ts_ns, self.layout.ts_source, h.quality),
            };
            let fc = &self.channels[h.ch];
            self.builder.push(&Reading {
                ts_ns,
                ts_source,
                sensor_id: &fc.spec.sensor_id,
                quantity: &fc.spec.quantity,
                value: h.value,
                unit: &fc.spec.unit,
                raw_value: h.raw,
                quality: q,
                seq: h.seq,
                label: h.label.as_deref(),
                source_line: h.line,
                conversion: fc.conversion_text.as_deref(),
            });
        }
    }

    fn time_of(&self, cell: &str) -> Result<(i64, i32), LineError> {
        time_and_flags(&self.layout.times, cell, self.prev_ts).ok_or_else(|| LineError::Time {
            cell: cell.to_string(),
            expected: match self.layout.times {
                Times::UnixSeconds => "Unix time in seconds",
                Times::Local(_) => "date-time (YYYY-MM-DD HH:MM:SS[.:]ffffff)",
                Times::Elapsed { .. } => "number of seconds",
            },
        })
    }

    /// Seen before: in the last readings of this file (only possible when time did not move
    /// on), or in the archive's readings of the file's span.
    fn is_duplicate(&mut self, ch: usize, ts: i64, raw: Option<f64>, advancing: bool) -> bool {
        let bits = raw.map(f64::to_bits).unwrap_or(u64::MAX);
        // Newest first, back to the first older time: a restart repeats the latest lines.
        let dup = (!advancing
            && self
                .recent
                .iter()
                .rev()
                .take_while(|k| k.1 >= ts)
                .any(|k| *k == (ch, ts, bits)))
            || (!self.prior.is_empty()
                && self
                    .prior
                    .contains(&(self.channels[ch].spec.sensor_id.clone(), ts, bits)));
        // A repeat is not remembered again: the newest entries stay the newest times.
        if !dup {
            if self.recent.len() >= DUP_WINDOW {
                self.recent.pop_front();
            }
            self.recent.push_back((ch, ts, bits));
        }
        dup
    }

    /// The channel of a long log's sensor, made from the template on first sight.
    fn long_channel(&mut self, sensor: &str) -> usize {
        if let Some(&i) = self.by_sensor.get(sensor) {
            return i;
        }
        let Shape::Long { template, .. } = &self.layout.shape else {
            unreachable!("long_channel is only called for long layouts")
        };
        self.channels.push(FileChannel::new(Channel {
            sensor_id: sensor.to_string(),
            ..template.clone()
        }));
        self.by_sensor
            .insert(sensor.to_string(), self.channels.len() - 1);
        self.channels.len() - 1
    }

    /// One data line: its readings, or the reason it is rejected.
    fn parse_line(&mut self, no: u64, text: &str) -> Result<(), LineError> {
        let mut cells = std::mem::take(&mut self.cells);
        cells.clear();
        let bytes = text.as_bytes();
        if memchr::memchr(b'"', bytes).is_some() {
            // Quoted cells (a label holding a comma): split properly, then parse the same way.
            let mut unquoted = std::mem::take(&mut self.unquoted);
            crate::ingest::csvcells::split_quoted(text, &mut unquoted, &mut cells);
            let r = self.parse_cells(no, &unquoted, &cells);
            (self.cells, self.unquoted) = (cells, unquoted);
            return r;
        }
        // Commas found in one vectorised scan of the line; a cell is trimmed only when it
        // starts or ends with whitespace (rare in logs).
        let mut start = 0;
        for end in memchr::memchr_iter(b',', bytes).chain(std::iter::once(bytes.len())) {
            let (mut a, mut b) = (start, end);
            let spacey = |c: u8| c.is_ascii_whitespace() || c >= 0x80; // non-ASCII: maybe a Unicode space
            if a < b && (spacey(bytes[a]) || spacey(bytes[b - 1])) {
                let cell = text[a..b].trim();
                a = cell.as_ptr() as usize - text.as_ptr() as usize;
                b = a + cell.len();
            }
            cells.push((a, b));
            start = end + 1;
        }
        let r = self.parse_cells(no, text, &cells);
        self.cells = cells;
        r
    }

    fn parse_cells(
        &mut self,
        no: u64,
        text: &str,
        cells: &[(usize, usize)],
    ) -> Result<(), LineError> {
        let field = |i: usize| &text[cells[i].0..cells[i].1];
        if cells.len() != self.layout.fields {
            return Err(LineError::Fields {
                expected: self.layout.fields,
                found: cells.len(),
            });
        }
        let (ts_ns, time_flags) = self.time_of(field(self.layout.time_col))?;
        // One batch per day (the table's date partition), so the writer need not divide it.
        if self
            .builder
            .first_date()
            .is_some_and(|d| d != day_of(ts_ns))
        {
            self.flush();
        }
        self.line_channels.clear();
        match &self.layout.shape {
            Shape::Wide(_) => self.line_channels.extend(0..self.channels.len()),
            Shape::Long { sensor_col, .. } => {
                let sensor = field(*sensor_col);
                if sensor.is_empty() {
                    return Err(LineError::EmptySensorId);
                }
                let i = self.long_channel(sensor);
                self.line_channels.push(i);
            }
        }
        self.raws.clear();
        for &i in &self.line_channels {
            let ch = &self.channels[i].spec;
            let cell = field(ch.col);
            let raw = if cell.is_empty() {
                None
            } else {
                let v: f64 = fast_float2::parse(cell).map_err(|_| LineError::NotANumber {
                    sensor: ch.sensor_id.clone(),
                    cell: cell.to_string(),
                    what: "a number",
                })?;
                if !v.is_finite() {
                    return Err(LineError::NotANumber {
                        sensor: ch.sensor_id.clone(),
                        cell: cell.to_string(),
                        what: "a finite number",
                    });
                }
                Some(v)
            };
            self.raws.push(raw);
        }
        // Clock: backwards past the newest time seen, or forwards by more than max_gap.
        let advancing = self.max_ts.is_none_or(|m| ts_ns > m);
        let backwards = self.max_ts.is_some_and(|m| ts_ns < m - 1_000_000_000);
        let forwards = self
            .prev_ts
            .is_some_and(|p| ts_ns > p + self.layout.max_gap_ns);
        let label = self.layout.label_col.map(field).filter(|l| !l.is_empty());
        if backwards {
            self.begin_hold();
        }
        if forwards && self.held.is_some() {
            let last = self.prev_ts.unwrap_or(ts_ns);
            self.release_held(Some(ts_ns - last - self.step_ns));
        } else if let (Some(p), false) = (self.prev_ts, forwards) {
            if ts_ns > p {
                self.step_ns = ts_ns - p;
            }
        }
        let label_code = if self.held.is_none() {
            self.builder.label(label)
        } else {
            NULL_CODE
        };
        for k in 0..self.line_channels.len() {
            let (i, raw) = (self.line_channels[k], self.raws[k]);
            let mut q = time_flags;
            if self.is_duplicate(i, ts_ns, raw, advancing) {
                q |= quality::DUPLICATE;
            } else if backwards || forwards {
                q |= quality::CLOCK_JUMP;
            }
            let fc = &mut self.channels[i];
            let value = match raw {
                None => {
                    q |= quality::MISSING;
                    None
                }
                Some(r) => {
                    if fc.spec.sentinels.contains(&r) {
                        q |= quality::SENTINEL;
                    }
                    let v = fc.spec.conversion.apply(r);
                    if q & quality::SENTINEL == 0 {
                        if let Some((lo, hi)) = fc.spec.valid {
                            if !(lo..=hi).contains(&v) {
                                q |= quality::OUT_OF_RANGE;
                            }
                        }
                    }
                    if let Some(full) = fc.spec.adc_full_scale {
                        q |= adc_flags(&mut fc.state, r, full);
                    }
                    Some(v)
                }
            };
            if let Some(held) = &mut self.held {
                held.push(Held {
                    ch: i,
                    ts_ns,
                    raw,
                    value,
                    quality: q,
                    seq: self.seq,
                    label: label.map(String::from),
                    line: no as i64,
                });
                continue;
            }
            let code = fc.code(&mut self.builder, self.layout.ts_source);
            self.builder.push_coded(
                code,
                label_code,
                Values {
                    ts_ns,
                    value,
                    raw_value: raw,
                    quality: q,
                    seq: self.seq,
                    source_line: no as i64,
                },
            );
        }
        if self.held.as_ref().is_some_and(|h| h.len() >= HOLD_MAX) {
            self.release_held(None);
        }
        self.max_ts = Some(self.max_ts.map_or(ts_ns, |m| m.max(ts_ns)));
        self.prev_ts = Some(ts_ns);
        self.seq += 1;
        Ok(())
    }

    fn flush(&mut self) {
        for group in self.builder.finish_groups() {
            self.out.push_back(Chunk::Group {
                table: crate::schema::tables::SENSOR_READINGS,
                group,
            });
        }
    }

    fn fill(&mut self) -> Result<(), IngestError> {
        while self.out.is_empty() && !self.done {
            let mut text = std::mem::take(&mut self.text);
            let line = self.lines.read_line(self.ctx, &mut text);
            let r = self.line(line, &text);
            self.text = text;
            r?;
        }
        Ok(())
    }

    /// Handles one line of the file (None: its end).
    fn line(
        &mut self,
        line: Result<Option<(u64, u64, bool)>, IngestError>,
        text: &str,
    ) -> Result<(), IngestError> {
        let Some((no, off, terminated)) = line? else {
            self.done = true;
            self.release_held(None);
            self.flush();
            return Ok(());
        };
        if text.trim().is_empty() || text.starts_with('#') {
            return Ok(());
        }
        if text.trim() == self.layout.header_line {
            self.begin_hold();
            self.out.push_back(Chunk::Rejected(Rejected::line(
                crate::schema::tables::SENSOR_READINGS,
                no,
                off,
                text,
                "header line repeated mid-file (a logger restart?)",
            )));
            return Ok(());
        }
        if let Err(reason) = self.parse_line(no, text) {
            let reason = if terminated {
                reason.to_string()
            } else {
                format!("truncated last line (no line end): {reason}")
            };
            self.out.push_back(Chunk::Rejected(Rejected::line(
                crate::schema::tables::SENSOR_READINGS,
                no,
                off,
                text,
                reason,
            )));
        }
        if self.builder.len() >= BATCH_ROWS {
            self.flush();
        }
        Ok(())
    }
}

impl Iterator for LogRows<'_> {
    type Item = Result<Chunk, IngestError>;

    fn next(&mut self) -> Option<Self::Item> {
        if let Err(e) = self.fill() {
            self.done = true;
            self.out.clear();
            return Some(Err(e));
        }
        self.out.pop_front().map(Ok)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions() {
        assert_eq!(Conversion::Scale(10.0).apply(37.05), 370.5);
        assert_eq!(
            Conversion::Affine {
                offset: 512000.0,
                divisor: 1000.0
            }
            .apply(512250.0),
            0.25
        );
        assert!(
            (Conversion::Adc {
                bits: 10,
                vref: 3.3
            }
            .apply(1023.0)
                - 3.3)
                .abs()
                < 1e-12
        );
    }
}
