//! Data files written straight into a table's folder, where the archive chooses the row groups
//! (points end them on curve cells, sensor readings per day) and needs more speed than the
//! Delta writer gives: columns of a row group are encoded in parallel, a constant column is
//! written from a one-value dictionary, and the file's sha256 is computed while it is written.
//! The file joins a commit like any other through the transaction's stage.

use super::coded::{self, CodedStrings};
pub use super::column_group::{ColumnGroup, GroupColumn, LateString, SourceSha};
use super::stage::writer_properties_builder;
use super::{ArchiveError, Result};
use crate::schema::TableSchema;
use arrow::array::{ArrayRef, RecordBatch};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::arrow_writer::{
    compute_leaves, ArrowColumnChunk, ArrowColumnWriter, ArrowRowGroupWriterFactory,
};
use parquet::arrow::ArrowSchemaConverter;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// How a data file's columns are encoded: by default plain (floats byte-stream split), zstd.
#[derive(Debug, Default, Clone, Copy)]
pub struct FileColumns<'a> {
    /// Columns worth a dictionary (few distinct values).
    pub dictionary: &'a [&'a str],
    /// Columns with an encoding of their own (e.g. DELTA_BINARY_PACKED for times and counters).
    pub encodings: &'a [(&'a str, parquet::basic::Encoding)],
    /// Columns whose Arrow type in the file differs from the table's (e.g. a dictionary type).
    pub types: &'a [(&'a str, DataType)],
    /// Columns with a codec of their own (e.g. LZ4 for the small counters of a file whose
    /// values take zstd: it is cheaper per column chunk).
    pub codecs: &'a [(&'a str, parquet::basic::Compression)],
    /// The codec of the other columns, if not zstd level 1.
    pub compression: Option<parquet::basic::Compression>,
    /// Statistics per column chunk only, no page index (for row groups of about one page
    /// each, where the page index repeats the chunk's statistics).
    pub chunk_statistics_only: bool,
}

/// A column chunk encoded by one of the writer's threads.
enum Encoded {
    Arrow(ArrowColumnChunk),
    Raw(Vec<u8>, parquet::column::writer::ColumnCloseResult),
}

/// A finished data file: what the commit records.
#[derive(Debug, Clone)]
pub struct WrittenFile {
    /// Path relative to the table folder (`site=a/timestep=1/part-....parquet`).
    pub path: String,
    pub partition_values: Vec<(String, String)>,
    pub bytes: u64,
    pub rows: u64,
    pub sha256: String,
    /// Delta statistics (numRecords, minValues, maxValues, nullCount) as JSON.
    pub stats_json: String,
}

impl WrittenFile {
    /// The file's add action; `data_change` false for a compaction's (the same rows in fewer
    /// files).
    pub fn into_add(self, data_change: bool) -> deltalake::kernel::Add {
        deltalake::kernel::Add {
            path: self.path,
            partition_values: self
                .partition_values
                .into_iter()
                .map(|(k, v)| (k, Some(v)))
                .collect(),
            size: self.bytes as i64,
            modification_time: crate::util::now_ns() / 1_000_000,
            data_change,
            stats: Some(self.stats_json),
            tags: None,
            deletion_vector: None,
            base_row_id: None,
            default_row_commit_version: None,
            clustering_provider: None,
        }
    }
}

/// Counts and hashes what goes through it.
struct HashingFile {
    file: std::io::BufWriter<std::fs::File>,
    hasher: Sha256,
    bytes: u64,
}

impl Write for HashingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

/// Writes one Parquet data file of a table, one row group per [`DataFileWriter::append`].
pub struct DataFileWriter {
    table: String,
    path: PathBuf,
    relative: String,
    partition_values: Vec<(String, String)>,
    /// The file's columns: the table's, without the partition columns.
    schema: SchemaRef,
    writer: Option<SerializedFileWriter<HashingFile>>,
    factory: ArrowRowGroupWriterFactory,
    row_groups: usize,
    rows: u64,
    group: Option<Group>,
    layout: FileLayout,
    /// Columns with one value on every row (see [`Self::set_constant`]).
    constants: Vec<(usize, String)>,
}

/// A row group being encoded: a channel to each encoding thread.
struct Group {
    senders: Vec<std::sync::mpsc::SyncSender<RecordBatch>>,
    handles:
        Vec<std::thread::JoinHandle<std::result::Result<Vec<(usize, ArrowColumnChunk)>, String>>>,
    rows: u64,
}

