//! Tests of the sensor formats, each on a small log written here.

use super::*;
use crate::archive::datafile::SourceSha;
use crate::ingest::{Chunk, Rejected};

/// Reads `text` as a `kind` log: the format, the batches and the rejected records.
fn read_log(
    kind: &str,
    text: &[u8],
    opts: SensorOptions,
) -> Result<(String, Vec<arrow::array::RecordBatch>, Vec<Rejected>), String> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("log.csv");
    std::fs::write(&path, text).unwrap();
    let ctx = SourceContext {
        path,
        sha256: "x".into(),
        ..Default::default()
    };
    let r = SensorLogReader::new(SensorOptions {
        kind: kind.into(),
        device_id: "d".into(),
        ..opts
    });
    let format = r.detect(&ctx).map_err(|e| e.to_string())?;
    let (mut batches, mut rejected) = (vec![], vec![]);
    for c in r.read(&ctx).map_err(|e| e.to_string())? {
        match c.map_err(|e| e.to_string())? {
            Chunk::Rejected(x) => rejected.push(x),
            Chunk::Points { .. } => {}
            Chunk::Group { table, group, .. } => {
                let schema = crate::schema::SchemaSet::embedded().get(table).unwrap();
                let group = group.with_source(&SourceSha::Known("x".into()));
                let group = group.with_source(&SourceSha::Known("x".into()));
                batches.push(group.to_batch(schema, &[]).unwrap());
            }
            Chunk::Rows { .. } => {}
        }
    }
    Ok((format, in_line_order(batches), rejected))
}

/// The readings as one batch in the order of their lines (within a line, the order of the
/// columns): the reader hands them over channel by channel.
fn in_line_order(batches: Vec<arrow::array::RecordBatch>) -> Vec<arrow::array::RecordBatch> {
    use arrow::array::AsArray;
    let Some(first) = batches.first() else {
        return batches;
    };
    let all = arrow::compute::concat_batches(&first.schema(), &batches).unwrap();
    let lines = all
        .column_by_name("source_line")
        .unwrap()
        .as_primitive::<arrow::datatypes::Int64Type>();
    let mut idx: Vec<u32> = (0..all.num_rows() as u32).collect();
    idx.sort_by_key(|&i| lines.value(i as usize)); // stable: a line's channels keep their order
    let idx = arrow::array::UInt32Array::from(idx);
    vec![arrow::compute::take_record_batch(&all, &idx).unwrap()]
}

mod basics {
    use super::*;
    use crate::ingest::sensors::quality;
    use crate::ingest::Rejected;
    use arrow::array::{Array, AsArray};
    use arrow::datatypes::{Float64Type, Int32Type, Int64Type};

    fn read_all(text: &[u8]) -> (Vec<arrow::array::RecordBatch>, Vec<Rejected>) {
        let (_, b, r) = read_log("ultrasonic", text, SensorOptions::default()).unwrap();
        (b, r)
    }

    /// The one batch of a log read without a rejected line.
    fn read_clean(text: &[u8]) -> arrow::array::RecordBatch {
        let (mut batches, rejected) = read_all(text);
        assert!(rejected.is_empty(), "{rejected:?}");
        batches.swap_remove(0)
    }

