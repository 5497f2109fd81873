//! E57 (ASTM E2807) decoding with the `e57` crate: one scan at a time, raw values, our own
//! conversions — pose applied in f64, spherical to Cartesian, intensity and colour kept raw
//! (the crate's simple reader normalises them and invents grey colour from intensity).

use super::seek_buffer::SeekBuffered;
use super::tally::ScanTally;
use super::{Pose, ScanInfo};
use crate::archive::points::{Attributes, Collector, DeclaredRange};
use crate::ingest::IngestError;
use e57::{E57Reader, PointCloud, RecordDataType, RecordName, RecordValue};
use std::path::Path;

/// The message of an e57 error with its causes.
pub fn message(e: &e57::Error) -> String {
    let mut m = e.to_string();
    let mut src = std::error::Error::source(e);
    while let Some(s) = src {
        m.push_str(&format!(": {s}"));
        src = s.source();
    }
    m
}

pub type FileReader = E57Reader<SeekBuffered>;

/// The page size of every E57 file (ASTM E2807: 1,020 bytes of data and a CRC-32C).
const E57_PAGE_BYTES: u64 = 1024;

pub fn open(path: &Path) -> Result<FileReader, IngestError> {
    // The length check comes first: a cut file otherwise fails later with a vaguer message.
    let mut head = [0u8; 48];
    let bytes = std::fs::File::open(path)
        .and_then(|mut f| {
            use std::io::Read;
            f.read_exact(&mut head)?;
            Ok(f.metadata()?.len())
        })
        .map_err(|e| {
            IngestError::new(path, "byte 0", format!("cannot read the E57 header: {e}"))
        })?;
    if &head[..8] != b"ASTM-E57" {
        return Err(IngestError::new(
            path,
            "byte 0",
            "not an E57 file: the signature is not ASTM-E57",
        ));
    }
    let declared = u64::from_le_bytes(head[16..24].try_into().expect("8 bytes"));
    if declared != bytes {
        return Err(IngestError::new(
            path,
            format!("byte {}", bytes.min(declared)),
            format!("truncated or padded: the header says the file has {declared} bytes, it has {bytes}"),
        ));
    }
    // The e57 crate allocates a page and the whole XML section from these fields: a crafted
    // header must not make it allocate gigabytes (or abort on an impossible size).
    let field = |at: usize| u64::from_le_bytes(head[at..at + 8].try_into().expect("8 bytes"));
    let (xml_offset, xml_length, page_size) = (field(24), field(32), field(40));
    if page_size != E57_PAGE_BYTES {
        return Err(IngestError::new(
            path,
            "byte 40",
            format!("a page size of {page_size} bytes: E57 pages have {E57_PAGE_BYTES}"),
        ));
    }
    if xml_offset
        .checked_add(xml_length)
        .is_none_or(|end| end > bytes)
    {
        return Err(IngestError::new(
            path,
            "byte 24",
            format!(
                "the XML section ({xml_length} bytes from byte {xml_offset}) runs past the end of the file ({bytes} bytes)"
            ),
        ));
    }
    let file = std::fs::File::open(path)
        .map_err(|e| IngestError::new(path, "byte 0", format!("cannot open: {e}")))?;
    E57Reader::new(SeekBuffered::new(file))
        .map_err(|e| IngestError::new(path, "header", message(&e)))
}

/// Field positions of a scan's prototype.
struct Fields {
    cartesian: Option<[usize; 3]>,
    cartesian_state: Option<usize>,
    spherical: Option<[usize; 3]>,
    spherical_state: Option<usize>,
    intensity: Option<usize>,
    intensity_invalid: Option<usize>,
    color: Option<[usize; 3]>,
    color_invalid: Option<usize>,
    row: Option<usize>,
    column: Option<usize>,
    return_index: Option<usize>,
    return_count: Option<usize>,
    time: Option<usize>,
    time_invalid: Option<usize>,
}

