//! M3C2 between two timesteps of a site as `derive growth` reads them: core points one per
//! voxel of the earlier timestep, both clouds held as k-d trees one tile at a time.
//!
//! A tile is a block of whole core voxels over x and y. Its trees hold the points of both
//! timesteps inside the tile grown by the reach of a core point's searches (the normal
//! radius, and the cylinder's corner), so every core point of the tile sees all it would see
//! in one tree: tiling changes no value.

use super::{m3c2, subsample, CoreChange, Epoch, M3c2Params};
use crate::derive::growth::cloud::{Cloud, CloudError};
use crate::query::bbox::BoundingBox;

/// The two timesteps, in the aligned frame.
pub struct Pair<'a> {
    pub earlier: &'a Cloud,
    pub earlier_rows: u64,
    /// Bounds of the earlier points (aligned frame), if known.
    pub earlier_bounds: Option<BoundingBox>,
    pub later: &'a Cloud,
}

/// How far from its core point a search reaches (m).
pub fn reach_m(p: &M3c2Params) -> f64 {
    let r = p.cyl_radius_m;
    let along = p.max_depth_m.max(r);
    let normal = p.normal_radii_m.iter().copied().fold(0.0, f64::max);
    normal.max((r * r + along * along).sqrt())
}

/// The change at one core point per voxel of `spacing_m` of the earlier timestep, in tiles
/// of about `max_points` earlier points; core points tile by tile.
pub fn change(
    pair: &Pair<'_>,
    p: &M3c2Params,
    spacing_m: f64,
    max_points: u64,
    threads: usize,
) -> Result<Vec<([f64; 3], CoreChange)>, CloudError> {
    let Some(bounds) = pair.earlier_bounds else {
        return Ok(vec![]);
    };
    let tree_err = |cloud: &Cloud| {
        let path = cloud.files.first().cloned().unwrap_or_default();
        move |message| CloudError { path, message }
    };
    let run = |earlier: Vec<[f64; 3]>,
               core: Vec<[f64; 3]>,
               within: Option<&BoundingBox>|
     -> Result<Vec<([f64; 3], CoreChange)>, CloudError> {
        let later = pair.later.collect(within, threads)?;
        let e1 = Epoch::new(earlier, p).map_err(tree_err(pair.earlier))?;
        let e2 = Epoch::new(later, p).map_err(tree_err(pair.later))?;
        let changes = m3c2(&core, &e1, &e2, p, threads);
        Ok(core.into_iter().zip(changes).collect())
    };
    if pair.earlier_rows <= max_points {
        let earlier = pair.earlier.collect(None, threads)?;
        let core = subsample(&earlier, spacing_m);
        return run(earlier, core, None);
    }
    // Tiles of whole voxels: a voxel's points, and so its core point, are in one tile.
    let voxel = |v: f64| (v / spacing_m).floor() as i64;
    let (vx0, vy0) = (voxel(bounds.min[0]), voxel(bounds.min[1]));
    let (vx1, vy1) = (voxel(bounds.max[0]), voxel(bounds.max[1]));
    let (wx, wy) = ((vx1 - vx0 + 1) as f64, (vy1 - vy0 + 1) as f64);
    let (nx, ny) = crate::derive::growth::c2c::tile_counts(pair.earlier_rows, max_points, wx, wy);
    let (nx, ny) = (nx as i64, ny as i64);
    let (kx, ky) = (
        ((wx / nx as f64).ceil() as i64).max(1),
        ((wy / ny as f64).ceil() as i64).max(1),
    );
    let tile_of = |q: &[f64; 3]| {
        (
            (voxel(q[0]) - vx0).div_euclid(kx).clamp(0, nx - 1),
            (voxel(q[1]) - vy0).div_euclid(ky).clamp(0, ny - 1),
        )
    };
    let reach = reach_m(p);
    let mut out = Vec::new();
    for iy in 0..ny {
        for ix in 0..nx {
            // The tile's voxels, a hair wider (the exact split is `tile_of`'s).
            let edge = |v: i64| v as f64 * spacing_m;
            let hair = spacing_m * 1e-6;
            let lo = |i: i64, v0: i64, k: i64| {
                if i == 0 {
                    f64::MIN
                } else {
                    edge(v0 + i * k) - hair
                }
            };
            let hi = |i: i64, n: i64, v0: i64, k: i64| {
                if i + 1 == n {
                    f64::MAX
                } else {
                    edge(v0 + (i + 1) * k) + hair
                }
            };
            let tile = BoundingBox {
                min: [lo(ix, vx0, kx), lo(iy, vy0, ky), f64::MIN],
                max: [hi(ix, nx, vx0, kx), hi(iy, ny, vy0, ky), f64::MAX],
            };
            let mut mine = Vec::new();
            pair.earlier.for_each_batch(Some(&tile), threads, |b| {
                mine.extend(b.iter().copied().filter(|q| tile_of(q) == (ix, iy)));
                Ok(())
            })?;
            let core = subsample(&mine, spacing_m);
            drop(mine);
            if core.is_empty() {
                continue;
            }
            let around = tile.grown(reach);
            let earlier = pair.earlier.collect(Some(&around), threads)?;
            out.extend(run(earlier, core, Some(&around))?);
            crate::util::release_free_memory();
        }
    }
    Ok(out)
}