    #[test]
    fn wide_rows_become_long_readings_in_mm_with_flags() {
        let text = b"Time,S1,S2,ObjectClass\n1609430059,37.05,5073.14,A\n1609430060,0,,B\n1609430061,1.5,400,\n";
        let b = &read_clean(text);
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

    /// Crafted sizes are refused before any large allocation, with the file and the place.
    #[test]
    fn too_many_columns_and_endless_lines_are_refused() {
        let header: Vec<String> = (0..5000).map(|i| format!("s{i}")).collect();
        let text = format!(
            "Time,{}\n1,{}\n",
            header.join(","),
            vec!["1"; 5000].join(",")
        );
        let err = read_log("ultrasonic", text.as_bytes(), SensorOptions::default()).unwrap_err();
        assert!(
            err.contains("line 1") && err.contains("5001 columns"),
            "{err}"
        );
        let mut endless = b"Time,S1\n1,".to_vec();
        endless.resize(endless.len() + (2 << 20), b'7');
        let err = read_log("ultrasonic", &endless, SensorOptions::default()).unwrap_err();
        assert!(
            err.contains("line 2, byte 8") && err.contains("longer than"),
            "{err}"
        );
    }

    /// A spreadsheet's export: the header quoted, a label holding a comma and quotes.
    #[test]
    fn quoted_headers_and_labels_are_read_as_csv() {
        let text = b"\"Time\",\"S1\",\"S2\",\"ObjectClass\"\n\
            1609430059,37.05,40.0,\"person, \"\"walking\"\"\"\n\
            1609430060,\"38.0\",41.0,EMPTY\n";
        let b = &read_clean(text);
        assert_eq!(b.num_rows(), 4);
        let sensor = b.column_by_name("sensor_id").unwrap().as_string::<i32>();
        assert_eq!((sensor.value(0), sensor.value(1)), ("S1", "S2"));
        let label = b.column_by_name("label").unwrap().as_string::<i32>();
        assert_eq!(label.value(0), "person, \"walking\"");
        assert_eq!(label.value(2), "EMPTY");
        let raw = b
            .column_by_name("raw_value")
            .unwrap()
            .as_primitive::<Float64Type>();
        assert_eq!(raw.value(2), 38.0);
    }

    /// A spreadsheet's CSV: a UTF-8 byte order mark before the header and CRLF line ends
    /// (the BOM made the time column unknown and the file rejected).
    #[test]
    fn a_byte_order_mark_and_crlf_line_ends_are_read_as_csv() {
        let text = b"\xEF\xBB\xBFTime,S1,S2\r\n1609430059,37.05,40.0\r\n1609430060,38.0,41.0\r\n";
        let b = &read_clean(text);
        assert_eq!(b.num_rows(), 4);
        let sensor = b.column_by_name("sensor_id").unwrap().as_string::<i32>();
        assert_eq!((sensor.value(0), sensor.value(1)), ("S1", "S2"));
        let raw = b
            .column_by_name("raw_value")
            .unwrap()
            .as_primitive::<Float64Type>();
        assert_eq!(raw.value(3), 41.0);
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
        assert!(reasons[1].0 == 4 && reasons[1].1.contains("time 'abc'"));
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
            ..Default::default()
        };
        let r = SensorLogReader::new(SensorOptions {
            kind: "ultrasonic".into(),
            device_id: "pi".into(),
            ..Default::default()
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

mod more_tests {
    use super::*;
    use crate::ingest::sensors::quality;
    use arrow::array::AsArray;
    use arrow::datatypes::{Float64Type, Int32Type, Int64Type};

    fn read(
        kind: &str,
        text: &str,
        opts: SensorOptions,
    ) -> Result<(String, Vec<arrow::array::RecordBatch>), String> {
        read_log(kind, text.as_bytes(), opts).map(|(f, b, _)| (f, b))
    }

    #[test]
    fn local_times_need_a_time_zone() {
        let text = "datetime,temp_external\n2016-11-07 09:00:00:000000,10.5\n";
        let e = read("phytosensor", text, SensorOptions::default()).unwrap_err();
        assert!(e.contains("--timezone") && e.contains("line 1"), "{e}");
        let tz = Some(chrono_tz::Europe::Copenhagen);
        let (format, b) = read(
            "phytosensor",
            text,
            SensorOptions {
                timezone: tz,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(format.starts_with("cybres-mu-csv"));
        let ts = b[0]
            .column_by_name("ts_ns")
            .unwrap()
            .as_primitive::<Int64Type>()
            .value(0);
        assert_eq!(ts, 1_478_505_600_000_000_000); // 08:00 UTC (CET)
        let unit = b[0]
            .column_by_name("unit")
            .unwrap()
            .as_string::<i32>()
            .value(0)
            .to_string();
        assert_eq!(unit, "Cel");
    }

    fn phyto_utc(text: &str) -> (String, Vec<arrow::array::RecordBatch>) {
        let opts = SensorOptions {
            timezone: Some(chrono_tz::UTC),
            ..Default::default()
        };
        read("phytosensor", text, opts).unwrap()
    }

    #[test]
    fn potentials_unit_is_decided_from_the_range() {
        let counts = "datetime,differential_potential_ch1\n2016-11-07 09:00:00,512250\n2016-11-07 09:00:10,511750\n";
        let (f, b) = phyto_utc(counts);
        assert!(f.contains("raw counts"), "{f}");
        let v = b[0]
            .column_by_name("value")
            .unwrap()
            .as_primitive::<Float64Type>();
        assert_eq!((v.value(0), v.value(1)), (0.25, -0.25));
        let mv = "datetime,differential_potential_ch1\n2016-11-07 09:00:00,12.5\n";
        let (f, b) = phyto_utc(mv);
        assert!(f.contains("in mV"), "{f}");
        assert_eq!(
            b[0].column_by_name("value")
                .unwrap()
                .as_primitive::<Float64Type>()
                .value(0),
            12.5
        );
    }

    #[test]
    fn gpiozero_metres_and_the_max_distance_clamp() {
        let text = "Time,front_m\n1.5,0.5\n2.5,1.0\n3.5,0.01\n";
        let (f, b) = read(
            "ultrasonic",
            text,
            SensorOptions {
                max_distance_m: Some(1.0),
                ..Default::default()
            },
        )
        .unwrap();
        assert!(f.contains("(m)"), "{f}");
        let v = b[0]
            .column_by_name("value")
            .unwrap()
            .as_primitive::<Float64Type>();
        let q = b[0]
            .column_by_name("quality")
            .unwrap()
            .as_primitive::<Int32Type>();
        assert_eq!(v.value(0), 500.0);
        assert_eq!(q.value(1), quality::SENTINEL);
        assert_eq!(q.value(2), quality::OUT_OF_RANGE); // 10 mm
        let ts = b[0]
            .column_by_name("ts_ns")
            .unwrap()
            .as_primitive::<Int64Type>();
        assert_eq!(ts.value(0), 1_500_000_000);
    }

    #[test]
    fn force_tester_needs_a_start_and_counts_from_it() {
        let text = "time_s,displacement_mm,force_N\n0.00,0.0,0.0\n0.02,0.1,1.5\n";
        assert!(read("force_tester", text, SensorOptions::default())
            .unwrap_err()
            .contains("start time"));
        let with = format!("# start: 2016-05-10T09:00:00+02:00\n{text}");
        let (_, b) = read("force_tester", &with, SensorOptions::default()).unwrap();
        let ts = b[0]
            .column_by_name("ts_ns")
            .unwrap()
            .as_primitive::<Int64Type>();
        assert_eq!(ts.value(0), 1_462_863_600_000_000_000);
        assert_eq!(ts.value(3) - ts.value(0), 20_000_000);
        let ids = b[0].column_by_name("sensor_id").unwrap().as_string::<i32>();
        assert_eq!((ids.value(0), ids.value(1)), ("displacement", "force"));
    }

    #[test]
    fn adc_counts_to_volts_with_the_bit_depth() {
        let text = "time,a,b\n1,1023,0\n2,511,4\n";
        let (f, b) = read(
            "photoresistor",
            text,
            SensorOptions {
                vref: Some(5.0),
                ..Default::default()
            },
        )
        .unwrap();
        assert!(f.contains("10-bit detected") && f.contains("5 V"), "{f}");
        let v = b[0]
            .column_by_name("value")
            .unwrap()
            .as_primitive::<Float64Type>();
        assert!((v.value(0) - 5.0).abs() < 1e-12);
        let q = b[0]
            .column_by_name("quality")
            .unwrap()
            .as_primitive::<Int32Type>();
        assert_eq!(
            (q.value(0), q.value(1)),
            (quality::SATURATED, quality::SATURATED)
        );
        let conv = b[0]
            .column_by_name("conversion")
            .unwrap()
            .as_string::<i32>()
            .value(0)
            .to_string();
        assert!(conv.contains("10-bit"), "{conv}");
    }
}

mod mapping_tests {
    use super::*;
    use crate::ingest::Chunk;
    use arrow::array::AsArray;

    #[test]
    fn a_column_mapping_overrides_the_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("odd.csv");
        std::fs::write(&path, "when,battery,left,right,note\n100,3.7,50.0,60.0,x\n").unwrap();
        let ctx = SourceContext {
            path,
            sha256: "x".into(),
            ..Default::default()
        };
        let opts = SensorOptions {
            kind: "ultrasonic".into(),
            device_id: "d".into(),
            time_column: Some("when".into()),
            label_column: Some("note".into()),
            skip_columns: vec!["battery".into()],
            rename: [("left".to_string(), "entrance".to_string())].into(),
            ..Default::default()
        };
        let r = SensorLogReader::new(opts.clone());
        r.detect(&ctx).unwrap();
        let mut batches = vec![];
        for c in r.read(&ctx).unwrap() {
            if let Chunk::Group { group, .. } = c.unwrap() {
                let schema = crate::schema::SchemaSet::embedded()
                    .get("sensor_readings")
                    .unwrap();
                let group = group.with_source(&SourceSha::Known("x".into()));
                batches.push(group.to_batch(schema, &[]).unwrap());
            }
        }
        let batches = in_line_order(batches);
        let b = &batches[0];
        assert_eq!(b.num_rows(), 2);
        let ids = b.column_by_name("sensor_id").unwrap().as_string::<i32>();
        assert_eq!((ids.value(0), ids.value(1)), ("entrance", "right"));
        assert_eq!(
            b.column_by_name("label")
                .unwrap()
                .as_string::<i32>()
                .value(0),
            "x"
        );
        let bad = SensorLogReader::new(SensorOptions {
            skip_columns: vec!["nope".into()],
            ..opts
        });
        let e = bad.detect(&ctx).unwrap_err().to_string();
        assert!(e.contains("'nope'") && e.contains("skip_columns"), "{e}");
    }
}
