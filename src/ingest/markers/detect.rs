//! Red dots in one frame: a redness threshold that survives uneven light and exposure changes,
//! a morphological open, connected components, a shape and area filter, and a sub-pixel
//! centroid weighted by redness.
//!
//! Redness is taken from hue and saturation, which an exposure gain or a light gradient does
//! not change: a pixel is red when red is its largest channel, its saturation (max − min) / max
//! is high enough, and its hue is within a few degrees of red on either side of 0° (the hue
//! wrap, which OpenCV handles with two ranges). Orange and magenta fail the hue test, the
//! fibrous grey background the saturation test.

use image::RgbImage;

/// Thresholds of the detector.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectOptions {
    /// Least saturation (max − min) / max of a red pixel.
    pub s_min: f32,
    /// Least red value (0-255): dark pixels have no reliable hue.
    pub v_min: u8,
    /// Largest distance of a red pixel's hue from 0°, in degrees.
    pub hue_max_deg: f32,
    /// Blob area bounds in pixels.
    pub min_area_px: u32,
    pub max_area_px: u32,
    /// Blob area bounds relative to the frame's median blob area (specks and big blobs).
    pub min_area_ratio: f32,
    pub max_area_ratio: f32,
    /// Largest ratio of a blob's long to short axis (streaks).
    pub max_elongation: f32,
    /// Least ratio of a blob's area to the area of its moment ellipse (rings, crescents).
    pub min_solidity: f32,
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            s_min: 0.45,
            v_min: 40,
            hue_max_deg: 18.0,
            min_area_px: 15,
            max_area_px: 5000,
            min_area_ratio: 0.4,
            max_area_ratio: 1.6,
            max_elongation: 2.5,
            min_solidity: 0.75,
        }
    }
}

/// One dot found in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dot {
    /// Centroid, pixel j centred at coordinate j.
    pub x_px: f64,
    pub y_px: f64,
    pub area_px: u32,
    /// Mean saturation of the blob's pixels (0-1).
    pub redness: f32,
    /// A dot cut by an occluder or the image's edge: where its centre is if the cut is on one
    /// side, and on the other (the centroid above is of what remains). Which one is the
    /// tracker's to say, from where the marker was expected.
    pub cut: Option<[(f64, f64); 2]>,
}

/// Saturation of a red pixel (0 when the pixel is not red).
#[inline]
fn red_saturation(p: [u8; 3], o: &DetectOptions) -> f32 {
    let [r, g, b] = p;
    if r < o.v_min || r <= g || r <= b {
        return 0.0;
    }
    let mn = g.min(b) as f32;
    let (r, g, b) = (r as f32, g as f32, b as f32);
    let chroma = r - mn;
    let s = chroma / r;
    // Hue in degrees for a red-max pixel: 60 (g − b) / chroma, in (−60, 60).
    let hue = 60.0 * (g - b) / chroma;
    if s >= o.s_min && hue.abs() <= o.hue_max_deg {
        s
    } else {
        0.0
    }
}

/// Weight of a pixel in a dot's centroid: the square of how much redder than the background
/// it is, so blurred edge pixels count less and noise in the background not at all (chosen by
/// measurement on synth_markers.py sequences: mean error 0.17-0.19 px, against 0.19-0.20 px
/// with linear weights and 0.21-0.22 px with the blob's pixels alone).
#[inline]
fn centroid_weight(p: [u8; 3]) -> f64 {
    let [r, g, b] = p;
    let r = r as f64;
    let other = g.max(b) as f64;
    if r <= other || r == 0.0 {
        return 0.0;
    }
    let excess = ((r - other) / r - BACKGROUND_RATIO).max(0.0);
    excess * excess
}

/// (r − max(g, b)) / r below which a pixel does not count: above the grey background's ~0.1.
const BACKGROUND_RATIO: f64 = 0.25;
/// How far around a blob its soft edge is looked for, in pixels.
const EDGE_PX: i64 = 2;

