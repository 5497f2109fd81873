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
