//! The sensor log formats: how each kind's header (and its first lines, where a unit must be
//! decided from the range) maps to a [`Layout`]. The formats are written down in the README
//! ("Sensor logs").

use super::csvlog::{Channel, Conversion, Layout, Lines, LogRows, Shape, Times};
use super::SensorOptions;
use crate::ingest::{Chunks, IngestError, PriorQuery, Reader, SourceContext};

/// Why a log's header (and first lines) cannot be read as its kind's format.
#[derive(Debug, thiserror::Error)]
pub enum HeaderError {
    #[error("column '{name}' ({option}) is not in the header '{header}'")]
    MissingColumn {
        name: String,
        option: &'static str,
        header: String,
    },
    #[error("the column mapping leaves no sensor column")]
    NothingLeft,
    #[error("rename applies to wide logs (a long log names its sensors in a column)")]
    RenameOnLongLog,
    #[error("no {wanted} column in header '{header}'")]
    NoColumn {
        wanted: &'static str,
        header: String,
    },
    #[error("no {what} columns in header '{header}'")]
    NoChannels { what: &'static str, header: String },
    #[error("times such as '{example}' are local times without a zone: give the logger's --timezone (e.g. Europe/Copenhagen)")]
    LocalTimesWithoutZone { example: String },
    #[error("unit '{0}' of ultrasonic distances is not one of mm, cm, m")]
    UnknownUnit(String),
    #[error(
        "the force-tester log needs its start time: give --start-time or a '# start: <time>' line"
    )]
    NoStartTime,
    #[error(transparent)]
    StartTime(#[from] super::OptionError),
    #[error("sensor kind '{0}' has no format")]
    UnknownKind(String),
    #[error("the header has {found} columns; a sensor log has at most {MAX_COLUMNS}")]
    TooManyColumns { found: usize },
}

/// Columns a log's header may have: more is not a sensor log (and would cost a channel each).
pub const MAX_COLUMNS: usize = 4096;

/// Lines looked at before reading, to decide units and time formats.
const PEEK_LINES: usize = 64;
const SIX_HOURS_NS: i64 = 6 * 3600 * 1_000_000_000;

/// The header, the `#` preamble before it, the first data lines, and a reader after the header.
struct Head {
    header: String,
    header_line_no: u64,
    header_offset: u64,
    preamble: Vec<String>,
    first: Vec<Vec<String>>,
}

fn read_head(ctx: &SourceContext) -> Result<Option<Head>, IngestError> {
    let mut lines = Lines::open(ctx)?;
    let mut preamble = Vec::new();
    let mut head: Option<Head> = None;
    while let Some((no, off, text, _)) = lines.next_line(ctx)? {
        if text.trim().is_empty() {
            continue;
        }
        match &mut head {
            None if text.starts_with('#') => {
                preamble.push(text.trim_start_matches('#').trim().to_string())
            }
            None => {
                head = Some(Head {
                    header: text.trim().to_string(),
                    header_line_no: no,
                    header_offset: off,
                    preamble: std::mem::take(&mut preamble),
                    first: Vec::new(),
                })
            }
            Some(h) => {
                if text.trim() != h.header {
                    h.first.push(crate::ingest::csvcells::cells(&text));
                }
                if h.first.len() >= PEEK_LINES {
                    break;
                }
            }
        }
    }
    Ok(head)
}

fn names(header: &str) -> Vec<String> {
    crate::ingest::csvcells::cells(header)
}

fn find(names: &[String], wanted: &[&str]) -> Option<usize> {
    names
        .iter()
        .position(|n| wanted.contains(&n.to_ascii_lowercase().as_str()))
}

/// The index of a column a mapping names.
fn column(names: &[String], name: &str, option: &'static str) -> Result<usize, HeaderError> {
    names
        .iter()
        .position(|n| n == name)
        .ok_or_else(|| HeaderError::MissingColumn {
            name: name.to_string(),
            option,
            header: names.join(","),
        })
}