#[derive(Default, Clone)]
struct Blob {
    area: u32,
    sx: f64,
    sy: f64,
    sxx: f64,
    syy: f64,
    sxy: f64,
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
}

impl Blob {
    /// Adds the pixels x0..x1 of row y (moments in closed form).
    fn add_run(&mut self, y: u32, x0: u32, x1: u32) {
        let n = (x1 - x0) as f64;
        let (a, b) = (x0 as f64, (x1 - 1) as f64);
        let sx = (a + b) * n / 2.0;
        // Σ x² over a..=b.
        let sq = |k: f64| k * (k + 1.0) * (2.0 * k + 1.0) / 6.0;
        let sxx = sq(b) - if a > 0.0 { sq(a - 1.0) } else { 0.0 };
        let fy = y as f64;
        if self.area == 0 {
            (self.x0, self.y0, self.x1, self.y1) = (x0, y, x1 - 1, y);
        }
        self.area += x1 - x0;
        self.sx += sx;
        self.sy += fy * n;
        self.sxx += sxx;
        self.syy += fy * fy * n;
        self.sxy += fy * sx;
        self.x0 = self.x0.min(x0);
        self.x1 = self.x1.max(x1 - 1);
        self.y0 = self.y0.min(y);
        self.y1 = self.y1.max(y);
    }
}

/// The red mask of a frame, one byte per pixel (1 = red).
fn red_mask(img: &RgbImage, o: &DetectOptions) -> Vec<u8> {
    // The thresholds as small integer ratios (sixty-fourths), so the test is 16-bit integer
    // arithmetic without branches, which the compiler vectorises: s >= s_min is
    // 64 chroma >= s_num r; |hue| <= hue_max is 240 |g - b| <= h_num chroma.
    let s_num = (o.s_min * 64.0).round().clamp(0.0, 255.0) as u16;
    let h_num = (o.hue_max_deg * 4.0).round().clamp(0.0, 240.0) as u16;
    let v_min = o.v_min as u16;
    let raw = img.as_raw();
    let mut mask = vec![0u8; raw.len() / 3];
    for (m, p) in mask.iter_mut().zip(raw.chunks_exact(3)) {
        let (r, g, b) = (p[0] as u16, p[1] as u16, p[2] as u16);
        let chroma = r.saturating_sub(g.min(b));
        let diff = g.abs_diff(b);
        let red = (r >= v_min)
            & (r > g)
            & (r > b)
            & (64 * chroma >= s_num * r)
            & ((240 * diff as u32) <= (h_num as u32 * chroma as u32));
        *m = red as u8;
    }
    mask
}

/// Columns `x0..x1` of each row of a mask outside which the row is zero (`x0 == x1`: empty).
/// Markers are a small part of a frame: the opening and the blob search visit only these.
type Spans = Vec<(usize, usize)>;

/// The spans of a 0/1 mask's rows.
fn spans_of(mask: &[u8], w: usize) -> Spans {
    mask.chunks_exact(w).map(|row| tight(row, (0, w))).collect()
}

/// The span of the ones of `row` within `lo..hi` (a 0/1 row, zero outside it).
fn tight(row: &[u8], (lo, hi): (usize, usize)) -> (usize, usize) {
    let part = &row[lo..hi.max(lo)];
    match memchr::memchr(1, part) {
        Some(a) => (lo + a, lo + memchr::memrchr(1, part).map_or(a, |b| b) + 1),
        None => (0, 0),
    }
}

