//! String columns given as a small dictionary and one code per row, written as Parquet
//! dictionary-encoded column chunks directly.
//!
//! Why: the Arrow writer of the parquet crate hashes, compares and copies every string of
//! every row (and takes min/max row by row), even for a dictionary array; for the long
//! `sensor_readings` table that was most of the ingest time (measured: 12-16 ns per row and
//! string column, eight string columns). The codes here are already the dictionary indices,
//! so a column chunk is one dictionary page and one data page of run-length/bit-packed codes
//! (the RLE hybrid of the Parquet format), at about a nanosecond per row.

use parquet::basic::{Compression, Encoding, PageType};
use parquet::column::page::{CompressedPage, Page, PageWriter};
use parquet::column::writer::ColumnCloseResult;
use parquet::data_type::ByteArray;
use parquet::file::metadata::ColumnChunkMetaData;
use parquet::file::page_index::offset_index::{OffsetIndexMetaData, PageLocation};
use parquet::file::statistics::{Statistics, ValueStatistics};
use parquet::file::writer::{SerializedPageWriter, TrackedWrite};
use parquet::schema::types::ColumnDescPtr;

/// The code of a null.
pub const NULL_CODE: u32 = u32::MAX;

/// A string column as a dictionary and codes (indices into `values`, or [`NULL_CODE`]).
#[derive(Debug, Clone, PartialEq)]
pub struct CodedStrings {
    pub values: Vec<String>,
    pub codes: Codes,
}

/// The codes of a column's rows.
#[derive(Debug, Clone, PartialEq)]
pub enum Codes {
    /// One code per row.
    Rows(Vec<u32>),
    /// (code, rows) runs: a constant column is one run.
    Runs(Vec<(u32, usize)>),
}

impl CodedStrings {
    /// `n` rows of one value.
    pub fn constant(value: &str, n: usize) -> Self {
        CodedStrings {
            values: vec![value.to_string()],
            codes: Codes::Runs(vec![(0, n)]),
        }
    }

