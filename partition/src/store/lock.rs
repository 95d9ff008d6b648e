//! The store's lock: an advisory exclusive lock (fs4) on `STORE/.lock`,
//! held by every run that writes the store (`prep`, `pyramid`) from before
//! it reads the old manifest until it has published, so that a second
//! writer fails at once, naming the lock and its holder, instead of
//! writing the same generation's files as the first.

use crate::{Error, Result};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// A held store lock, released when dropped (or when the process ends,
/// however it ends: the kernel drops advisory locks with the file).
#[derive(Debug)]
pub struct StoreLock {
    _file: File,
    path: PathBuf,
}

impl StoreLock {
    /// Takes the lock of the store in `dir` (created if missing), or fails
    /// at once when another run holds it.
    pub fn acquire(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join(".lock");
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        if let Err(e) = fs4::FileExt::try_lock(&file) {
            let holder = std::fs::read_to_string(&path).unwrap_or_default();
            return Err(Error::Invalid(format!(
                "{}: the store is locked by another run that writes it ({}{}); wait for it to finish",
                path.display(),
                holder.trim(),
                match e {
                    fs4::TryLockError::WouldBlock => String::new(),
                    fs4::TryLockError::Error(e) => format!(": {e}"),
                }
            )));
        }
        // Who holds it, for the message another run prints.
        let _ = file.set_len(0).and_then(|()| {
            write!(
                file,
                "{} (pid {})",
                std::env::args().take(2).collect::<Vec<_>>().join(" "),
                std::process::id()
            )
        });
        Ok(Self { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}
