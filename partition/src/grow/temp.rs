//! Temporary files of region growing: a private directory that is removed
//! on success, on error and on cancellation (its guard's `Drop`), packed
//! 1-bit slices written and read back in order, and a free-space check.

use crate::{Error, Result};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

/// A directory that deletes itself (and everything in it) when dropped.
#[derive(Debug)]
pub struct TempDir {
    path: Option<PathBuf>,
}

impl TempDir {
    /// Creates `BASE/flexblock-PURPOSE-PID-N`, first removing the
    /// directories of that name whose process is gone (a killed run's
    /// stash, which no drop removed).
    pub fn new(base: &Path, purpose: &str) -> Result<Self> {
        remove_stale(base, purpose);
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let path = base.join(format!("flexblock-{purpose}-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&path).map_err(|e| Error::io(&path, e))?;
        Ok(Self { path: Some(path) })
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        self.path.as_deref().unwrap_or(Path::new(""))
    }

    /// Fails unless the file system holds `bytes` more (plus 1% and 16 MiB).
    pub fn check_free_space(&self, bytes: u64) -> Result<()> {
        let free = fs4::available_space(self.path()).map_err(|e| Error::io(self.path(), e))?;
        let need = bytes + bytes / 100 + (16 << 20);
        if free < need {
            return Err(Error::Invalid(format!(
                "{}: temporary files need {} MiB, only {} MiB free (choose another --temp-dir)",
                self.path().display(),
                need >> 20,
                free >> 20
            )));
        }
        Ok(())
    }

    pub(crate) fn writer(&self, name: &str) -> Result<BitWriter> {
        let path = self.path().join(name);
        let f = File::create(&path).map_err(|e| Error::io(&path, e))?;
        Ok(BitWriter {
            out: BufWriter::with_capacity(1 << 20, f),
            path,
            bytes: 0,
        })
    }

    /// Reads back slices of `words` words each.
    pub(crate) fn reader(&self, name: &str, words: usize) -> Result<BitReader> {
        let path = self.path().join(name);
        let f = File::open(&path).map_err(|e| Error::io(&path, e))?;
        Ok(BitReader {
            input: BufReader::with_capacity(1 << 20, f),
            path,
            words: vec![0; words],
        })
    }

    /// Removes the directory now, reporting failure.
    pub fn remove(mut self) -> Result<()> {
        match self.path.take() {
            Some(p) => std::fs::remove_dir_all(&p).map_err(|e| Error::io(&p, e)),
            None => Ok(()),
        }
    }
}

/// Removes the `flexblock-PURPOSE-PID-N` directories in `base` whose
/// process no longer runs, leaving every other (a live run's, or one this
/// cannot tell about: without `/proc` nothing is removed).
fn remove_stale(base: &Path, purpose: &str) {
    let prefix = format!("flexblock-{purpose}-");
    let Ok(entries) = std::fs::read_dir(base) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix(&prefix)
            .and_then(|rest| rest.split_once('-'))
            .and_then(|(pid, n)| n.parse::<u32>().ok().and(pid.parse::<u32>().ok()))
        else {
            continue;
        };
        if pid != std::process::id() && gone(pid) {
            log::info!(
                "removing {}: left by a run that is gone",
                e.path().display()
            );
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// True when process `pid` is known not to run (Linux `/proc`).
fn gone(pid: u32) -> bool {
    Path::new("/proc/self").exists() && !Path::new(&format!("/proc/{pid}")).exists()
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if let Some(p) = self.path.take() {
            let _ = std::fs::remove_dir_all(p);
        }
    }
}

/// Writes slices of packed bits (`SliceBits` words, in this host's byte
/// order: the file is read back by the same process).
pub(crate) struct BitWriter {
    out: BufWriter<File>,
    path: PathBuf,
    bytes: u64,
}

impl BitWriter {
    pub fn write(&mut self, words: &[u64]) -> Result<()> {
        let bytes: &[u8] = bytemuck::cast_slice(words);
        self.out
            .write_all(bytes)
            .map_err(|e| Error::io(&self.path, e))?;
        self.bytes += bytes.len() as u64;
        Ok(())
    }

    /// Flushes; returns the bytes written.
    pub fn finish(&mut self) -> Result<u64> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))?;
        Ok(self.bytes)
    }
}

/// Reads back slices written by [`BitWriter`], in order.
pub(crate) struct BitReader {
    input: BufReader<File>,
    path: PathBuf,
    words: Vec<u64>,
}

impl BitReader {
    pub fn read(&mut self) -> Result<&[u64]> {
        self.input
            .read_exact(bytemuck::cast_slice_mut(&mut self.words))
            .map_err(|e| Error::io(&self.path, e))?;
        Ok(&self.words)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_killed_run_s_stash_goes_and_a_live_one_s_stays() {
        let base = tempfile::tempdir().expect("dir");
        // No process has a pid above the kernel's limit (2^22); pid 1 runs.
        let dead = base.path().join("flexblock-prep-4194999-0");
        let live = base.path().join("flexblock-prep-1-0");
        let other = base.path().join("flexblock-grow-4194999-0");
        for d in [&dead, &live, &other] {
            std::fs::create_dir_all(d).expect("dir");
            std::fs::write(d.join("slices.bits"), b"x").expect("file");
        }
        let t = TempDir::new(base.path(), "prep").expect("temp");
        assert!(!dead.exists(), "the killed run's stash is removed");
        assert!(live.exists(), "a live process's stash stays");
        assert!(other.exists(), "another purpose's stays");
        t.remove().expect("remove");
    }
}
