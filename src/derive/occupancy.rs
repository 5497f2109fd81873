//! Human occupancy from ultrasonic distances (§6.4 of the reference document).
//!
//! Each sensor's empty-scene baseline is the median of its valid readings (quality 0) taken
//! while the scene was empty: readings whose label starts with `baseline_label` (the HC-SR04
//! loggers label rows, e.g. `EMPTY_SEVEN`). A person in front of a sensor shortens the echo,
//! so a sensor is *present* in a window when the median of its valid readings there is below
//! `baseline − max(min_drop_mm, k · 1.4826 · MAD)` (the MAD of the baseline readings, scaled
//! to a standard deviation). Occupancy of a window is the share of sensors present among
//! those with a decision. Flagged readings (timeouts, out of range, missing) never decide.

use arrow::array::{
    ArrayRef, BooleanArray, Date32Array, Float64Array, Int32Array, Int64Array, RecordBatch,
    StringArray,
};
use polars::prelude::*;
use std::sync::Arc;

/// Parameters of the occupancy derivation; stored with every result (`occupancy.method`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OccupancyParams {
    /// Readings whose label starts with this are the empty scene.
    #[serde(default = "default_label")]
    pub baseline_label: String,
    #[serde(default = "default_window")]
    pub window_seconds: u32,
    /// Smallest drop below the baseline that counts as a person.
    #[serde(default = "default_drop")]
    pub min_drop_mm: f64,
    /// Drops within k robust standard deviations of the baseline are noise.
    #[serde(default = "default_k")]
    pub mad_k: f64,
}

fn default_label() -> String {
    "EMPTY".into()
}
fn default_window() -> u32 {
    60
}
fn default_drop() -> f64 {
    100.0
}
fn default_k() -> f64 {
    3.0
}

impl Default for OccupancyParams {
    fn default() -> Self {
        OccupancyParams {
            baseline_label: default_label(),
            window_seconds: default_window(),
            min_drop_mm: default_drop(),
            mad_k: default_k(),
        }
    }
}

/// Occupancy parameters out of their ranges.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("window_seconds must be 1 or more")]
    Window,
    #[error("min_drop_mm and mad_k must be numbers, 0 or more")]
    Thresholds,
}

impl OccupancyParams {
    pub fn check(&self) -> Result<(), ParamError> {
        if self.window_seconds == 0 {
            return Err(ParamError::Window);
        }
        if !(self.min_drop_mm.is_finite()
            && self.min_drop_mm >= 0.0
            && self.mad_k.is_finite()
            && self.mad_k >= 0.0)
        {
            return Err(ParamError::Thresholds);
        }
        Ok(())
    }

    pub fn describe(&self) -> String {
        format!(
            "baseline: labels starting '{}'; window {} s; present below baseline - max({} mm, {} x 1.4826 x MAD)",
            self.baseline_label, self.window_seconds, self.min_drop_mm, self.mad_k
        )
    }
}

/// Presence per sensor and window, and occupancy per window, from `sensor_readings` rows.
/// Pure: it knows nothing of the archive.
pub fn compute(readings: LazyFrame, p: &OccupancyParams) -> PolarsResult<(DataFrame, DataFrame)> {
    let w_ns = p.window_seconds as i64 * 1_000_000_000;
    let keys = [col("device_id"), col("sensor_id")];
    let base = readings.filter(col("kind").eq(lit("ultrasonic"))).select([
        col("device_id"),
        col("sensor_id"),
        col("ts_ns"),
        col("value"),
        col("quality"),
        col("label"),
    ]);
    let valid = || col("quality").eq(lit(0)).and(col("value").is_not_null());
    let empty_scene = base.clone().filter(
        valid().and(
            col("label")
                .str()
                .starts_with(lit(p.baseline_label.clone())),
        ),
    );
    let medians = empty_scene
        .clone()
        .group_by(keys.clone())
        .agg([col("value").median().alias("baseline_mm")]);
    let deviation = col("value") - col("baseline_mm");
    let mads = empty_scene
        .join(
            medians.clone(),
            keys.clone(),
            keys.clone(),
            JoinArgs::new(JoinType::Inner),
        )
        .with_column(
            when(deviation.clone().lt(lit(0.0)))
                .then(-deviation.clone())
                .otherwise(deviation)
                .alias("abs_dev"),
        )
        .group_by(keys.clone())
        .agg([col("abs_dev").median().alias("mad_mm")]);
    let spread = lit(p.mad_k * 1.4826) * col("mad_mm");
    let baselines = medians
        .join(
            mads,
            keys.clone(),
            keys.clone(),
            JoinArgs::new(JoinType::Inner),
        )
        .with_column(
            (col("baseline_mm")
                - when(spread.clone().gt(lit(p.min_drop_mm)))
                    .then(spread)
                    .otherwise(lit(p.min_drop_mm)))
            .alias("threshold_mm"),
        )
        .select([
            col("device_id"),
            col("sensor_id"),
            col("baseline_mm"),
            col("threshold_mm"),
        ]);
    let presence = base
        .with_column((col("ts_ns").floor_div(lit(w_ns)) * lit(w_ns)).alias("window_start_ns"))
        .group_by([col("device_id"), col("sensor_id"), col("window_start_ns")])
        .agg([
            len().cast(DataType::Int32).alias("readings"),
            valid().sum().cast(DataType::Int32).alias("valid_readings"),
            col("value").filter(valid()).median().alias("median_mm"),
        ])
        .join(baselines, keys.clone(), keys, JoinArgs::new(JoinType::Left))
        .with_column(col("median_mm").lt(col("threshold_mm")).alias("present"))
        .sort(
            ["device_id", "sensor_id", "window_start_ns"],
            Default::default(),
        )
        .collect()?;
    let occupancy = presence
        .clone()
        .lazy()
        .group_by([col("device_id"), col("window_start_ns")])
        .agg([
            col("present")
                .is_not_null()
                .sum()
                .cast(DataType::Int32)
                .alias("sensors"),
            col("present")
                .sum()
                .cast(DataType::Int32)
                .alias("sensors_present"),
        ])
        .with_column(
            when(col("sensors").gt(lit(0)))
                .then(
                    col("sensors_present").cast(DataType::Float64)
                        / col("sensors").cast(DataType::Float64),
                )
                .otherwise(lit(NULL).cast(DataType::Float64))
                .alias("occupancy"),
        )
        .sort(["device_id", "window_start_ns"], Default::default())
        .collect()?;
    Ok((presence, occupancy))
}