/// Applies the column mapping of a pipeline or the command line to a layout.
fn apply_mapping(
    mut l: Layout,
    names: &[String],
    opts: &SensorOptions,
) -> Result<Layout, HeaderError> {
    let mut skip: Vec<usize> = Vec::new();
    for c in &opts.skip_columns {
        skip.push(column(names, c, "skip_columns")?);
    }
    if let Some(c) = &opts.label_column {
        let i = column(names, c, "label_column")?;
        l.label_col = Some(i);
        skip.push(i);
    }
    for c in opts.rename.keys() {
        column(names, c, "rename")?;
    }
    match &mut l.shape {
        Shape::Wide(chs) => {
            chs.retain(|ch| !skip.contains(&ch.col));
            for ch in chs.iter_mut() {
                if let Some(id) = opts.rename.get(&names[ch.col]) {
                    ch.sensor_id = id.clone();
                }
            }
            if chs.is_empty() {
                return Err(HeaderError::NothingLeft);
            }
        }
        Shape::Long { .. } => {
            if !opts.rename.is_empty() {
                return Err(HeaderError::RenameOnLongLog);
            }
        }
    }
    Ok(l)
}

fn column_values(h: &Head, col: usize) -> Vec<f64> {
    h.first
        .iter()
        .filter_map(|r| r.get(col)?.parse::<f64>().ok())
        .collect()
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

fn channel(
    col: usize,
    sensor_id: &str,
    quantity: &str,
    unit: &str,
    conversion: Conversion,
) -> Channel {
    Channel {
        col,
        sensor_id: sensor_id.to_string(),
        quantity: quantity.to_string(),
        unit: unit.to_string(),
        conversion,
        valid: None,
        sentinels: vec![],
        adc_full_scale: None,
    }
}

/// The time column and how to read it: numbers are Unix seconds; anything else a local
/// date-time, which needs the logger's time zone.
fn times(h: &Head, names: &[String], opts: &SensorOptions) -> Result<(usize, Times), HeaderError> {
    let col = match &opts.time_column {
        Some(c) => Some(column(names, c, "time_column")?),
        None => find(names, &["time", "timestamp", "datetime", "date_time"]),
    };
    let col = col.ok_or_else(|| no_column(h, "time (Time, timestamp or datetime)"))?;
    let numeric = h
        .first
        .first()
        .and_then(|r| r.get(col))
        .is_none_or(|c| c.parse::<f64>().is_ok());
    if numeric {
        return Ok((col, Times::UnixSeconds));
    }
    let offset_given = h
        .first
        .first()
        .and_then(|r| r.get(col))
        .is_some_and(|c| chrono::DateTime::parse_from_rfc3339(c).is_ok());
    match opts.timezone {
        Some(tz) => Ok((col, Times::Local(tz))),
        None if offset_given => Ok((col, Times::Local(chrono_tz::UTC))),
        None => Err(HeaderError::LocalTimesWithoutZone {
            example: h.first[0][col].clone(),
        }),
    }
}

fn no_column(h: &Head, wanted: &'static str) -> HeaderError {
    HeaderError::NoColumn {
        wanted,
        header: h.header.clone(),
    }
}

fn no_channels(h: &Head, what: &'static str) -> HeaderError {
    HeaderError::NoChannels {
        what,
        header: h.header.clone(),
    }
}

fn layout_base(h: &Head, format: String, time_col: usize, times: Times, shape: Shape) -> Layout {
    Layout {
        format,
        header_line: h.header.clone(),
        fields: names(&h.header).len(),
        time_col,
        label_col: None,
        shape,
        times,
        ts_source: "host_wall",
        max_gap_ns: SIX_HOURS_NS,
    }
}

/// HC-SR04: wide `Time,<sensor>...[,ObjectClass]` or long `Time,SensorId,Value`; distances in
/// cm (hand-written loops, adafruit_hcsr04), m (gpiozero) or mm.
fn ultrasonic(h: &Head, opts: &SensorOptions) -> Result<Layout, HeaderError> {
    let n = names(&h.header);
    let (time_col, times) = times(h, &n, opts)?;
    let suffix_unit = n.iter().find_map(|c| {
        let c = c.to_ascii_lowercase();
        ["_mm", "_cm", "_m"]
            .iter()
            .find(|s| c.ends_with(*s))
            .map(|s| s[1..].to_string())
    });
    let unit = opts
        .unit
        .clone()
        .or(suffix_unit)
        .unwrap_or_else(|| "cm".into());
    let (conversion, per_m) = match unit.as_str() {
        "cm" => (Conversion::Scale(10.0), 100.0),
        "m" => (Conversion::Scale(1000.0), 1.0),
        "mm" => (Conversion::Identity, 1000.0),
        other => return Err(HeaderError::UnknownUnit(other.to_string())),
    };
    let mut sentinels = vec![0.0, -1.0];
    if let Some(max_m) = opts.max_distance_m {
        sentinels.push(max_m * per_m); // gpiozero clamps to max_distance
    }
    let template = |col: usize, id: &str| Channel {
        valid: Some((20.0, 4000.0)),
        sentinels: sentinels.clone(),
        ..channel(col, id, "distance", "mm", conversion.clone())
    };
    let sensor_col = find(&n, &["sensorid", "sensor_id", "sensor"]);
    let value_col = find(&n, &["value", "distance"]);
    if let (Some(sensor_col), Some(value_col)) = (sensor_col, value_col) {
        let shape = Shape::Long {
            sensor_col,
            template: template(value_col, ""),
        };
        return Ok(layout_base(
            h,
            format!("hcsr04-long-csv ({unit})"),
            time_col,
            times,
            shape,
        ));
    }
    let label_col = find(&n, &["objectclass", "label", "class"]);
    let channels: Vec<Channel> = n
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != time_col && Some(*i) != label_col)
        .map(|(i, name)| template(i, name))
        .collect();
    if channels.is_empty() || channels.iter().any(|c| c.sensor_id.is_empty()) {
        return Err(no_channels(h, "sensor"));
    }
    let format = if unit == "cm" {
        "hcsr04-wide-csv".to_string()
    } else {
        format!("hcsr04-wide-csv ({unit})")
    };
    let mut l = layout_base(h, format, time_col, times, Shape::Wide(channels));
    l.label_col = label_col;
    Ok(l)
}

