//! One site's growth history, timestep by timestep, from its points partitions: what is
//! stale is recomputed (new points, changed points, a changed previous timestep or changed
//! parameters), the rest is kept as derived before.

use super::c2c::{self, Summary, Tiling};
use super::cloud::{Cloud, CloudError, Rigid};
use super::icp::{self, Alignment, IcpOptions};
use super::m3c2::{files::ChangeSummary, CoreChange};
use super::pair::{self, Held, Methods, Side};
use super::params::{Align, GrowthParams};
use super::shoots::{self, Shoot};
use super::skeleton::Geodesic;
use super::traits::{self, PlantTraits, Structure};
use super::voxels::{Accumulator, Cell, OutOfGrid, VoxelGrid, VoxelSet};
use crate::archive::snapshot::TableFiles;
use crate::query::bbox::BoundingBox;
use std::collections::BTreeMap;

/// Why a site's growth cannot be derived.
#[derive(Debug, thiserror::Error)]
pub enum GrowthError {
    #[error("{0}")]
    Param(#[from] super::params::ParamError),
    #[error("--site: no site '{site}' in scans or points (sites: {known})")]
    UnknownSite { site: String, known: String },
    #[error("site {site}, timestep {timestep}: alignment: {source}")]
    Align {
        site: String,
        timestep: i32,
        #[source]
        source: icp::IcpError,
    },
    #[error("site {site}, timestep {timestep}: {source}")]
    Grid {
        site: String,
        timestep: i32,
        #[source]
        source: OutOfGrid,
    },
    #[error("site {site}, timestep {timestep}: {source}")]
    Cloud {
        site: String,
        timestep: i32,
        #[source]
        source: CloudError,
    },
    #[error("growth_metrics row of site {site}, timestep {timestep}: {message}")]
    Row {
        site: String,
        timestep: i32,
        message: String,
    },
}

/// What a kept row says about how it was derived.
#[derive(Debug, Clone, PartialEq)]
pub struct KeptRow {
    pub points_fingerprint: String,
    pub previous_fingerprint: Option<String>,
    pub params_json: String,
    pub transform: Option<Rigid>,
    /// The alignment's uncertainty over the timestep (m).
    pub uncertainty_m: Option<f64>,
    /// Whether the structure defined traits (and so shoots).
    pub traits_defined: bool,
}

/// The metrics of one timestep.
#[derive(Debug, Clone)]
pub struct TimestepMetrics {
    pub timestep: i32,
    pub points: u64,
    pub occupied_voxels: u64,
    pub hull_volume_m3: Option<f64>,
    pub bounds: Option<BoundingBox>,
    pub centroid: Option<[f64; 3]>,
    pub base_z_m: Option<f64>,
    pub max_height_m: Option<f64>,
    /// (grown, lost) voxels against the previous timestep.
    pub change_voxels: Option<(u64, u64)>,
    pub c2c: Option<Summary>,
    pub m3c2: Option<M3c2Change>,
    pub traits: Option<PlantTraits>,
    /// The plant's skeleton and why traits are missing, when they are.
    pub structure: Option<Structure>,
    /// The §3.3 morphology of its voxels above the static region.
    pub morphology: Option<super::morphology::Morphology>,
    /// Its shoots, when it defines traits (the main shoot first).
    pub shoots: Vec<Shoot>,
    pub alignment: Option<Alignment>,
    /// The standard deviation of the alignment's displacement at the farthest corner of the
    /// timestep's aligned bounds (m); 0 for the reference timestep.
    pub align_uncertainty_m: Option<f64>,
    pub points_fingerprint: String,
    pub previous_fingerprint: Option<String>,
    pub params_json: String,
    pub cells: Vec<((i32, i32), Cell)>,
}

/// M3C2 of a timestep against the previous one.
#[derive(Debug, Clone)]
pub struct M3c2Change {
    pub summary: ChangeSummary,
    pub spacing_m: f64,
    pub registration_error_m: f64,
    /// Each core point and its change, in curve order.
    pub rows: Vec<([f64; 3], CoreChange)>,
}

/// A site's derivation: rows recomputed, and the timesteps whose rows stay.
#[derive(Debug, Default)]
pub struct SiteGrowth {
    pub computed: Vec<TimestepMetrics>,
    pub kept: Vec<i32>,
}

/// One timestep's inputs.
struct Step {
    timestep: i32,
    cloud: Cloud,
    rows: u64,
    /// World bounds from the footers.
    bounds: Option<BoundingBox>,
    fingerprint: String,
}

/// Derives `p.site`'s timesteps `timesteps` from `points`, given the rows derived before.
pub fn compute(
    points: &TableFiles,
    timesteps: &[i32],
    kept_rows: &BTreeMap<i32, KeptRow>,
    p: &GrowthParams,
    threads: usize,
) -> Result<SiteGrowth, GrowthError> {
    let site = p.site.clone();
    let cloud_err = |timestep: i32| {
        let site = site.clone();
        move |source: CloudError| GrowthError::Cloud {
            site: site.clone(),
            timestep,
            source,
        }
    };
    let mut steps = Vec::new();
    for &t in timesteps {
        let cloud = Cloud::of(points, &p.site, t);
        let (rows, bounds) = cloud.footprint().map_err(cloud_err(t))?;
        let fingerprint = cloud.fingerprint();
        steps.push(Step {
            timestep: t,
            cloud,
            rows,
            bounds,
            fingerprint,
        });
    }
    let site_min = steps
        .iter()
        .filter_map(|s| s.bounds)
        .map(|b| b.min)
        .reduce(|a, b| std::array::from_fn(|i| a[i].min(b[i])))
        .unwrap_or([0.0; 3]);
    // A margin of a metre: alignment moves points a little.
    let grid = VoxelGrid::new(p.voxel, site_min.map(|v| v - 1.0));
    let reference_fp = (p.align == Align::Icp).then(|| steps[0].fingerprint.clone());
    let params_json = p.key_json(reference_fp.as_deref());
    let stale: Vec<bool> = steps
        .iter()
        .enumerate()
        .map(|(i, s)| match kept_rows.get(&s.timestep) {
            None => true,
            Some(k) => {
                k.points_fingerprint != s.fingerprint
                    || k.previous_fingerprint.as_deref()
                        != i.checked_sub(1).map(|j| steps[j].fingerprint.as_str())
                    || k.params_json != params_json
            }
        })
        .collect();
    let mut out = SiteGrowth::default();
    let icp_options = IcpOptions {
        max_points: p.align_points,
        max_pair_m: (5.0 * p.voxel).max(0.05),
        max_iterations: 100,
        tolerance: 1e-10,
        relative_rms: 1e-7,
    };
    let reference = match (p.align, p.static_region) {
        (Align::Icp, Some(region)) => {
            let pts = steps[0]
                .cloud
                .collect(Some(&region), threads)
                .map_err(cloud_err(steps[0].timestep))?;
            Some(icp::sample(&pts, icp_options.max_points))
        }
        _ => None,
    };
    // The transform of each timestep, as it is found or as kept rows say.
    let mut transforms: Vec<Option<Alignment>> = vec![None; steps.len()];
    // And the uncertainty of each, likewise.
    let mut uncertainties: Vec<Option<f64>> = vec![None; steps.len()];
    let mut last_voxels: Option<(usize, VoxelSet)> = None;
    // The last timestep's points, when the pair it begins is held whole.
    let mut held: Option<(usize, Held)> = None;
    let tiling = Tiling {
        max_points: p.tile_points(),
        halo_m: (4.0 * p.voxel).max(0.05),
    };
    for i in 0..steps.len() {
        if !stale[i] {
            out.kept.push(steps[i].timestep);
            continue;
        }
        let t = steps[i].timestep;
        let started = std::time::Instant::now();
        // A timestep's row kept from before (its transform and residual stand).
        let kept_of = |j: usize| kept_rows.get(&steps[j].timestep).filter(|_| !stale[j]);
        // The previous timestep's transform, when this one is aligned.
        let transform_of = |j: usize, found: &Vec<Option<Alignment>>| -> Option<Rigid> {
            found[j]
                .map(|a| a.transform)
                .or_else(|| kept_of(j).and_then(|k| k.transform))
        };
        // The previous timestep's alignment uncertainty, likewise.
        let uncertainty_of = |j: usize, found: &Vec<Option<f64>>| -> Option<f64> {
            found[j].or_else(|| kept_of(j).and_then(|k| k.uncertainty_m))
        };
        if let Some(reference) = &reference {
            let region = p.static_region.expect("icp has a static region");
            let alignment = if i == 0 {
                Alignment {
                    transform: Rigid::identity(),
                    rms_m: 0.0,
                    iterations: 0,
                    points: reference.len(),
                    pairs: reference.len(),
                    uncertainty: Some(icp::Uncertainty::none()),
                }
            } else if steps[i].rows == 0 {
                Alignment {
                    transform: Rigid::identity(),
                    rms_m: f64::NAN,
                    iterations: 0,
                    points: 0,
                    pairs: 0,
                    uncertainty: None,
                }
            } else {
                let start = (0..i)
                    .rev()
                    .find_map(|j| transform_of(j, &transforms))
                    .unwrap_or_else(Rigid::identity);
                let mut raw = steps[i].cloud.clone();
                raw.crop = None;
                let pts = raw
                    .collect(Some(&start.inverse().apply_box(&region)), threads)
                    .map_err(cloud_err(t))?;
                let source = icp::sample(&pts, icp_options.max_points);
                icp::register(&source, reference, start, &icp_options).map_err(|source| {
                    GrowthError::Align {
                        site: site.clone(),
                        timestep: t,
                        source,
                    }
                })?
            };
            transforms[i] = Some(alignment);
        }
        let mut cur = steps[i].cloud.clone();
        cur.transform = transforms[i]
            .map(|a| a.transform)
            .unwrap_or_else(Rigid::identity);
        cur.crop = p.crop;
        let cur_bounds = steps[i].bounds.map(|b| cur.transform.apply_box(&b));
        uncertainties[i] = transforms[i].and_then(|a| a.uncertainty_in(cur_bounds.as_ref()));
        let mut acc = Accumulator::new(grid, p.cell, p.static_region);
        let mut grid_err: Option<OutOfGrid> = None;
        let mut push = |b: &[[f64; 3]]| {
            if let Err(e) = acc.push(b) {
                grid_err.get_or_insert(e);
            }
            Ok(())
        };
        let mut prev_voxels = None;
        let mut m3c2 = None;
        let later = Side {
            cloud: &cur,
            rows: steps[i].rows,
            bounds: cur_bounds,
        };
        // Held for the next pair when that is computed and held whole.
        let hold = i + 1 < steps.len()
            && stale[i + 1]
            && pair::whole(&tiling, steps[i].rows, steps[i + 1].rows);
        let carried = held.take().filter(|(j, _)| j + 1 == i).map(|(_, h)| h);
        let distances = if i == 0 {
            if hold {
                held = Some((
                    i,
                    Held::read(&later, threads, &mut push).map_err(cloud_err(t))?,
                ));
            } else {
                cur.for_each_batch(None, threads, &mut push)
                    .map_err(cloud_err(t))?;
            }
            None
        } else {
            let mut prev = steps[i - 1].cloud.clone();
            prev.transform = if p.align == Align::Icp {
                transform_of(i - 1, &transforms).unwrap_or_else(Rigid::identity)
            } else {
                Rigid::identity()
            };
            prev.crop = p.crop;
            prev_voxels = match last_voxels.take() {
                Some((j, v)) if j == i - 1 => Some(v),
                _ => Some(voxels_of(&prev, grid, p.cell, threads).map_err(cloud_err(t - 1))?),
            };
            let earlier = Side {
                cloud: &prev,
                rows: steps[i - 1].rows,
                bounds: steps[i - 1].bounds.map(|b| prev.transform.apply_box(&b)),
            };
            // Both timesteps aligned to the first: their uncertainties add in quadrature.
            let registration_error_m = if p.align == Align::Icp {
                let u = |a: Option<f64>| a.filter(|r| r.is_finite()).unwrap_or(0.0);
                u(uncertainty_of(i - 1, &uncertainties)).hypot(u(uncertainties[i]))
            } else {
                0.0
            };
            let params = p.m3c2(registration_error_m);
            let methods = Methods {
                m3c2: p.change.m3c2().then_some((&params, p.core_spacing())),
                c2c: p.change.c2c(),
                tiling,
            };
            let (changes, kept) = pair::change(
                &earlier, &later, carried, hold, &methods, threads, &mut push,
            )
            .map_err(cloud_err(t))?;
            held = kept.map(|h| (i, h));
            if let Some(mut rows) = changes.m3c2 {
                crate::archive::points::sort_along_curve_by(&mut rows, |r| r.0);
                let changes: Vec<CoreChange> = rows.iter().map(|r| r.1).collect();
                let summary = ChangeSummary::of(&changes);
                if summary.core_points > 0 && summary.with_normal == 0 {
                    return Err(super::params::ParamError {
                        option: "normal-radius",
                        message: format!(
                            "site {site}, timestep {}: no core point has a normal at {} m (fewer than 3 points within it, or all on a line); try a radius of several point spacings",
                            steps[i - 1].timestep,
                            p.normal_radius_m
                        ),
                    }
                    .into());
                }
                m3c2 = Some(M3c2Change {
                    summary,
                    spacing_m: p.core_spacing(),
                    registration_error_m: params.registration_error_m,
                    rows,
                });
            }
            changes.distances
        };
        if let Some(source) = grid_err {
            return Err(GrowthError::Grid {
                site: site.clone(),
                timestep: t,
                source,
            });
        }
        let passed = started.elapsed().as_secs_f64();
        let occ = acc.finish();
        let finished = started.elapsed().as_secs_f64();
        let c2c = distances.and_then(|mut d| c2c::summarize(&mut d));
        let change_voxels = prev_voxels.as_ref().map(|pv| {
            (
                occ.voxels.count_not_in(pv) as u64,
                pv.count_not_in(&occ.voxels) as u64,
            )
        });
        let above_z = p.static_region.map(|r| r.max[2]);
        let has = occ.points > 0;
        // The artifact above its static scene.
        let artifact = occ.voxels.above(&grid, above_z);
        // Its graph and geodesic distances, which the skeleton and the morphology share.
        let graph = Geodesic::of(&grid, &artifact);
        let structure = graph.as_ref().map(|g| traits::structure(g, p.min_shoot_m));
        let metrics = TimestepMetrics {
            timestep: t,
            points: occ.points,
            occupied_voxels: occ.voxels.len() as u64,
            hull_volume_m3: occ.hull_volume_m3,
            bounds: has.then_some(BoundingBox {
                min: occ.min,
                max: occ.max,
            }),
            centroid: has.then_some(occ.centroid),
            base_z_m: occ.base_z_m,
            max_height_m: occ.base_z_m.filter(|_| has).map(|b| occ.max[2] - b),
            change_voxels,
            c2c,
            m3c2,
            morphology: graph.as_ref().map(super::morphology::morphology),
            traits: structure.as_ref().and_then(|s| s.traits),
            shoots: structure
                .as_ref()
                .filter(|s| s.traits.is_some())
                .map(|s| shoots::shoots(&s.skeleton))
                .unwrap_or_default(),
            structure,
            alignment: transforms[i],
            align_uncertainty_m: uncertainties[i],
            points_fingerprint: steps[i].fingerprint.clone(),
            previous_fingerprint: i.checked_sub(1).map(|j| steps[j].fingerprint.clone()),
            params_json: params_json.clone(),
            cells: occ.cells,
        };
        tracing::debug!(
            "growth of site {site}, timestep {t}: {} points, read and change {passed:.2} s, occupancy and hull {:.2} s, traits and summary {:.2} s",
            metrics.points,
            finished - passed,
            started.elapsed().as_secs_f64() - finished
        );
        out.computed.push(metrics);
        last_voxels = Some((i, occ.voxels));
        crate::util::release_free_memory();
    }
    Ok(out)
}

/// The voxels of a cloud (a pass of its own, for a previous timestep kept from before).
fn voxels_of(
    cloud: &Cloud,
    grid: VoxelGrid,
    cell: f64,
    threads: usize,
) -> Result<VoxelSet, CloudError> {
    let mut acc = Accumulator::new(grid, cell, None);
    let mut bad = None;
    cloud.for_each_batch(None, threads, |b| {
        if let Err(e) = acc.push(b) {
            bad.get_or_insert(e);
        }
        Ok(())
    })?;
    if let Some(e) = bad {
        return Err(CloudError {
            path: cloud.files.first().cloned().unwrap_or_default(),
            message: e.to_string(),
        });
    }
    Ok(acc.finish().voxels)
}