const NS_PER_DAY: i64 = 86_400_000_000_000;
const BATCH_ROWS: usize = 65_536;

fn strs(df: &DataFrame, name: &str) -> PolarsResult<ArrayRef> {
    Ok(Arc::new(
        df.column(name)?.str()?.iter().collect::<StringArray>(),
    ))
}
fn i64s(df: &DataFrame, name: &str) -> PolarsResult<Vec<i64>> {
    Ok(df
        .column(name)?
        .i64()?
        .iter()
        .map(|v| v.unwrap_or(0))
        .collect())
}
fn i32s(df: &DataFrame, name: &str) -> PolarsResult<ArrayRef> {
    Ok(Arc::new(
        df.column(name)?
            .i32()?
            .iter()
            .map(|v| v.or(Some(0)))
            .collect::<Int32Array>(),
    ))
}
fn f64s(df: &DataFrame, name: &str) -> PolarsResult<ArrayRef> {
    Ok(Arc::new(
        df.column(name)?.f64()?.iter().collect::<Float64Array>(),
    ))
}

fn chunks(df: &DataFrame) -> Vec<DataFrame> {
    (0..df.height())
        .step_by(BATCH_ROWS)
        .map(|o| df.slice(o as i64, BATCH_ROWS))
        .collect()
}

fn time_columns(df: &DataFrame, window_s: i32) -> PolarsResult<(ArrayRef, ArrayRef, ArrayRef)> {
    let starts = i64s(df, "window_start_ns")?;
    let dates = Date32Array::from(
        starts
            .iter()
            .map(|t| t.div_euclid(NS_PER_DAY) as i32)
            .collect::<Vec<i32>>(),
    );
    Ok((
        Arc::new(Int64Array::from(starts)),
        Arc::new(Int32Array::from(vec![window_s; df.height()])),
        Arc::new(dates),
    ))
}

/// The `presence` rows of `compute`'s first frame, in the table's column order.
pub fn presence_batches(
    df: &DataFrame,
    schema: arrow::datatypes::SchemaRef,
    p: &OccupancyParams,
    version_read: u64,
) -> PolarsResult<Vec<RecordBatch>> {
    let mut out = Vec::new();
    for part in chunks(df) {
        let (start, window, date) = time_columns(&part, p.window_seconds as i32)?;
        let present: BooleanArray = part.column("present")?.bool()?.iter().collect();
        let columns: Vec<ArrayRef> = vec![
            strs(&part, "device_id")?,
            strs(&part, "sensor_id")?,
            start,
            window,
            i32s(&part, "readings")?,
            i32s(&part, "valid_readings")?,
            f64s(&part, "median_mm")?,
            f64s(&part, "baseline_mm")?,
            f64s(&part, "threshold_mm")?,
            Arc::new(present),
            Arc::new(Int64Array::from(vec![version_read as i64; part.height()])),
            date,
        ];
        out.push(
            RecordBatch::try_new(schema.clone(), columns)
                .map_err(|e| polars_err!(ComputeError: "{e}"))?,
        );
    }
    Ok(out)
}

