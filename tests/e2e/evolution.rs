//! Schema evolution through the library: a newer schema version that adds a nullable column
//! is applied by the next writer; old files read the new column as null; old versions keep
//! their old schema.

use arrow::array::{ArrayRef, Int64Array, RecordBatch, StringArray};
use florarch::archive::{Archive, AsOf, Txn, TxnOptions};
use florarch::query;
use florarch::schema::{SchemaSet, TableSchema};
use std::sync::Arc;
use std::time::Duration;

fn opts() -> TxnOptions {
    TxnOptions {
        operation: "test".into(),
        command: "evolution test".into(),
        lock_timeout: Duration::from_secs(5),
    }
}

/// A `calibration_runs` row (model, run_id, parameters_json, fitness, seed[,
/// archive_version_read]; the later columns null).
fn calibration_row(schema: &TableSchema, seed: i64) -> RecordBatch {
    let s = |v: &str| -> ArrayRef { Arc::new(StringArray::from(vec![v])) };
    let mut cols: Vec<ArrayRef> = vec![
        s("vmc"),
        s("run"),
        s("{\"alpha\":0.9}"),
        Arc::new(arrow::array::Float64Array::from(vec![Some(0.5)])),
        Arc::new(Int64Array::from(vec![seed])),
    ];
    if schema.column("archive_version_read").is_some() {
        cols.push(Arc::new(Int64Array::from(vec![Some(7)])));
    }
    let arrow_schema = schema.arrow_schema();
    for field in &arrow_schema.fields()[cols.len()..] {
        cols.push(arrow::array::new_null_array(field.data_type(), 1));
    }
    RecordBatch::try_new(arrow_schema, cols).unwrap()
}

fn rows(archive: &Archive, as_of: AsOf, sql: &str) -> polars::prelude::DataFrame {
    let snap = archive.snapshot(&as_of).unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let plans = rt.block_on(query::plan(&snap, sql)).unwrap();
    query::execute(&plans, sql, &[]).unwrap()
}

#[test]
fn added_nullable_column_is_a_new_schema_version() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("a");
    let current = SchemaSet::embedded()
        .get("calibration_runs")
        .unwrap()
        .clone();
    let mut v1 = current.clone();
    v1.columns.retain(|c| c.name != "archive_version_read");
    v1.version = 1;
    let mut v2 = current.clone();
    v2.version = 2;
    // The column v2 adds must be nullable: old files do not have it.
    for c in v2
        .columns
        .iter_mut()
        .filter(|c| c.name == "archive_version_read")
    {
        c.nullable = true;
    }
    let old_set = SchemaSet::embedded().clone().with_table(v1.clone());
    let new_set = SchemaSet::embedded().clone().with_table(v2.clone());
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();

    let (archive, _) = rt
        .block_on(Archive::init_with_schemas(&root, old_set, "init"))
        .unwrap();
    rt.block_on(async {
        let mut txn = Txn::begin(&archive, opts()).await.unwrap();
        let mut stage = txn.stage();
        txn.write(&mut stage, "calibration_runs", calibration_row(&v1, 1))
            .await
            .unwrap();
        // A v2 batch does not match the v1 table: the error names table and column.
        let err = txn
            .write(&mut stage, "calibration_runs", calibration_row(&v2, 9))
            .await
            .unwrap_err();
        assert!(
            err.to_string().contains("calibration_runs")
                && err.to_string().contains("archive_version_read")
        );
        flush(&mut txn, stage).await;
        txn.commit().await.unwrap();
    });

    let archive2 = Archive::open_with_schemas(&root, new_set).unwrap();
    let entry = rt.block_on(async {
        let mut txn = Txn::begin(&archive2, opts()).await.unwrap();
        let mut stage = txn.stage();
        txn.write(&mut stage, "calibration_runs", calibration_row(&v2, 2))
            .await
            .unwrap();
        flush(&mut txn, stage).await;
        txn.commit().await.unwrap()
    });
    assert_eq!(entry.tables["calibration_runs"].schema_version, 2);
    let df = rows(
        &archive2,
        AsOf::Head,
        "SELECT seed, archive_version_read FROM calibration_runs ORDER BY seed",
    );
    assert_eq!(df.height(), 2);
    let col = df.column("archive_version_read").unwrap();
    assert_eq!(
        col.null_count(),
        1,
        "the old file has no value for the new column"
    );
    assert_eq!(col.get(1).unwrap().extract::<i64>(), Some(7));
    // Version 1 still has the old schema and one row.
    let old = rows(
        &archive2,
        AsOf::Version(1),
        "SELECT * FROM calibration_runs",
    );
    assert_eq!(old.height(), 1);
    assert!(old.column("archive_version_read").is_err());

    // Changing a column's type is refused as a migration.
    let mut bad = current.clone();
    bad.version = 3;
    bad.columns
        .iter_mut()
        .find(|c| c.name == "seed")
        .unwrap()
        .ty = florarch::schema::ColumnType::Int32;
    let archive3 =
        Archive::open_with_schemas(&root, SchemaSet::embedded().clone().with_table(bad)).unwrap();
    let err = rt
        .block_on(Txn::begin(&archive3, opts()))
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("seed") && err.contains("migration"), "{err}");
}

