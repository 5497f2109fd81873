//! `florarch render tracks`: the frames of a marker sequence with their polylines.

use super::{parse_as_of, runtime, CliError, CliResult, EXIT_OK};
use crate::archive::Archive;
use crate::render::markers as render;
use std::path::Path;

pub fn render_tracks(dir: &Path, sequence: &str, out: &Path, as_of: Option<&str>) -> CliResult {
    if super::one_picture(out) {
        return Err(CliError::Usage(format!(
            "render tracks makes one picture per frame: --out names a folder, not {}",
            out.display()
        )));
    }
    let archive = Archive::open(dir)?;
    let snapshot = archive.snapshot(&parse_as_of(as_of)?)?;
    let written = runtime()?.block_on(render::render_sequence(&snapshot, sequence, out))?;
    println!(
        "{written} frames of sequence {sequence} drawn into {} (archive version {})",
        out.display(),
        snapshot.version()
    );
    Ok(EXIT_OK)
}
