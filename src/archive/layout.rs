//! How each table's data files are laid out — encodings, dictionaries, codecs, column types
//! in the file: the archive's storage choices, in one place. Readers hand over rows (or row
//! groups of columns) and never choose them.

use super::datafile::{constant_string_type, FileColumns};
use crate::schema::tables;
use parquet::basic::{Compression, Encoding};

/// `sensor_readings`: one row group per channel and UTC day. Times and counters as deltas;
/// values byte-stream split, raw values plain (split, the file's decimals compressed to
/// twice the size: 6.4 against 2.7 bytes a reading); zstd level 1 for the three, which hold
/// nearly all the bytes (the benchmark log's readings: 11.3 bytes each with LZ4, 6.0 with
/// zstd-1, 5.6 with zstd-3, which took 7 % longer: 5.2 against 4.9 s), LZ4 for the counters.
const SENSOR_READINGS: FileColumns<'static> = FileColumns {
    dictionary: &[],
    encodings: &[
        ("ts_ns", Encoding::DELTA_BINARY_PACKED),
        ("quality", Encoding::DELTA_BINARY_PACKED),
        ("seq", Encoding::DELTA_BINARY_PACKED),
        ("source_line", Encoding::DELTA_BINARY_PACKED),
        ("raw_value", Encoding::PLAIN),
    ],
    types: &[],
    codecs: &[
        ("seq", Compression::LZ4_RAW),
        ("source_line", Compression::LZ4_RAW),
        ("quality", Compression::LZ4_RAW),
        ("date", Compression::LZ4_RAW),
    ],
    // The writer's own codec for the rest: zstd level 1.
    compression: None,
    chunk_statistics_only: false,
};

/// Rows per row group of a compacted `sensor_readings` file (about five days of a garden's
/// four sensors each 30 s): a compaction merges a month, and a night's overlap check reads the
/// days around its log by the row groups' statistics, not the whole month.
const SENSOR_READINGS_COMPACTED_GROUP_ROWS: usize = 64 << 10;

/// Rows per row group of the files a compaction of `table` writes.
pub fn compaction_group_rows(table: &str) -> usize {
    let rows = super::stage::row_group_rows();
    match table {
        tables::SENSOR_READINGS => rows.min(SENSOR_READINGS_COMPACTED_GROUP_ROWS),
        _ => rows,
    }
}

/// `points` columns with few distinct values, worth a Parquet dictionary. (`source_sha256`,
/// one value per file, is written from its value: see `DataFileWriter::set_constant`. Scan
/// index and colours were dictionaries too: 1 % smaller, but the writer hashes every value, 8 %
/// of the merge phase.)
const POINTS_DICTIONARY: [&str; 3] = ["return_number", "return_count", "classification"];

/// `points` coordinates are decimals whose neighbours along the curve differ by a few
/// hundred units: delta-packed they take about a byte each (on the growth pair 0.9 B per
/// coordinate, against 6.2 for byte-split f64 and 1.05 for byte-split integers).
const POINTS_ENCODINGS: [(&str, Encoding); 3] = [
    ("x", Encoding::DELTA_BINARY_PACKED),
    ("y", Encoding::DELTA_BINARY_PACKED),
    ("z", Encoding::DELTA_BINARY_PACKED),
];

/// Where readers that order their own rows (point clouds in curve order) write data files:
/// the archive's table folders, each file laid out as [`file_columns`] says. The files join
/// the commit when the reader hands them over (`Chunk::File`) and its source is accepted.
#[derive(Debug, Clone)]
pub struct FileSink {
    root: std::path::PathBuf,
}

impl FileSink {
    pub(crate) fn new(root: std::path::PathBuf) -> FileSink {
        FileSink { root }
    }

    /// A new data file of `table` in `partition` (partition column, value).
    pub fn create(
        &self,
        table: &crate::schema::TableSchema,
        partition: &[(String, String)],
    ) -> super::Result<super::datafile::DataFileWriter> {
        super::datafile::DataFileWriter::create(
            &self.root.join(&table.name),
            table,
            partition,
            &file_columns(&table.name),
        )
    }
}

/// The layout of `table`'s data files written directly (not through the Delta writer).
pub fn file_columns(table: &str) -> FileColumns<'static> {
    match table {
        tables::SENSOR_READINGS => SENSOR_READINGS,
        // LZ4 for points: zstd-1 took +0.5 s of a 20 M-point ingest for 3 % less space.
        tables::POINTS => FileColumns {
            dictionary: &POINTS_DICTIONARY,
            encodings: &POINTS_ENCODINGS,
            // A group of 16 Ki rows is one page a column: its page index only repeated its
            // statistics (0.1 bytes a point of footer).
            chunk_statistics_only: true,
            types: points_types(),
            compression: Some(Compression::LZ4_RAW),
            ..Default::default()
        },
        // A night's buckets are a few hundred rows: a zstd compressor per column chunk cost
        // more than it saved (the soak's night wrote its file in 1.1 ms, in 0.5 with LZ4),
        // for bytes that do not matter.
        tables::SENSOR_ROLLUPS => FileColumns {
            compression: Some(Compression::LZ4_RAW),
            ..Default::default()
        },
        _ => FileColumns::default(),
    }
}

/// `points.source_sha256` in the file: one value per file, as an 8-bit dictionary; the
/// coordinates as Decimal64, the INT64 they are written as (no conversion from Decimal128
/// in the writer).
fn points_types() -> &'static [(&'static str, arrow::datatypes::DataType)] {
    static TYPES: std::sync::OnceLock<[(&str, arrow::datatypes::DataType); 4]> =
        std::sync::OnceLock::new();
    TYPES.get_or_init(|| {
        let c = crate::schema::metres::file_type;
        [
            ("source_sha256", constant_string_type()),
            ("x", c()),
            ("y", c()),
            ("z", c()),
        ]
    })
}