/// A 3×3 binary opening (erosion, then dilation), each as two separable passes over bytes,
/// within the rows' spans (updated to the result's). imageproc's `open` does the same through
/// distance transforms at 4.3 ms per 720p frame. A 1080p frame's detection and ordering in
/// the markers bench: 19.3 ms with four passes over the whole frame, 13.8 ms within spans
/// kept from the threshold, 7.5 ms with spans narrowed after each pass (the PNG frames'
/// scattered red noise widens a row's first span) and the passes vectorised.
fn open3x3(mask: &mut [u8], w: usize, spans: &mut Spans) {
    let h = spans.len();
    let row = |y: usize| y * w..(y + 1) * w;
    let mut tmp = vec![0u8; mask.len()];
    let zero = vec![0u8; w];
    let and = |a: u8, b: u8| a & b;
    let or = |a: u8, b: u8| a | b;
    // Erosion: a row's pixels stay within its span, and within its neighbours' down.
    for y in 0..h {
        across(&mask[row(y)], &mut tmp[row(y)], spans[y], and);
    }
    let mut eroded: Spans = vec![(0, 0); h];
    for y in 0..h {
        let (a, b) = spans[y];
        mask[y * w + a..y * w + b].fill(0);
        if y == 0 || y + 1 == h {
            continue;
        }
        let lo = a.max(spans[y - 1].0).max(spans[y + 1].0);
        let hi = b.min(spans[y - 1].1).min(spans[y + 1].1);
        if lo < hi {
            let near = [&tmp[row(y - 1)], &tmp[row(y)], &tmp[row(y + 1)]];
            down(near, &mut mask[row(y)], (lo, hi), and);
        }
        // Noise wide apart leaves a wide span and nothing in it.
        eroded[y] = tight(&mask[row(y)], (lo, hi));
    }
    for (y, &(a, b)) in spans.iter().enumerate() {
        tmp[y * w + a..y * w + b].fill(0);
    }
    // Dilation: a row's pixels reach one column beyond its span, and one row down each way.
    let mut grown: Spans = vec![(0, 0); h];
    for y in 0..h {
        let (a, b) = eroded[y];
        if a < b {
            grown[y] = (a.saturating_sub(1), (b + 1).min(w));
            across(&mask[row(y)], &mut tmp[row(y)], grown[y], or);
        }
    }
    for y in 0..h {
        let up = y.checked_sub(1);
        let below = (y + 1 < h).then_some(y + 1);
        let (lo, hi) = [up, Some(y), below]
            .iter()
            .flatten()
            .map(|&k| grown[k])
            .filter(|(a, b)| a < b)
            .fold((w, 0), |(lo, hi), (a, b)| (lo.min(a), hi.max(b)));
        // The eroded row's pixels are inside [lo, hi): all rewritten.
        if lo < hi {
            let at = |k: Option<usize>| k.map_or(&zero[..], |k| &tmp[row(k)]);
            down(
                [at(up), at(Some(y)), at(below)],
                &mut mask[row(y)],
                (lo, hi),
                or,
            );
        }
        spans[y] = tight(&mask[row(y)], (lo, hi));
    }
}

/// `dst[x] = op(op(src[x − 1], src[x]), src[x + 1])` over `lo..hi`, 0 beyond the row; the
/// inside as slices the compiler vectorises.
fn across(src: &[u8], dst: &mut [u8], (lo, hi): (usize, usize), op: impl Fn(u8, u8) -> u8) {
    let w = src.len();
    let (a, b) = (lo.max(1), hi.min(w.saturating_sub(1)));
    let edge = |x: usize| {
        let l = if x > 0 { src[x - 1] } else { 0 };
        let r = if x + 1 < w { src[x + 1] } else { 0 };
        op(op(l, src[x]), r)
    };
    if a < b {
        let (l, c, r) = (&src[a - 1..b - 1], &src[a..b], &src[a + 1..b + 1]);
        for (((d, &l), &c), &r) in dst[a..b].iter_mut().zip(l).zip(c).zip(r) {
            *d = op(op(l, c), r);
        }
        for x in (lo..a).chain(b..hi) {
            dst[x] = edge(x);
        }
    } else {
        for x in lo..hi {
            dst[x] = edge(x);
        }
    }
}

/// `dst[x] = op(op(up[x], mid[x]), down[x])` over `lo..hi`.
fn down(
    [up, mid, below]: [&[u8]; 3],
    dst: &mut [u8],
    (lo, hi): (usize, usize),
    op: impl Fn(u8, u8) -> u8,
) {
    let (u, m, b) = (&up[lo..hi], &mid[lo..hi], &below[lo..hi]);
    for (((d, &u), &m), &b) in dst[lo..hi].iter_mut().zip(u).zip(m).zip(b) {
        *d = op(op(u, m), b);
    }
}

