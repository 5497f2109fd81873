//! Reading a spilled run back, a batch at a time: one positioned read of exactly the batch
//! into a fresh buffer, decoded in place. (Arrow's `FileReader` seeks before every batch,
//! which empties a `BufReader`, and zeroes each buffer before reading into it.)

use arrow::array::RecordBatch;
use arrow::buffer::Buffer;
use arrow::ipc::reader::FileDecoder;
use arrow::ipc::Block;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The batches of a spilled run from a given one on.
pub struct RunReader {
    path: PathBuf,
    file: std::fs::File,
    file_len: u64,
    decoder: FileDecoder,
    blocks: Vec<Block>,
    next: usize,
}

fn invalid(path: &Path, what: impl std::fmt::Display) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::InvalidData,
        format!("spilled run {}: {what}", path.display()),
    )
}

/// `len` bytes of `file` from `offset`, read without zeroing a buffer first.
fn read_at(file: &std::fs::File, offset: u64, len: u64) -> std::io::Result<Vec<u8>> {
    use std::io::{Read, Seek};
    let mut buf = Vec::with_capacity(len as usize);
    let mut f = file;
    f.seek(std::io::SeekFrom::Start(offset))?;
    f.take(len).read_to_end(&mut buf)?;
    if buf.len() as u64 != len {
        return Err(std::io::ErrorKind::UnexpectedEof.into());
    }
    Ok(buf)
}

/// The batches of the IPC file `path` from batch `start` on.
pub fn read(path: &Path, start: usize) -> std::io::Result<RunReader> {
    let file = std::fs::File::open(path)?;
    let file_len = file.metadata()?.len();
    if file_len < 10 {
        return Err(invalid(path, "too short for an Arrow IPC file"));
    }
    let mut trailer = [0u8; 10];
    file.read_exact_at(&mut trailer, file_len - 10)?;
    let footer_len =
        arrow::ipc::reader::read_footer_length(trailer).map_err(|e| invalid(path, e))? as u64;
    let footer_start = (file_len - 10)
        .checked_sub(footer_len)
        .ok_or_else(|| invalid(path, "footer longer than the file"))?;
    let footer_bytes = read_at(&file, footer_start, footer_len)?;
    let footer = arrow::ipc::root_as_footer(&footer_bytes).map_err(|e| invalid(path, e))?;
    let schema = footer
        .schema()
        .map(arrow::ipc::convert::fb_to_schema)
        .ok_or_else(|| invalid(path, "no schema"))?;
    let decoder = FileDecoder::new(Arc::new(schema), footer.version());
    let blocks: Vec<Block> = footer
        .recordBatches()
        .map(|b| b.iter().copied().collect())
        .unwrap_or_default();
    Ok(RunReader {
        path: path.to_path_buf(),
        file,
        file_len,
        decoder,
        blocks,
        next: start,
    })
}

impl RunReader {
    fn batch(&self, block: &Block) -> std::io::Result<Option<RecordBatch>> {
        let len = block.metaDataLength() as u64 + block.bodyLength() as u64;
        let offset = u64::try_from(block.offset()).map_err(|e| invalid(&self.path, e))?;
        if offset
            .checked_add(len)
            .is_none_or(|end| end > self.file_len)
        {
            return Err(invalid(&self.path, "a batch beyond the end of the file"));
        }
        // Allocations this large are 16-byte aligned: the arrays are used where they lie.
        let data = Buffer::from_vec(read_at(&self.file, offset, len)?);
        self.decoder
            .read_record_batch(block, &data)
            .map_err(|e| invalid(&self.path, e))
    }
}

impl Iterator for RunReader {
    type Item = std::io::Result<RecordBatch>;

    fn next(&mut self) -> Option<Self::Item> {
        let block = *self.blocks.get(self.next)?;
        self.next += 1;
        self.batch(&block).transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Array, Float64Array, UInt64Array};

    #[test]
    fn a_run_reads_back_from_any_batch_and_a_cut_run_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.arrow");
        let schema = Arc::new(arrow::datatypes::Schema::new(vec![
            arrow::datatypes::Field::new("k", arrow::datatypes::DataType::UInt64, false),
            arrow::datatypes::Field::new("x", arrow::datatypes::DataType::Float64, true),
        ]));
        let batches: Vec<RecordBatch> = (0..4u64)
            .map(|b| {
                let k: Vec<u64> = (0..1000).map(|i| b * 1000 + i).collect();
                let x: Vec<Option<f64>> = (0..1000)
                    .map(|i| (i % 7 != 0).then_some(i as f64 * 0.5))
                    .collect();
                RecordBatch::try_new(
                    schema.clone(),
                    vec![
                        Arc::new(UInt64Array::from(k)),
                        Arc::new(Float64Array::from(x)),
                    ],
                )
                .unwrap()
            })
            .collect();
        let mut w =
            arrow::ipc::writer::FileWriter::try_new(std::fs::File::create(&path).unwrap(), &schema)
                .unwrap();
        for b in &batches {
            w.write(b).unwrap();
        }
        w.finish().unwrap();
        let back: Vec<RecordBatch> = read(&path, 1).unwrap().map(|b| b.unwrap()).collect();
        assert_eq!(back, batches[1..].to_vec());
        assert_eq!(back[0].column(1).null_count(), 143);
        // Cut in the middle: the footer is gone, an error names the file.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let e = read(&path, 0).err().expect("a cut run is an error");
        assert!(e.to_string().contains("run.arrow"), "{e}");
    }
}
