//! Evaluating recorded growth: the characteristics of an occupancy raster placed against a
//! setup's projected attractor distribution (the runs of `formation simulate`), so a designer
//! sees whether the built artifact landed where the formation space said.
//!
//! Characteristics are compared per cell, so rasters and runs of other sizes compare:
//! heterogeneity (share of differing 4-adjacent pairs), the largest open area's share of the
//! cells, and for binary grids the marching-squares contour length per cell.

use crate::characteristics::Characteristics;
use serde::Serialize;

/// One run of the distribution: (heterogeneity, open share, contour per cell).
pub type RunPoint = (f64, f64, Option<f64>);

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Placement {
    pub characteristic: String,
    pub value: f64,
    pub runs: usize,
    pub mean: f64,
    pub sd: f64,
    /// (value − mean) / sd; null when the runs do not spread.
    pub z: Option<f64>,
    /// Share of runs at or below the value, in %.
    pub percentile: f64,
}

fn place_one(name: &str, value: f64, xs: &[f64]) -> Placement {
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n.max(1) as f64;
    let sd = if n > 1 {
        (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    Placement {
        characteristic: name.into(),
        value,
        runs: n,
        mean,
        sd,
        z: (sd > 0.0).then(|| (value - mean) / sd),
        percentile: if n == 0 {
            0.0
        } else {
            100.0 * xs.iter().filter(|&&x| x <= value).count() as f64 / n as f64
        },
    }
}

/// Places a raster's characteristics (`cells` cells) against the runs.
pub fn place(c: &Characteristics, cells: usize, runs: &[RunPoint]) -> Vec<Placement> {
    let mut out = vec![
        place_one(
            "heterogeneity",
            c.heterogeneity,
            &runs.iter().map(|r| r.0).collect::<Vec<_>>(),
        ),
        place_one(
            "largest_open_share",
            c.largest_open_area as f64 / cells as f64,
            &runs.iter().map(|r| r.1).collect::<Vec<_>>(),
        ),
    ];
    if let Some(ms) = c.marching_squares_length {
        let xs: Vec<f64> = runs.iter().filter_map(|r| r.2).collect();
        out.push(place_one("contour_per_cell", ms / cells as f64, &xs));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_z_scores() {
        let p = place_one("x", 3.0, &[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(p.percentile, 60.0);
        assert_eq!(p.mean, 3.0);
        assert_eq!(p.z, Some(0.0));
        let q = place_one("x", 9.0, &[1.0, 1.0]);
        assert_eq!((q.percentile, q.z), (100.0, None));
    }
}
