//! Pictures of formation experiments: the contact sheet of final grids (Fig. 8 of D3.1) and
//! their boundaries (Fig. 9), one tile per setup.

use super::RenderError;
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

/// A 3x5 pixel font of the label characters (rows top to bottom, 3 bits each, high bit left).
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b111, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        'r' => [0b000, 0b110, 0b101, 0b100, 0b100],
        's' => [0b000, 0b111, 0b110, 0b011, 0b111],
        '=' => [0b000, 0b111, 0b000, 0b111, 0b000],
        ' ' => [0; 5],
        _ => return None,
    })
}

/// Pixels per font pixel of the labels.
const LABEL_SCALE: u32 = 2;

/// Draws `text` with its top left corner at (x, y); characters without a glyph are skipped.
fn draw_label(img: &mut RgbImage, x: u32, y: u32, text: &str) {
    let mut cx = x;
    for c in text.chars() {
        let Some(rows) = glyph(c) else { continue };
        for (ry, bits) in rows.iter().enumerate() {
            for rx in 0..3 {
                if bits & (0b100 >> rx) == 0 {
                    continue;
                }
                for dy in 0..LABEL_SCALE {
                    for dx in 0..LABEL_SCALE {
                        let (px, py) =
                            (cx + rx * LABEL_SCALE + dx, y + ry as u32 * LABEL_SCALE + dy);
                        if px < img.width() && py < img.height() {
                            img.put_pixel(px, py, Rgb([0, 0, 0]));
                        }
                    }
                }
            }
        }
        cx += 4 * LABEL_SCALE;
    }
}

/// `sheet` with its labels: each row's number of states on the left (`s=3`), each column's
/// radius on top (`r=2`), as in Fig. 8 of D3.1.
pub fn labelled(sheet: &RgbImage, states: &[u8], radii: &[u32]) -> RgbImage {
    let gap = 4;
    let (left, top) = (4 * 4 * LABEL_SCALE + gap, 5 * LABEL_SCALE + 2 * gap);
    let mut img = RgbImage::from_pixel(
        sheet.width() + left,
        sheet.height() + top,
        Rgb([255, 255, 255]),
    );
    image::imageops::replace(&mut img, sheet, left as i64, top as i64);
    let rows = states.len().max(1) as u32;
    let cols = radii.len().max(1) as u32;
    let tile_h = (sheet.height() - gap) / rows;
    let tile_w = (sheet.width() - gap) / cols;
    for (i, s) in states.iter().enumerate() {
        let y = top + gap + i as u32 * tile_h + tile_h / 2 - 5 * LABEL_SCALE / 2;
        draw_label(&mut img, gap, y, &format!("s={s}"));
    }
    for (j, r) in radii.iter().enumerate() {
        let x = left + gap + j as u32 * tile_w + tile_w / 2 - 6 * LABEL_SCALE;
        draw_label(&mut img, x, gap, &format!("r={r}"));
    }
    img
}

/// The pictures `render ca` makes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Picture {
    /// Final grids (Fig. 8).
    ContactSheet,
    /// Their boundaries (Fig. 9).
    Boundaries,
}

impl Picture {
    /// The file name of the picture when several go into a folder.
    pub fn file_name(self) -> &'static str {
        match self {
            Picture::ContactSheet => "ca_contact_sheet.png",
            Picture::Boundaries => "ca_boundaries.png",
        }
    }
}

/// Where `render` writes: one file, or a folder for several pictures.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    File(std::path::PathBuf, Picture),
    Folder(std::path::PathBuf),
}

/// Draws the first run of every setup of `e` (as `simulate` runs it with the same seed),
/// labelled, into `out`: the paths written.
pub fn render_ca(
    e: &crate::formation::Experiment,
    scale: u32,
    out: &Output,
) -> Result<Vec<std::path::PathBuf>, crate::formation::FormationError> {
    e.check()?;
    let grids = e.final_grids();
    let rows: Vec<Vec<(Grid, u8)>> = e
        .states
        .iter()
        .map(|&s| {
            grids
                .iter()
                .filter(|(r, _)| r.states == s)
                .map(|(r, g)| (g.clone(), r.states))
                .collect()
        })
        .collect();
    let wanted: Vec<(std::path::PathBuf, Picture)> = match out {
        Output::File(p, picture) => vec![(p.clone(), *picture)],
        Output::Folder(dir) => {
            std::fs::create_dir_all(dir).map_err(|err| RenderError::output(dir, err))?;
            [Picture::ContactSheet, Picture::Boundaries]
                .into_iter()
                .map(|p| (dir.join(p.file_name()), p))
                .collect()
        }
    };
    let mut written = Vec::new();
    for (path, picture) in wanted {
        let plain = sheet(&rows, scale, picture == Picture::Boundaries);
        labelled(&plain, &e.states, &e.radii)
            .save(&path)
            .map_err(|err| RenderError::output(&path, err))?;
        written.push(path);
    }
    Ok(written)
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

    #[test]
    fn labels_name_each_row_and_column() {
        let g = Grid::new(4, 4, vec![0; 16]);
        let plain = sheet(
            &[
                vec![(g.clone(), 2), (g.clone(), 2)],
                vec![(g.clone(), 3), (g, 3)],
            ],
            4,
            false,
        );
        let img = labelled(&plain, &[2, 3], &[1, 2]);
        let dark = |x0: u32, y0: u32, x1: u32, y1: u32| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y)[0] == 0)
                .count()
        };
        let (left, top) = (img.width() - plain.width(), img.height() - plain.height());
        // Text in the left margin beside each row and in the top margin above each column,
        // and none over the tiles.
        let tile = (plain.height() - 4) / 2;
        assert!(dark(0, top, left, top + tile) > 10);
        assert!(dark(0, top + tile, left, img.height()) > 10);
        assert!(dark(left, 0, left + plain.width() / 2, top) > 10);
        assert!(dark(left + plain.width() / 2, 0, img.width(), top) > 10);
        assert_eq!(dark(left, top, img.width(), img.height()), 0);
        // Different numbers draw differently.
        assert_ne!(glyph('2'), glyph('3'));
    }
}
