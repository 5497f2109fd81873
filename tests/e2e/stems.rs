//! Plant stem sequences (issue 5): frames drawn here with exact ground truth — a growing
//! S-shaped stem on a textured background whose light drifts from frame to frame — traced
//! against the background baseline; tip within 1 px, the sign of curvature right along the
//! stem, the inflection where the curve has it; a frame without the plant; bad frames.

use crate::common::*;
use image::RgbImage;
use std::path::Path;

const W: u32 = 320;
const H: u32 = 240;
const HALF_WIDTH: f64 = 3.0;

/// The centre line of frame k's stem at t in 0..=1 (base at t = 0): up the image, swinging
/// right then left, so its curvature changes sign at t = 2/3.
fn centre(k: u32, t: f64) -> (f64, f64) {
    let len = 120.0 + 8.0 * k as f64;
    (
        160.0 + 25.0 * (1.5 * std::f64::consts::PI * t).sin(),
        225.0 - len * t,
    )
}

/// The stem's extremity: the centre line's end continued by the half width (round cap).
fn tip(k: u32) -> (f64, f64) {
    let (a, b) = (centre(k, 0.999), centre(k, 1.0));
    let d = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
    (
        b.0 + (b.0 - a.0) / d * HALF_WIDTH,
        b.1 + (b.1 - a.1) / d * HALF_WIDTH,
    )
}

fn background(x: u32, y: u32) -> f64 {
    // Texture plus deterministic noise.
    let n = ((x.wrapping_mul(73856093) ^ y.wrapping_mul(19349663)) % 13) as f64 - 6.0;
    120.0 + 20.0 * (x as f64 / 9.0).sin() * (y as f64 / 7.0).sin() + n
}

