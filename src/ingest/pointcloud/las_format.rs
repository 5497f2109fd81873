//! LAS 1.0–1.4, LAZ and COPC decoding with the `las` crate's column batches. A LAS file is one
//! scan: coordinates with scale and offset applied, all points valid.

use super::tally::ScanTally;
use super::{Pose, ScanInfo};
use crate::archive::points::{Attributes, Collector, DeclaredRange};
use crate::ingest::IngestError;
use las::{PointDataBuilder, Reader};
use std::io::Read;
use std::path::Path;

/// Points per batch read from the file.
const BATCH_POINTS: u64 = 65_536;

pub struct LasFile {
    pub reader: Reader,
    /// Version from the header bytes (the crate reports some 1.1 files as 1.2).
    pub version: (u8, u8),
    pub format: &'static str,
}

pub fn open(path: &Path) -> Result<LasFile, IngestError> {
    let mut head = [0u8; 100];
    let bytes = std::fs::File::open(path)
        .and_then(|mut f| {
            f.read_exact(&mut head)?;
            Ok(f.metadata()?.len())
        })
        .map_err(|e| {
            IngestError::new(path, "byte 0", format!("cannot read the LAS header: {e}"))
        })?;
    if &head[..4] != b"LASF" {
        return Err(IngestError::new(
            path,
            "byte 0",
            "not a LAS file: the signature is not LASF",
        ));
    }
    let reader = Reader::from_path(path)
        .map_err(|e| IngestError::new(path, "header", explain(e.to_string())))?;
    let h = reader.header();
    if !h.point_format().is_compressed {
        let offset = u32::from_le_bytes(head[96..100].try_into().expect("4 bytes")) as u64;
        let record = h.point_format().len() as u64;
        // Checked: a crafted count (10^12 points, say) must not overflow into a small end.
        let end = h
            .number_of_points()
            .checked_mul(record)
            .and_then(|n| n.checked_add(offset))
            .unwrap_or(u64::MAX);
        if bytes < end {
            return Err(IngestError::new(
                path,
                format!("byte {bytes}"),
                format!(
                    "truncated: the header declares {} points of {record} bytes from byte {offset} (to byte {end}), the file has {bytes} bytes",
                    h.number_of_points()
                ),
            ));
        }
    }
    let copc = h.all_vlrs().any(|v| v.user_id == "copc");
    let format = if copc {
        "copc"
    } else if h.point_format().is_compressed {
        "laz"
    } else {
        "las"
    };
    Ok(LasFile {
        reader,
        version: (head[24], head[25]),
        format,
    })
}

pub fn describe(file: &LasFile) -> ScanInfo {
    let h = file.reader.header();
    let f = h.point_format();
    let t = h.transforms();
    let b = h.bounds();
    let mut names = vec!["x:scaled", "y:scaled", "z:scaled", "intensity:uint16"];
    names.extend(["returnNumber", "numberOfReturns", "classification"]);
    let mut not_stored = vec![
        "scanDirection",
        "edgeOfFlightLine",
        "classificationFlags",
        "scanAngle",
        "userData",
        "pointSourceId",
    ];
    if f.has_gps_time {
        names.push("gpsTime");
    }
    if f.has_color {
        names.push("rgb:uint16");
    }
    if f.has_nir {
        names.push("nir");
        not_stored.push("nir");
    }
    if f.has_waveform {
        names.push("waveform");
        not_stored.push("waveform");
    }
    let extra = format!("extraBytes({})", f.extra_bytes);
    if f.extra_bytes > 0 {
        names.push(&extra);
        not_stored.push(&extra);
    }
    let header = serde_json::json!({
        "version": format!("{}.{}", file.version.0, file.version.1),
        "point_format": f.to_u8().ok(),
        "scale": [t.x.scale, t.y.scale, t.z.scale],
        "offset": [t.x.offset, t.y.offset, t.z.offset],
        "bounds_min": [b.min.x, b.min.y, b.min.z],
        "bounds_max": [b.max.x, b.max.y, b.max.z],
        "gps_time_type": format!("{:?}", h.gps_time_type()),
        "system_identifier": h.system_identifier(),
        "generating_software": h.generating_software(),
        "crs_vlrs": h.has_crs_vlrs(),
    });
    ScanInfo {
        guid: Some(h.guid().to_string()),
        name: None,
        records: h.number_of_points(),
        coordinates: "las".into(),
        pose: Pose::default(),
        intensity_limits: (Some(0.0), Some(65535.0)),
        color_limits_json: f.has_color.then(|| {
            serde_json::json!({"red": [0, 65535], "green": [0, 65535], "blue": [0, 65535]})
                .to_string()
        }),
        fields: names.join(","),
        fields_not_stored: not_stored.join(","),
        acquisition_start_ns: None,
        sensor: None,
        header_json: Some(header.to_string()),
        source_scale_m: Some(t.x.scale.min(t.y.scale).min(t.z.scale)),
    }
}

