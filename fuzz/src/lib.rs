//! The coverage-guided fuzz targets' shared code (`cargo fuzz`, see
//! `scripts/fuzz-cov.sh`): each target hands libFuzzer's bytes to one
//! reader exactly as a user's file would reach it — written into a
//! scratch directory, opened by path, read to the end — and the only
//! property is the run's: no panic, no allocation over the run's
//! `-malloc_limit_mb`, no input over its `-timeout`. Errors are the
//! expected outcome for most inputs and are ignored.

pub mod archive;

use flexblock_partition::formats::{open_source, open_source_with};
use flexblock_partition::partitioners::{CostProfile, FlexBlockTree, GroupedPartition};
use flexblock_partition::store::{Store, StoreBricks};
use flexblock_partition::BrickSource;
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::scene::SceneFile;
use flexblock_raytrace::schedule::MaxWork;
use flexblock_raytrace::tracer::{QueueTracer, TraceOptions};
use flexblock_raytrace::world::World;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Most voxels of a store the CPU tracer is asked to render (it holds the
/// volume whole; a store of constant tiles may be any size on disk).
const RENDER_VOXELS: u64 = 1 << 20;

/// A fresh, empty directory for this input (one per process, emptied).
pub fn case_dir() -> PathBuf {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    let root = ROOT.get_or_init(|| {
        let base = std::env::var_os("FLEXBLOCK_FUZZ_SCRATCH")
            .map(PathBuf::from)
            .unwrap_or_else(std::env::temp_dir);
        base.join(format!("flexblock-fuzz-{}", std::process::id()))
    });
    let _ = std::fs::remove_dir_all(root);
    std::fs::create_dir_all(root).expect("scratch directory");
    root.clone()
}

/// Writes `files` into `dir`.
fn write_all(dir: &Path, files: &[(String, Vec<u8>)]) {
    std::fs::create_dir_all(dir).expect("case directory");
    for (name, data) in files {
        std::fs::write(dir.join(name), data).expect("case file");
    }
}

/// Opens a volume and reads every slice (errors are fine).
fn read_volume(path: &Path, stack_spacing: bool) {
    let src = if stack_spacing {
        open_source_with(path, None, [1.0; 3])
    } else {
        open_source(path, None)
    };
    if let Ok(mut s) = src {
        for z in 0..s.dims()[2] {
            if s.read_slice(z).is_err() {
                break;
            }
        }
    }
}

/// A single file named `name`, opened as a volume.
pub fn volume_file(name: &str, data: &[u8], stack_spacing: bool) {
    let dir = case_dir();
    let path = dir.join(name);
    std::fs::write(&path, data).expect("case file");
    read_volume(&path, stack_spacing);
}

/// NRRD: the first file is the header (`v.nrrd`), the rest are what a
/// detached header may name.
pub fn nrrd(data: &[u8]) {
    let mut files = archive::unpack(data);
    if files.is_empty() {
        return;
    }
    files[0].0 = "v.nrrd".into();
    let dir = case_dir();
    write_all(&dir, &files);
    read_volume(&dir.join("v.nrrd"), false);
}

/// NIfTI: `.nii.gz` when the bytes start as gzip does, else `.nii`.
pub fn nifti(data: &[u8]) {
    let name = if data.starts_with(&[0x1f, 0x8b]) {
        "v.nii.gz"
    } else {
        "v.nii"
    };
    volume_file(name, data, false);
}

/// A directory of files (an image stack, a DICOM series) opened as one
/// volume.
pub fn directory(data: &[u8]) {
    let files = archive::unpack(data);
    let dir = case_dir().join("series");
    write_all(&dir, &files);
    read_volume(&dir, true);
}

/// A raw volume `v.raw` and its sidecar `v.raw.json`, among the files.
pub fn raw(data: &[u8]) {
    let files = archive::unpack(data);
    let dir = case_dir();
    write_all(&dir, &files);
    read_volume(&dir.join("v.raw"), true);
}

/// A scene file, parsed and checked (its volumes are not loaded: a scene
/// may name any path).
pub fn scene(data: &[u8]) {
    let _ = SceneFile::parse(&String::from_utf8_lossy(data), "scene.toml");
}

/// A partition tree, and its visibility orders when it parses.
pub fn tree(data: &[u8]) {
    if let Ok(t) = FlexBlockTree::from_json(&String::from_utf8_lossy(data), "tree.json") {
        let _ = t.order_perspective([-1.0, 2.0, 3.5]);
        let _ = t.order_orthographic([0.3, -1.0, 0.2]);
    }
}

/// A grouping partition.
pub fn grouping(data: &[u8]) {
    let _ = GroupedPartition::from_json(&String::from_utf8_lossy(data), "grouping.json");
}

/// A cost profile.
pub fn profile(data: &[u8]) {
    let path = case_dir().join("profile.json");
    std::fs::write(&path, data).expect("case file");
    let _ = CostProfile::load(&path);
}

/// A store (its manifest and data files): opened and verified against its
/// checksums as `flexblock info` does, every data brick read, and (when
/// small enough to hold whole) one frame rendered by the CPU tracer from
/// a scene naming it.
pub fn store(data: &[u8]) {
    let files = archive::unpack(data);
    let root = case_dir();
    let dir = root.join("s.store");
    write_all(&dir, &files);
    // Store::open verifies every piece, slab and brick record.
    let Ok(s) = Store::open(&dir) else {
        return;
    };
    if let Ok(b) = StoreBricks::open(&dir) {
        let mut out = vec![0u8; b.layout().record_bytes()];
        for &t in b.ranges().data_tiles() {
            if b.read_brick(t, &mut out).is_err() {
                break;
            }
        }
    }
    let dims = s.manifest.dims;
    if dims.iter().map(|&d| u64::from(d)).product::<u64>() > RENDER_VOXELS {
        return;
    }
    let text = "[image]\nwidth = 8\nheight = 8\n[camera]\neye = [40, 30, 60]\n\
                target = [0, 0, 0]\nfov_deg = 40\n[[volumes]]\nsource = \"s.store\"\n\
                transfer_function = \"default\"\n";
    let Ok(scene) = SceneFile::parse(text, "fuzz.toml") else {
        return;
    };
    let Ok(world) = World::build(&scene, &root) else {
        return;
    };
    let grid = CellGrid::new(world.bounds, [2, 2, 2]);
    let camera = world.camera(0, 0.0);
    let _ = QueueTracer::new(&world, grid, TraceOptions::default()).trace(&camera, &mut MaxWork);
}