fn fields(pc: &PointCloud) -> Fields {
    let at = |n: RecordName| pc.prototype.iter().position(|r| r.name == n);
    let three = |a, b, c| Some([at(a)?, at(b)?, at(c)?]);
    Fields {
        cartesian: three(
            RecordName::CartesianX,
            RecordName::CartesianY,
            RecordName::CartesianZ,
        ),
        cartesian_state: at(RecordName::CartesianInvalidState),
        spherical: three(
            RecordName::SphericalRange,
            RecordName::SphericalAzimuth,
            RecordName::SphericalElevation,
        ),
        spherical_state: at(RecordName::SphericalInvalidState),
        intensity: at(RecordName::Intensity),
        intensity_invalid: at(RecordName::IsIntensityInvalid),
        color: three(
            RecordName::ColorRed,
            RecordName::ColorGreen,
            RecordName::ColorBlue,
        ),
        color_invalid: at(RecordName::IsColorInvalid),
        row: at(RecordName::RowIndex),
        column: at(RecordName::ColumnIndex),
        return_index: at(RecordName::ReturnIndex),
        return_count: at(RecordName::ReturnCount),
        time: at(RecordName::TimeStamp),
        time_invalid: at(RecordName::IsTimeStampInvalid),
    }
}

fn type_name(t: &RecordDataType) -> String {
    match t {
        RecordDataType::Single { .. } => "float32".into(),
        RecordDataType::Double { .. } => "float64".into(),
        RecordDataType::ScaledInteger { scale, .. } => format!("scaled({scale})"),
        RecordDataType::Integer { .. } => "integer".into(),
    }
}

fn field_name(n: &RecordName) -> String {
    match n {
        RecordName::Unknown { namespace, name } if namespace.is_empty() => name.clone(),
        RecordName::Unknown { namespace, name } => format!("{namespace}:{name}"),
        other => {
            let s = format!("{other:?}");
            let mut c = s.chars();
            c.next()
                .map(|f| f.to_lowercase().collect::<String>() + c.as_str())
                .unwrap_or_default()
        }
    }
}

fn limit(v: &Option<RecordValue>, dt: Option<&RecordDataType>) -> Option<f64> {
    let v = v.as_ref()?;
    match (v, dt) {
        (RecordValue::ScaledInteger(_), Some(dt)) => v.to_f64(dt).ok(),
        (RecordValue::ScaledInteger(i), None) => Some(*i as f64),
        (RecordValue::Single(s), _) => Some(*s as f64),
        (RecordValue::Double(d), _) => Some(*d),
        (RecordValue::Integer(i), _) => Some(*i as f64),
    }
}

/// The declared range of a field's data type (the fallback for missing limits).
fn type_range(dt: &RecordDataType) -> (Option<f64>, Option<f64>) {
    match dt {
        RecordDataType::Single { min, max } => (min.map(f64::from), max.map(f64::from)),
        RecordDataType::Double { min, max } => (*min, *max),
        RecordDataType::ScaledInteger {
            min,
            max,
            scale,
            offset,
        } => (
            Some(*min as f64 * scale + offset),
            Some(*max as f64 * scale + offset),
        ),
        RecordDataType::Integer { min, max } => (Some(*min as f64), Some(*max as f64)),
    }
}

/// The optional `points` columns a scan has values for.
pub fn stored_columns(pc: &PointCloud) -> Vec<&'static str> {
    let f = fields(pc);
    let mut c = vec![];
    if f.intensity.is_some() {
        c.push("intensity");
    }
    if f.color.is_some() {
        c.extend(["red", "green", "blue"]);
    }
    if f.row.is_some() || f.column.is_some() {
        c.extend(["row_index", "column_index"]);
    }
    if f.return_index.is_some() {
        c.push("return_number");
    }
    if f.return_count.is_some() {
        c.push("return_count");
    }
    if f.time.is_some() {
        c.push("time_offset_s");
    }
    c
}

/// The declared ranges of the integer columns the scans fill (see `archive::points`).
pub fn declared_ranges(clouds: &[PointCloud]) -> Vec<DeclaredRange<'static>> {
    let integer = |pc: &PointCloud, i: usize| match pc.prototype[i].data_type {
        RecordDataType::Integer { min, max } => Some((min, max)),
        _ => None,
    };
    let mut ranges = vec![("scan_index", Some((0, clouds.len().max(1) as i64 - 1)))];
    for pc in clouds {
        let f = fields(pc);
        if let Some([r, g, b]) = f.color {
            ranges.push(("red", integer(pc, r)));
            ranges.push(("green", integer(pc, g)));
            ranges.push(("blue", integer(pc, b)));
        }
        // A missing row or column is stored as -1.
        let with_missing = |r: Option<(i64, i64)>| r.map(|(lo, hi)| (lo.min(-1), hi));
        if f.row.is_some() || f.column.is_some() {
            ranges.push((
                "row_index",
                f.row.and_then(|i| with_missing(integer(pc, i))),
            ));
            ranges.push((
                "column_index",
                f.column.and_then(|i| with_missing(integer(pc, i))),
            ));
        }
    }
    ranges
}

