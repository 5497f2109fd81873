//! One plant stem in one frame: the difference to a background baseline (robust to slow light
//! drift), a threshold, the plant as the largest component, its skeleton (Zhang–Suen
//! thinning), the main path from base to tip, a smoothing spline through it, resampled at even
//! arc length, and curvature, tip, apex and inflection points along it.

use image::{GrayImage, Luma, RgbImage};

/// A traced stem: points from base to tip.
#[derive(Debug, Clone, PartialEq)]
pub struct Stem {
    /// Smoothed points, `STEP_PX` apart along the stem, base first; the last is the tip.
    pub points: Vec<(f64, f64)>,
    /// Signed curvature per pixel at each point (positive: turning clockwise on screen, y down).
    pub curvature: Vec<f64>,
    /// Index of the apex (the highest point).
    pub apex: usize,
    /// Indices where the curvature changes sign.
    pub inflections: Vec<usize>,
    /// Pixels of the plant.
    pub area_px: u32,
}

/// Arc length between resampled points.
pub const STEP_PX: f64 = 2.0;
/// Weight of roughness in the smoothing spline (per point, squared second differences).
const SMOOTHING: f64 = 800.0;
/// Least difference from the baseline counted as plant, whatever Otsu says.
const MIN_LEVEL: u8 = 25;
/// Curvature below this (per pixel) does not count as a sign change.
const KAPPA_EPS: f64 = 1e-3;

/// Median luminance: the frame's overall light level.
fn level(img: &RgbImage) -> f64 {
    let mut hist = [0u64; 256];
    for p in img.pixels() {
        let l = (p.0[0] as u32 * 77 + p.0[1] as u32 * 150 + p.0[2] as u32 * 29) >> 8;
        hist[l as usize] += 1;
    }
    let half = img.pixels().len() as u64 / 2;
    let mut seen = 0;
    for (v, n) in hist.iter().enumerate() {
        seen += n;
        if seen >= half {
            return (v as f64).max(1.0);
        }
    }
    255.0
}

/// |frame − baseline| per pixel (largest over the channels), after scaling each to the same
/// light level, so a slow change of the light is not taken for the plant.
fn difference(frame: &RgbImage, baseline: &RgbImage) -> GrayImage {
    let (gf, gb) = (level(frame), level(baseline));
    let mut out = GrayImage::new(frame.width(), frame.height());
    for ((o, f), b) in out.pixels_mut().zip(frame.pixels()).zip(baseline.pixels()) {
        let mut d: f64 = 0.0;
        for c in 0..3 {
            d = d.max((f.0[c] as f64 / gf - b.0[c] as f64 / gb).abs() * 128.0);
        }
        o.0[0] = d.round().min(255.0) as u8;
    }
    out
}

/// Zhang–Suen thinning of a 0/1 mask (one pixel wide, 8-connected result).
fn thin(mask: &mut [u8], w: usize, h: usize) {
    let at = |m: &[u8], x: isize, y: isize| -> u8 {
        if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
            0
        } else {
            m[y as usize * w + x as usize]
        }
    };
    loop {
        let mut changed = false;
        for step in 0..2 {
            let mut remove = vec![];
            for y in 0..h as isize {
                for x in 0..w as isize {
                    if at(mask, x, y) == 0 {
                        continue;
                    }
                    // Neighbours P2..P9 clockwise from north.
                    let p = [
                        at(mask, x, y - 1),
                        at(mask, x + 1, y - 1),
                        at(mask, x + 1, y),
                        at(mask, x + 1, y + 1),
                        at(mask, x, y + 1),
                        at(mask, x - 1, y + 1),
                        at(mask, x - 1, y),
                        at(mask, x - 1, y - 1),
                    ];
                    let b: u8 = p.iter().sum();
                    let a = (0..8).filter(|&i| p[i] == 0 && p[(i + 1) % 8] == 1).count();
                    let (c1, c2) = if step == 0 {
                        (p[0] * p[2] * p[4], p[2] * p[4] * p[6])
                    } else {
                        (p[0] * p[2] * p[6], p[0] * p[4] * p[6])
                    };
                    if (2..=6).contains(&b) && a == 1 && c1 == 0 && c2 == 0 {
                        remove.push(y as usize * w + x as usize);
                    }
                }
            }
            changed |= !remove.is_empty();
            for i in remove {
                mask[i] = 0;
            }
        }
        if !changed {
            return;
        }
    }
}

