//! A text log's lines, one at a time, with their number and byte offset (the places errors
//! and quarantine rows name), each bounded in length.

use crate::ingest::{IngestError, SourceContext};
use std::fs::File;
use std::io::{BufRead, BufReader};

/// Lines longer than this reject their file (a sensor log's lines are short; a file without
/// line ends is not a log).
pub const MAX_LINE_BYTES: u64 = 1 << 20;

const UTF8_BOM: &[u8] = b"\xEF\xBB\xBF";

/// Reads lines with their 1-based number and byte offset, without holding the file.
pub struct Lines {
    reader: BufReader<File>,
    pub line_no: u64,
    pub offset: u64,
}

impl Lines {
    pub fn open(ctx: &SourceContext) -> Result<Lines, IngestError> {
        let f = File::open(&ctx.path)
            .map_err(|e| IngestError::new(&ctx.path, "open", e.to_string()))?;
        Ok(Lines {
            reader: BufReader::with_capacity(1 << 20, f),
            line_no: 0,
            offset: 0,
        })
    }

    /// (line number, byte offset, text without line ending, ended with a newline)
    pub fn next_line(
        &mut self,
        ctx: &SourceContext,
    ) -> Result<Option<(u64, u64, String, bool)>, IngestError> {
        let mut text = String::new();
        Ok(self
            .read_line(ctx, &mut text)?
            .map(|(no, off, terminated)| (no, off, text, terminated)))
    }

    /// The next line into `text`, without its line ending (the hot path: no allocation):
    /// (line number, byte offset, ended with a newline), or None at the end of the file.
    pub fn read_line(
        &mut self,
        ctx: &SourceContext,
        text: &mut String,
    ) -> Result<Option<(u64, u64, bool)>, IngestError> {
        let mut bytes = std::mem::take(text).into_bytes();
        bytes.clear();
        let place = || format!("line {}, byte {}", self.line_no + 1, self.offset);
        // A line is read up to its limit only: a file without line ends cannot fill memory.
        let n = std::io::Read::take(&mut self.reader, MAX_LINE_BYTES + 1)
            .read_until(b'\n', &mut bytes)
            .map_err(|e| IngestError::new(&ctx.path, place(), e.to_string()))?;
        if n == 0 {
            return Ok(None);
        }
        if n as u64 > MAX_LINE_BYTES {
            return Err(IngestError::new(
                &ctx.path,
                place(),
                format!("a line longer than {MAX_LINE_BYTES} bytes: not a sensor log"),
            ));
        }
        let start = self.offset;
        self.offset += n as u64;
        self.line_no += 1;
        let terminated = bytes.ends_with(b"\n");
        while bytes.last().is_some_and(|b| *b == b'\n' || *b == b'\r') {
            bytes.pop();
        }
        // Spreadsheets save CSV with a UTF-8 byte order mark before the header.
        if self.line_no == 1 && bytes.starts_with(UTF8_BOM) {
            bytes.drain(..UTF8_BOM.len());
        }
        *text = String::from_utf8(bytes)
            .unwrap_or_else(|e| String::from_utf8_lossy(e.as_bytes()).into_owned());
        Ok(Some((self.line_no, start, terminated)))
    }
}