/// The `occupancy` rows of `compute`'s second frame.
pub fn occupancy_batches(
    df: &DataFrame,
    schema: arrow::datatypes::SchemaRef,
    p: &OccupancyParams,
    version_read: u64,
) -> PolarsResult<Vec<RecordBatch>> {
    let method = p.describe();
    let mut out = Vec::new();
    for part in chunks(df) {
        let (start, window, date) = time_columns(&part, p.window_seconds as i32)?;
        let n = part.height();
        let columns: Vec<ArrayRef> = vec![
            strs(&part, "device_id")?,
            start,
            window,
            i32s(&part, "sensors")?,
            i32s(&part, "sensors_present")?,
            f64s(&part, "occupancy")?,
            Arc::new(StringArray::from(vec![method.as_str(); n])),
            Arc::new(Int64Array::from(vec![version_read as i64; n])),
            date,
        ];
        out.push(
            RecordBatch::try_new(schema.clone(), columns)
                .map_err(|e| polars_err!(ComputeError: "{e}"))?,
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn readings() -> LazyFrame {
        // Sensor A: empty scene at 2000 mm (noise ±5); a person at 600 mm in window 2.
        // Sensor B: empty at 1500 mm; only a timeout (flagged) in window 2.
        let s = 1_000_000_000i64;
        let mut dev = vec![];
        let mut sen = vec![];
        let mut ts = vec![];
        let mut val: Vec<Option<f64>> = vec![];
        let mut q = vec![];
        let mut lab = vec![];
        let mut push = |d: &str, n: &str, t: i64, v: Option<f64>, qq: i32, l: &str| {
            dev.push(d.to_string());
            sen.push(n.to_string());
            ts.push(t);
            val.push(v);
            q.push(qq);
            lab.push(l.to_string());
        };
        for i in 0..10 {
            push(
                "pi",
                "A",
                i * 10 * s,
                Some(2000.0 + (i % 3) as f64 * 5.0),
                0,
                "EMPTY_SEVEN",
            );
            push(
                "pi",
                "B",
                i * 10 * s,
                Some(1500.0 - (i % 2) as f64 * 4.0),
                0,
                "EMPTY_SEVEN",
            );
        }
        push("pi", "A", 120 * s, Some(600.0), 0, "VISIT");
        push("pi", "A", 130 * s, Some(610.0), 0, "VISIT");
        push("pi", "B", 125 * s, Some(0.0), 4, "VISIT");
        push("pi", "A", 185 * s, Some(1995.0), 0, "VISIT");
        push("pi", "B", 185 * s, Some(1497.0), 0, "VISIT");
        let n = ts.len();
        df!(
            "device_id" => dev,
            "sensor_id" => sen,
            "ts_ns" => ts,
            "value" => val,
            "quality" => q,
            "label" => lab,
            "kind" => vec!["ultrasonic"; n],
        )
        .unwrap()
        .lazy()
    }

    #[test]
    fn presence_and_occupancy_against_an_empty_scene() {
        let (presence, occupancy) = compute(readings(), &OccupancyParams::default()).unwrap();
        let at = |sensor: &str, window_s: i64| -> Option<bool> {
            let f = presence
                .clone()
                .lazy()
                .filter(
                    col("sensor_id")
                        .eq(lit(sensor))
                        .and(col("window_start_ns").eq(lit(window_s * 1_000_000_000))),
                )
                .collect()
                .unwrap();
            assert_eq!(f.height(), 1, "{sensor} {window_s}");
            f.column("present").unwrap().bool().unwrap().get(0)
        };
        assert_eq!(at("A", 0), Some(false));
        assert_eq!(at("A", 120), Some(true));
        assert_eq!(at("B", 120), None, "a flagged timeout decides nothing");
        assert_eq!(at("A", 180), Some(false));
        assert_eq!(at("B", 180), Some(false));
        let baseline = presence
            .column("baseline_mm")
            .unwrap()
            .f64()
            .unwrap()
            .get(0)
            .unwrap();
        assert_eq!(baseline, 2005.0);
        let occ = occupancy
            .lazy()
            .filter(col("window_start_ns").eq(lit(120i64 * 1_000_000_000)))
            .collect()
            .unwrap();
        assert_eq!(
            occ.column("sensors").unwrap().i32().unwrap().get(0),
            Some(1)
        );
        assert_eq!(
            occ.column("sensors_present").unwrap().i32().unwrap().get(0),
            Some(1)
        );
        assert_eq!(
            occ.column("occupancy").unwrap().f64().unwrap().get(0),
            Some(1.0)
        );
    }

    #[test]
    fn no_baseline_means_no_decision() {
        let p = OccupancyParams {
            baseline_label: "NOTHING".into(),
            ..Default::default()
        };
        let (presence, occupancy) = compute(readings(), &p).unwrap();
        assert_eq!(
            presence.column("present").unwrap().null_count(),
            presence.height()
        );
        assert!(occupancy
            .column("occupancy")
            .unwrap()
            .f64()
            .unwrap()
            .iter()
            .all(|v| v.is_none()));
    }
}