/// The columns of a table's data files and how they are encoded.
#[derive(Clone)]
pub struct FileLayout {
    table: String,
    schema: SchemaRef,
    props: Arc<WriterProperties>,
    descr: Arc<parquet::schema::types::SchemaDescriptor>,
    /// The columns the Delta statistics of a file bound (all when `None`).
    stats_columns: Option<Arc<[String]>>,
    /// Column writers for encoding groups away from any file.
    factory: Arc<ArrowRowGroupWriterFactory>,
}

/// A row group encoded (all but its late columns), waiting to be appended to a file.
pub struct EncodedGroup {
    pub partition_values: Vec<(String, String)>,
    rows: usize,
    chunks: Vec<Option<Encoded>>,
    late: Vec<(usize, LateString, usize)>,
}

impl EncodedGroup {
    /// True when every late value is known (asks without waiting).
    pub fn ready(&self) -> bool {
        self.late.iter().all(|(_, v, _)| v(false).is_some())
    }

    /// Bytes held (an estimate: the rows times the encoded width of a reading).
    pub fn bytes(&self) -> usize {
        self.rows * 16
    }
}

impl FileLayout {
    pub fn new(schema: &TableSchema, columns: &FileColumns<'_>) -> Result<Self> {
        let table = schema.name.clone();
        let full = schema.arrow_schema();
        let fields: Vec<Field> = full
            .fields()
            .iter()
            .filter(|f| !schema.partition_by.contains(f.name()))
            .map(
                |f| match columns.types.iter().find(|(n, _)| n == f.name()) {
                    Some((_, t)) => f.as_ref().clone().with_data_type(t.clone()),
                    None => f.as_ref().clone(),
                },
            )
            .collect();
        let file_schema = Arc::new(Schema::new(fields));
        let mut props = writer_properties_builder()
            .set_dictionary_enabled(false)
            .set_compression(
                columns
                    .compression
                    .unwrap_or(parquet::basic::Compression::ZSTD(
                        parquet::basic::ZstdLevel::try_new(1).expect("level 1 is valid"),
                    )),
            );
        if columns.chunk_statistics_only {
            props =
                props.set_statistics_enabled(parquet::file::properties::EnabledStatistics::Chunk);
        }
        for f in file_schema.fields() {
            let c = parquet::schema::types::ColumnPath::from(f.name().as_str());
            if let Some((_, codec)) = columns.codecs.iter().find(|(n, _)| n == f.name()) {
                props = props.set_column_compression(c.clone(), *codec);
            }
            if let Some((_, e)) = columns.encodings.iter().find(|(n, _)| n == f.name()) {
                props = props.set_column_encoding(c, *e);
            } else if columns.dictionary.contains(&f.name().as_str()) {
                props = props.set_column_dictionary_enabled(c, true);
            } else if matches!(f.data_type(), DataType::Float64 | DataType::Float32) {
                // Floats compress far better with their bytes split into streams.
                props = props.set_column_encoding(c, parquet::basic::Encoding::BYTE_STREAM_SPLIT);
            }
        }
        let props: Arc<WriterProperties> = Arc::new(props.build());
        let descr = ArrowSchemaConverter::new()
            .with_coerce_types(props.coerce_types())
            .convert(&file_schema)
            .map_err(|e| write_error(&table, e))?;
        // The factory only borrows the schema and properties of a writer; one over a sink
        // serves every group.
        let sink =
            SerializedFileWriter::new(std::io::sink(), descr.root_schema_ptr(), props.clone())
                .map_err(|e| write_error(&table, e))?;
        let factory = Arc::new(ArrowRowGroupWriterFactory::new(&sink, file_schema.clone()));
        Ok(FileLayout {
            table,
            schema: file_schema,
            props,
            descr: Arc::new(descr),
            stats_columns: schema.stats_columns.as_deref().map(Arc::from),
            factory,
        })
    }

    fn err(&self, e: impl std::fmt::Display) -> ArchiveError {
        write_error(&self.table, e)
    }