/// A world box holding every scan's points, from the headers: Cartesian bounds through the
/// pose, or the maximum range around the scanner. None when a scan with records has neither.
pub fn world_bounds(clouds: &[PointCloud]) -> Option<([f64; 3], [f64; 3])> {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for pc in clouds.iter().filter(|c| c.records > 0) {
        let pose = describe(pc).pose;
        let (r, t) = (pose.matrix(), pose.translation);
        let mut add = |p: [f64; 3]| {
            for i in 0..3 {
                let w = r[3 * i] * p[0] + r[3 * i + 1] * p[1] + r[3 * i + 2] * p[2] + t[i];
                lo[i] = lo[i].min(w);
                hi[i] = hi[i].max(w);
            }
        };
        let cart = pc
            .cartesian_bounds
            .as_ref()
            .and_then(|b| Some([b.x_min?, b.x_max?, b.y_min?, b.y_max?, b.z_min?, b.z_max?]));
        let range = pc.spherical_bounds.as_ref().and_then(|b| b.range_max);
        match (cart, range) {
            (Some([x0, x1, y0, y1, z0, z1]), _) => {
                for x in [x0, x1] {
                    for y in [y0, y1] {
                        for z in [z0, z1] {
                            add([x, y, z]);
                        }
                    }
                }
            }
            (None, Some(r)) => {
                for i in 0..3 {
                    lo[i] = lo[i].min(t[i] - r);
                    hi[i] = hi[i].max(t[i] + r);
                }
            }
            (None, None) => return None,
        }
    }
    (lo[0] <= hi[0]).then_some((lo, hi))
}

/// What `scans` records of an E57 scan before its points are read.
pub fn describe(pc: &PointCloud) -> ScanInfo {
    let f = fields(pc);
    let dt = |i: Option<usize>| i.map(|i| &pc.prototype[i].data_type);
    let names: Vec<String> = pc
        .prototype
        .iter()
        .map(|r| format!("{}:{}", field_name(&r.name), type_name(&r.data_type)))
        .collect();
    let not_stored: Vec<String> = pc
        .prototype
        .iter()
        .filter(|r| matches!(r.name, RecordName::Unknown { .. }))
        .map(|r| field_name(&r.name))
        .collect();
    let (mut imin, mut imax) = (None, None);
    if let Some(l) = &pc.intensity_limits {
        imin = limit(&l.intensity_min, dt(f.intensity));
        imax = limit(&l.intensity_max, dt(f.intensity));
    }
    if let Some(d) = dt(f.intensity) {
        let (a, b) = type_range(d);
        imin = imin.or(a);
        imax = imax.or(b);
    }
    let color_limits = f.color.map(|c| {
        let l = pc.color_limits.as_ref();
        let none = None;
        let pick = |v: &Option<RecordValue>, i: usize, lo: bool| {
            limit(v, dt(Some(i))).or_else(|| {
                let (a, b) = type_range(&pc.prototype[i].data_type);
                if lo {
                    a
                } else {
                    b
                }
            })
        };
        serde_json::json!({
            "red": [pick(l.map_or(&none, |l| &l.red_min), c[0], true),
                    pick(l.map_or(&none, |l| &l.red_max), c[0], false)],
            "green": [pick(l.map_or(&none, |l| &l.green_min), c[1], true),
                      pick(l.map_or(&none, |l| &l.green_max), c[1], false)],
            "blue": [pick(l.map_or(&none, |l| &l.blue_min), c[2], true),
                     pick(l.map_or(&none, |l| &l.blue_max), c[2], false)],
        })
        .to_string()
    });
    let pose = pc
        .transform
        .as_ref()
        .map(|t| Pose {
            rotation: [t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z],
            translation: [t.translation.x, t.translation.y, t.translation.z],
        })
        .unwrap_or_default();
    let sensor: Vec<&str> = [&pc.sensor_vendor, &pc.sensor_model, &pc.sensor_serial]
        .into_iter()
        .filter_map(|s| s.as_deref())
        .collect();
    ScanInfo {
        guid: pc.guid.clone(),
        name: pc.name.clone(),
        records: pc.records,
        coordinates: if f.cartesian.is_some() {
            "cartesian"
        } else if f.spherical.is_some() {
            "spherical"
        } else {
            "none"
        }
        .into(),
        pose,
        intensity_limits: (imin, imax),
        color_limits_json: color_limits,
        fields: names.join(","),
        fields_not_stored: not_stored.join(","),
        acquisition_start_ns: pc
            .acquisition_start
            .as_ref()
            .and_then(|d| gps_to_unix_ns(d.gps_time)),
        sensor: (!sensor.is_empty()).then(|| sensor.join(" ")),
        header_json: None,
        // Scaled integers have a quantum; floats (and angles) do not.
        source_scale_m: f.cartesian.and_then(|xyz| {
            xyz.iter()
                .map(|&i| match pc.prototype[i].data_type {
                    RecordDataType::ScaledInteger { scale, .. } => Some(scale),
                    _ => None,
                })
                .try_fold(f64::INFINITY, |a, s| Some(a.min(s?)))
        }),
    }
}