/// Quantity and unit of a CYBRES MU field (WatchPlant mu_interface names).
fn mu_field(name: &str) -> (&'static str, &'static str) {
    let n = name.to_ascii_lowercase();
    match n.as_str() {
        "temp_external" | "temp_pcb" | "temp_thermostat" | "soil_temperature" => {
            ("temperature", "Cel")
        }
        "light_external" | "ambient_light" => ("illuminance", "lx"),
        "humidity_external" => ("relative_humidity", "%"),
        "air_pressure" => ("air_pressure", "mbar"),
        "transpiration" => ("transpiration", "%"),
        "soil_moisture" => ("soil_moisture", "1"),
        "mag_x" | "mag_y" | "mag_z" => ("magnetic_flux_density", "uT"),
        "acc_x" | "acc_y" | "acc_z" => ("acceleration", "1"),
        _ if n.starts_with("differential_potential") || n == "filtered" => {
            ("electric_potential", "mV")
        }
        _ => ("raw", "1"),
    }
}

/// Potentials near 512000 are raw counts ((x − 512000) / 1000 gives mV); smaller ones are mV
/// already. Decided per file from the median of the first lines.
fn potential_conversion(h: &Head, cols: &[usize]) -> (Conversion, &'static str) {
    let values: Vec<f64> = cols.iter().flat_map(|&c| column_values(h, c)).collect();
    match median(values) {
        Some(m) if m > 100_000.0 => (
            Conversion::Affine {
                offset: 512_000.0,
                divisor: 1000.0,
            },
            "potentials as raw counts",
        ),
        _ => (Conversion::Identity, "potentials in mV"),
    }
}

/// CYBRES MU (`datetime,<fields>`) and PhytoNode (`timestamp,differential_potential,filtered`).
fn phytosensor(h: &Head, opts: &SensorOptions) -> Result<Layout, HeaderError> {
    let n = names(&h.header);
    let (time_col, times) = times(h, &n, opts)?;
    let potential_cols: Vec<usize> = (0..n.len())
        .filter(|&i| mu_field(&n[i]).0 == "electric_potential")
        .collect();
    let (pconv, decided) = potential_conversion(h, &potential_cols);
    let channels: Vec<Channel> = (0..n.len())
        .filter(|&i| i != time_col)
        .map(|i| {
            let (q, unit) = mu_field(&n[i]);
            let conv = if q == "electric_potential" {
                pconv.clone()
            } else {
                Conversion::Identity
            };
            channel(i, &n[i], q, unit, conv)
        })
        .collect();
    let base = if n[time_col].eq_ignore_ascii_case("datetime") {
        "cybres-mu-csv"
    } else {
        "phytonode-csv"
    };
    Ok(layout_base(
        h,
        format!("{base} ({decided})"),
        time_col,
        times,
        Shape::Wide(channels),
    ))
}