/// Connected components (8-connected) of a sparse mask, by runs: each row's runs are joined
/// to the runs of the row above they touch.
fn blobs_of(mask: &[u8], w: usize, spans: &Spans) -> Vec<Blob> {
    struct Run {
        y: u32,
        x0: u32,
        x1: u32,
    }
    let mut runs: Vec<Run> = Vec::new();
    let mut parent: Vec<u32> = Vec::new();
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            let p = parent[parent[i as usize] as usize];
            parent[i as usize] = p;
            i = p;
        }
        i
    }
    let mut prev = 0..0;
    for (y, row) in mask.chunks_exact(w).enumerate() {
        let start = runs.len();
        let (mut x, end) = spans[y];
        while x < end {
            if row[x] == 0 {
                x += 1;
                continue;
            }
            let x0 = x;
            while x < end && row[x] != 0 {
                x += 1;
            }
            runs.push(Run {
                y: y as u32,
                x0: x0 as u32,
                x1: x as u32,
            });
            parent.push(runs.len() as u32 - 1);
        }
        let cur = start..runs.len();
        // Two pointers over the runs above: 8-connected when they overlap or touch diagonally.
        let mut j = prev.start;
        for i in cur.clone() {
            while j < prev.end && runs[j].x1 < runs[i].x0 {
                j += 1;
            }
            let mut k = j;
            while k < prev.end && runs[k].x0 <= runs[i].x1 {
                let (a, b) = (find(&mut parent, i as u32), find(&mut parent, k as u32));
                if a != b {
                    parent[a.max(b) as usize] = a.min(b);
                }
                k += 1;
            }
        }
        prev = cur;
    }
    let mut index: Vec<u32> = vec![u32::MAX; runs.len()];
    let mut blobs: Vec<Blob> = Vec::new();
    for i in 0..runs.len() {
        let root = find(&mut parent, i as u32) as usize;
        if index[root] == u32::MAX {
            index[root] = blobs.len() as u32;
            blobs.push(Blob::default());
        }
        let r = &runs[i];
        blobs[index[root] as usize].add_run(r.y, r.x0, r.x1);
    }
    blobs
}

/// The dots of a frame, in no particular order.
pub fn detect(img: &RgbImage, o: &DetectOptions) -> Vec<Dot> {
    let w = img.width() as usize;
    let mut mask = red_mask(img, o);
    let mut spans = spans_of(&mask, w);
    open3x3(&mut mask, w, &mut spans);
    let blobs = blobs_of(&mask, w, &spans);
    // Shape: elongation and solidity from the second moments.
    let shaped: Vec<&Blob> = blobs
        .iter()
        .filter(|b| b.area >= o.min_area_px && b.area <= o.max_area_px)
        .filter(|b| {
            let n = b.area as f64;
            let (mx, my) = (b.sx / n, b.sy / n);
            // Covariance of a pixel grid: add 1/12 per axis for the pixels' own extent.
            let cxx = b.sxx / n - mx * mx + 1.0 / 12.0;
            let cyy = b.syy / n - my * my + 1.0 / 12.0;
            let cxy = b.sxy / n - mx * my;
            let tr = cxx + cyy;
            let det = (cxx * cyy - cxy * cxy).max(1e-12);
            let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
            let (l1, l2) = (tr / 2.0 + disc, (tr / 2.0 - disc).max(1e-12));
            let elongation = (l1 / l2).sqrt();
            let solidity = n / (4.0 * std::f64::consts::PI * det.sqrt());
            elongation <= o.max_elongation as f64 && solidity >= o.min_solidity as f64
        })
        .collect();
    let mut areas: Vec<u32> = shaped.iter().map(|b| b.area).collect();
    areas.sort_unstable();
    let Some(&median) = areas.get(areas.len() / 2) else {
        return vec![];
    };
    let (lo, hi) = (
        median as f64 * o.min_area_ratio as f64,
        median as f64 * o.max_area_ratio as f64,
    );
    let kept: Vec<&Blob> = shaped
        .into_iter()
        .filter(|b| (lo..=hi).contains(&(b.area as f64)))
        .collect();
    // Every blob's box, so that a dot's soft edge never takes pixels of another blob.
    let boxes: Vec<[i64; 4]> = blobs
        .iter()
        .map(|b| [b.x0 as i64, b.y0 as i64, b.x1 as i64, b.y1 as i64])
        .collect();
    let mut dots: Vec<Dot> = kept.iter().map(|b| centroid(img, b, &boxes, o)).collect();
    cut_dots(&kept, &mut dots, median);
    dots
}

