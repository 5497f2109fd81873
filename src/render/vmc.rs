//! A picture of a grown structure (like Fig. 13 and 14 of D3.1): the light field in grey
//! (white is light 1), the bars in black, modules as thick lines (the base darker), free
//! extension points as green dots and blocked ones as grey dots, the ground in brown.

use crate::models::vmc::simulate::{Grown, Place};
use crate::models::vmc::Environment;
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_circle_mut, draw_filled_rect_mut, draw_line_segment_mut};
use imageproc::rect::Rect;

/// Pixels per module length.
const SCALE: f64 = 40.0;

/// Draws `grown` in `env`.
pub fn structure(grown: &Grown, env: Environment) -> RgbImage {
    let points = grown.robot.modules.iter().flat_map(|m| [m.p, m.q]);
    let (mut x0, mut x1, mut y1) = (-3.0f64, 3.0f64, 4.0f64);
    for [x, y] in points {
        x0 = x0.min(x - 1.0);
        x1 = x1.max(x + 1.0);
        y1 = y1.max(y + 1.0);
    }
    for bar in env.obstacles() {
        x0 = x0.min(bar.x0 - 0.5);
        x1 = x1.max(bar.x1 + 0.5);
        y1 = y1.max(bar.y + 1.0);
    }
    let (w, h) = (((x1 - x0) * SCALE) as u32, ((y1 + 0.5) * SCALE) as u32);
    let px = |[x, y]: [f64; 2]| (((x - x0) * SCALE) as f32, ((y1 - y) * SCALE) as f32);
    let mut img = RgbImage::new(w, h);
    for (i, j, p) in img.enumerate_pixels_mut() {
        let (x, y) = (x0 + i as f64 / SCALE, y1 - j as f64 / SCALE);
        let v = (80.0 + 175.0 * env.light(x, y)) as u8;
        *p = Rgb([v, v, v]);
    }
    let ground = px([x0, 0.0]).1 as i32;
    draw_filled_rect_mut(
        &mut img,
        Rect::at(0, ground).of_size(w, (h as i32 - ground).max(1) as u32),
        Rgb([120, 90, 60]),
    );
    for bar in env.obstacles() {
        thick(
            &mut img,
            px([bar.x0, bar.y]),
            px([bar.x1, bar.y]),
            3,
            Rgb([0, 0, 0]),
        );
    }
    for (k, m) in grown.robot.modules.iter().enumerate() {
        let colour = if k == 0 {
            Rgb([30, 30, 120])
        } else {
            Rgb([60, 90, 200])
        };
        thick(&mut img, px(m.p), px(m.q), 3, colour);
        let (x, y) = px(m.q);
        draw_filled_circle_mut(&mut img, (x as i32, y as i32), 4, Rgb([20, 20, 60]));
    }
    for i in grown.controller.leaves() {
        if let Place::Slot(m, s) = grown.place[i] {
            let (x, y) = px(grown.robot.slot_point(m, s));
            let colour = if grown.controller.blocked[i] {
                Rgb([150, 150, 150])
            } else {
                Rgb([30, 180, 60])
            };
            draw_filled_circle_mut(&mut img, (x as i32, y as i32), 4, colour);
        }
    }
    img
}

fn thick(img: &mut RgbImage, a: (f32, f32), b: (f32, f32), half: i32, colour: Rgb<u8>) {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = dx.hypot(dy).max(1e-6);
    let (nx, ny) = (-dy / len, dx / len);
    for k in -half..=half {
        let o = k as f32 * 0.7;
        draw_line_segment_mut(
            img,
            (a.0 + nx * o, a.1 + ny * o),
            (b.0 + nx * o, b.1 + ny * o),
            colour,
        );
    }
}