    /// Encodes a whole row group (not its late columns) on up to `threads` threads.
    pub fn encode(&self, group: ColumnGroup, threads: usize) -> Result<EncodedGroup> {
        if group.columns.len() != self.schema.fields().len() {
            return Err(self.err(format!(
                "a group of {} columns for a file of {}",
                group.columns.len(),
                self.schema.fields().len()
            )));
        }
        for (c, f) in group.columns.iter().zip(self.schema.fields()) {
            let (ty, len, nulls) = match c {
                GroupColumn::Array(a) => (a.data_type().clone(), a.len(), a.null_count()),
                GroupColumn::Coded(c) => (DataType::Utf8, c.len(), c.null_count()),
                GroupColumn::Late { rows, .. } => (DataType::Utf8, *rows, 0),
                GroupColumn::Source { .. } => {
                    return Err(
                        self.err(format!("column {}: the source was not filled in", f.name()))
                    )
                }
            };
            if &ty != f.data_type() || len != group.rows || (nulls > 0 && !f.is_nullable()) {
                return Err(self.err(format!(
                    "column {}: {len} values of {ty} ({nulls} null) for {} rows of {}{}",
                    f.name(),
                    group.rows,
                    f.data_type(),
                    if f.is_nullable() { "" } else { ", not null" }
                )));
            }
        }
        let writers: Vec<std::sync::Mutex<Option<ArrowColumnWriter>>> = self
            .factory
            .create_column_writers(0)
            .map_err(|e| self.err(e))?
            .into_iter()
            .map(|w| std::sync::Mutex::new(Some(w)))
            .collect();
        let encode = |i: usize| -> std::result::Result<Option<Encoded>, String> {
            let w = writers[i].lock().map_err(|e| e.to_string())?.take();
            match &group.columns[i] {
                GroupColumn::Coded(c) => coded::encode(&self.descr.column(i), c)
                    .map(|(b, close)| Some(Encoded::Raw(b, close)))
                    .map_err(|e| e.to_string()),
                GroupColumn::Late { .. } | GroupColumn::Source { .. } => Ok(None),
                GroupColumn::Array(a) => {
                    let mut w = w.ok_or("a column encoded twice")?;
                    for leaf in
                        compute_leaves(self.schema.field(i), a).map_err(|e| e.to_string())?
                    {
                        w.write(&leaf).map_err(|e| e.to_string())?;
                    }
                    w.close()
                        .map(|c| Some(Encoded::Arrow(c)))
                        .map_err(|e| e.to_string())
                }
            }
        };
        let n = group.columns.len();
        let mut chunks: Vec<Option<Encoded>> = (0..n).map(|_| None).collect();
        if group.rows > 0 {
            let results = crate::util::parallel(n, threads, encode);
            for (i, r) in results.into_iter().enumerate() {
                chunks[i] = r.map_err(|e| self.err(e))?;
            }
        }
        let late = group
            .columns
            .iter()
            .enumerate()
            .filter_map(|(i, c)| match c {
                GroupColumn::Late { value, rows } => Some((i, value.clone(), *rows)),
                _ => None,
            })
            .collect();
        Ok(EncodedGroup {
            partition_values: group.partition_values,
            rows: group.rows,
            chunks,
            late,
        })
    }
}

impl DataFileWriter {
    /// A new file under `table_dir` in the partition `partition_values` (in the table's
    /// partition order; values must be plain names), its columns encoded as `columns` says.
    pub fn create(
        table_dir: &Path,
        schema: &TableSchema,
        partition_values: &[(String, String)],
        columns: &FileColumns<'_>,
    ) -> Result<Self> {
        Self::create_with(
            table_dir,
            &FileLayout::new(schema, columns)?,
            partition_values,
        )
    }

    /// A new file of `layout` under `table_dir` in the partition `partition_values`.
    pub fn create_with(
        table_dir: &Path,
        layout: &FileLayout,
        partition_values: &[(String, String)],
    ) -> Result<Self> {
        let table = layout.table.clone();
        let file_schema = layout.schema.clone();
        let mut dir = PathBuf::new();
        for (k, v) in partition_values {
            dir.push(format!("{k}={v}"));
        }
        let name = format!("part-{}-c000.zstd.parquet", uuid::Uuid::new_v4());
        let relative = dir.join(&name).to_string_lossy().replace('\\', "/");
        let path = table_dir.join(&relative);
        let io = |e: std::io::Error| ArchiveError::io(&path, e);
        std::fs::create_dir_all(path.parent().expect("a file has a parent")).map_err(io)?;
        let file = std::fs::File::create(&path).map_err(io)?;
        let parquet_err = |e: parquet::errors::ParquetError| {
            write_error(&table, format!("{}: {e}", path.display()))
        };
        let props = layout.props.clone();
        let descr = &layout.descr;
        let writer = SerializedFileWriter::new(
            HashingFile {
                file: std::io::BufWriter::with_capacity(1 << 20, file),
                hasher: Sha256::new(),
                bytes: 0,
            },
            descr.root_schema_ptr(),
            props,
        )
        .map_err(parquet_err)?;
        let factory = ArrowRowGroupWriterFactory::new(&writer, file_schema.clone());
        Ok(DataFileWriter {
            table,
            path,
            relative,
            partition_values: partition_values.to_vec(),
            schema: file_schema,
            writer: Some(writer),
            factory,
            row_groups: 0,
            rows: 0,
            group: None,
            layout: layout.clone(),
            constants: vec![],
        })
    }

