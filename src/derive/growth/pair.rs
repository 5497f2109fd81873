//! The change of one timestep against the one before it: M3C2 and C2C, with the later
//! timestep's points fed to its occupancy in the same pass.
//!
//! Two timesteps of at most `--tile-points` points each are held whole, and each timestep is
//! read once: its points stay in memory (inside M3C2's epoch when M3C2 is computed) for the
//! pair it is the earlier timestep of. The later epoch's points are the C2C queries, and the
//! earlier's points move into the C2C reference, so no timestep's points are copied: a pair
//! holds each of its two timesteps once. Reading them per method instead (four reads of 6 M
//! points a pair, and one epoch built twice) cost the 6 M-point site 1.4 s a timestep.
//! Larger timesteps go in tiles ([`c2c::change`], [`m3c2::tiles::change`]), read tile by tile.
//!
//! Both ways give the same values: the points are read in the same order, so M3C2's core
//! points and grids are the ones it builds from the files; C2C is exact in any order (only
//! the rounding of its mean can depend on the order summed, in the last place).

use super::c2c::{self, Previous, Tiling};
use super::cloud::{Cloud, CloudError};
use super::m3c2::{self, CoreChange, Epoch, M3c2Params};
use crate::query::bbox::BoundingBox;

/// One side of a pair, in the aligned frame.
pub struct Side<'a> {
    pub cloud: &'a Cloud,
    pub rows: u64,
    /// World bounds from the footers, aligned.
    pub bounds: Option<BoundingBox>,
}

/// What a pair computes.
pub struct Methods<'a> {
    /// M3C2 with these parameters and core points this far apart (m).
    pub m3c2: Option<(&'a M3c2Params, f64)>,
    pub c2c: bool,
    pub tiling: Tiling,
}

/// Whether two timesteps of these sizes are held whole (not tiled).
pub fn whole(tiling: &Tiling, earlier_rows: u64, later_rows: u64) -> bool {
    earlier_rows <= tiling.max_points && later_rows <= tiling.max_points
}

/// What a pair gives.
#[derive(Default)]
pub struct Changes {
    /// Each point of the later timestep's distance to the earlier (C2C).
    pub distances: Option<Vec<f64>>,
    /// Each core point of the earlier timestep and its change (M3C2).
    pub m3c2: Option<Vec<([f64; 3], CoreChange)>>,
}

/// A timestep's points kept for the pair it begins.
pub enum Held {
    /// In the order read.
    Read(Vec<[f64; 3]>),
    /// In M3C2's epoch, with the core points taken from them in the order read.
    Epoch { epoch: Epoch, core: Vec<[f64; 3]> },
}

impl Held {
    /// Every point of `side`, `on_batch` called with each batch read.
    pub fn read(
        side: &Side<'_>,
        threads: usize,
        on_batch: impl FnMut(&[[f64; 3]]) -> Result<(), CloudError>,
    ) -> Result<Held, CloudError> {
        read_points(side, threads, on_batch).map(Held::Read)
    }

    /// The epoch and core points M3C2 with `p` takes from these points.
    fn into_epoch(
        self,
        p: &M3c2Params,
        spacing_m: f64,
        cloud: &Cloud,
    ) -> Result<(Epoch, Vec<[f64; 3]>), CloudError> {
        match self {
            Held::Epoch { epoch, core } => Ok((epoch, core)),
            Held::Read(points) => {
                let core = m3c2::subsample(&points, spacing_m);
                Ok((Epoch::new(points, p).map_err(search_err(cloud))?, core))
            }
        }
    }

    fn into_points(self) -> Points {
        match self {
            Held::Read(points) => Points::Read(points),
            Held::Epoch { epoch, .. } => Points::Epoch(epoch),
        }
    }
}

/// A timestep's points as read, or inside M3C2's epoch.
enum Points {
    Read(Vec<[f64; 3]>),
    Epoch(Epoch),
}

impl Points {
    fn as_slice(&self) -> &[[f64; 3]] {
        match self {
            Points::Read(points) => points,
            Points::Epoch(epoch) => epoch.points(),
        }
    }

    fn into_vec(self) -> Vec<[f64; 3]> {
        match self {
            Points::Read(points) => points,
            Points::Epoch(epoch) => epoch.into_points(),
        }
    }
}

/// How long each phase of a pair took, for the debug log.
struct Phases {
    at: std::time::Instant,
    laps: Vec<String>,
}

impl Phases {
    fn start() -> Phases {
        Phases {
            at: std::time::Instant::now(),
            laps: Vec::new(),
        }
    }

    fn lap(&mut self, what: &str) {
        let now = std::time::Instant::now();
        self.laps
            .push(format!("{what} {:.2} s", (now - self.at).as_secs_f64()));
        self.at = now;
    }
}

