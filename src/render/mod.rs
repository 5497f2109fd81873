//! Pictures: every PNG florarch draws, from the archive at a pinned version or from a model's
//! result, and the charts' font.
//!
//! - [`markers`]: a marker sequence's frames with their polylines (`render tracks`);
//! - [`growth`]: a site's height map, the change between two timesteps and its timeline
//!   (`growth render`), and [`change`]: M3C2's change map;
//! - [`braid`]: a braid fit's frames and its force–deflection loop (`calibrate braid --render`);
//! - [`formation`]: the contact sheets of formation experiments (`formation render`);
//! - [`vmc`]: a grown structure (`vmc simulate --render`).
//!
//! A picture is drawn whole and saved; nothing here writes to the archive. This room may import
//! `models`, `query` and `archive` (to read a snapshot).

pub mod braid;
pub mod change;
pub mod formation;
pub mod growth;
pub mod markers;
pub mod vmc;

use std::path::{Path, PathBuf};

/// Why a picture cannot be drawn.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(transparent)]
    Query(#[from] crate::query::QueryError),
    #[error("{what}: no rows in the archive (version {version}); run `florarch derive growth --site {site}` first")]
    NoRows {
        what: String,
        site: String,
        version: u64,
    },
    #[error("no markers of sequence '{sequence}' in archive version {version}")]
    NoMarkers { sequence: String, version: u64 },
    /// A picture drawn on cannot be read.
    #[error("{path}: {message}")]
    Frame { path: String, message: String },
    #[error("{}: {message}", path.display())]
    Output { path: PathBuf, message: String },
    #[error("{0}")]
    Read(String),
}

impl RenderError {
    /// `path` cannot be written, for `why`.
    pub fn output(path: &Path, why: impl std::fmt::Display) -> Self {
        RenderError::Output {
            path: path.to_path_buf(),
            message: why.to_string(),
        }
    }
}

/// The font of charts: DejaVu Sans (`$FLORARCH_FONT` for another TTF), registered with
/// plotters as "sans-serif" once.
pub fn register_plot_font() -> Result<(), String> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        let path = std::env::var("FLORARCH_FONT")
            .unwrap_or_else(|_| "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into());
        let font = std::fs::read(&path).map_err(|e| {
            format!("{path}: {e} (the charts' font: apt install fonts-dejavu-core, or set FLORARCH_FONT)")
        })?;
        plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            Box::leak(font.into_boxed_slice()),
        )
        .map_err(|_| format!("{path}: not a font plotters can load"))
    })
    .clone()
}

/// What a chart's drawing returns (plotters' errors borrow the buffer).
pub type ChartResult<'a> = Result<(), Box<dyn std::error::Error + 'a>>;

/// Draws a chart of `size` pixels into an RGB buffer (white, the font registered) with `f`
/// and saves it as the PNG `path`; the error says what failed.
pub fn chart_png(
    path: &Path,
    size: (u32, u32),
    f: impl FnOnce(&mut [u8]) -> ChartResult<'_>,
) -> Result<(), String> {
    register_plot_font()?;
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    f(&mut buf).map_err(|e| e.to_string())?;
    let img = image::RgbImage::from_raw(size.0, size.1, buf)
        .ok_or_else(|| "the chart's buffer has the wrong size".to_string())?;
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| e.to_string())
}

/// Saves `img` as the PNG `path`.
pub fn save_png(img: &image::RgbImage, path: &Path) -> Result<(), image::ImageError> {
    img.save_with_format(path, image::ImageFormat::Png)
}
