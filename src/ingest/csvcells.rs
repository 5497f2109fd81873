//! One CSV line split into cells, quotes and all: a quoted cell may hold commas and doubled
//! quotes (RFC 4180, as spreadsheets and pandas write them). Lines without a quote keep the
//! callers' fast split; a line with one goes through csv-core.

/// The lines of a small CSV file (a force log, frame times), read as a stream: (line
/// number from 1, text), an unreadable line an error naming it.
pub fn lines(
    path: &std::path::Path,
) -> Result<
    impl Iterator<Item = Result<(usize, String), super::IngestError>> + '_,
    super::IngestError,
> {
    use std::io::BufRead;
    let file = std::fs::File::open(path)
        .map_err(|e| super::IngestError::new(path, "file", e.to_string()))?;
    Ok(std::io::BufReader::new(file)
        .lines()
        .enumerate()
        .map(move |(i, line)| {
            // A UTF-8 byte order mark (spreadsheets write one) is not part of the header.
            let line = line.map(|l| match l.strip_prefix('\u{feff}') {
                Some(rest) if i == 0 => rest.to_string(),
                _ => l,
            });
            line.map(|l| (i + 1, l)).map_err(|e| {
                super::IngestError::new(path, format!("line {}", i + 1), e.to_string())
            })
        }))
}

/// The cells of `line`, unquoted and trimmed.
pub fn cells(line: &str) -> Vec<String> {
    if !line.contains('"') {
        return line.split(',').map(|c| c.trim().to_string()).collect();
    }
    let (mut text, mut ranges) = (String::new(), Vec::new());
    split_quoted(line, &mut text, &mut ranges);
    ranges
        .iter()
        .map(|&(a, b)| text[a..b].to_string())
        .collect()
}

/// Cell `i` of `line`, unquoted and trimmed (without copying when the line has no quote).
pub fn cell(line: &str, i: usize) -> Option<std::borrow::Cow<'_, str>> {
    if !line.contains('"') {
        return line.split(',').nth(i).map(|c| c.trim().into());
    }
    cells(line).into_iter().nth(i).map(Into::into)
}

/// Splits a line that holds quotes: the unquoted, trimmed cells one after another in `text`,
/// and each cell's byte range in it in `ranges`.
pub fn split_quoted(line: &str, text: &mut String, ranges: &mut Vec<(usize, usize)>) {
    text.clear();
    ranges.clear();
    let mut reader = csv_core::Reader::new();
    let mut input = line.as_bytes();
    let mut out = vec![0u8; line.len() + 1];
    let mut field: Vec<u8> = Vec::new();
    loop {
        // An empty input tells the reader the line has ended.
        let (result, read, written) = reader.read_field(input, &mut out);
        input = &input[read..];
        field.extend_from_slice(&out[..written]);
        match result {
            csv_core::ReadFieldResult::InputEmpty | csv_core::ReadFieldResult::OutputFull => {}
            csv_core::ReadFieldResult::Field { record_end } => {
                // The reader only removes ASCII quotes from the valid UTF-8 it was given.
                let cell = String::from_utf8_lossy(&field);
                let cell = cell.trim();
                ranges.push((text.len(), text.len() + cell.len()));
                text.push_str(cell);
                field.clear();
                if record_end {
                    return;
                }
            }
            csv_core::ReadFieldResult::End => return,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoted_cells_keep_their_commas_and_quotes() {
        assert_eq!(cells("a, b ,c"), ["a", "b", "c"]);
        assert_eq!(
            cells(r#""Time","Sensor, left","say ""hi""",,x"#),
            ["Time", "Sensor, left", "say \"hi\"", "", "x"]
        );
        assert_eq!(cells(r#"1,"""#), ["1", ""]);
        assert_eq!(cells(""), [""]);
        assert_eq!(cell(r#""a,b", c"#, 1).as_deref(), Some("c"));
        assert_eq!(cell("a, b", 1).as_deref(), Some("b"));
    }

    #[test]
    fn lines_drop_a_byte_order_mark_before_the_header_only() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("force.csv");
        std::fs::write(&path, "\u{feff}time_s,force_n\r\n0.5,1.25\r\n\u{feff}x\n").unwrap();
        let got: Vec<(usize, String)> = lines(&path).unwrap().map(Result::unwrap).collect();
        assert_eq!(got[0], (1, "time_s,force_n".to_string()));
        assert_eq!(got[1], (2, "0.5,1.25".to_string()));
        assert_eq!(got[2], (3, "\u{feff}x".to_string()));
    }
}