/// Mask covariance of a blob (a pixel's own extent included).
fn covariance(b: &Blob) -> [f64; 3] {
    let n = b.area as f64;
    let (mx, my) = (b.sx / n, b.sy / n);
    [
        b.sxx / n - mx * mx + 1.0 / 12.0,
        b.syy / n - my * my + 1.0 / 12.0,
        b.sxy / n - mx * my,
    ]
}

/// A dot cut by an occluder or the image's edge has its centroid pulled towards what remains
/// of it (half a dot: 0.42 of its radius). Where a dot is clearly smaller than the frame's
/// median dot, the cut's direction is the one in which its spread shrank most against a whole
/// dot's, and its centre lies by the shift of a disc's centroid, when a straight cut leaves the
/// same share of it, to one side or the other. Which side the image does not say reliably (a
/// blurred occluder's edge leaves neither a flat side nor a one-sided mass): both go to the
/// tracker.
fn cut_dots(blobs: &[&Blob], dots: &mut [Dot], median_area: u32) {
    let whole: Vec<[f64; 3]> = blobs
        .iter()
        .filter(|b| b.area as f64 >= 0.9 * median_area as f64)
        .map(|b| covariance(b))
        .collect();
    if whole.len() < 3 {
        return;
    }
    let mean = |k: usize| whole.iter().map(|c| c[k]).sum::<f64>() / whole.len() as f64;
    let full = [mean(0), mean(1), mean(2)];
    for (b, d) in blobs.iter().zip(dots.iter_mut()) {
        let share = b.area as f64 / median_area as f64;
        if share >= 0.8 {
            continue;
        }
        let c = covariance(b);
        // The direction of the largest shrinkage: the top eigenvector of full − c.
        let (dxx, dyy, dxy) = (full[0] - c[0], full[1] - c[1], full[2] - c[2]);
        let l1 = 0.5 * (dxx + dyy) + (0.25 * (dxx - dyy).powi(2) + dxy * dxy).sqrt();
        let (nx, ny) = if dxy.abs() > 1e-12 {
            (l1 - dyy, dxy)
        } else if dxx >= dyy {
            (1.0, 0.0)
        } else {
            (0.0, 1.0)
        };
        let norm = nx.hypot(ny);
        let (nx, ny) = (nx / norm, ny / norm);
        let var_full = full[0] * nx * nx + 2.0 * full[2] * nx * ny + full[1] * ny * ny;
        if l1 < 0.15 * var_full {
            continue; // smaller all round, not cut
        }
        let shift = cut_disc_shift(share.clamp(0.15, 0.99)) * 2.0 * var_full.sqrt();
        d.cut = Some([
            (d.x_px + shift * nx, d.y_px + shift * ny),
            (d.x_px - shift * nx, d.y_px - shift * ny),
        ]);
    }
}

