//! A buffered file for the e57 crate's page reader.

/// A buffered file whose absolute seeks stay inside the buffer when they can. The crate's
/// page reader seeks before every 1 KiB page; `BufReader` drops its buffer on every seek, so
/// `E57Reader::from_file` reads 8 KiB from the kernel for each page it uses.
pub struct SeekBuffered {
    inner: std::io::BufReader<std::fs::File>,
    pos: u64,
}

/// Read buffer of an E57 reader.
const READ_BUFFER_BYTES: usize = 1 << 20;

impl SeekBuffered {
    pub fn new(file: std::fs::File) -> Self {
        SeekBuffered {
            inner: std::io::BufReader::with_capacity(READ_BUFFER_BYTES, file),
            pos: 0,
        }
    }
}

impl std::io::Read for SeekBuffered {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.pos += n as u64;
        Ok(n)
    }
}

impl std::io::Seek for SeekBuffered {
    fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
        match to {
            std::io::SeekFrom::Start(n) => {
                let delta = i64::try_from(n)
                    .ok()
                    .and_then(|n| n.checked_sub(self.pos as i64));
                match delta {
                    Some(d) => self.inner.seek_relative(d)?,
                    None => {
                        self.inner.seek(to)?;
                    }
                }
                self.pos = n;
            }
            other => self.pos = self.inner.seek(other)?,
        }
        Ok(self.pos)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Seek, SeekFrom};

    #[test]
    fn seeks_inside_and_outside_the_buffer_read_the_right_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f");
        let bytes: Vec<u8> = (0..3 * READ_BUFFER_BYTES as u32)
            .map(|i| (i % 251) as u8)
            .collect();
        std::fs::write(&path, &bytes).unwrap();
        let mut f = SeekBuffered::new(std::fs::File::open(&path).unwrap());
        let mut page = [0u8; 1024];
        // Forward within the buffer, back within it, beyond it, back before it, from the end.
        for at in [0u64, 5000, 1200, 2_500_000, 10, 3_000_000] {
            assert_eq!(f.seek(SeekFrom::Start(at)).unwrap(), at);
            f.read_exact(&mut page).unwrap();
            assert_eq!(
                &page[..],
                &bytes[at as usize..at as usize + 1024],
                "at {at}"
            );
        }
        let end = f.seek(SeekFrom::End(-1024)).unwrap();
        assert_eq!(end, bytes.len() as u64 - 1024);
        f.read_exact(&mut page).unwrap();
        assert_eq!(&page[..], &bytes[bytes.len() - 1024..]);
        assert_eq!(f.seek(SeekFrom::Start(7)).unwrap(), 7);
        f.read_exact(&mut page[..4]).unwrap();
        assert_eq!(&page[..4], &bytes[7..11]);
    }
}