/// Every point of `side` in the order read, `on_batch` called with each batch.
fn read_points(
    side: &Side<'_>,
    threads: usize,
    mut on_batch: impl FnMut(&[[f64; 3]]) -> Result<(), CloudError>,
) -> Result<Vec<[f64; 3]>, CloudError> {
    let mut all = Vec::with_capacity(side.rows as usize);
    side.cloud.for_each_batch(None, threads, |b| {
        on_batch(b)?;
        all.extend_from_slice(b);
        Ok(())
    })?;
    Ok(all)
}

fn search_err(cloud: &Cloud) -> impl FnOnce(String) -> CloudError {
    let path = cloud.files.first().cloned().unwrap_or_default();
    move |message| CloudError { path, message }
}

/// The change from `earlier` to `later` (the earlier's points taken from `held` when given),
/// `on_later` called with every point of `later` exactly once; with `later`'s points held
/// for the next pair when `hold` and the pair is held whole.
pub fn change(
    earlier: &Side<'_>,
    later: &Side<'_>,
    held: Option<Held>,
    hold: bool,
    methods: &Methods<'_>,
    threads: usize,
    mut on_later: impl FnMut(&[[f64; 3]]) -> Result<(), CloudError>,
) -> Result<(Changes, Option<Held>), CloudError> {
    if !whole(&methods.tiling, earlier.rows, later.rows) {
        return Ok((tiled(earlier, later, methods, threads, on_later)?, None));
    }
    let held = match held {
        Some(h) => h,
        None => Held::read(earlier, threads, |_| Ok(()))?,
    };
    let mut clock = Phases::start();
    let points = read_points(later, threads, &mut on_later)?;
    clock.lap("read");
    let mut out = Changes::default();
    // The later epoch's core points, taken in the order read.
    let core = match methods.m3c2 {
        Some((_, spacing_m)) if hold => {
            let core = m3c2::subsample(&points, spacing_m);
            clock.lap("core points");
            Some(core)
        }
        _ => None,
    };
    // The later points as M3C2 holds them, or as read.
    let (held, later_points) = match methods.m3c2 {
        Some((p, spacing_m)) => {
            let (e1, core) = held.into_epoch(p, spacing_m, earlier.cloud)?;
            let e2 = Epoch::new(points, p).map_err(search_err(later.cloud))?;
            clock.lap("M3C2 epochs");
            out.m3c2 = Some(if earlier.bounds.is_none() {
                vec![]
            } else {
                let changes = m3c2::m3c2(&core, &e1, &e2, p, threads);
                core.into_iter().zip(changes).collect()
            });
            clock.lap("M3C2 searches");
            (Points::Epoch(e1), Points::Epoch(e2))
        }
        None => (held.into_points(), Points::Read(points)),
    };
    if methods.c2c {
        out.distances = Some(if earlier.bounds.is_none() || later.bounds.is_none() {
            vec![]
        } else {
            let reference =
                c2c::Nearest::whole(held.into_vec()).map_err(search_err(earlier.cloud))?;
            clock.lap("C2C build");
            reference.distances(later_points.as_slice(), threads)
        });
        clock.lap("C2C searches");
    }
    tracing::debug!("pair held whole: {}", clock.laps.join(", "));
    let kept = hold.then(|| match (later_points, core) {
        (Points::Epoch(epoch), Some(core)) => Held::Epoch { epoch, core },
        // Without M3C2 (no core points, no epoch).
        (later_points, _) => Held::Read(later_points.into_vec()),
    });
    Ok((out, kept))
}

/// The change of a pair too large to hold, tile by tile.
fn tiled(
    earlier: &Side<'_>,
    later: &Side<'_>,
    methods: &Methods<'_>,
    threads: usize,
    on_later: impl FnMut(&[[f64; 3]]) -> Result<(), CloudError>,
) -> Result<Changes, CloudError> {
    let mut out = Changes::default();
    if let Some((p, spacing_m)) = methods.m3c2 {
        let pair = m3c2::tiles::Pair {
            earlier: earlier.cloud,
            earlier_rows: earlier.rows,
            earlier_bounds: earlier.bounds,
            later: later.cloud,
        };
        out.m3c2 = Some(m3c2::tiles::change(
            &pair,
            p,
            spacing_m,
            methods.tiling.max_points,
            threads,
        )?);
    }
    if methods.c2c {
        let previous = Previous {
            cloud: earlier.cloud,
            rows: earlier.rows,
            bounds: earlier.bounds,
        };
        out.distances = Some(c2c::change(
            &previous,
            later.cloud,
            later.rows,
            later.bounds,
            methods.tiling,
            threads,
            on_later,
        )?);
    } else {
        later.cloud.for_each_batch(None, threads, on_later)?;
    }
    Ok(out)
}
