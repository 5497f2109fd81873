//! Rasters of states for the formation models: a text grid (one row per line, integers
//! separated by spaces or commas, as numpy's savetxt writes) or a greyscale PNG (levels
//! quantised to the states). An occupancy raster from the growth metrics is one of them.

use crate::ca::Grid;
use std::path::Path;

/// A raster that cannot be read: the file, and what is wrong where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct RasterError {
    pub path: std::path::PathBuf,
    /// The message, naming the file and the line.
    pub message: String,
}

/// Reads a raster with `states` states; errors name the file and the line or pixel.
pub fn read(path: &Path, states: u8) -> Result<Grid, RasterError> {
    read_text_or_png(path, states).map_err(|message| RasterError {
        path: path.to_path_buf(),
        message,
    })
}

fn read_text_or_png(path: &Path, states: u8) -> Result<Grid, String> {
    let shown = path.display();
    if states < 2 {
        return Err(format!("{shown}: a raster needs 2 or more states"));
    }
    let is_png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if is_png {
        let img = image::open(path)
            .map_err(|e| format!("{shown}: not a readable PNG: {e}"))?
            .to_luma8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        if w == 0 || h == 0 {
            return Err(format!("{shown}: no cells"));
        }
        let top = (states - 1) as f64;
        let cells = img
            .pixels()
            .map(|p| (p.0[0] as f64 / 255.0 * top).round() as u8)
            .collect();
        return Ok(Grid::new(w, h, cells));
    }
    let text = std::fs::read_to_string(path).map_err(|e| format!("{shown}: {e}"))?;
    let mut rows: Vec<Vec<u8>> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() || line.starts_with('#') {
            continue;
        }
        let row: Result<Vec<u8>, String> = line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|t| !t.is_empty())
            .map(|t| match t.parse::<f64>() {
                Ok(v) if v >= 0.0 && v.fract() == 0.0 && v < states as f64 => Ok(v as u8),
                _ => Err(format!(
                    "{shown}: line {}: '{t}' is not a state 0..{}",
                    i + 1,
                    states - 1
                )),
            })
            .collect();
        let row = row?;
        if let Some(first) = rows.first() {
            if row.len() != first.len() {
                return Err(format!(
                    "{shown}: line {}: {} cells, the first row has {}",
                    i + 1,
                    row.len(),
                    first.len()
                ));
            }
        }
        rows.push(row);
    }
    if rows.is_empty() || rows[0].is_empty() {
        return Err(format!("{shown}: no cells"));
    }
    let (w, h) = (rows[0].len(), rows.len());
    Ok(Grid::new(w, h, rows.concat()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_and_png_rasters() {
        let d = tempfile::tempdir().unwrap();
        let t = d.path().join("g.txt");
        std::fs::write(&t, "0 1 1\n1,0,0\n").unwrap();
        let g = read(&t, 2).unwrap();
        assert_eq!(
            (g.width, g.height, g.cells.clone()),
            (3, 2, vec![0, 1, 1, 1, 0, 0])
        );
        std::fs::write(&t, "0 1\n1 2\n").unwrap();
        let e = read(&t, 2).unwrap_err().message;
        assert!(e.contains("line 2") && e.contains("'2'"), "{e}");
        std::fs::write(&t, "0 1\n1\n").unwrap();
        assert!(read(&t, 2)
            .unwrap_err()
            .message
            .contains("the first row has 2"));
        let p = d.path().join("g.png");
        let img = image::GrayImage::from_raw(2, 1, vec![0, 255]).unwrap();
        img.save(&p).unwrap();
        assert_eq!(read(&p, 2).unwrap().cells, vec![0, 1]);
        std::fs::write(&p, b"not a png").unwrap();
        assert!(read(&p, 2)
            .unwrap_err()
            .message
            .contains("not a readable PNG"));
    }
}
