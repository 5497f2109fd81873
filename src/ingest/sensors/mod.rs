//! Sensor logs into the long `sensor_readings` table. One module per log format; they share
//! the row builder and the quality flags defined here.

pub mod csvlog;
pub mod formats;
mod layout;
pub mod readings;
pub mod times;

use super::Reader;
pub use readings::{Reading, ReadingsBuilder};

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

    /// Each flag and its name, in bit order.
    pub const NAMES: [(i32, &str); 10] = [
        (MISSING, "missing"),
        (OUT_OF_RANGE, "out of range"),
        (SENTINEL, "sentinel"),
        (CLOCK_JUMP, "clock jump"),
        (DUPLICATE, "duplicate"),
        (AMBIGUOUS_TIME, "ambiguous local time"),
        (NONEXISTENT_TIME, "nonexistent local time"),
        (STUCK, "stuck"),
        (FLOATING, "floating"),
        (SATURATED, "saturated"),
    ];
}

/// Readings per row group handed to the archive (a row group of `sensor_readings`).
pub const BATCH_ROWS: usize = 1 << 20;

use crate::ingest::settings::SettingError;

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

/// The settings of a sensor log, as `florarch ingest sensors` and a pipeline's sensors source
/// give them (see `ingest::settings`).
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorSettings {
    /// Kind of sensor: ultrasonic, phytosensor, photoresistor, ir_proximity, force_tester.
    #[arg(long, required = true)]
    pub kind: Option<String>,
    /// Logging device id.
    #[arg(long, default_value = DEVICE)]
    pub device: String,
    /// Time zone of local times in the logs (IANA name, e.g. Europe/Copenhagen).
    #[arg(long)]
    pub timezone: Option<String>,
    /// Ultrasonic: unit of the logged distances (mm, cm, m; default from the header, else cm).
    #[arg(long)]
    pub unit: Option<String>,
    /// Ultrasonic: the configured maximum distance in metres; readings equal to it are clamps.
    #[arg(long)]
    pub max_distance_m: Option<f64>,
    /// Photoresistor, IR proximity: ADC bit depth (8, 10, 12, 16; default detected).
    #[arg(long)]
    pub adc_bits: Option<u32>,
    /// Photoresistor: ADC reference voltage in volts (default 3.3).
    #[arg(long)]
    pub vref: Option<f64>,
    /// Force tester: start of the test (RFC 3339, or local with --timezone).
    #[arg(long)]
    pub start_time: Option<String>,
    /// The time column, when the header does not name it Time, timestamp or datetime.
    #[arg(long)]
    pub time_column: Option<String>,
    /// The label column (kept as `label`, not read as a sensor).
    #[arg(long)]
    pub label_column: Option<String>,
    /// Columns to leave out (neither time nor sensor); repeat the option for several.
    #[arg(long = "skip-column")]
    pub skip_columns: Vec<String>,
    /// Sensor ids for columns (`column = "sensor id"`): a pipeline file's table.
    #[arg(skip)]
    pub rename: std::collections::BTreeMap<String, String>,
}

/// The device id of logs that do not say which device wrote them.
pub const DEVICE: &str = "unknown";

impl Default for SensorSettings {
    fn default() -> Self {
        SensorSettings {
            kind: None,
            device: DEVICE.into(),
            timezone: None,
            unit: None,
            max_distance_m: None,
            adc_bits: None,
            vref: None,
            start_time: None,
            time_column: None,
            label_column: None,
            skip_columns: Vec::new(),
            rename: Default::default(),
        }
    }
}

