//! What a format module makes of a log's header (a [`Layout`]): the engine in `csvlog.rs` reads
//! every format's data lines through it.

use super::times::Times;

/// How a raw number becomes a value in the channel's unit.
#[derive(Debug, Clone, PartialEq)]
pub enum Conversion {
    Identity,
    /// value = raw × factor (e.g. cm → mm).
    Scale(f64),
    /// value = (raw − offset) / divisor (e.g. CYBRES potentials: counts − 512000, ÷ 1000 → mV).
    Affine {
        offset: f64,
        divisor: f64,
    },
    /// An ADC count to volts: raw / (2^bits − 1) × vref.
    Adc {
        bits: u32,
        vref: f64,
    },
}

impl Conversion {
    pub fn apply(&self, raw: f64) -> f64 {
        match self {
            Conversion::Identity => raw,
            Conversion::Scale(f) => raw * f,
            Conversion::Affine { offset, divisor } => (raw - offset) / divisor,
            Conversion::Adc { bits, vref } => raw / (2f64.powi(*bits as i32) - 1.0) * vref,
        }
    }

    /// Recorded in `sensor_readings.conversion`.
    pub fn describe(&self) -> Option<String> {
        match self {
            Conversion::Identity => None,
            Conversion::Scale(f) => Some(format!("raw x {f}")),
            Conversion::Affine { offset, divisor } => Some(format!("(raw - {offset}) / {divisor}")),
            Conversion::Adc { bits, vref } => Some(format!(
                "adc {bits}-bit, vref {vref} V: raw / {} x {vref}",
                (1u64 << bits) - 1
            )),
        }
    }
}

/// One column of a wide log (or the value column of a long one).
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    pub col: usize,
    pub sensor_id: String,
    pub quantity: String,
    pub unit: String,
    pub conversion: Conversion,
    /// Valid range of the converted value; outside it OUT_OF_RANGE.
    pub valid: Option<(f64, f64)>,
    /// Raw values that mean "no reading" (timeouts, clamps): SENTINEL.
    pub sentinels: Vec<f64>,
    /// Raw full scale of an ADC channel: enables SATURATED, STUCK and FLOATING.
    pub adc_full_scale: Option<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Wide(Vec<Channel>),
    /// `time, sensor, value`: the template's sensor_id is replaced by the sensor cell.
    Long {
        sensor_col: usize,
        template: Channel,
    },
}

/// What a format module makes of a header.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    pub format: String,
    pub header_line: String,
    pub fields: usize,
    pub time_col: usize,
    pub label_col: Option<usize>,
    pub shape: Shape,
    pub times: Times,
    pub ts_source: &'static str,
    /// A forward jump larger than this is a clock jump.
    pub max_gap_ns: i64,
}
