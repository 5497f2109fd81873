//! `points` schema version 3: coordinates stored as decimal(18,4) metres. An archive made by
//! the binary before the change (tests/data/archives/points-v2, its README says how) is
//! rewritten by the next writer; its old archive versions still read their float64 files;
//! every coordinate moves by at most half the quantum; DuckDB reads the decimals as metres.

use crate::common::*;
use florarch::archive::{Archive, AsOf};
use florarch::schema::metres;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The points files of `archive` at `version`, by partition folder (`site=…/timestep=…`).
fn points_files(archive: &Path, version: u64) -> BTreeMap<String, PathBuf> {
    let a = Archive::open(archive).unwrap();
    let snap = a.snapshot(&AsOf::Version(version)).unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let files = rt.block_on(snap.table_files("points")).unwrap();
    let dir = archive.join("points");
    let mut out = BTreeMap::new();
    for f in files.files {
        let part = f.parent().unwrap().strip_prefix(&dir).unwrap();
        let part = part.to_string_lossy().into_owned();
        assert!(out.insert(part, f).is_none(), "one file per partition here");
    }
    out
}

/// The x, y, z of a points file in its row order (m), and the file's coordinate column.
fn xyz(path: &Path) -> (Vec<[f64; 3]>, parquet::schema::types::ColumnDescPtr) {
    let b = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(path).unwrap()).unwrap();
    let schema = b.metadata().file_metadata().schema_descr_ptr();
    let x = (0..schema.num_columns())
        .map(|i| schema.column(i))
        .find(|c| c.name() == "x")
        .unwrap();
    let mut out = vec![];
    for batch in b.build().unwrap() {
        let batch = batch.unwrap();
        let axis = |n: &str| metres::values_m(batch.column_by_name(n).unwrap().as_ref()).unwrap();
        let (xs, ys, zs) = (axis("x"), axis("y"), axis("z"));
        out.extend((0..xs.len()).map(|i| [xs[i], ys[i], zs[i]]));
    }
    (out, x)
}

/// autzen.laz ingested as site autzen at `timestep`; its stderr.
fn ingest_autzen(archive: &Path, timestep: &str) -> String {
    let laz = data("pointclouds/las/las-rs/autzen.laz");
    let args = ["ingest", "las", "--site", "autzen", "--timestep", timestep];
    let o = florarch(archive, &[&args[..], &[laz.to_str().unwrap()]].concat());
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    stderr(&o)
}