/// GPS seconds (since 1980-01-06, no leap seconds) to Unix ns (18 leap seconds since 2017).
fn gps_to_unix_ns(gps: f64) -> Option<i64> {
    const GPS_EPOCH_UNIX_S: f64 = 315_964_800.0;
    const LEAP_S: f64 = 18.0;
    let s = gps + GPS_EPOCH_UNIX_S - LEAP_S;
    (s.is_finite() && s.abs() < 9.2e9).then(|| (s * 1e9).round() as i64)
}

/// The e57 crate reads a compressed-vector header only when there are records to read:
/// check its section id (1) for every scan, so a bad header is an error even with 0 records.
fn check_section_header(path: &Path, scan_index: usize, offset: u64) -> Result<(), IngestError> {
    use std::io::{Read, Seek, SeekFrom};
    let place = format!("scan {scan_index}, byte {offset}");
    let mut id = [0u8; 1];
    std::fs::File::open(path)
        .and_then(|mut f| {
            f.seek(SeekFrom::Start(offset))?;
            f.read_exact(&mut id)
        })
        .map_err(|e| {
            IngestError::new(
                path,
                &place,
                format!("cannot read the compressed-vector header: {e}"),
            )
        })?;
    if id[0] != 1 {
        return Err(IngestError::new(
            path,
            place,
            format!(
                "bad compressed-vector header: section id {} (must be 1)",
                id[0]
            ),
        ));
    }
    Ok(())
}

/// What turns a stored integer into its value (1 and 0 for other types).
#[derive(Debug, Clone, Copy)]
struct Scale {
    scale: f64,
    offset: f64,
}

fn scale_of(dt: &RecordDataType) -> Scale {
    match dt {
        RecordDataType::ScaledInteger { scale, offset, .. } => Scale {
            scale: *scale,
            offset: *offset,
        },
        _ => Scale {
            scale: 1.0,
            offset: 0.0,
        },
    }
}

/// `RecordValue::to_f64` without its data-type lookup and error path: the crate makes each
/// value of the variant its field's type names.
#[inline]
fn number(v: &RecordValue, s: Scale) -> f64 {
    match *v {
        RecordValue::Double(d) => d,
        RecordValue::Single(x) => x as f64,
        RecordValue::ScaledInteger(i) => i as f64 * s.scale + s.offset,
        RecordValue::Integer(i) => i as f64,
    }
}

/// `RecordValue::to_i64` likewise (scaled integers scaled, floats truncated).
#[inline]
fn integer(v: &RecordValue, s: Scale) -> i64 {
    match *v {
        RecordValue::Integer(i) => i,
        _ => number(v, s) as i64,
    }
}

