//! HC-SR04 ultrasonic logs, wide CSV: `Time,<sensor>...[,ObjectClass]`, Time in Unix seconds,
//! one column of distances in centimetres per sensor, an optional label column.
//!
//! Each cell becomes one reading in millimetres; the cell's text is kept as `raw_value` (cm).
//! Valid range 20–4000 mm: outside it the reading is flagged `OUT_OF_RANGE`; the timeout
//! values 0 and −1 are flagged `SENTINEL`; an empty cell is a null value flagged `MISSING`.
//! A line that cannot be read (wrong field count, a time or number that does not parse, a
//! header repeated mid-file, a truncated last line) goes to quarantine whole.

use super::{quality, Reading, ReadingsBuilder, SensorOptions, BATCH_ROWS};
use crate::ingest::{Chunk, IngestError, Reader, Rejected, SourceContext};
use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufRead, BufReader};

pub const FORMAT: &str = "hcsr04-wide-csv";
const LABEL_COLUMNS: [&str; 3] = ["objectclass", "label", "class"];
const MIN_MM: f64 = 20.0;
const MAX_MM: f64 = 4000.0;

pub struct Hcsr04Reader {
    opts: SensorOptions,
}

impl Hcsr04Reader {
    pub fn new(opts: SensorOptions) -> Self {
        Hcsr04Reader { opts }
    }
}

/// The columns of a wide header.
#[derive(Debug, Clone)]
struct Layout {
    header_line: String,
    fields: usize,
    time: usize,
    label: Option<usize>,
    /// (column index, sensor id)
    sensors: Vec<(usize, String)>,
}

fn layout(header: &str) -> Option<Layout> {
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let time = names.iter().position(|n| n.eq_ignore_ascii_case("time"))?;
    let label = names
        .iter()
        .position(|n| LABEL_COLUMNS.contains(&n.to_ascii_lowercase().as_str()));
    let sensors: Vec<(usize, String)> = names
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != time && Some(*i) != label)
        .map(|(i, n)| (i, n.to_string()))
        .collect();
    if sensors.is_empty() || sensors.iter().any(|(_, n)| n.is_empty()) {
        return None;
    }
    Some(Layout {
        header_line: header.trim().to_string(),
        fields: names.len(),
        time,
        label,
        sensors,
    })
}

/// Reads lines with their 1-based number and byte offset, without holding the file.
struct Lines {
    reader: BufReader<File>,
    buf: Vec<u8>,
    line_no: u64,
    offset: u64,
}

impl Lines {
    /// (line number, byte offset, text without line ending, ended with a newline)
    fn next_line(&mut self) -> std::io::Result<Option<(u64, u64, String, bool)>> {
        self.buf.clear();
        let n = self.reader.read_until(b'\n', &mut self.buf)?;
        if n == 0 {
            return Ok(None);
        }
        let start = self.offset;
        self.offset += n as u64;
        self.line_no += 1;
        let terminated = self.buf.ends_with(b"\n");
        let text = String::from_utf8_lossy(&self.buf);
        let text = text.trim_end_matches(['\n', '\r']).to_string();
        Ok(Some((self.line_no, start, text, terminated)))
    }
}

fn open_lines(ctx: &SourceContext) -> Result<Lines, IngestError> {
    let f =
        File::open(&ctx.path).map_err(|e| IngestError::new(&ctx.path, "open", e.to_string()))?;
    Ok(Lines {
        reader: BufReader::with_capacity(1 << 16, f),
        buf: Vec::new(),
        line_no: 0,
        offset: 0,
    })
}

/// The header (first non-blank line) and the lines reader positioned after it.
fn read_header(ctx: &SourceContext) -> Result<Option<(Layout, Lines)>, IngestError> {
    let mut lines = open_lines(ctx)?;
    loop {
        let next = lines.next_line().map_err(|e| {
            IngestError::new(
                &ctx.path,
                format!("line {}", lines.line_no + 1),
                e.to_string(),
            )
        })?;
        let Some((no, off, text, _)) = next else {
            return Ok(None);
        };
        if text.trim().is_empty() {
            continue;
        }
        let layout = layout(&text).ok_or_else(|| {
            IngestError::new(
                &ctx.path,
                format!("line {no}, byte {off}"),
                format!(
                    "not an HC-SR04 wide CSV: the header must be Time,<sensor>...[,ObjectClass]; found '{}'",
                    text.chars().take(120).collect::<String>()
                ),
            )
        })?;
        return Ok(Some((layout, lines)));
    }
}

impl Reader for Hcsr04Reader {
    fn kind(&self) -> &str {
        &self.opts.kind
    }