impl SensorSettings {
    /// The options of the logs, checked as their reader needs them.
    pub fn options(&self) -> Result<SensorOptions, SettingError> {
        let Some(kind) = &self.kind else {
            return Err(SettingError::new(
                "kind",
                format!("needed: the kind of sensor ({})", KINDS.join(", ")),
            ));
        };
        let setting =
            |key: &'static str| move |e: OptionError| SettingError::new(key, e.to_string());
        check_kind(kind).map_err(setting("kind"))?;
        let timezone = self
            .timezone
            .as_deref()
            .map(parse_timezone)
            .transpose()
            .map_err(setting("timezone"))?;
        let start_time_ns = self
            .start_time
            .as_deref()
            .map(|t| parse_start_time(t, timezone))
            .transpose()
            .map_err(setting("start_time"))?;
        let opts = SensorOptions {
            kind: kind.clone(),
            device_id: self.device.clone(),
            timezone,
            unit: self.unit.clone(),
            max_distance_m: self.max_distance_m,
            adc_bits: self.adc_bits,
            vref: self.vref,
            start_time_ns,
            time_column: self.time_column.clone(),
            label_column: self.label_column.clone(),
            skip_columns: self.skip_columns.clone(),
            rename: self.rename.clone(),
        };
        check_adc_bits(opts.adc_bits).map_err(setting("adc_bits"))?;
        Ok(opts)
    }
}

/// Sensor kinds with a reader.
pub const KINDS: &[&str] = &[
    "ultrasonic",
    "phytosensor",
    "photoresistor",
    "ir_proximity",
    "force_tester",
];

/// A sensor option that cannot be used (from the command line or a pipeline file).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OptionError {
    #[error("sensor kind '{kind}' is not supported yet (supported: {supported})")]
    UnknownKind { kind: String, supported: String },
    #[error("'{0}' is not an IANA time zone (e.g. Europe/Copenhagen, UTC)")]
    TimeZone(String),
    #[error("start time '{0}' is not a date-time")]
    NotATime(String),
    #[error("start time '{0}' has no zone: give --timezone or an RFC 3339 time")]
    NoZone(String),
    #[error("start time '{0}' is out of range")]
    OutOfRange(String),
    #[error("ADC bit depth {0} is not 8, 10, 12 or 16")]
    AdcBits(u32),
}

/// A start time: RFC 3339, or a local date-time in `tz`.
pub fn parse_start_time(text: &str, tz: Option<chrono_tz::Tz>) -> Result<i64, OptionError> {
    if let Ok(t) = chrono::DateTime::parse_from_rfc3339(text.trim()) {
        return t
            .timestamp_nanos_opt()
            .ok_or_else(|| OptionError::OutOfRange(text.into()));
    }
    let local = csvlog::parse_local(text).ok_or_else(|| OptionError::NotATime(text.into()))?;
    let tz = tz.ok_or_else(|| OptionError::NoZone(text.into()))?;
    csvlog::local_to_utc(local, tz, None)
        .map(|(t, _)| t)
        .ok_or_else(|| OptionError::OutOfRange(text.into()))
}

/// Parses a time zone name (IANA, e.g. Europe/Copenhagen).
pub fn parse_timezone(name: &str) -> Result<chrono_tz::Tz, OptionError> {
    name.parse::<chrono_tz::Tz>()
        .map_err(|_| OptionError::TimeZone(name.into()))
}

/// An error naming the supported kinds unless `kind` is one of them.
pub fn check_kind(kind: &str) -> Result<(), OptionError> {
    if KINDS.contains(&kind) {
        Ok(())
    } else {
        Err(OptionError::UnknownKind {
            kind: kind.into(),
            supported: KINDS.join(", "),
        })
    }
}

/// The reader for a sensor kind.
pub fn reader_for(opts: SensorOptions) -> Result<Box<dyn Reader>, OptionError> {
    check_kind(&opts.kind)?;
    check_adc_bits(opts.adc_bits)?;
    Ok(Box::new(formats::SensorLogReader::new(opts)))
}

/// An ADC bit depth, if given: 8, 10, 12 or 16.
pub fn check_adc_bits(bits: Option<u32>) -> Result<(), OptionError> {
    match bits {
        Some(b) if ![8, 10, 12, 16].contains(&b) => Err(OptionError::AdcBits(b)),
        _ => Ok(()),
    }
}
