//! A forward byte stream over a plain or gzip-compressed file, positioned by
//! absolute offset: seeks forward by skipping, backward by reopening. Slice
//! sources read slices in order, so compressed volumes stream in one pass.

use crate::{Error, Result};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

/// Deflate expands at most 1032 times (a run of one byte, maximally
/// coded); gzip adds headers, so a bound on a gzip file's decompressed size.
pub const MAX_INFLATE: u64 = 1032;

/// Compression of the byte stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Compression {
    None,
    Gzip,
}

/// A positioned forward reader.
pub struct Stream {
    path: PathBuf,
    compression: Compression,
    /// File offset where the (possibly compressed) stream begins.
    start: u64,
    inner: Box<dyn Read + Send>,
    pos: u64,
}

impl std::fmt::Debug for Stream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stream")
            .field("path", &self.path)
            .field("pos", &self.pos)
            .finish()
    }
}

impl Stream {
    /// Opens `path`.
    pub fn open(path: &Path, compression: Compression) -> Result<Self> {
        Self::open_at(path, compression, 0)
    }

    /// Opens `path` with the stream starting at file offset `start` (data
    /// attached after a text header).
    pub fn open_at(path: &Path, compression: Compression, start: u64) -> Result<Self> {
        let inner = Self::reader(path, compression, start)?;
        Ok(Self {
            path: path.to_path_buf(),
            compression,
            start,
            inner,
            pos: 0,
        })
    }

    fn reader(path: &Path, c: Compression, start: u64) -> Result<Box<dyn Read + Send>> {
        use std::io::{Seek, SeekFrom};
        let mut f = File::open(path).map_err(|e| Error::io(path, e))?;
        f.seek(SeekFrom::Start(start))
            .map_err(|e| Error::io(path, e))?;
        let buf = BufReader::with_capacity(1 << 20, f);
        Ok(match c {
            Compression::None => Box::new(buf),
            Compression::Gzip => Box::new(flate2::bufread::MultiGzDecoder::new(buf)),
        })
    }

    /// Fills `out` with the bytes at absolute offset `at` (of the
    /// decompressed stream). A short stream is an error naming the file.
    pub fn read_at(&mut self, at: u64, out: &mut [u8]) -> Result<()> {
        if at < self.pos {
            self.inner = Self::reader(&self.path, self.compression, self.start)?;
            self.pos = 0;
        }
        let skip = at - self.pos;
        let skipped = std::io::copy(&mut (&mut self.inner).take(skip), &mut std::io::sink())
            .map_err(|e| Error::io(&self.path, e))?;
        self.pos += skipped;
        if skipped < skip {
            return Err(self.truncated(at + out.len() as u64));
        }
        let mut done = 0;
        while done < out.len() {
            match self.inner.read(&mut out[done..]) {
                Ok(0) => return Err(self.truncated(at + out.len() as u64)),
                Ok(n) => done += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(Error::io(&self.path, e)),
            }
        }
        self.pos += out.len() as u64;
        Ok(())
    }

    /// Checks, before anything is allocated, that the file can hold
    /// `claimed` bytes of (decompressed) stream: a raw file must have them
    /// after the stream's start; a gzip stream cannot inflate to more than
    /// `MAX_INFLATE` times its compressed size. `what` says where the
    /// claim comes from (the header's fields).
    pub fn check_claim(&self, claimed: u64, what: &str) -> Result<()> {
        let len = std::fs::metadata(&self.path)
            .map_err(|e| Error::io(&self.path, e))?
            .len()
            .saturating_sub(self.start);
        let (limit, how) = match self.compression {
            Compression::None => (len, "holds"),
            Compression::Gzip => (len.saturating_mul(MAX_INFLATE), "can inflate to at most"),
        };
        if claimed > limit {
            return Err(Error::Invalid(format!(
                "{}: {what} claims {claimed} bytes of data, but the file {how} {limit}: truncated, or a header that lies",
                self.path.display()
            )));
        }
        Ok(())
    }

    fn truncated(&self, needed: u64) -> Error {
        Error::Invalid(format!(
            "{}: truncated: the data ends before byte {needed}{}",
            self.path.display(),
            if self.compression == Compression::Gzip {
                " (decompressed)"
            } else {
                ""
            }
        ))
    }
}
