//! The rows `derive growth` writes (`growth_metrics`, `height_maps`, `growth_change`), and the
//! rows of a site it keeps from before, read back from the partition's files.

use super::cloud::Rigid;
use super::compute::{KeptRow, TimestepMetrics};
use super::shoots::ShootRow;
use super::skeleton::Node;
use crate::archive::snapshot::TableFiles;
use arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, Int32Array, Int64Array, RecordBatch, StringArray,
};
use arrow::datatypes::SchemaRef;
use nalgebra::{Matrix3, Vector3};
use std::collections::BTreeMap;
use std::sync::Arc;

type Rows<T> = Result<T, arrow::error::ArrowError>;

/// One `growth_metrics` batch for `site`'s computed timesteps.
pub fn metrics_batch(
    schema: SchemaRef,
    site: &str,
    p: &super::GrowthParams,
    m: &[TimestepMetrics],
    version_read: u64,
) -> Rows<RecordBatch> {
    let f = |g: &dyn Fn(&TimestepMetrics) -> Option<f64>| -> ArrayRef {
        Arc::new(m.iter().map(g).collect::<Float64Array>())
    };
    let voxel_m3 = p.voxel.powi(3);
    let bound = |i: usize, max: bool| -> ArrayRef {
        f(&move |t: &TimestepMetrics| t.bounds.map(|b| if max { b.max[i] } else { b.min[i] }))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![site; m.len()])),
        Arc::new(m.iter().map(|t| t.timestep).collect::<Int32Array>()),
        Arc::new(m.iter().map(|t| t.points as i64).collect::<Int64Array>()),
        Arc::new(Float64Array::from(vec![p.voxel; m.len()])),
        Arc::new(Float64Array::from(vec![p.cell; m.len()])),
        Arc::new(
            m.iter()
                .map(|t| t.occupied_voxels as i64)
                .collect::<Int64Array>(),
        ),
        Arc::new(
            m.iter()
                .map(|t| t.occupied_voxels as f64 * voxel_m3)
                .collect::<Float64Array>(),
        ),
        f(&|t| t.hull_volume_m3),
        bound(0, false),
        bound(1, false),
        bound(2, false),
        bound(0, true),
        bound(1, true),
        bound(2, true),
        f(&|t| t.centroid.map(|c| c[0])),
        f(&|t| t.centroid.map(|c| c[1])),
        f(&|t| t.centroid.map(|c| c[2])),
        f(&|t| t.base_z_m),
        f(&|t| t.max_height_m),
        f(&|t| t.change_voxels.map(|c| c.0 as f64 * voxel_m3)),
        f(&|t| t.change_voxels.map(|c| c.1 as f64 * voxel_m3)),
        f(&|t| t.c2c.map(|s| s.mean_m)),
        f(&|t| t.c2c.map(|s| s.median_m)),
        f(&|t| t.c2c.map(|s| s.p95_m)),
        f(&|t| t.c2c.map(|s| s.max_m)),
        Arc::new(
            m.iter()
                .map(|t| t.traits.map(|x| x.tips as i32))
                .collect::<Int32Array>(),
        ),
        f(&|t| t.traits.map(|x| x.main_stem_m)),
        f(&|t| t.traits.and_then(|x| x.first_branch_height_m)),
        Arc::new(StringArray::from(vec![p.align.name(); m.len()])),
        Arc::new(
            m.iter()
                .map(|t| t.alignment.map(|a| matrix_json(&a.transform)))
                .collect::<StringArray>(),
        ),
        f(&|t| t.alignment.map(|a| a.rms_m).filter(|r| r.is_finite())),
        Arc::new(
            m.iter()
                .map(|t| t.alignment.map(|a| a.iterations as i32))
                .collect::<Int32Array>(),
        ),
        Arc::new(
            m.iter()
                .map(|t| Some(t.points_fingerprint.as_str()))
                .collect::<StringArray>(),
        ),
        Arc::new(
            m.iter()
                .map(|t| t.previous_fingerprint.as_deref())
                .collect::<StringArray>(),
        ),
        Arc::new(
            m.iter()
                .map(|t| Some(t.params_json.as_str()))
                .collect::<StringArray>(),
        ),
        Arc::new(Int64Array::from(vec![version_read as i64; m.len()])),
        Arc::new(
            m.iter()
                .map(|t| t.m3c2.as_ref().map(|c| c.summary.core_points as i64))
                .collect::<Int64Array>(),
        ),
        f(&|t| t.m3c2.as_ref().and_then(|c| c.summary.significant_share)),
        f(&|t| t.m3c2.as_ref().and_then(|c| c.summary.mean_significant_m)),
        f(&|t| t.m3c2.as_ref().and_then(|c| c.summary.lod_median_m)),
        f(&|t| {
            t.m3c2
                .as_ref()
                .map(|c| c.summary.grown as f64 * c.spacing_m.powi(2))
        }),
        f(&|t| {
            t.m3c2
                .as_ref()
                .map(|c| c.summary.receded as f64 * c.spacing_m.powi(2))
        }),
        f(&|t| t.m3c2.as_ref().map(|c| c.registration_error_m)),
        Arc::new(
            m.iter()
                .map(|t| t.alignment.map(|a| a.points as i64))
                .collect::<Int64Array>(),
        ),
        Arc::new(
            m.iter()
                .map(|t| t.alignment.map(|a| a.pairs as i64))
                .collect::<Int64Array>(),
        ),
        f(&|t| t.align_uncertainty_m),
        f(&|t| {
            let u = t.alignment?.uncertainty?;
            Some(u.sigmas().0.to_degrees())
        }),
        f(&|t| Some(t.alignment?.uncertainty?.sigmas().1)),
        Arc::new(
            m.iter()
                .map(|t| t.structure.as_ref().and_then(|s| s.note.as_deref()))
                .collect::<StringArray>(),
        ),
        Arc::new(
            m.iter()
                .map(|t| t.traits.map(|_| t.shoots.len() as i32))
                .collect::<Int32Array>(),
        ),
        f(&|t| t.morphology.and_then(|m| m.density_global)),
        f(&|t| t.morphology.map(|m| m.density_local_mean)),
        f(&|t| t.morphology.map(|m| m.heterogeneity)),
        Arc::new(
            m.iter()
                .map(|t| t.morphology.map(|m| m.clusters as i64))
                .collect::<Int64Array>(),
        ),
        f(&|t| t.morphology.map(|m| m.largest_cluster_share)),
        f(&|t| t.morphology.map(|m| m.boundary_m2)),
        f(&|t| t.morphology.and_then(|m| m.residual_m3)),
        f(&|t| t.morphology.map(|m| m.free_box_m[0])),
        f(&|t| t.morphology.map(|m| m.free_box_m[1])),
        f(&|t| t.morphology.map(|m| m.free_box_m[2])),
        f(&|t| t.morphology.map(|m| m.free_box_m3)),
    ];
    RecordBatch::try_new(schema, columns)
}