    fn table(&self) -> &'static str {
        "sensor_readings"
    }

    fn detect(&self, ctx: &SourceContext) -> Result<String, IngestError> {
        read_header(ctx).map(|_| FORMAT.to_string())
    }

    fn read<'a>(
        &'a self,
        ctx: &'a SourceContext,
    ) -> Result<Box<dyn Iterator<Item = Result<Chunk, IngestError>> + 'a>, IngestError> {
        let Some((layout, lines)) = read_header(ctx)? else {
            return Ok(Box::new(std::iter::empty()));
        };
        Ok(Box::new(WideRows {
            ctx,
            layout,
            lines,
            builder: ReadingsBuilder::new(&self.opts.device_id, &self.opts.kind, &ctx.sha256),
            out: VecDeque::new(),
            seq: 0,
            done: false,
        }))
    }
}

struct WideRows<'a> {
    ctx: &'a SourceContext,
    layout: Layout,
    lines: Lines,
    builder: ReadingsBuilder,
    out: VecDeque<Chunk>,
    seq: i64,
    done: bool,
}

/// Unix seconds (integer or decimal) to nanoseconds, exactly for integers.
fn parse_unix_seconds(s: &str) -> Option<i64> {
    if let Ok(secs) = s.parse::<i64>() {
        return secs.checked_mul(1_000_000_000);
    }
    let f: f64 = s.parse().ok()?;
    let ns = (f * 1e9).round();
    (f.is_finite() && ns.abs() < 9.2e18).then_some(ns as i64)
}

fn flags_for_cm(raw_cm: f64) -> i32 {
    if raw_cm == 0.0 || raw_cm == -1.0 {
        quality::SENTINEL
    } else {
        let mm = raw_cm * 10.0;
        if (MIN_MM..=MAX_MM).contains(&mm) {
            0
        } else {
            quality::OUT_OF_RANGE
        }
    }
}

impl WideRows<'_> {
    /// One data line: its readings, or the reason it is rejected.
    fn parse_line(&mut self, no: u64, text: &str) -> Result<(), String> {
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        if fields.len() != self.layout.fields {
            return Err(format!(
                "expected {} fields as in the header, found {}",
                self.layout.fields,
                fields.len()
            ));
        }
        let time = fields[self.layout.time];
        let ts_ns = parse_unix_seconds(time)
            .ok_or_else(|| format!("Time '{time}' is not a Unix time in seconds"))?;
        let mut cells = Vec::with_capacity(self.layout.sensors.len());
        for (i, name) in &self.layout.sensors {
            let cell = fields[*i];
            let raw = if cell.is_empty() {
                None
            } else {
                let v: f64 = cell
                    .parse()
                    .map_err(|_| format!("{name}: '{cell}' is not a number"))?;
                if !v.is_finite() {
                    return Err(format!("{name}: '{cell}' is not a finite number"));
                }
                Some(v)
            };
            cells.push(raw);
        }
        let label = self
            .layout
            .label
            .map(|i| fields[i])
            .filter(|l| !l.is_empty());
        for ((_, name), raw) in self.layout.sensors.iter().zip(cells) {
            let (value, q) = match raw {
                None => (None, quality::MISSING),
                Some(cm) => (Some(cm * 10.0), flags_for_cm(cm)),
            };
            self.builder.push(&Reading {
                ts_ns,
                ts_source: "host_wall",
                sensor_id: name,
                quantity: "distance",
                value,
                unit: "mm",
                raw_value: raw,
                quality: q,
                seq: self.seq,
                label,
                source_line: no as i64,
            });
        }
        self.seq += 1;
        Ok(())
    }

    fn fill(&mut self) -> Result<(), IngestError> {
        while self.out.is_empty() && !self.done {
            let next = self.lines.next_line().map_err(|e| {
                IngestError::new(
                    &self.ctx.path,
                    format!(
                        "line {}, byte {}",
                        self.lines.line_no + 1,
                        self.lines.offset
                    ),
                    e.to_string(),
                )
            })?;
            let Some((no, off, text, terminated)) = next else {
                self.done = true;
                if !self.builder.is_empty() {
                    let b = self
                        .builder
                        .finish()
                        .map_err(|e| IngestError::new(&self.ctx.path, "batch", e.message))?;
                    self.out.push_back(Chunk::Rows {
                        table: "sensor_readings",
                        batch: b,
                    });
                }
                break;
            };
            if text.trim().is_empty() {
                continue;
            }
            if text.trim() == self.layout.header_line {
                self.out.push_back(Chunk::Rejected(Rejected::line(
                    "sensor_readings",
                    no,
                    off,
                    &text,
                    "header line repeated mid-file (a logger restart?)",
                )));
                continue;
            }
            if let Err(reason) = self.parse_line(no, &text) {
                let reason = if terminated {
                    reason
                } else {
                    format!("truncated last line (no line end): {reason}")
                };
                self.out.push_back(Chunk::Rejected(Rejected::line(
                    "sensor_readings",
                    no,
                    off,
                    &text,
                    reason,
                )));
            }
            if self.builder.len() >= BATCH_ROWS {
                let b = self
                    .builder
                    .finish()
                    .map_err(|e| IngestError::new(&self.ctx.path, "batch", e.message))?;
                self.out.push_back(Chunk::Rows {
                    table: "sensor_readings",
                    batch: b,
                });
            }
        }
        Ok(())
    }
}