/// How far a unit disc's centroid moves (in radii) when a straight cut leaves `share` of it.
fn cut_disc_shift(share: f64) -> f64 {
    // The disc left of x = h: area h√(1−h²) + asin h + π/2, centroid −(2/3)(1−h²)^{3/2}/area.
    let area = |h: f64| h * (1.0 - h * h).sqrt() + h.asin() + std::f64::consts::FRAC_PI_2;
    let (mut lo, mut hi) = (-1.0, 1.0);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if area(mid) / std::f64::consts::PI < share {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let h = 0.5 * (lo + hi);
    (2.0 / 3.0) * (1.0 - h * h).powf(1.5) / area(h)
}

/// The redness-weighted centroid of a blob over its box widened by [`EDGE_PX`] (its soft
/// edge), leaving out the boxes of other blobs.
fn centroid(img: &RgbImage, b: &Blob, boxes: &[[i64; 4]], o: &DetectOptions) -> Dot {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let own = [b.x0 as i64, b.y0 as i64, b.x1 as i64, b.y1 as i64];
    let [x0, y0, x1, y1] = [
        (own[0] - EDGE_PX).max(0),
        (own[1] - EDGE_PX).max(0),
        (own[2] + EDGE_PX).min(w - 1),
        (own[3] + EDGE_PX).min(h - 1),
    ];
    let others: Vec<&[i64; 4]> = boxes
        .iter()
        .filter(|q| **q != own && q[0] <= x1 && q[2] >= x0 && q[1] <= y1 && q[3] >= y0)
        .collect();
    let (mut sw, mut swx, mut swy, mut sat, mut n_sat) = (0.0, 0.0, 0.0, 0.0, 0u32);
    for y in y0..=y1 {
        for x in x0..=x1 {
            if others
                .iter()
                .any(|q| x >= q[0] && x <= q[2] && y >= q[1] && y <= q[3])
            {
                continue;
            }
            let p = img.get_pixel(x as u32, y as u32).0;
            let wgt = centroid_weight(p);
            sw += wgt;
            swx += wgt * x as f64;
            swy += wgt * y as f64;
            let s = red_saturation(p, o);
            if s > 0.0 {
                sat += s as f64;
                n_sat += 1;
            }
        }
    }
    let n = b.area as f64;
    let (x_px, y_px) = if sw > 0.0 {
        (swx / sw, swy / sw)
    } else {
        (b.sx / n, b.sy / n)
    };
    Dot {
        x_px,
        y_px,
        area_px: b.area,
        redness: if n_sat > 0 {
            (sat / n_sat as f64) as f32
        } else {
            0.0
        },
        cut: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The opening as four passes over the whole frame, bytes beyond it 0.
    fn open3x3_whole(mask: &mut [u8], w: usize, h: usize) {
        let at = |m: &[u8], x: isize, y: isize| -> u8 {
            if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
                0
            } else {
                m[y as usize * w + x as usize]
            }
        };
        let pass = |src: &[u8], op: fn(u8, u8) -> u8, (dx, dy): (isize, isize)| -> Vec<u8> {
            let mut out = vec![0u8; src.len()];
            for y in 0..h as isize {
                for x in 0..w as isize {
                    let v = op(
                        op(at(src, x - dx, y - dy), at(src, x, y)),
                        at(src, x + dx, y + dy),
                    );
                    out[y as usize * w + x as usize] = v;
                }
            }
            out
        };
        let (and, or): (fn(u8, u8) -> u8, fn(u8, u8) -> u8) = (|a, b| a & b, |a, b| a | b);
        let e = pass(&pass(mask, and, (1, 0)), and, (0, 1));
        mask.copy_from_slice(&pass(&pass(&e, or, (1, 0)), or, (0, 1)));
    }

    #[test]
    fn the_opening_within_spans_equals_the_whole_frames() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        for (w, h, blots, density) in [
            (40, 30, 6, 0.8),
            (64, 48, 20, 0.6),
            (17, 5, 3, 0.9),
            (9, 1, 2, 1.0),
        ] {
            for _ in 0..20 {
                // Blots of random pixels, some touching the frame's edges.
                let mut mask = vec![0u8; w * h];
                for _ in 0..blots {
                    let (cx, cy) = (rng.random_range(0..w), rng.random_range(0..h));
                    let (rx, ry) = (rng.random_range(0..6usize), rng.random_range(0..6usize));
                    for y in cy.saturating_sub(ry)..(cy + ry + 1).min(h) {
                        for x in cx.saturating_sub(rx)..(cx + rx + 1).min(w) {
                            if rng.random::<f64>() < density {
                                mask[y * w + x] = 1;
                            }
                        }
                    }
                }
                let mut expected = mask.clone();
                open3x3_whole(&mut expected, w, h);
                let mut spans = spans_of(&mask, w);
                open3x3(&mut mask, w, &mut spans);
                assert_eq!(mask, expected, "{w}x{h}");
                // The spans bound the result, and the blobs are those of a whole-frame search.
                for (y, &(a, b)) in spans.iter().enumerate() {
                    let row = &mask[y * w..(y + 1) * w];
                    assert!(row[..a].iter().chain(&row[b..]).all(|&m| m == 0));
                }
                let whole: Spans = vec![(0, w); h];
                let (ours, theirs) = (blobs_of(&mask, w, &spans), blobs_of(&mask, w, &whole));
                assert_eq!(ours.len(), theirs.len());
                for (a, b) in ours.iter().zip(&theirs) {
                    assert_eq!(
                        (a.area, a.x0, a.y0, a.x1, a.y1),
                        (b.area, b.x0, b.y0, b.x1, b.y1)
                    );
                }
            }
        }
    }

    /// A frame with anti-aliased red ellipses on a grey gradient, drawn here by supersampling.
    fn frame(dots: &[(f64, f64)], gain: f32) -> RgbImage {
        let (w, h) = (200u32, 120u32);
        let mut img = RgbImage::new(w, h);
        for (x, y, p) in img.enumerate_pixels_mut() {
            let light = 0.6 + 0.5 * x as f32 / w as f32;
            let mut cover = 0.0f32;
            for sy in 0..8 {
                for sx in 0..8 {
                    let fx = x as f64 + (sx as f64 + 0.5) / 8.0 - 0.5;
                    let fy = y as f64 + (sy as f64 + 0.5) / 8.0 - 0.5;
                    if dots.iter().any(|(cx, cy)| {
                        ((fx - cx) / 6.0).powi(2) + ((fy - cy) / 4.5).powi(2) <= 1.0
                    }) {
                        cover += 1.0 / 64.0;
                    }
                }
            }
            let bg = [110.0, 99.0, 93.5];
            let red = [200.0, 40.0, 35.0];
            for c in 0..3 {
                let v = (bg[c] * (1.0 - cover) + red[c] * cover) * light * gain;
                p.0[c] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
        img
    }

    #[test]
    fn dots_are_found_to_a_tenth_of_a_pixel_under_any_exposure() {
        let truth = [(30.3, 40.7), (100.0, 60.25), (160.6, 30.1), (60.45, 95.5)];
        for gain in [0.7, 1.0, 1.25] {
            let found = detect(&frame(&truth, gain), &DetectOptions::default());
            assert_eq!(found.len(), truth.len(), "gain {gain}");
            for (tx, ty) in truth {
                let d = found
                    .iter()
                    .map(|d| ((d.x_px - tx).powi(2) + (d.y_px - ty).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min);
                assert!(d < 0.1, "gain {gain}: ({tx}, {ty}) found {d:.3} px off");
            }
        }
    }

    #[test]
    fn grey_orange_and_magenta_are_not_red() {
        let o = DetectOptions::default();
        assert!(red_saturation([200, 40, 35], &o) > 0.0);
        assert!(red_saturation([35, 40, 200], &o) == 0.0);
        assert!(red_saturation([215, 100, 30], &o) == 0.0, "orange");
        assert!(red_saturation([200, 50, 140], &o) == 0.0, "magenta");
        assert!(red_saturation([110, 99, 93], &o) == 0.0, "grey");
        assert!(red_saturation([30, 5, 4], &o) == 0.0, "too dark for a hue");
    }
}
