//! Interoperability: python deltalake, polars and DuckDB read every table of an archive the
//! tests build, and an export of it, with the same rows and columns
//! (tests/tools/check_delta_interop.py).

use crate::common::*;

#[test]
fn python_deltalake_polars_and_duckdb_read_every_table() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let logs = fixture_logs();
    ingest(&a, &logs[..1]);
    ingest(&a, &logs[1..]);
    ok(&a, &["derive", "occupancy"], 0);
    ok(&a, &["compact", "sources"], 0);
    // Point clouds too: scans with different fields (nulls), images, a LAZ file.
    let pc = |rel: &str| data(&format!("pointclouds/{rel}")).display().to_string();
    let (pump, dims) = (
        pc("e57/pye57/pumpAVisualReferenceImage.e57"),
        pc("e57/pdal/A_B_different_dims.e57"),
    );
    ok(
        &a,
        &[
            "ingest",
            "e57",
            &pump,
            &dims,
            "--site",
            "lab",
            "--timestep",
            "1",
        ],
        0,
    );
    let laz = pc("las/pdal/simple.laz");
    ok(
        &a,
        &["ingest", "las", &laz, "--site", "lab", "--timestep", "2"],
        0,
    );
    let growth = fixture("growth/tower.jsonl");
    ok(&a, &["ingest", "growth", growth.to_str().unwrap()], 0);
    // Derived growth (a partition overwrite of growth_metrics and height_maps) reads alike.
    // The LAZ timestep lies in UTM, far from the E57 ones: cropped away (points 0, nulls).
    ok(
        &a,
        &[
            "derive",
            "growth",
            "--site",
            "lab",
            "--voxel",
            "0.05",
            "--crop=-1000,-1000,-1000:1000,1000,1000",
        ],
        0,
    );
    // An exported version is read the same way: its tables are Delta tables of their own.
    let exported = d.path().join("exported");
    ok(&a, &["export", exported.to_str().unwrap()], 0);
    for archive in [&a, &exported] {
        let last = assert_engines_agree(archive);
        assert_eq!(
            last["tables"].as_u64(),
            Some(table_count() as u64),
            "{last}"
        );
    }
    assert_same(&content(&exported), &content(&a), "the exported archive");
    ok(&exported, &["verify"], 0);
}