impl Iterator for WideRows<'_> {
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
    use arrow::array::{Array, AsArray};
    use arrow::datatypes::{Float64Type, Int32Type, Int64Type};

    fn read_all(text: &[u8]) -> (Vec<arrow::array::RecordBatch>, Vec<Rejected>) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.csv");
        std::fs::write(&path, text).unwrap();
        let ctx = SourceContext {
            path,
            sha256: "x".into(),
        };
        let reader = Hcsr04Reader::new(SensorOptions {
            kind: "ultrasonic".into(),
            device_id: "pi".into(),
        });
        reader.detect(&ctx).unwrap();
        let (mut batches, mut rejected) = (vec![], vec![]);
        for c in reader.read(&ctx).unwrap() {
            match c.unwrap() {
                Chunk::Rows { batch, .. } => batches.push(batch),
                Chunk::Rejected(r) => rejected.push(r),
            }
        }
        (batches, rejected)
    }

    #[test]
    fn wide_rows_become_long_readings_in_mm_with_flags() {
        let text = b"Time,S1,S2,ObjectClass\n1609430059,37.05,5073.14,A\n1609430060,0,,B\n1609430061,1.5,400,\n";
        let (batches, rejected) = read_all(text);
        assert!(rejected.is_empty());
        let b = &batches[0];
        assert_eq!(b.num_rows(), 6);
        let value = b
            .column_by_name("value")
            .unwrap()
            .as_primitive::<Float64Type>();
        let raw = b
            .column_by_name("raw_value")
            .unwrap()
            .as_primitive::<Float64Type>();
        let q = b
            .column_by_name("quality")
            .unwrap()
            .as_primitive::<Int32Type>();
        let ts = b
            .column_by_name("ts_ns")
            .unwrap()
            .as_primitive::<Int64Type>();
        assert!((value.value(0) - 370.5).abs() < 1e-9);
        assert_eq!(raw.value(0), 37.05);
        assert_eq!(q.value(0), 0);
        assert_eq!(q.value(1), quality::OUT_OF_RANGE); // 50 m echo
        assert_eq!(q.value(2), quality::SENTINEL); // 0 = timeout
        assert!(value.is_null(3));
        assert_eq!(q.value(3), quality::MISSING);
        assert_eq!(q.value(4), quality::OUT_OF_RANGE); // 15 mm, under 20 mm
        assert_eq!(q.value(5), 0); // exactly 4000 mm is valid
        assert_eq!(ts.value(0), 1_609_430_059_000_000_000);
        let label = b.column_by_name("label").unwrap().as_string::<i32>();
        assert_eq!(label.value(0), "A");
        assert!(label.is_null(4));
        let date = b
            .column_by_name("date")
            .unwrap()
            .as_primitive::<arrow::datatypes::Date32Type>();
        assert_eq!(date.value(0), 18627); // 2020-12-31
    }

    #[test]
    fn bad_lines_are_quarantined_with_line_and_offset() {
        let text = b"Time,S1,S2\n1,100,100\nTime,S1,S2\nabc,1,2\n3,1\n4,x,2\n5,100";
        let (batches, rejected) = read_all(text);
        assert_eq!(batches.iter().map(|b| b.num_rows()).sum::<usize>(), 2);
        let reasons: Vec<(i64, &str)> = rejected
            .iter()
            .map(|r| (r.line.unwrap(), r.reason.as_str()))
            .collect();
        assert_eq!(reasons.len(), 5, "{reasons:?}");
        assert!(reasons[0].0 == 3 && reasons[0].1.contains("header"));
        assert!(reasons[1].0 == 4 && reasons[1].1.contains("Time 'abc'"));
        assert!(reasons[2].0 == 5 && reasons[2].1.contains("expected 3 fields"));
        assert!(reasons[3].0 == 6 && reasons[3].1.contains("S1: 'x'"));
        assert!(reasons[4].0 == 7 && reasons[4].1.contains("truncated"));
        assert_eq!(rejected[0].byte_offset, Some(21));
        assert_eq!(rejected[0].raw.as_deref(), Some("Time,S1,S2"));
    }

    #[test]
    fn not_a_wide_csv_is_an_error_naming_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.csv");
        std::fs::write(&path, b"\nfoo,bar\n1,2\n").unwrap();
        let ctx = SourceContext {
            path: path.clone(),
            sha256: "x".into(),
        };
        let r = Hcsr04Reader::new(SensorOptions {
            kind: "ultrasonic".into(),
            device_id: "pi".into(),
        });
        let e = r.detect(&ctx).unwrap_err().to_string();
        assert!(
            e.contains("x.csv") && e.contains("line 2") && e.contains("Time"),
            "{e}"
        );
    }

    #[test]
    fn empty_file_reads_nothing() {
        let (batches, rejected) = read_all(b"");
        assert!(batches.is_empty() && rejected.is_empty());
    }
}