/// Frame k (None: the background alone) under a light gain with a gradient.
fn draw(k: Option<u32>, gain: f64) -> RgbImage {
    let samples: Vec<(f64, f64)> = match k {
        Some(k) => (0..=2000).map(|i| centre(k, i as f64 / 2000.0)).collect(),
        None => vec![],
    };
    RgbImage::from_fn(W, H, |x, y| {
        let light = gain * (1.0 + 0.04 * (x as f64 / W as f64 - 0.5));
        let v = background(x, y);
        let bg = [v, v * 0.95, v * 0.85];
        let d = samples
            .iter()
            .map(|p| ((p.0 - x as f64).powi(2) + (p.1 - y as f64).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        let alpha = (HALF_WIDTH + 0.5 - d).clamp(0.0, 1.0);
        let stem = [60.0, 140.0, 50.0];
        let px = |c: usize| {
            ((bg[c] * (1.0 - alpha) + stem[c] * alpha) * light)
                .round()
                .clamp(0.0, 255.0) as u8
        };
        image::Rgb([px(0), px(1), px(2)])
    })
}

fn write_sequence(dir: &Path, frames: u32) {
    std::fs::create_dir_all(dir).unwrap();
    for k in 0..frames {
        let gain = 1.0 + 0.06 * (k as f64 * 1.3).sin();
        draw(Some(k), gain)
            .save(dir.join(format!("frame_{k:03}.png")))
            .unwrap();
    }
}

#[test]
fn stems_are_traced_to_the_tip_with_the_right_curvature() {
    let t = tempfile::tempdir().unwrap();
    let a = init(t.path());
    let dir = t.path().join("frames");
    write_sequence(&dir, 6);
    let baseline = t.path().join("baseline.png");
    draw(None, 1.0).save(&baseline).unwrap();
    // A frame of the background alone, in other light: no plant.
    draw(None, 0.93).save(dir.join("frame_006.png")).unwrap();
    let (d, b) = (dir.display().to_string(), baseline.display().to_string());
    let out = ok(
        &a,
        &["ingest", "stems", &d, "--plant", "p1", "--baseline", &b],
        0,
    );
    assert!(out.contains("frame_006.png: empty"), "{out}");
    let rows = query_csv(
        &a,
        "SELECT frame, point_index, x_px, y_px, curvature_per_px, is_tip, is_inflection FROM stem_tracks WHERE plant = 'p1' ORDER BY frame, point_index",
        None,
    );
    let dense: Vec<Vec<(f64, f64)>> = (0..6)
        .map(|k| (0..=2000).map(|i| centre(k, i as f64 / 2000.0)).collect())
        .collect();
    for k in 0..6u32 {
        let pts: Vec<Vec<&str>> = rows
            .iter()
            .skip(1)
            .map(|l| l.split(',').collect::<Vec<_>>())
            .filter(|f| f[0] == k.to_string())
            .collect();
        assert!(pts.len() > 50, "frame {k}: {} points", pts.len());
        let last = pts.last().unwrap();
        assert_eq!(last[5], "true");
        let (x, y): (f64, f64) = (last[2].parse().unwrap(), last[3].parse().unwrap());
        let (tx, ty) = tip(k);
        let e = ((x - tx).powi(2) + (y - ty).powi(2)).sqrt();
        eprintln!("frame {k}: tip {e:.2} px from the truth");
        assert!(
            e <= 1.0,
            "frame {k}: tip at ({x:.2}, {y:.2}), truth ({tx:.2}, {ty:.2}): {e:.2} px"
        );
        // Curvature sign along the stem: negative before the inflection (t = 2/3), positive
        // after, away from the ends and the inflection itself.
        let (mut right, mut checked) = (0, 0);
        let mut inflection_t = vec![];
        for p in &pts {
            let (x, y): (f64, f64) = (p[2].parse().unwrap(), p[3].parse().unwrap());
            let i = (0..dense[k as usize].len())
                .min_by(|&i, &j| {
                    let d = |q: (f64, f64)| (q.0 - x).powi(2) + (q.1 - y).powi(2);
                    d(dense[k as usize][i]).total_cmp(&d(dense[k as usize][j]))
                })
                .unwrap();
            let t = i as f64 / 2000.0;
            if p[6] == "true" {
                inflection_t.push(t);
            }
            let Ok(kappa) = p[4].parse::<f64>() else {
                continue;
            };
            if t < 0.08 || t > 0.92 || (t - 2.0 / 3.0).abs() < 0.1 {
                continue;
            }
            let want = -(1.5 * std::f64::consts::PI * t).sin().signum();
            checked += 1;
            if kappa.signum() == want {
                right += 1;
            } else {
                eprintln!("frame {k}: point {} of {} at t {t:.3}: curvature {kappa:.5}, expected sign {want}", p[1], pts.len());
            }
        }
        assert!(
            checked > 30 && right == checked,
            "frame {k}: curvature sign right at {right} of {checked} points"
        );
        assert!(
            inflection_t.iter().any(|t| (t - 2.0 / 3.0).abs() < 0.1),
            "frame {k}: inflections at {inflection_t:?}, the curve's at t = 0.667"
        );
    }
    // Per-frame features: the tip and length grow frame by frame, one inflection each.
    let f = query_csv(
        &a,
        "SELECT frame, points, length_px, tip_x_px, tip_y_px, inflections FROM stem_frames WHERE plant = 'p1' ORDER BY frame",
        None,
    );
    assert_eq!(f.len(), 7, "{f:?}");
    let mut last_length = 0.0;
    for (k, l) in f.iter().skip(1).enumerate() {
        let c: Vec<&str> = l.split(',').collect();
        let (len, ty): (f64, f64) = (c[2].parse().unwrap(), c[4].parse().unwrap());
        assert!(len > last_length, "{f:?}");
        last_length = len;
        assert!((ty - tip(k as u32).1).abs() <= 1.0, "{l}");
        assert_eq!(c[5], "1", "{l}");
    }
    // Again: nothing new.
    let out = ok(
        &a,
        &["ingest", "stems", &d, "--plant", "p1", "--baseline", &b],
        0,
    );
    assert!(
        out.contains("nothing new; the archive is unchanged"),
        "{out}"
    );
}

#[test]
fn bad_stem_frames_are_quarantined_and_the_rest_proceeds() {
    let t = tempfile::tempdir().unwrap();
    let a = init(t.path());
    let dir = t.path().join("frames");
    write_sequence(&dir, 2);
    RgbImage::new(100, 80)
        .save(dir.join("frame_002.png"))
        .unwrap();
    std::fs::write(dir.join("frame_003.png"), b"\x89PNG broken").unwrap();
    let baseline = t.path().join("baseline.png");
    draw(None, 1.0).save(&baseline).unwrap();
    let (d, b) = (dir.display().to_string(), baseline.display().to_string());
    let out = ok(
        &a,
        &["ingest", "stems", &d, "--plant", "p2", "--baseline", &b],
        1,
    );
    assert!(
        out.contains("frame 2: the frame is 100x80 px, the baseline 320x240 px"),
        "{out}"
    );
    assert!(out.contains("frame 3: not a readable image"), "{out}");
    let n = query_csv(
        &a,
        "SELECT DISTINCT frame FROM stem_tracks ORDER BY frame",
        None,
    );
    assert_eq!(n[1..], ["0".to_string(), "1".into()]);
    let q = query_csv(&a, "SELECT locator FROM quarantine ORDER BY locator", None);
    assert_eq!(q[1..], ["frame 2".to_string(), "frame 3".into()]);
}
