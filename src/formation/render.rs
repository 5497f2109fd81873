//! Pictures of formation experiments: the contact sheet of final grids (Fig. 8 of D3.1) and
//! their boundaries (Fig. 9), one tile per setup.

use crate::models::ca::Grid;
use image::{Rgb, RgbImage};

/// Grey levels from light (state 0) to dark (the highest state).
fn shade(state: u8, states: u8) -> Rgb<u8> {
    let v = 235 - (state as u32 * 200 / (states.max(2) - 1) as u32) as u8;
    Rgb([v, v, v])
}

/// Tiles laid out in rows (one per entry of `rows`), `scale` pixels per cell, a 4-pixel gap.
pub fn sheet(rows: &[Vec<(Grid, u8)>], scale: u32, boundaries: bool) -> RgbImage {
    let gap = 4;
    let tile_w = rows
        .iter()
        .flatten()
        .map(|(g, _)| g.width as u32 * scale)
        .max()
        .unwrap_or(1);
    let tile_h = rows
        .iter()
        .flatten()
        .map(|(g, _)| g.height as u32 * scale)
        .max()
        .unwrap_or(1);
    let cols = rows.iter().map(Vec::len).max().unwrap_or(1) as u32;
    let mut img = RgbImage::from_pixel(
        cols * (tile_w + gap) + gap,
        rows.len() as u32 * (tile_h + gap) + gap,
        Rgb([255, 255, 255]),
    );
    for (r, row) in rows.iter().enumerate() {
        for (c, (g, states)) in row.iter().enumerate() {
            let (ox, oy) = (
                gap + c as u32 * (tile_w + gap),
                gap + r as u32 * (tile_h + gap),
            );
            for y in 0..g.height {
                for x in 0..g.width {
                    let s = g.get(x, y);
                    let edge = boundaries
                        && (s != g.get((x + 1) % g.width, y) || s != g.get(x, (y + 1) % g.height));
                    let colour = match (boundaries, edge) {
                        (false, _) => shade(s, *states),
                        (true, true) => Rgb([20, 20, 20]),
                        (true, false) => Rgb([250, 250, 250]),
                    };
                    for py in 0..scale {
                        for px in 0..scale {
                            img.put_pixel(
                                ox + x as u32 * scale + px,
                                oy + y as u32 * scale + py,
                                colour,
                            );
                        }
                    }
                }
            }
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_and_boundaries() {
        let g = Grid::new(2, 2, vec![0, 1, 0, 1]);
        let img = sheet(&[vec![(g.clone(), 2), (g.clone(), 2)]], 3, false);
        assert_eq!((img.width(), img.height()), (2 * (6 + 4) + 4, 6 + 8));
        assert_eq!(img.get_pixel(4, 4), &Rgb([235, 235, 235]));
        assert_eq!(img.get_pixel(4 + 3, 4), &Rgb([35, 35, 35]));
        let b = sheet(&[vec![(g, 2)]], 1, true);
        assert_eq!(
            b.get_pixel(4, 4),
            &Rgb([20, 20, 20]),
            "state 0 next to 1 is a boundary"
        );
    }
}