/// The las crate's error for a file that ends early, said plainly.
fn explain(message: String) -> String {
    if message.contains("failed to fill whole buffer") {
        format!("the file ends early (truncated?): {message}")
    } else {
        message
    }
}

/// The optional `points` columns a LAS file has values for.
pub fn stored_columns(file: &LasFile) -> Vec<&'static str> {
    let f = file.reader.header().point_format();
    let mut c = vec![
        "intensity",
        "return_number",
        "return_count",
        "classification",
    ];
    if f.has_gps_time {
        c.push("gps_time");
    }
    if f.has_color {
        c.extend(["red", "green", "blue"]);
    }
    c
}

/// LAS colours are 16-bit; a file is one scan.
pub const DECLARED_RANGES: [DeclaredRange<'static>; 4] = [
    ("scan_index", Some((0, 0))),
    ("red", Some((0, u16::MAX as i64))),
    ("green", Some((0, u16::MAX as i64))),
    ("blue", Some((0, u16::MAX as i64))),
];

/// The header's bounds (min, max).
pub fn bounds(file: &LasFile) -> ([f64; 3], [f64; 3]) {
    let b = file.reader.header().bounds();
    ([b.min.x, b.min.y, b.min.z], [b.max.x, b.max.y, b.max.z])
}

/// The centre of the header's bounds (where the curve is anchored when they are unusable).
pub fn centre(file: &LasFile) -> [f64; 3] {
    let b = file.reader.header().bounds();
    let mid = |a: f64, b: f64| {
        if a.is_finite() && b.is_finite() {
            (a + b) / 2.0
        } else {
            0.0
        }
    };
    [
        mid(b.min.x, b.max.x),
        mid(b.min.y, b.max.y),
        mid(b.min.z, b.max.z),
    ]
}

pub fn decode(
    path: &Path,
    file: &mut LasFile,
    points: &mut Collector,
) -> Result<ScanTally, IngestError> {
    let mut tally = ScanTally::new();
    let declared = file.reader.header().number_of_points();
    let mut pd = PointDataBuilder::new()
        .for_header(file.reader.header())
        .build();
    let mut read = 0u64;
    while read < declared {
        let n = file
            .reader
            .fill_points(BATCH_POINTS.min(declared - read), &mut pd)
            .map_err(|e| IngestError::new(path, format!("point {read}"), explain(e.to_string())))?;
        if n == 0 {
            break;
        }
        let mut gps = pd.gps_time();
        let mut rgb = pd.rgb();
        let cols = pd
            .x()
            .zip(pd.y())
            .zip(pd.z())
            .zip(pd.intensity())
            .zip(pd.return_number())
            .zip(pd.number_of_returns())
            .zip(pd.classification());
        for ((((((x, y), z), i), rn), nr), c) in cols {
            let p = [x, y, z];
            let a = Attributes {
                intensity: Some(i as f32),
                rgb: rgb
                    .as_mut()
                    .and_then(|it| it.next())
                    .map(|(r, g, b)| [r as i32, g as i32, b as i32]),
                return_number: Some(rn as i16),
                return_count: Some(nr as i16),
                classification: Some(c as i16),
                gps_time: gps.as_mut().and_then(|it| it.next()),
                ..Default::default()
            };
            tally.add(p, a.intensity);
            points.push(0, p, &a).map_err(|e| {
                IngestError::new(
                    path,
                    format!("point {read}"),
                    format!("spilling sorted points: {e}"),
                )
            })?;
        }
        read += n;
    }
    if read != declared {
        return Err(IngestError::new(
            path,
            format!("point {read}"),
            format!("truncated: the header declares {declared} points, {read} could be read"),
        ));
    }
    Ok(tally)
}