/// Accepts a stage's writes as lineage-less rows (test helper: a fake source record).
async fn flush(txn: &mut Txn<'_>, stage: florarch::archive::Stage) {
    let record = florarch::archive::SourceRecord {
        sha256: format!("{:064x}", txn.version()),
        path: "test".into(),
        bytes: 0,
        mtime_ns: None,
        format: "test".into(),
        kind: "test".into(),
        outcome: florarch::archive::SourceOutcome::Ingested,
        error: None,
        rows: 0,
        quarantined: 0,
        tables: vec![],
        ingested_ns: 0,
    };
    txn.accept(stage, record).await.unwrap();
}

/// A `sensor_readings` batch of `schema`: three sensors each minute from `start_ns` for
/// `minutes` (the table's partition columns filled from ts_ns, as a reader does).
fn readings(schema: &TableSchema, start_ns: i64, minutes: i64) -> RecordBatch {
    let n = (minutes * 3) as usize;
    let ts: Vec<i64> = (0..n as i64)
        .map(|i| start_ns + (i / 3) * 60_000_000_000)
        .collect();
    let day = |t: i64| chrono::DateTime::from_timestamp(t.div_euclid(1_000_000_000), 0).unwrap();
    let cols: Vec<ArrayRef> = schema
        .arrow_schema()
        .fields()
        .iter()
        .map(|f| -> ArrayRef {
            let text = |v: &dyn Fn(usize) -> String| -> ArrayRef {
                Arc::new(StringArray::from_iter_values((0..n).map(v)))
            };
            match f.name().as_str() {
                "ts_ns" | "seq" | "source_line" => Arc::new(Int64Array::from(ts.clone())),
                "sensor_id" => text(&|i| format!("HCSR04_{}", i % 3)),
                "kind" => text(&|_| "ultrasonic".into()),
                "value" | "raw_value" => Arc::new(arrow::array::Float64Array::from_iter_values(
                    (0..n).map(|i| i as f64 * 0.5),
                )),
                "quality" => Arc::new(arrow::array::Int32Array::from(vec![0; n])),
                "date" => Arc::new(arrow::array::Date32Array::from_iter_values(
                    ts.iter().map(|&t| t.div_euclid(86_400_000_000_000) as i32),
                )),
                "month" => text(&|i| day(ts[i]).format("%Y-%m").to_string()),
                _ if f.is_nullable() => arrow::array::new_null_array(f.data_type(), n),
                _ => text(&|_| "x".into()),
            }
        })
        .collect();
    RecordBatch::try_new(schema.arrow_schema(), cols).unwrap()
}

