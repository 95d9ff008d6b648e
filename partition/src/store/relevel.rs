//! `flexblock pyramid STORE`: the pyramid's levels added to (or written
//! anew in) an existing store, published as a re-run of `prep` publishes:
//! under the store's lock, the other generation's files are written beside
//! the store — level 0's data files hard-linked (copied where the file
//! system cannot link), the levels and the histogram computed from level
//! 0's pieces — and the manifest replaced by atomic rename, after which
//! the old generation's files go. A run killed at any point leaves the old
//! store or the complete new one.

use super::writer::{publish, remove_leftovers, sync_dir, Unpublished};
use super::{Manifest, Store, StoreLock, MAX_LEVELS, VERSION};
use crate::{Error, Result};
use std::path::Path;

/// Level 0's data files, shared by both generations' manifests.
const LEVEL0_FILES: [&str; 4] = ["pieces.bin", "sps.bin", "bricks.bin", "ranges.bin"];

/// Writes `levels` pyramid levels (`None`: up to the first level within one
/// brick) into the store in `dir` and publishes it; returns the new
/// manifest.
pub fn add_levels(dir: &Path, levels: Option<u32>) -> Result<Manifest> {
    let _lock = StoreLock::acquire(dir)?;
    let old = Store::open_manifest(dir)?;
    let m = &old.manifest;
    if m.records.is_empty() || m.ranges.is_none() {
        return Err(Error::Invalid(format!(
            "{}: a version-{} store without brick records; re-run `flexblock prep` to write it as version {VERSION} (with levels)",
            dir.display(),
            m.version
        )));
    }
    let levels = levels.unwrap_or_else(|| super::auto_levels(m.dims, m.brick_size));
    if levels > MAX_LEVELS {
        return Err(Error::Parse {
            field: "levels",
            value: levels.to_string(),
            reason: format!("at most {MAX_LEVELS}"),
        });
    }
    let generation = u32::from(m.generation == 0);
    // What an interrupted run left for the new generation goes, and what
    // this run writes goes too unless it publishes.
    remove_leftovers(dir, generation)?;
    let mut unpublished = Unpublished::new(dir, generation);
    let mut manifest = m.clone();
    manifest.generation = generation;
    manifest.version = VERSION;
    for base in LEVEL0_FILES {
        let (from, to) = (old.file(base), dir.join(manifest.file(base)));
        if from.exists() {
            link_or_copy(&from, &to)?;
        }
    }
    sync_dir(dir)?;
    let new = Store::from_parts(dir, manifest.clone());
    let extremes = match &m.histogram {
        Some(h) => Some((h.min, h.max)),
        None => super::bricks::region_extremes(&new)?,
    };
    super::bricks::write_levels(&new, &mut manifest, levels, extremes)?;
    publish(dir, &manifest, Some(m.generation), &mut unpublished)?;
    Ok(manifest)
}

/// A hard link `to` of `from`, or a synced copy where links fail.
fn link_or_copy(from: &Path, to: &Path) -> Result<()> {
    if std::fs::hard_link(from, to).is_ok() {
        return Ok(());
    }
    std::fs::copy(from, to).map_err(|e| Error::io(to, e))?;
    std::fs::File::open(to)
        .and_then(|f| f.sync_all())
        .map_err(|e| Error::io(to, e))
}