    /// The file's columns (what a group given to [`Self::append`] must have).
    pub fn schema(&self) -> &SchemaRef {
        &self.schema
    }

    fn err(&self, e: impl std::fmt::Display) -> ArchiveError {
        write_error(&self.table, format!("{}: {e}", self.path.display()))
    }

    /// Declares that `column` holds `value` on every row of the groups begun later: it is
    /// written from the value when a group ends (no per-row work), and its values in the
    /// batches given to [`Self::write`] are not read.
    pub fn set_constant(&mut self, column: &str, value: &str) -> Result<()> {
        let i = self
            .schema
            .index_of(column)
            .map_err(|_| self.err(format!("no column {column}")))?;
        self.constants.retain(|(c, _)| *c != i);
        self.constants.push((i, value.to_string()));
        Ok(())
    }

    /// Starts a row group whose columns are encoded on up to `threads` threads, fed by
    /// [`Self::write`] as rows arrive (so a group is never held whole in memory).
    pub fn begin_group(&mut self, threads: usize) -> Result<()> {
        let constants = &self.constants;
        let writers: Vec<(usize, ArrowColumnWriter)> = self
            .factory
            .create_column_writers(self.row_groups)
            .map_err(|e| self.err(e))?
            .into_iter()
            .enumerate()
            .filter(|(i, _)| !constants.iter().any(|(c, _)| c == i))
            .collect();
        let threads = threads.clamp(1, writers.len().max(1));
        let mut shares: Vec<Vec<(usize, ArrowColumnWriter)>> =
            (0..threads).map(|_| vec![]).collect();
        // Deal the columns out round-robin; each thread encodes its columns of every batch.
        for (n, (i, w)) in writers.into_iter().enumerate() {
            shares[n % threads].push((i, w));
        }
        let mut group = Group {
            senders: vec![],
            handles: vec![],
            rows: 0,
        };
        for share in shares {
            let (tx, rx) = std::sync::mpsc::sync_channel::<RecordBatch>(2);
            let schema = self.schema.clone();
            group.senders.push(tx);
            group.handles.push(std::thread::spawn(move || {
                let mut share = share;
                for batch in rx {
                    for (i, w) in &mut share {
                        let field = schema.field(*i);
                        for leaf in
                            compute_leaves(field, batch.column(*i)).map_err(|e| e.to_string())?
                        {
                            w.write(&leaf).map_err(|e| e.to_string())?;
                        }
                    }
                }
                share
                    .into_iter()
                    .map(|(i, w)| w.close().map(|c| (i, c)).map_err(|e| e.to_string()))
                    .collect()
            }));
        }
        self.group = Some(group);
        Ok(())
    }