#[test]
fn a_table_partitioned_by_day_is_rewritten_by_month_in_the_next_commit() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("a");
    let current = SchemaSet::embedded()
        .get("sensor_readings")
        .unwrap()
        .clone();
    // Schema version 2 as it was: partitioned by kind and day, no month, every statistic.
    let mut v2 = current.clone();
    v2.version = 2;
    v2.partition_by = vec!["kind".into(), "date".into()];
    v2.stats_columns = None;
    v2.columns.retain(|c| c.name != "month");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (old, _) = rt
        .block_on(Archive::init_with_schemas(
            &root,
            SchemaSet::embedded().clone().with_table(v2.clone()),
            "init",
        ))
        .unwrap();
    // Two nights of a day each across a month's end: 2027-01-31 12:00 to 2027-02-02 12:00,
    // four day partitions.
    let start = 1_801_396_800_000_000_000i64;
    for night in 0..2 {
        rt.block_on(async {
            let mut txn = Txn::begin(&old, opts()).await.unwrap();
            let mut stage = txn.stage();
            let from = start + night * 86_400_000_000_000;
            txn.write(&mut stage, "sensor_readings", readings(&v2, from, 1440))
                .await
                .unwrap();
            flush(&mut txn, stage).await;
            txn.commit().await.unwrap();
        });
    }
    let sql = "SELECT ts_ns, sensor_id, value, CAST(date AS VARCHAR) AS day FROM sensor_readings ORDER BY ts_ns, sensor_id";
    let before = rows(&old, AsOf::Head, sql);
    assert_eq!(before.height(), 2 * 1440 * 3);

    let archive = Archive::open(&root).unwrap();
    let entry = rt.block_on(async {
        let txn = Txn::begin(&archive, opts()).await.unwrap();
        assert!(
            txn.repaired().iter().any(|r| r.contains(
                "table sensor_readings: schema version 3 partitions it by kind, month (was kind, date): 8640 rows of 4 files rewritten"
            )),
            "{:?}",
            txn.repaired()
        );
        txn.commit().await.unwrap()
    });
    assert_eq!(entry.tables["sensor_readings"].schema_version, 3);
    let snap = archive.snapshot(&AsOf::Head).unwrap();
    let plan = rt.block_on(snap.table_files("sensor_readings")).unwrap();
    assert_eq!(plan.partition_by, ["kind", "month"]);
    let dirs: std::collections::BTreeSet<String> = plan
        .files
        .iter()
        .map(|f| {
            f.parent()
                .unwrap()
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(
        dirs.into_iter().collect::<Vec<_>>(),
        ["month=2027-01", "month=2027-02"]
    );
    // The same rows, each with its day, and the month of its day.
    assert!(rows(&archive, AsOf::Head, sql).equals_missing(&before));
    let months = rows(
        &archive,
        AsOf::Head,
        "SELECT month, count(*) AS n FROM sensor_readings GROUP BY month ORDER BY month",
    );
    let got: Vec<(String, u32)> = months
        .column("month")
        .unwrap()
        .str()
        .unwrap()
        .iter()
        .zip(months.column("n").unwrap().u32().unwrap().iter())
        .map(|(m, n)| (m.unwrap().to_string(), n.unwrap()))
        .collect();
    assert_eq!(
        got,
        [
            ("2027-01".into(), 12 * 60 * 3),
            ("2027-02".into(), 36 * 60 * 3)
        ]
    );
    // The version before still reads its own files, and verify passes on both.
    let v = entry.version - 1;
    assert!(rows(&archive, AsOf::Version(v), sql).equals_missing(&before));
    for as_of in [AsOf::Head, AsOf::Version(v)] {
        let report = rt
            .block_on(florarch::archive::verify::verify(&archive, &as_of))
            .unwrap();
        assert!(report.problems.is_empty(), "{:?}", report.problems);
    }
    // Done once: the next writer rewrites nothing.
    rt.block_on(async {
        let txn = Txn::begin(&archive, opts()).await.unwrap();
        assert!(txn.repaired().is_empty(), "{:?}", txn.repaired());
    });
    // The rewrite (a Delta version of the new metadata removing every file, then the rows
    // in the new layout) reads in other engines as in florarch.
    crate::common::assert_engines_agree(&root);
}