/// The `growth_change` rows of the computed timesteps (each timestep's in curve order).
pub fn change_batch(
    schema: SchemaRef,
    site: &str,
    m: &[TimestepMetrics],
    version_read: u64,
) -> Rows<RecordBatch> {
    let (mut ts, mut core, mut changes) = (Vec::new(), Vec::new(), Vec::new());
    for t in m {
        for (c, ch) in t.m3c2.iter().flat_map(|c| c.rows.iter()) {
            ts.push(t.timestep);
            core.push(*c);
            changes.push(*ch);
        }
    }
    let n = ts.len();
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![site; n])),
        Arc::new(Int32Array::from(ts)),
    ];
    columns.extend(super::m3c2::files::change_columns(&core, &changes));
    columns.push(Arc::new(Int64Array::from(vec![version_read as i64; n])));
    RecordBatch::try_new(schema, columns)
}

/// The `skeletons` rows of the computed timesteps.
pub fn skeleton_batch(
    schema: SchemaRef,
    site: &str,
    m: &[TimestepMetrics],
    version_read: u64,
) -> Rows<RecordBatch> {
    let nodes = || {
        m.iter().flat_map(|t| {
            t.structure
                .iter()
                .flat_map(move |s| s.skeleton.nodes.iter().enumerate().map(move |n| (t, n)))
        })
    };
    let n = nodes().count();
    let f = |g: &dyn Fn(&Node) -> f64| -> ArrayRef {
        Arc::new(nodes().map(|(_, (_, x))| g(x)).collect::<Float64Array>())
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![site; n])),
        Arc::new(nodes().map(|(t, _)| t.timestep).collect::<Int32Array>()),
        Arc::new(nodes().map(|(_, (i, _))| i as i32).collect::<Int32Array>()),
        Arc::new(
            nodes()
                .map(|(_, (_, x))| x.parent.map(|p| p as i32))
                .collect::<Int32Array>(),
        ),
        f(&|x| x.xyz[0]),
        f(&|x| x.xyz[1]),
        f(&|x| x.xyz[2]),
        f(&|x| x.radius_m),
        Arc::new(
            nodes()
                .map(|(_, (_, x))| x.level as i32)
                .collect::<Int32Array>(),
        ),
        Arc::new(
            nodes()
                .map(|(_, (_, x))| x.voxels as i32)
                .collect::<Int32Array>(),
        ),
        f(&|x| x.far[0]),
        f(&|x| x.far[1]),
        f(&|x| x.far[2]),
        f(&|x| x.far_m),
        f(&|x| x.low_z_m),
        Arc::new(Int64Array::from(vec![version_read as i64; n])),
    ];
    RecordBatch::try_new(schema, columns)
}