    pub fn len(&self) -> usize {
        match &self.codes {
            Codes::Rows(c) => c.len(),
            Codes::Runs(r) => r.iter().map(|r| r.1).sum(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn null_count(&self) -> usize {
        match &self.codes {
            Codes::Rows(c) => c.iter().filter(|&&x| x == NULL_CODE).count(),
            Codes::Runs(r) => r.iter().filter(|r| r.0 == NULL_CODE).map(|r| r.1).sum(),
        }
    }

    /// Calls `f(code, rows)` for each run of equal codes.
    fn for_each_run(&self, mut f: impl FnMut(u32, usize)) {
        match &self.codes {
            Codes::Runs(r) => r.iter().filter(|r| r.1 > 0).for_each(|&(c, n)| f(c, n)),
            Codes::Rows(codes) => {
                let mut i = 0;
                while i < codes.len() {
                    let c = codes[i];
                    let mut j = i + 1;
                    while j < codes.len() && codes[j] == c {
                        j += 1;
                    }
                    f(c, j - i);
                    i = j;
                }
            }
        }
    }

    /// The column as an Arrow string array.
    pub fn to_array(&self) -> arrow::array::StringArray {
        let mut b = arrow::array::StringBuilder::new();
        self.for_each_run(|c, n| {
            for _ in 0..n {
                match c {
                    NULL_CODE => b.append_null(),
                    c => b.append_value(&self.values[c as usize]),
                }
            }
        });
        b.finish()
    }
}

/// Appends `value` as an unsigned LEB128 varint.
fn varint(out: &mut Vec<u8>, mut value: u64) {
    while value >= 0x80 {
        out.push((value as u8) | 0x80);
        value >>= 7;
    }
    out.push(value as u8);
}

/// The RLE / bit-packing hybrid of the Parquet format: runs of 16 or more equal values as
/// RLE runs, the rest bit-packed in groups of eight (the last group padded with zeros).
struct Hybrid {
    out: Vec<u8>,
    bit_width: u8,
    pending: Vec<u32>,
    run_value: u32,
    run_len: usize,
}

const MIN_RLE_RUN: usize = 16;

impl Hybrid {
    fn new(bit_width: u8) -> Self {
        Hybrid {
            out: Vec::new(),
            bit_width,
            pending: Vec::new(),
            run_value: 0,
            run_len: 0,
        }
    }

    /// Adds `len` copies of `v`.
    fn put_run(&mut self, v: u32, len: usize) {
        if self.run_len > 0 && v == self.run_value {
            self.run_len += len;
        } else {
            self.end_run();
            self.run_value = v;
            self.run_len = len;
        }
    }

    #[cfg(test)]
    fn put(&mut self, v: u32) {
        self.put_run(v, 1)
    }

    fn end_run(&mut self) {
        let (v, mut len) = (self.run_value, self.run_len);
        self.run_len = 0;
        if len < MIN_RLE_RUN {
            self.pending.extend(std::iter::repeat_n(v, len));
            return;
        }
        // Top the bit-packed values up to whole groups of eight from this run.
        let fill = (8 - self.pending.len() % 8) % 8;
        self.pending.extend(std::iter::repeat_n(v, fill));
        len -= fill;
        self.flush_packed();
        if len > 0 {
            varint(&mut self.out, (len as u64) << 1);
            let bytes = self.bit_width.div_ceil(8) as usize;
            self.out.extend_from_slice(&v.to_le_bytes()[..bytes]);
        }
    }

    /// Writes the pending values bit-packed (LSB first), padded to a multiple of eight.
    fn flush_packed(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let groups = self.pending.len().div_ceil(8);
        self.pending.resize(groups * 8, 0);
        varint(&mut self.out, ((groups as u64) << 1) | 1);
        let width = self.bit_width as u32;
        let (mut acc, mut bits) = (0u64, 0u32);
        for &v in &self.pending {
            acc |= (v as u64) << bits;
            bits += width;
            while bits >= 8 {
                self.out.push(acc as u8);
                acc >>= 8;
                bits -= 8;
            }
        }
        // Eight values of any width end on a byte boundary.
        debug_assert_eq!(bits, 0);
        self.pending.clear();
    }

    fn finish(mut self) -> Vec<u8> {
        self.end_run();
        self.flush_packed();
        self.out
    }
}

/// Bits needed for codes below `n` (at least one: some readers reject width 0).
fn bit_width(n: usize) -> u8 {
    (usize::BITS - n.saturating_sub(1).leading_zeros()).max(1) as u8
}

/// Encodes `col` as one column chunk of column `descr`: the chunk's bytes, starting at
/// offset 0, and what the row group records of it.
pub fn encode(
    descr: &ColumnDescPtr,
    col: &CodedStrings,
) -> parquet::errors::Result<(Vec<u8>, ColumnCloseResult)> {
    let rows = col.len();
    let nullable = descr.max_def_level() > 0;
    let mut defs = Hybrid::new(1);
    let mut codes = Hybrid::new(bit_width(col.values.len()));
    let mut used = vec![false; col.values.len()];
    let mut nulls = 0u64;
    // Whole runs at a time: the columns written this way are mostly long runs.
    col.for_each_run(|c: u32, len: usize| {
        if c == NULL_CODE {
            nulls += len as u64;
            defs.put_run(0, len);
        } else {
            used[c as usize] = true;
            if nullable {
                defs.put_run(1, len);
            }
            codes.put_run(c, len);
        }
    });
    if nulls > 0 && !nullable {
        return Err(parquet::errors::ParquetError::General(format!(
            "column {} is not nullable but has {nulls} nulls",
            descr.name()
        )));
    }
    let mut data = Vec::new();
    if nullable {
        let d = defs.finish();
        data.extend_from_slice(&(d.len() as u32).to_le_bytes());
        data.extend_from_slice(&d);
    }
    data.push(codes.bit_width);
    data.extend_from_slice(&codes.finish());

    let mut dict = Vec::new();
    for v in &col.values {
        dict.extend_from_slice(&(v.len() as u32).to_le_bytes());
        dict.extend_from_slice(v.as_bytes());
    }
    let mut sink = TrackedWrite::new(Vec::new());
    let (dict_spec, data_spec) = {
        let mut pages = SerializedPageWriter::new(&mut sink);
        let dict_len = dict.len();
        let dict_spec = pages.write_page(CompressedPage::new(
            Page::DictionaryPage {
                buf: dict.into(),
                num_values: col.values.len() as u32,
                encoding: Encoding::PLAIN,
                is_sorted: false,
            },
            dict_len,
        ))?;
        let data_len = data.len();
        let data_spec = pages.write_page(CompressedPage::new(
            Page::DataPage {
                buf: data.into(),
                num_values: rows as u32,
                encoding: Encoding::RLE_DICTIONARY,
                def_level_encoding: Encoding::RLE,
                rep_level_encoding: Encoding::RLE,
                statistics: None,
            },
            data_len,
        ))?;
        pages.close()?;
        (dict_spec, data_spec)
    };
    debug_assert_eq!(dict_spec.page_type, PageType::DICTIONARY_PAGE);
    let bytes = sink.into_inner()?;

    // Min and max of the values that occur (byte order, as Parquet compares strings).
    let present = col.values.iter().zip(&used).filter(|(_, u)| **u);
    let min = present.clone().map(|(v, _)| v).min();
    let max = present.map(|(v, _)| v).max();
    let stats = Statistics::ByteArray(ValueStatistics::new(
        min.map(|v| ByteArray::from(v.as_str())),
        max.map(|v| ByteArray::from(v.as_str())),
        None,
        Some(nulls),
        false,
    ));
    let metadata = ColumnChunkMetaData::builder(descr.clone())
        .set_compression(Compression::UNCOMPRESSED)
        .set_encodings(vec![
            Encoding::PLAIN,
            Encoding::RLE,
            Encoding::RLE_DICTIONARY,
        ])
        .set_num_values(rows as i64)
        .set_total_compressed_size(bytes.len() as i64)
        .set_total_uncompressed_size(bytes.len() as i64)
        .set_dictionary_page_offset(Some(dict_spec.offset as i64))
        .set_data_page_offset(data_spec.offset as i64)
        .set_statistics(stats)
        .build()?;
    let close = ColumnCloseResult {
        bytes_written: bytes.len() as u64,
        rows_written: rows as u64,
        metadata,
        bloom_filter: None,
        column_index: None,
        // Writers of this parquet version need every chunk's offset index.
        offset_index: Some(OffsetIndexMetaData {
            page_locations: vec![PageLocation {
                offset: data_spec.offset as i64,
                compressed_page_size: data_spec.bytes_written as i32,
                first_row_index: 0,
            }],
            unencoded_byte_array_data_bytes: None,
        }),
    };
    Ok((bytes, close))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Decodes the hybrid encoding (written from the format's description, independently of
    /// the encoder above).
    fn decode(mut data: &[u8], width: u8, n: usize) -> Vec<u32> {
        let mut out = Vec::new();
        let read_varint = |d: &mut &[u8]| {
            let (mut v, mut shift) = (0u64, 0);
            loop {
                let b = d[0];
                *d = &d[1..];
                v |= ((b & 0x7f) as u64) << shift;
                shift += 7;
                if b < 0x80 {
                    return v;
                }
            }
        };
        while out.len() < n {
            let h = read_varint(&mut data);
            if h & 1 == 0 {
                let bytes = width.div_ceil(8) as usize;
                let mut b = [0u8; 4];
                b[..bytes].copy_from_slice(&data[..bytes]);
                data = &data[bytes..];
                out.extend(std::iter::repeat_n(
                    u32::from_le_bytes(b),
                    (h >> 1) as usize,
                ));
            } else {
                let count = (h >> 1) as usize * 8;
                for i in 0..count {
                    let mut v = 0u32;
                    for bit in 0..width as usize {
                        let pos = i * width as usize + bit;
                        v |= (((data[pos / 8] >> (pos % 8)) & 1) as u32) << bit;
                    }
                    out.push(v);
                }
                data = &data[count * width as usize / 8..];
            }
        }
        out.truncate(n);
        out
    }

    #[test]
    fn hybrid_runs_and_packed_groups_decode_to_the_input() {
        let mut seed = 7u64;
        for width in [1u8, 3, 7, 9, 17] {
            let max = 1u32 << width;
            let mut input = Vec::new();
            for _ in 0..200 {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let v = ((seed >> 33) as u32) % max;
                let len = match (seed >> 20) % 4 {
                    0 => 1,
                    1 => 5,
                    2 => 16,
                    _ => 300,
                };
                input.extend(std::iter::repeat_n(v, len));
            }
            let mut h = Hybrid::new(width);
            input.iter().for_each(|&v| h.put(v));
            let bytes = h.finish();
            assert_eq!(decode(&bytes, width, input.len()), input, "width {width}");
        }
    }

    #[test]
    fn bit_widths() {
        assert_eq!(bit_width(0), 1);
        assert_eq!(bit_width(1), 1);
        assert_eq!(bit_width(2), 1);
        assert_eq!(bit_width(3), 2);
        assert_eq!(bit_width(256), 8);
        assert_eq!(bit_width(257), 9);
    }
}