/// ADC channels (MCP3008 10-bit, MCP3208 12-bit, Adafruit AnalogIn 16-bit scaled): the bit
/// depth as given, else the smallest that holds the first lines' largest count.
fn adc_bits(h: &Head, cols: &[usize], opts: &SensorOptions) -> (u32, bool) {
    if let Some(b) = opts.adc_bits {
        return (b, false);
    }
    let max = cols
        .iter()
        .flat_map(|&c| column_values(h, c))
        .fold(0.0, f64::max);
    let bits = [10, 12, 16]
        .into_iter()
        .find(|b| max <= ((1u64 << b) - 1) as f64)
        .unwrap_or(16);
    (bits, true)
}

/// Photoresistors (divider voltages through an ADC) and IR proximity (raw reflectance).
fn adc_log(h: &Head, opts: &SensorOptions, photo: bool) -> Result<Layout, HeaderError> {
    let n = names(&h.header);
    let (time_col, times) = times(h, &n, opts)?;
    let cols: Vec<usize> = (0..n.len()).filter(|&i| i != time_col).collect();
    if cols.is_empty() {
        return Err(no_channels(h, "channel"));
    }
    let (bits, detected) = adc_bits(h, &cols, opts);
    let vref = opts.vref.unwrap_or(3.3);
    let full = ((1u64 << bits) - 1) as f64;
    let channels = cols
        .iter()
        .map(|&i| {
            let (q, unit, conv) = if photo {
                ("divider_voltage", "V", Conversion::Adc { bits, vref })
            } else {
                ("reflectance", "1", Conversion::Identity)
            };
            Channel {
                adc_full_scale: Some(full),
                ..channel(i, &n[i], q, unit, conv)
            }
        })
        .collect();
    let how = if detected { "detected" } else { "given" };
    let name = if photo {
        format!("adc-csv ({bits}-bit {how}, vref {vref} V)")
    } else {
        format!("ir-proximity-csv ({bits}-bit {how})")
    };
    Ok(layout_base(h, name, time_col, times, Shape::Wide(channels)))
}

/// The force tester (Mecmesin style): `time_s,displacement_mm,force_N` at 50 Hz, seconds since
/// the test's start, given with --start-time or a `# start: <time>` line before the header.
fn force_tester(h: &Head, opts: &SensorOptions) -> Result<Layout, HeaderError> {
    let n = names(&h.header);
    let time_col = find(&n, &["time_s", "time"]).ok_or_else(|| no_column(h, "time_s"))?;
    let disp = find(&n, &["displacement_mm", "displacement"])
        .ok_or_else(|| no_column(h, "displacement_mm"))?;
    let force = find(&n, &["force_n", "force"]).ok_or_else(|| no_column(h, "force_N"))?;
    let from_preamble = h.preamble.iter().find_map(|l| {
        let (k, v) = l.split_once([':', '='])?;
        matches!(
            k.trim().to_ascii_lowercase().as_str(),
            "start" | "start_time" | "started"
        )
        .then(|| v.trim().to_string())
    });
    let start_ns = match (opts.start_time_ns, from_preamble) {
        (Some(t), _) => t,
        (None, Some(text)) => super::parse_start_time(&text, opts.timezone)?,
        (None, None) => return Err(HeaderError::NoStartTime),
    };
    let channels = vec![
        channel(
            disp,
            "displacement",
            "displacement",
            "mm",
            Conversion::Identity,
        ),
        channel(force, "force", "force", "N", Conversion::Identity),
    ];
    let mut l = layout_base(
        h,
        "force-tester-csv".into(),
        time_col,
        Times::Elapsed { start_ns },
        Shape::Wide(channels),
    );
    l.ts_source = "device_rtc";
    Ok(l)
}

/// One reader for every sensor kind; the kind picks the format family.
pub struct SensorLogReader {
    opts: SensorOptions,
}

impl SensorLogReader {
    pub fn new(opts: SensorOptions) -> Self {
        SensorLogReader { opts }
    }

