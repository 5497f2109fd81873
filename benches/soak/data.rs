//! The soak's inputs, seeded: a day of sensor logs (an HC-SR04 garden log, a tower robot's
//! photoresistors), a weekly LAS scan of a growing poplar, a monthly load test (frames of red
//! markers on a braid and the force tester's log). Each writer returns what it wrote, for the
//! independent tally.

use chrono::NaiveDate;
use image::{Rgb, RgbImage};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::io::Write;
use std::path::Path;

/// Seconds between garden rows and between tower rows.
const GARDEN_STEP_S: i64 = 30;
const TOWER_STEP_S: i64 = 60;
pub const GARDEN_SENSORS: usize = 4;
pub const TOWER_SENSORS: usize = 3;
pub const SCAN_POINTS: usize = 20_000;
pub const FRAMES: usize = 4;
pub const MARKERS: usize = 12;

fn rng(seed: u64, day: usize, what: u64) -> StdRng {
    StdRng::seed_from_u64(seed ^ ((day as u64) << 8) ^ what)
}

fn midnight(date: NaiveDate) -> i64 {
    date.and_hms_opt(0, 0, 0).unwrap().and_utc().timestamp()
}

/// The garden's HC-SR04 log of one day (wide CSV, mm, an object class per row): readings.
pub fn garden_log(path: &Path, seed: u64, day: usize, date: NaiveDate) -> usize {
    let mut r = rng(seed, day, 1);
    let mut out = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    writeln!(
        out,
        "Time,HCSR04_001,HCSR04_002,HCSR04_003,HCSR04_004,ObjectClass"
    )
    .unwrap();
    let base = [2865.0, 2987.0, 1590.0, 2575.0];
    let rows = (86_400 / GARDEN_STEP_S) as usize;
    for k in 0..rows {
        let t = midnight(date) + k as i64 * GARDEN_STEP_S;
        // A visitor now and then, between 9:00 and 17:00.
        let visit = (1080..2040).contains(&k) && r.random::<f64>() < 0.05;
        write!(out, "{t}").unwrap();
        for b in base {
            let v = if visit { b * 0.4 } else { b } + r.random_range(-15.0..15.0);
            write!(out, ",{v:.2}").unwrap();
        }
        writeln!(out, ",{}", if visit { "PERSON" } else { "EMPTY" }).unwrap();
    }
    out.flush().unwrap();
    rows * GARDEN_SENSORS
}

/// The tower robot's three photoresistors (12-bit ADC counts, a day's light): readings.
pub fn tower_log(path: &Path, seed: u64, day: usize, date: NaiveDate) -> usize {
    let mut r = rng(seed, day, 2);
    let mut out = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    writeln!(out, "time,ldr_top,ldr_left,ldr_right").unwrap();
    let rows = (86_400 / TOWER_STEP_S) as usize;
    for k in 0..rows {
        let t = midnight(date) + k as i64 * TOWER_STEP_S;
        let light = (std::f64::consts::PI * k as f64 / rows as f64)
            .sin()
            .max(0.0);
        write!(out, "{t}").unwrap();
        for gain in [1.0, 0.8, 0.6] {
            let v = 300.0 + 3000.0 * gain * light + r.random_range(-40.0..40.0);
            write!(out, ",{}", v.round().clamp(1.0, 4094.0) as u32).unwrap();
        }
        writeln!(out).unwrap();
    }
    out.flush().unwrap();
    rows * TOWER_SENSORS
}

/// A poplar scan of `week`: a trunk and a crown that grow week by week (LAS 1.2, format 0).
pub fn scan(path: &Path, seed: u64, week: usize) -> usize {
    let mut r = rng(seed, week, 3);
    let mut b = las::Builder::from((1, 2));
    b.point_format = las::point::Format::new(0).unwrap();
    let t = las::Transform {
        scale: 0.001,
        offset: 0.0,
    };
    b.transforms = las::Vector { x: t, y: t, z: t };
    let mut w = las::Writer::from_path(path, b.into_header().unwrap()).unwrap();
    let height_m = 2.0 + 0.05 * week as f64;
    for k in 0..SCAN_POINTS {
        let a = r.random_range(0.0..std::f64::consts::TAU);
        let (radius, z) = if k % 3 == 0 {
            (
                0.6 + 0.01 * week as f64,
                height_m + r.random_range(-0.5..0.5),
            )
        } else {
            (0.08, r.random_range(0.0..height_m))
        };
        let point = las::Point {
            x: radius * a.cos(),
            y: radius * a.sin(),
            z,
            intensity: r.random_range(100..4000),
            ..Default::default()
        };
        w.write_point(point).unwrap();
    }
    w.close().unwrap();
    SCAN_POINTS
}

/// A load test: `FRAMES` PNG frames of `MARKERS` red dots on a braid stretched by the tester,
/// and the tester's log at 50 Hz. Returns the marker rows the frames hold.
pub fn load_test(dir: &Path, seed: u64, month: usize) -> usize {
    std::fs::create_dir_all(dir).unwrap();
    let mut r = rng(seed, month, 4);
    let mut log = String::from("time_s,displacement_mm,force_N\n");
    for k in 0..=150 {
        let t = k as f64 * 0.02;
        let d = 2.0 * (1.0 - (t / 1.5 - 1.0).abs());
        // Each month's braid is a little stiffer (and its log a file of its own).
        log += &format!(
            "{t:.2},{d:.4},{:.3}\n",
            (40.0 + month as f64) * (d / 2.0).powf(1.5)
        );
    }
    std::fs::write(dir.join("force.csv"), log).unwrap();
    for f in 0..FRAMES {
        let mut img = RgbImage::from_fn(320, 240, |_, _| {
            let g = 120 + r.random_range(0..12) as u8;
            Rgb([g, g, g])
        });
        let stretch = 1.0 + 0.04 * f as f64;
        for m in 0..MARKERS {
            let y = 30.0 + m as f64 * 14.0 * stretch;
            let x = 160.0 + 6.0 * (m as f64 * 0.7).sin();
            imageproc::drawing::draw_filled_circle_mut(
                &mut img,
                (x.round() as i32, y.round() as i32),
                4,
                Rgb([205, 30, 28]),
            );
        }
        img.save(dir.join(format!("frame_{f:03}.png"))).unwrap();
    }
    FRAMES * MARKERS
}