    /// Adds rows (with the file's columns) to the open row group.
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        let group = self.group.as_mut().expect("write needs begin_group");
        group.rows += batch.num_rows() as u64;
        for tx in &group.senders {
            if tx.send(batch.clone()).is_err() {
                // The encoder stopped on an error: end_group reports it.
                break;
            }
        }
        Ok(())
    }

    /// Ends the open row group: waits for its columns and appends them to the file.
    pub fn end_group(&mut self) -> Result<()> {
        let Group {
            senders,
            handles,
            rows,
        } = self.group.take().expect("end_group needs begin_group");
        drop(senders);
        let mut chunks = Vec::new();
        let mut failed = None;
        for h in handles {
            match h.join() {
                Ok(Ok(c)) => chunks.extend(c),
                Ok(Err(e)) => failed = Some(e),
                Err(_) => failed = Some("an encoding thread panicked".into()),
            }
        }
        if let Some(e) = failed {
            return Err(self.err(e));
        }
        if rows == 0 {
            return Ok(());
        }
        let mut encoded: Vec<Option<Encoded>> =
            (0..self.schema.fields().len()).map(|_| None).collect();
        for (i, chunk) in chunks {
            encoded[i] = Some(Encoded::Arrow(chunk));
        }
        let late = self
            .constants
            .iter()
            .map(|(i, v)| {
                let v = v.clone();
                let value: LateString = Arc::new(move |_| Some(Ok(v.clone())));
                (*i, value, rows as usize)
            })
            .collect();
        self.append(EncodedGroup {
            partition_values: self.partition_values.clone(),
            rows: rows as usize,
            chunks: encoded,
            late,
        })
    }

    /// The partition the file is in.
    pub fn partition_values(&self) -> &[(String, String)] {
        &self.partition_values
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Appends an encoded row group (waiting for its late columns).
    pub fn append(&mut self, mut group: EncodedGroup) -> Result<()> {
        if group.rows == 0 {
            return Ok(());
        }
        for (i, value, rows) in std::mem::take(&mut group.late) {
            let v = value(true)
                .expect("waited for")
                .map_err(|e| self.err(format!("column {}: {e}", self.schema.field(i).name())))?;
            let (bytes, close) = coded::encode(
                &self.layout.descr.column(i),
                &CodedStrings::constant(&v, rows),
            )
            .map_err(|e| self.err(e))?;
            group.chunks[i] = Some(Encoded::Raw(bytes, close));
        }
        let fail = {
            let (table, path) = (self.table.clone(), self.path.display().to_string());
            move |e: parquet::errors::ParquetError| write_error(&table, format!("{path}: {e}"))
        };
        let writer = self.writer.as_mut().expect("open until finish");
        let mut rg = writer.next_row_group().map_err(&fail)?;
        for chunk in group.chunks {
            match chunk.ok_or_else(|| ArchiveError::Worker("a column was not encoded".into()))? {
                Encoded::Arrow(c) => c.append_to_row_group(&mut rg),
                Encoded::Raw(bytes, close) => rg.append_column(&bytes::Bytes::from(bytes), close),
            }
            .map_err(&fail)?;
        }
        rg.close().map_err(&fail)?;
        self.row_groups += 1;
        self.rows += group.rows as u64;
        Ok(())
    }

    /// Closes the file: its size, hash and Delta statistics.
    pub fn finish(mut self) -> Result<WrittenFile> {
        if self.group.is_some() {
            self.end_group()?;
        }
        let writer = self.writer.take().expect("open until finish");
        let row_groups = writer.flushed_row_groups().to_vec();
        // Writes the footer.
        let mut inner = writer.into_inner().map_err(|e| self.err(e))?;
        inner.flush().map_err(|e| ArchiveError::io(&self.path, e))?;
        Ok(WrittenFile {
            path: self.relative.clone(),
            partition_values: self.partition_values.clone(),
            bytes: inner.bytes,
            rows: self.rows,
            sha256: hex::encode(inner.hasher.finalize()),
            stats_json: super::file_stats::stats_json(
                &row_groups,
                self.rows,
                self.layout.stats_columns.as_deref(),
            ),
        })
    }
}

/// A column of `n` copies of `value`, as a one-value dictionary (cheap to build and write).
pub fn constant_string(value: &str, n: usize) -> ArrayRef {
    let keys = arrow::array::Int8Array::from(vec![0i8; n]);
    let values = arrow::array::StringArray::from(vec![value]);
    Arc::new(
        arrow::array::DictionaryArray::<arrow::datatypes::Int8Type>::try_new(
            keys,
            Arc::new(values),
        )
        .expect("key 0 is in range"),
    )
}

/// The dictionary type of [`constant_string`] columns.
pub fn constant_string_type() -> DataType {
    DataType::Dictionary(Box::new(DataType::Int8), Box::new(DataType::Utf8))
}

impl Drop for DataFileWriter {
    /// A file never finished (its reader failed) is not left behind.
    fn drop(&mut self) {
        if self.writer.take().is_some() {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

fn write_error(table: &str, e: impl std::fmt::Display) -> ArchiveError {
    ArchiveError::Write {
        table: table.to_string(),
        message: e.to_string(),
    }
}