/// The longest path through the skeleton from its pixel nearest the bottom (the base), by
/// breadth-first search: pixel positions from base to tip.
fn main_path(skel: &[u8], w: usize, h: usize) -> Vec<(usize, usize)> {
    let Some(base) = (0..skel.len())
        .filter(|&i| skel[i] != 0)
        .max_by_key(|&i| (i / w, usize::MAX - (i % w).abs_diff(w / 2)))
    else {
        return vec![];
    };
    let mut parent = vec![usize::MAX; skel.len()];
    let mut queue = std::collections::VecDeque::from([base]);
    parent[base] = base;
    let mut last = base;
    while let Some(i) = queue.pop_front() {
        last = i;
        let (x, y) = ((i % w) as isize, (i / w) as isize);
        for (dx, dy) in [
            (0, -1),
            (1, -1),
            (1, 0),
            (1, 1),
            (0, 1),
            (-1, 1),
            (-1, 0),
            (-1, -1),
        ] {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                continue;
            }
            let j = ny as usize * w + nx as usize;
            if skel[j] != 0 && parent[j] == usize::MAX {
                parent[j] = i;
                queue.push_back(j);
            }
        }
    }
    let mut path = vec![];
    let mut i = last;
    while i != base {
        path.push((i % w, i / w));
        i = parent[i];
    }
    path.push((base % w, base / w));
    path.reverse();
    path
}

/// A discrete smoothing spline (Whittaker): the z minimising Σ(z − v)² + λ Σ(Δ²z)², from the
/// pentadiagonal system (I + λ DᵀD) z = v, solved by Gaussian elimination on its bands.
fn smooth(v: &[f64], lambda: f64) -> Vec<f64> {
    let n = v.len();
    if n < 3 {
        return v.to_vec();
    }
    // DᵀD of the second-difference operator, as 5 bands (offsets −2..=2).
    let mut a = vec![[0.0f64; 5]; n];
    for k in 0..n - 2 {
        let d = [1.0, -2.0, 1.0];
        for (i, di) in d.iter().enumerate() {
            for (j, dj) in d.iter().enumerate() {
                a[k + i][2 + j - i] += lambda * di * dj;
            }
        }
    }
    for row in a.iter_mut() {
        row[2] += 1.0;
    }
    let mut b = v.to_vec();
    // Forward elimination within the band.
    for i in 0..n {
        let piv = a[i][2];
        for r in 1..=2 {
            if i + r >= n {
                break;
            }
            let f = a[i + r][2 - r] / piv;
            if f == 0.0 {
                continue;
            }
            for c in 0..=2 {
                if 2 + c <= 4 && 2 - r + c <= 4 {
                    a[i + r][2 - r + c] -= f * a[i][2 + c];
                }
            }
            b[i + r] -= f * b[i];
        }
    }
    let mut z = vec![0.0; n];
    for i in (0..n).rev() {
        let mut s = b[i];
        for c in 1..=2 {
            if i + c < n {
                s -= a[i][2 + c] * z[i + c];
            }
        }
        z[i] = s / a[i][2];
    }
    z
}

/// Points `step` apart along the polyline `pts`.
fn resample(pts: &[(f64, f64)], step: f64) -> Vec<(f64, f64)> {
    let mut out = vec![pts[0]];
    let mut carry = 0.0;
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let mut t = step - carry;
        while t <= len {
            out.push((a.0 + (b.0 - a.0) * t / len, a.1 + (b.1 - a.1) * t / len));
            t += step;
        }
        carry = len - (t - step);
    }
    if let Some(&last) = pts.last() {
        if out.last() != Some(&last) {
            out.push(last);
        }
    }
    out
}

/// κ = (x′y″ − y′x″)/(x′² + y′²)^{3/2} by central differences.
fn curvature(p: &[(f64, f64)]) -> Vec<f64> {
    let n = p.len();
    (0..n)
        .map(|i| {
            if i == 0 || i + 1 >= n {
                return f64::NAN;
            }
            let (a, b, c) = (p[i - 1], p[i], p[i + 1]);
            let (dx, dy) = ((c.0 - a.0) / 2.0, (c.1 - a.1) / 2.0);
            let (ddx, ddy) = (c.0 - 2.0 * b.0 + a.0, c.1 - 2.0 * b.1 + a.1);
            (dx * ddy - dy * ddx) / (dx * dx + dy * dy).powf(1.5)
        })
        .collect()
}