/// The nodes of the `skeletons` rows, by timestep (rows of a timestep in node order).
pub fn skeleton_nodes(batches: &[RecordBatch]) -> Rows<BTreeMap<i32, Vec<Node>>> {
    let mut out: BTreeMap<i32, Vec<(i32, Node)>> = BTreeMap::new();
    for b in batches {
        let ts = timestep_column(b)?;
        let i32s = |name: &str| -> Rows<&Int32Array> {
            b.column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<Int32Array>())
                .ok_or_else(|| arrow::error::ArrowError::SchemaError(format!("no {name}")))
        };
        let f64s = |name: &str| -> Rows<&Float64Array> {
            b.column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<Float64Array>())
                .ok_or_else(|| arrow::error::ArrowError::SchemaError(format!("no {name}")))
        };
        let (node, parent, level, voxels) = (
            i32s("node")?,
            i32s("parent_node")?,
            i32s("level")?,
            i32s("voxels")?,
        );
        let g: Vec<&Float64Array> = [
            "x_m",
            "y_m",
            "z_m",
            "radius_m",
            "far_x_m",
            "far_y_m",
            "far_z_m",
            "far_path_m",
            "low_z_m",
        ]
        .iter()
        .map(|c| f64s(c))
        .collect::<Rows<_>>()?;
        for i in 0..b.num_rows() {
            let v = |k: usize| g[k].value(i);
            out.entry(ts.value(i)).or_default().push((
                node.value(i),
                Node {
                    parent: (!parent.is_null(i)).then(|| parent.value(i) as u32),
                    xyz: [v(0), v(1), v(2)],
                    radius_m: v(3),
                    level: level.value(i) as u32,
                    voxels: voxels.value(i) as u32,
                    far: [v(4), v(5), v(6)],
                    far_m: v(7),
                    low_z_m: v(8),
                },
            ));
        }
    }
    Ok(out
        .into_iter()
        .map(|(t, mut nodes)| {
            nodes.sort_by_key(|n| n.0);
            (t, nodes.into_iter().map(|n| n.1).collect())
        })
        .collect())
}