    fn layout(&self, ctx: &SourceContext) -> Result<Option<(Layout, u64, u64)>, IngestError> {
        let Some(h) = read_head(ctx)? else {
            return Ok(None);
        };
        let columns = names(&h.header).len();
        let made = match self.opts.kind.as_str() {
            _ if columns > MAX_COLUMNS => Err(HeaderError::TooManyColumns { found: columns }),
            "ultrasonic" => ultrasonic(&h, &self.opts),
            "phytosensor" => phytosensor(&h, &self.opts),
            "photoresistor" => adc_log(&h, &self.opts, true),
            "ir_proximity" => adc_log(&h, &self.opts, false),
            "force_tester" => force_tester(&h, &self.opts),
            other => Err(HeaderError::UnknownKind(other.to_string())),
        };
        let made = made.and_then(|l| apply_mapping(l, &names(&h.header), &self.opts));
        let place = format!("line {}, byte {}", h.header_line_no, h.header_offset);
        made.map(|l| Some((l, h.header_line_no, h.header_offset)))
            .map_err(|e| {
                IngestError::new(
                    &ctx.path,
                    place,
                    format!("cannot be read as a {} log: {e}", self.opts.kind),
                )
            })
    }
}

impl Reader for SensorLogReader {
    fn kind(&self) -> &str {
        &self.opts.kind
    }

    fn table(&self) -> &'static str {
        crate::schema::tables::SENSOR_READINGS
    }

    /// Logs split at midnight or noon repeat the readings around the split.
    fn overlap(&self) -> Option<(&'static str, String)> {
        Some(("kind", self.opts.kind.clone()))
    }

    /// The file is hashed on another thread while it is read: rows name their source once
    /// the hash is known (see `archive::groups`), so the read does not wait for it.
    fn hashes_alongside(&self) -> bool {
        true
    }

    fn detect(&self, ctx: &SourceContext) -> Result<String, IngestError> {
        Ok(self
            .layout(ctx)?
            .map(|l| l.0.format)
            .unwrap_or_else(|| "empty".into()))
    }

    /// The device's readings between the file's first and last times (a pass over its time
    /// column), widened by a day so that daylight-saving and clock faults cannot hide an
    /// overlap: what a log split at midnight or noon repeats (see `csvlog::prior_set`).
    fn prior(&self, ctx: &SourceContext) -> Result<Option<PriorQuery>, IngestError> {
        let Some((layout, header_line, _)) = self.layout(ctx)? else {
            return Ok(None);
        };
        let mut lines = Lines::open(ctx)?;
        let (mut lo, mut hi) = (i64::MAX, i64::MIN);
        let mut text = String::new();
        while let Some((no, _, _)) = lines.read_line(ctx, &mut text)? {
            if no <= header_line || text.starts_with('#') {
                continue;
            }
            let Some(cell) = crate::ingest::csvcells::cell(&text, layout.time_col) else {
                continue;
            };
            if let Some(t) = super::csvlog::time_of(&layout.times, &cell, None) {
                lo = lo.min(t);
                hi = hi.max(t);
            }
        }
        const DAY: i64 = 86_400_000_000_000;
        use polars::prelude::{col, lit};
        let (lo, hi) = (lo.saturating_sub(DAY), hi.saturating_add(DAY));
        Ok((lo <= hi).then(|| PriorQuery {
            table: crate::schema::tables::SENSOR_READINGS,
            filter: col("device_id")
                .eq(lit(self.opts.device_id.clone()))
                .and(col("kind").eq(lit(self.opts.kind.clone())))
                .and(col("ts_ns").gt_eq(lit(lo)))
                .and(col("ts_ns").lt_eq(lit(hi))),
            columns: vec!["sensor_id", "ts_ns", "raw_value"],
            within: Some(("ts_ns", lo, hi)),
        }))
    }

    fn read<'a>(&'a self, ctx: &'a SourceContext) -> Result<Chunks<'a>, IngestError> {
        let Some((layout, header_line, _)) = self.layout(ctx)? else {
            return Ok(Box::new(std::iter::empty()));
        };
        let mut lines = Lines::open(ctx)?;
        while lines.line_no < header_line {
            if lines.next_line(ctx)?.is_none() {
                break;
            }
        }
        Ok(Box::new(LogRows::new(
            ctx,
            layout,
            lines,
            &self.opts.device_id,
            &self.opts.kind,
        )))
    }
}

#[cfg(test)]
#[path = "formats_tests.rs"]
mod tests;