/// Traces the stem of `frame` against `baseline` (frames of the same size), or None when no
/// plant is seen.
pub fn trace(frame: &RgbImage, baseline: &RgbImage) -> Option<Stem> {
    let diff = difference(frame, baseline);
    let level = imageproc::contrast::otsu_level(&diff).max(MIN_LEVEL);
    let fg =
        imageproc::contrast::threshold(&diff, level, imageproc::contrast::ThresholdType::Binary);
    let fg = imageproc::morphology::open(&fg, imageproc::distance_transform::Norm::LInf, 1);
    let labels = imageproc::region_labelling::connected_components(
        &fg,
        imageproc::region_labelling::Connectivity::Eight,
        Luma([0u8]),
    );
    let mut areas: std::collections::HashMap<u32, u32> = Default::default();
    for l in labels.pixels().filter(|l| l.0[0] != 0) {
        *areas.entry(l.0[0]).or_default() += 1;
    }
    let (&plant, &area_px) = areas.iter().max_by_key(|(_, a)| **a)?;
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let mut mask: Vec<u8> = labels.pixels().map(|l| (l.0[0] == plant) as u8).collect();
    let inside = mask.clone();
    thin(&mut mask, w, h);
    let path = main_path(&mask, w, h);
    if path.len() < 4 {
        return None;
    }
    // Thinning stops half a stem's width short of the tip: continue along the last direction
    // to the plant's edge.
    let pts: Vec<(f64, f64)> = path.iter().map(|&(x, y)| (x as f64, y as f64)).collect();
    let xs = smooth(&pts.iter().map(|p| p.0).collect::<Vec<_>>(), SMOOTHING);
    let ys = smooth(&pts.iter().map(|p| p.1).collect::<Vec<_>>(), SMOOTHING);
    let mut smoothed: Vec<(f64, f64)> = xs.into_iter().zip(ys).collect();
    let n = smoothed.len();
    // From the skeleton's own end (smoothing pulls the ends in), along the smoothed direction.
    let (a, e) = (smoothed[n.saturating_sub(6)], smoothed[n - 1]);
    let len = ((e.0 - a.0).powi(2) + (e.1 - a.1).powi(2)).sqrt().max(1e-9);
    let dir = ((e.0 - a.0) / len, (e.1 - a.1) / len);
    let b = *pts.last().expect("a path of 4 or more");
    let mut t = 0.0;
    let is_in = |x: f64, y: f64| {
        let (xi, yi) = (x.round() as isize, y.round() as isize);
        xi >= 0
            && yi >= 0
            && (xi as usize) < w
            && (yi as usize) < h
            && inside[yi as usize * w + xi as usize] != 0
    };
    while is_in(b.0 + dir.0 * (t + 0.25), b.1 + dir.1 * (t + 0.25)) {
        t += 0.25;
    }
    // The last pixel inside is centred up to half a pixel before the edge.
    let tip = (b.0 + dir.0 * (t + 0.5), b.1 + dir.1 * (t + 0.5));
    smoothed.push(tip);
    let points = resample(&smoothed, STEP_PX);
    let mut curvature = curvature(&points);
    // Within three stem widths of either end the skeleton bends into the end caps: no
    // curvature there (the width from the plant's area over its length).
    let width = area_px as f64 / (points.len() as f64 * STEP_PX).max(1.0);
    let ends = ((3.0 * width / STEP_PX).ceil() as usize).min(points.len() / 4);
    let n_pts = curvature.len();
    for (i, k) in curvature.iter_mut().enumerate() {
        if i < ends || i + ends >= n_pts {
            *k = f64::NAN;
        }
    }
    let apex = (0..points.len())
        .min_by(|&i, &j| points[i].1.total_cmp(&points[j].1))
        .unwrap_or(0);
    let mut inflections = vec![];
    let mut sign = 0.0;
    for (i, k) in curvature.iter().enumerate() {
        if k.is_nan() || k.abs() < KAPPA_EPS {
            continue;
        }
        if sign != 0.0 && k.signum() != sign {
            inflections.push(i);
        }
        sign = k.signum();
    }
    Some(Stem {
        points,
        curvature,
        apex,
        inflections,
        area_px,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_smoothing_spline_keeps_a_line_and_evens_out_noise() {
        let line: Vec<f64> = (0..50).map(|i| 3.0 + 0.5 * i as f64).collect();
        for (a, b) in smooth(&line, 40.0).iter().zip(&line) {
            assert!(
                (a - b).abs() < 1e-9,
                "a straight line is its own smoothing spline"
            );
        }
        let noisy: Vec<f64> = (0..50)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let s = smooth(&noisy, 40.0);
        // Away from the ends (where fewer differences hold it) the ±1 noise is gone.
        assert!(s[6..44].iter().all(|v| v.abs() < 0.05), "{s:?}");
        assert!(s.iter().all(|v| v.abs() < 0.3), "{s:?}");
    }

    #[test]
    fn curvature_of_a_circle_is_one_over_its_radius() {
        let r = 50.0;
        let pts: Vec<(f64, f64)> = (0..60)
            .map(|i| {
                let a = i as f64 * STEP_PX / r;
                (100.0 + r * a.cos(), 100.0 + r * a.sin())
            })
            .collect();
        let k = curvature(&pts);
        for v in &k[1..59] {
            assert!((v - 1.0 / r).abs() < 1e-3, "{v}");
        }
    }
}