/// The `shoots` rows of a site.
pub fn shoots_batch(
    schema: SchemaRef,
    site: &str,
    rows: &[ShootRow],
    version_read: u64,
) -> Rows<RecordBatch> {
    let n = rows.len();
    let tip = |k: usize| -> ArrayRef {
        Arc::new(rows.iter().map(|r| r.tip[k]).collect::<Float64Array>())
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![site; n])),
        Arc::new(rows.iter().map(|r| r.timestep).collect::<Int32Array>()),
        Arc::new(
            rows.iter()
                .map(|r| r.shoot_id as i32)
                .collect::<Int32Array>(),
        ),
        Arc::new(
            rows.iter()
                .map(|r| r.parent_id.map(|p| p as i32))
                .collect::<Int32Array>(),
        ),
        Arc::new(
            rows.iter()
                .map(|r| Some(r.status.name()))
                .collect::<StringArray>(),
        ),
        Arc::new(rows.iter().map(|r| r.length_m).collect::<Float64Array>()),
        tip(0),
        tip(1),
        tip(2),
        Arc::new(rows.iter().map(|r| r.first_seen).collect::<Int32Array>()),
        Arc::new(Int64Array::from(vec![version_read as i64; n])),
    ];
    RecordBatch::try_new(schema, columns)
}

/// The `height_maps` rows of the computed timesteps.
pub fn height_map_batch(
    schema: SchemaRef,
    site: &str,
    p: &super::GrowthParams,
    m: &[TimestepMetrics],
    version_read: u64,
) -> Rows<RecordBatch> {
    let cells = || m.iter().flat_map(|t| t.cells.iter().map(move |c| (t, c)));
    let n = cells().count();
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![site; n])),
        Arc::new(cells().map(|(t, _)| t.timestep).collect::<Int32Array>()),
        Arc::new(cells().map(|(_, c)| c.0 .0).collect::<Int32Array>()),
        Arc::new(cells().map(|(_, c)| c.0 .1).collect::<Int32Array>()),
        Arc::new(Float64Array::from(vec![p.cell; n])),
        Arc::new(cells().map(|(_, c)| c.1.z_max_m).collect::<Float64Array>()),
        Arc::new(cells().map(|(_, c)| c.1.z_min_m).collect::<Float64Array>()),
        Arc::new(
            cells()
                .map(|(_, c)| c.1.points as i64)
                .collect::<Int64Array>(),
        ),
        Arc::new(
            cells()
                .map(|(t, c)| {
                    Some(
                        t.base_z_m
                            .is_some_and(|b| c.1.z_max_m - b > p.occupied_above_m),
                    )
                })
                .collect::<BooleanArray>(),
        ),
        Arc::new(Int64Array::from(vec![version_read as i64; n])),
    ];
    RecordBatch::try_new(schema, columns)
}

/// The 4×4 matrix as JSON rows.
pub fn matrix_json(t: &Rigid) -> String {
    let m = t.matrix();
    let rows: Vec<Vec<f64>> = (0..4)
        .map(|i| (0..4).map(|j| m[(i, j)]).collect())
        .collect();
    serde_json::to_string(&rows).expect("numbers serialise")
}

/// A transform from its JSON rows.
pub fn matrix_from_json(text: &str) -> Option<Rigid> {
    let rows: Vec<Vec<f64>> = serde_json::from_str(text).ok()?;
    if rows.len() != 4 || rows.iter().any(|r| r.len() != 4) {
        return None;
    }
    Some(Rigid {
        r: Matrix3::from_fn(|i, j| rows[i][j]),
        t: Vector3::new(rows[0][3], rows[1][3], rows[2][3]),
    })
}