/// Decodes one scan into `points`; counts every record.
pub fn decode_scan(
    path: &Path,
    scan_index: usize,
    pc: &PointCloud,
    points: &mut Collector,
) -> Result<ScanTally, IngestError> {
    let place = |record: u64| match &pc.name {
        Some(n) => format!("scan {scan_index} ('{n}'), record {record}"),
        None => format!("scan {scan_index}, record {record}"),
    };
    let mut tally = ScanTally::new();
    let f = fields(pc);
    if f.cartesian.is_none() && f.spherical.is_none() && pc.records > 0 {
        return Err(IngestError::new(
            path,
            place(0),
            "the scan has neither Cartesian nor spherical coordinates",
        ));
    }
    check_section_header(path, scan_index, pc.file_offset)?;
    let pose = describe(pc).pose;
    let rot = pose.matrix();
    let t = pose.translation;
    let mut reader = open(path)?;
    let iter = reader
        .pointcloud_raw(pc)
        .map_err(|e| IngestError::new(path, place(0), message(&e)))?;
    if pc.records == 0 {
        // Opening the reader checked the compressed-vector header; there is nothing to read.
        return Ok(tally);
    }
    let scales: Vec<Scale> = pc
        .prototype
        .iter()
        .map(|r| scale_of(&r.data_type))
        .collect();
    let num = |v: &[RecordValue], i: usize| number(&v[i], scales[i]);
    let int = |v: &[RecordValue], i: usize| integer(&v[i], scales[i]);
    // A flag that is absent reads as 0 (valid).
    let flag = |v: &[RecordValue], i: Option<usize>| i.map_or(0, |i| int(v, i));
    let bad = |record: u64, e: e57::Error| IngestError::new(path, place(record), message(&e));
    let (state_field, state_name) = match f.cartesian {
        Some(_) => (f.cartesian_state, "cartesianInvalidState"),
        None => (f.spherical_state, "sphericalInvalidState"),
    };
    // Integer colours as they are; others (scaled, float) rounded.
    let integer_colour: Vec<bool> = pc
        .prototype
        .iter()
        .map(|r| matches!(r.data_type, RecordDataType::Integer { .. }))
        .collect();
    let colour = |v: &[RecordValue], i: usize| -> i32 {
        if integer_colour[i] {
            int(v, i) as i32
        } else {
            num(v, i).round() as i32
        }
    };
    let has_row_column = f.row.is_some() || f.column.is_some();
    let scan = scan_index as i32;
    for (n, values) in iter.enumerate() {
        let v = values.map_err(|e| bad(n as u64, e))?;
        let v = v.as_slice();
        match flag(v, state_field) {
            0 => {}
            1 => {
                tally.direction_only += 1;
                continue;
            }
            2 => {
                tally.invalid += 1;
                continue;
            }
            s => {
                return Err(IngestError::new(
                    path,
                    place(n as u64),
                    format!("{state_name} is {s} (0, 1 or 2 allowed)"),
                ))
            }
        }
        let local = if let Some([ix, iy, iz]) = f.cartesian {
            [num(v, ix), num(v, iy), num(v, iz)]
        } else {
            let [ir, ia, ie] = f.spherical.expect("checked above");
            let (r, az, el) = (num(v, ir), num(v, ia), num(v, ie));
            let (sa, ca) = az.sin_cos();
            let (se, ce) = el.sin_cos();
            [r * ce * ca, r * ce * sa, r * se]
        };
        let p = [
            rot[0] * local[0] + rot[1] * local[1] + rot[2] * local[2] + t[0],
            rot[3] * local[0] + rot[4] * local[1] + rot[5] * local[2] + t[1],
            rot[6] * local[0] + rot[7] * local[1] + rot[8] * local[2] + t[2],
        ];
        let a = Attributes {
            intensity: f
                .intensity
                .filter(|_| flag(v, f.intensity_invalid) == 0)
                .map(|i| num(v, i) as f32),
            rgb: f
                .color
                .filter(|_| flag(v, f.color_invalid) == 0)
                .map(|[r, g, b]| [colour(v, r), colour(v, g), colour(v, b)]),
            row_column: has_row_column.then(|| {
                let rc = |i: Option<usize>| i.map_or(-1, |i| int(v, i) as i32);
                [rc(f.row), rc(f.column)]
            }),
            return_number: f.return_index.map(|i| int(v, i) as i16 + 1),
            return_count: f.return_count.map(|i| int(v, i) as i16),
            classification: None,
            gps_time: None,
            time_offset_s: f
                .time
                .filter(|_| flag(v, f.time_invalid) == 0)
                .map(|i| num(v, i)),
        };
        tally.add(p, a.intensity);
        points.push(scan, p, &a).map_err(|e| {
            IngestError::new(
                path,
                place(n as u64),
                format!("spilling sorted points: {e}"),
            )
        })?;
    }
    let read = tally.valid + tally.direction_only + tally.invalid;
    if read != pc.records {
        return Err(IngestError::new(
            path,
            place(read),
            format!("the scan declares {} records, {read} were read", pc.records),
        ));
    }
    Ok(tally)
}