#[test]
fn an_archive_of_float_coordinates_is_rewritten_to_decimals_by_the_next_writer() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("archive");
    copy_dir(&data("archives/points-v2"), &a);
    let sums = "SELECT site, timestep, count(*) AS n, sum(x) AS x, sum(z) AS z FROM points \
                GROUP BY site, timestep ORDER BY site, timestep";
    let before = query_csv(&a, sums, None);
    let old = points_files(&a, 2);
    assert_eq!(old.len(), 2);
    for f in old.values() {
        assert_eq!(xyz(f).1.physical_type(), parquet::basic::Type::DOUBLE);
    }

    // Any writer migrates the table in its own commit: here a LAZ of a new timestep.
    let o = ingest_autzen(&a, "1");
    assert!(
        o.contains(
            "table points: schema version 3 stores x, y, z as decimal(18,4) (was float64): 1863 rows of 2 files rewritten"
        ),
        "{o}"
    );
    let new = points_files(&a, 3);
    assert_eq!(new.len(), 3);
    let mut largest = 0f64;
    for (part, f) in &old {
        let (was, _) = xyz(f);
        let (now, x) = xyz(&new[part]);
        assert_eq!(x.physical_type(), parquet::basic::Type::INT64, "{part}");
        assert!(
            matches!(x.logical_type_ref(), Some(parquet::basic::LogicalType::Decimal(d)) if d.scale == 4 && d.precision == 18),
            "{part}: {:?}",
            x.logical_type_ref()
        );
        // Row for row in the same order: each coordinate the nearest 0.1 mm of its old value.
        assert_eq!(was.len(), now.len(), "{part}");
        for (w, n) in was.iter().zip(&now) {
            for a in 0..3 {
                assert_eq!(
                    n[a],
                    metres::of_units(metres::units(w[a]).unwrap()),
                    "{part}"
                );
                assert!((n[a] - w[a]).abs() <= metres::max_error_m(w[a]), "{part}");
                if part.contains("bonsai") {
                    largest = largest.max((n[a] - w[a]).abs());
                }
            }
        }
    }
    // The bonsai's float coordinates move by up to half the quantum.
    assert!(largest > 0.9 * metres::MAX_ERROR_M, "{largest}");
    // Autzen's LAS is at 1 cm on an offset of whole metres: stored exactly, as the decimal
    // of each integer (which the old double of `X * scale + offset` was within a bit or two
    // of: 636454.6900000001 is now 636454.69).
    let (autzen_was, _) = xyz(&old["site=autzen/timestep=0"]);
    let (autzen_now, _) = xyz(&new["site=autzen/timestep=0"]);
    for (w, n) in autzen_was.iter().zip(&autzen_now) {
        for a in 0..3 {
            assert!(
                (w[a] - n[a]).abs() <= 4.0 * f64::EPSILON * w[a].abs(),
                "{w:?} {n:?}"
            );
            assert_eq!(n[a], (n[a] * 100.0).round() / 100.0, "a whole centimetre");
        }
    }

    // The old version reads its old files, exactly as before; the new one the decimals.
    assert_eq!(query_csv(&a, sums, Some("2")), before);
    let after = query_csv(&a, sums, None);
    assert_eq!(after.len(), 4, "{after:?}");
    let numbers = |line: &str| -> Vec<f64> {
        line.split(',')
            .skip(1)
            .map(|v| v.parse().unwrap())
            .collect()
    };
    let (was, now) = (numbers(&before[1]), numbers(&after[1]));
    for (w, n) in was.iter().zip(&now) {
        assert!(
            (w - n).abs() <= 1e-9 * w.abs(),
            "autzen unchanged: {was:?} {now:?}"
        );
    }
    assert_eq!(
        after[1].replace("autzen,0,", "autzen,1,"),
        after[2],
        "the same file's points as LAZ, written as decimals from the start"
    );
    let scale = query_csv(
        &a,
        "SELECT source_scale_m FROM scans WHERE site = 'autzen' AND timestep = 1",
        None,
    );
    assert_eq!(scale, ["source_scale_m", "0.01"]);
    // A second writer has nothing to migrate.
    let o = ingest_autzen(&a, "2");
    assert!(!o.contains("rewritten"), "{o}");
    ok(&a, &["verify"], 0);

    // DuckDB, polars and deltalake read the same rows; DuckDB sees metres as DECIMAL(18,4).
    assert_engines_agree(&a);
    let (python, tools) = peers();
    let script = format!(
        "import sys; sys.path.insert(0, {tools:?}); import check_delta_interop as c\n\
         con, mode, why = c.duckdb_con(False)\n\
         assert mode == 'delta_scan', why\n\
         t, lo, hi = con.execute(\"SELECT typeof(min(z)), min(z), max(z) FROM delta_scan('{}') \
         WHERE site = 'bonsai'\").fetchone()\n\
         print(t, float(lo), float(hi))",
        a.join("points").display()
    );
    let out = run_py(&python, &["-c".as_ref(), script.as_ref()]);
    let ours = query_csv(
        &a,
        "SELECT min(z) AS lo, max(z) AS hi FROM points WHERE site = 'bonsai'",
        None,
    );
    let (lo, hi) = ours[1].split_once(',').unwrap();
    let duck: Vec<&str> = out.split_whitespace().collect();
    assert_eq!(duck[0], "DECIMAL(18,4)", "{out}");
    let num = |s: &str| s.parse::<f64>().unwrap();
    assert_eq!(
        (num(duck[1]), num(duck[2])),
        (num(lo), num(hi)),
        "{out} {ours:?}"
    );
}