/// The rows of partition `column = value` of a table, with the partition column put back
/// (Delta keeps it in the path), columns in the schema's order.
pub fn read_partition(
    plan: &TableFiles,
    schema: SchemaRef,
    partition: (&str, &str),
) -> Result<Vec<RecordBatch>, String> {
    let part = format!(
        "{}={}",
        partition.0,
        percent_encoding::utf8_percent_encode(partition.1, percent_encoding::NON_ALPHANUMERIC)
    );
    let mut out = Vec::new();
    for path in &plan.files {
        let in_part = path.components().any(|c| {
            let c = c.as_os_str().to_string_lossy();
            c == part
                || c.strip_prefix(&format!("{}=", partition.0))
                    .is_some_and(|v| {
                        percent_encoding::percent_decode_str(v).decode_utf8_lossy() == partition.1
                    })
        });
        if !in_part {
            continue;
        }
        let err = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
        let file = std::fs::File::open(path).map_err(|e| err(&e))?;
        let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
            .map_err(|e| err(&e))?
            .build()
            .map_err(|e| err(&e))?;
        for batch in reader {
            let batch = batch.map_err(|e| err(&e))?;
            let n = batch.num_rows();
            let columns: Vec<ArrayRef> = schema
                .fields()
                .iter()
                .map(|f| {
                    if f.name() == partition.0 {
                        Arc::new(StringArray::from(vec![partition.1; n])) as ArrayRef
                    } else {
                        batch
                            .column_by_name(f.name())
                            .cloned()
                            .unwrap_or_else(|| arrow::array::new_null_array(f.data_type(), n))
                    }
                })
                .collect();
            out.push(RecordBatch::try_new(schema.clone(), columns).map_err(|e| err(&e))?);
        }
    }
    Ok(out)
}

/// The rows of `batches` whose timestep is in `keep`.
pub fn keep_timesteps(batches: &[RecordBatch], keep: &[i32]) -> Rows<Vec<RecordBatch>> {
    batches
        .iter()
        .map(|b| {
            let ts = timestep_column(b)?;
            let mask: BooleanArray = ts
                .iter()
                .map(|t| Some(t.is_some_and(|t| keep.contains(&t))))
                .collect();
            arrow::compute::filter_record_batch(b, &mask)
        })
        .filter(|b| b.as_ref().map_or(true, |b| b.num_rows() > 0))
        .collect()
}

fn timestep_column(b: &RecordBatch) -> Rows<&Int32Array> {
    b.column_by_name("timestep")
        .and_then(|c| c.as_any().downcast_ref::<Int32Array>())
        .ok_or_else(|| arrow::error::ArrowError::SchemaError("no int32 timestep".into()))
}

/// What the kept `growth_metrics` rows say of their derivation, by timestep.
pub fn kept_rows(batches: &[RecordBatch]) -> Rows<BTreeMap<i32, KeptRow>> {
    let mut out = BTreeMap::new();
    for b in batches {
        let ts = timestep_column(b)?;
        let s = |name: &str| -> Rows<&StringArray> {
            b.column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<StringArray>())
                .ok_or_else(|| arrow::error::ArrowError::SchemaError(format!("no {name}")))
        };
        let (fp, prev, params, matrix) = (
            s("points_fingerprint")?,
            s("previous_fingerprint")?,
            s("params_json")?,
            s("align_matrix_json")?,
        );
        // Rows of schema version 3 and older have none (and other parameters: they are
        // derived again).
        let uncertainty = b
            .column_by_name("align_uncertainty_m")
            .and_then(|c| c.as_any().downcast_ref::<Float64Array>());
        let tips = b
            .column_by_name("tips")
            .and_then(|c| c.as_any().downcast_ref::<Int32Array>());
        for i in 0..b.num_rows() {
            let text = |a: &StringArray| (!a.is_null(i)).then(|| a.value(i).to_string());
            out.insert(
                ts.value(i),
                KeptRow {
                    points_fingerprint: text(fp).unwrap_or_default(),
                    previous_fingerprint: text(prev),
                    params_json: text(params).unwrap_or_default(),
                    transform: text(matrix).and_then(|m| matrix_from_json(&m)),
                    uncertainty_m: uncertainty.filter(|u| !u.is_null(i)).map(|u| u.value(i)),
                    traits_defined: tips.is_some_and(|t| !t.is_null(i)),
                },
            );
        }
    }
    Ok(out)
}
