//! Store round trip, verification, and crash safety.

use super::*;
use crate::{BrickBuilder, Result, SlabBuilder, Volume, VoxelData, VoxelType};

fn sample() -> (Volume, Vec<bool>) {
    let v = crate::procedural::demo(24);
    let VoxelData::U8(d) = &v.data else {
        panic!("u8")
    };
    let mask: Vec<bool> = d.iter().map(|&x| x > 40).collect();
    (v, mask)
}

/// Writes `v` with `mask` through the streaming builders, as `prep` does.
fn write(dir: &std::path::Path, v: &Volume, mask: &[bool]) -> Result<Manifest> {
    write_failing(dir, v, mask, None)
}

fn write_failing(
    dir: &std::path::Path,
    v: &Volume,
    mask: &[bool],
    fail_after: Option<usize>,
) -> Result<Manifest> {
    let [nx, ny, nz] = v.dims;
    let area = (nx * ny) as usize;
    let mut w = StoreWriter::create(
        dir,
        v.dims,
        VoxelType::U8,
        v.spacing,
        "test".into(),
        "mask".into(),
        8,
    )?;
    if let Some(n) = fail_after {
        w.inject_failure_after(n);
    }
    let mut slabs = SlabBuilder::new(nx, ny, 2, 6);
    let mut bricks = BrickBuilder::new(nx, ny, 8);
    let mut src = v.slices();
    for z in 0..nz {
        let m = &mask[z as usize * area..(z as usize + 1) * area];
        w.add_slice(z, &crate::SliceSource::read_slice(&mut src, z)?, m)?;
        slabs.push(z, m);
        bricks.push(z, m);
    }
    let (slabs, blocks) = slabs.finish_with_blocks();
    w.set_blocks(blocks);
    w.finish(&slabs, bricks.finish())
}

#[test]
fn round_trip_slices_slabs_and_bricks() {
    let (v, mask) = sample();
    let dir = tempfile::tempdir().expect("dir");
    let m = write(dir.path(), &v, &mask).expect("write");
    let store = Store::open(dir.path()).expect("open verifies");
    assert_eq!(store.manifest, m);
    let [nx, ny, nz] = v.dims;
    let area = (nx * ny) as usize;
    let VoxelData::U8(all) = &v.data else {
        panic!("u8")
    };
    for z in 0..nz {
        let (vals, got_mask) = store.read_slice(z).expect("slice");
        let want_mask = &mask[z as usize * area..(z as usize + 1) * area];
        assert_eq!(got_mask, want_mask, "mask of slice {z}");
        let want: Vec<u8> = (0..area)
            .map(|i| {
                if want_mask[i] {
                    all[z as usize * area + i]
                } else {
                    0
                }
            })
            .collect();
        assert_eq!(vals, VoxelData::U8(want), "values of slice {z}");
    }
    let nonempty = mask.iter().filter(|&&b| b).count() as u64;
    assert_eq!(m.stats.nonempty_voxels, nonempty);
    assert!(
        m.stats.stored_bytes < m.stats.input_bytes,
        "cropping stores less"
    );
    // Every slab-projection count equals the direct count.
    let slabs = store.slabs().expect("slabs");
    assert_eq!(slabs.first().map(|s| s.z0), Some(0));
    assert_eq!(slabs.last().map(|s| s.z1), Some(nz));
    for s in &slabs {
        for y in 0..ny {
            for x in 0..nx {
                let direct = (s.z0..s.z1)
                    .filter(|&z| mask[(z * ny * nx + y * nx + x) as usize])
                    .count() as u32;
                assert_eq!(
                    s.count(x, y),
                    direct,
                    "slab {}..{} at ({x},{y})",
                    s.z0,
                    s.z1
                );
            }
        }
    }
    assert_eq!(m.bricks.iter().map(|b| b.count).sum::<u64>(), nonempty);
    // Blocks partition the non-empty voxels, each inside its slab, and
    // every block is in exactly one group that contains it.
    assert_eq!(
        m.blocks.blocks.iter().map(|b| b.count).sum::<u64>(),
        nonempty
    );
    for b in &m.blocks.blocks {
        let s = &m.slabs[b.slab as usize];
        assert!(
            s.z0 <= b.bbox.lo[2] && b.bbox.hi[2] <= s.z1,
            "block {b:?} outside slab {}..{}",
            s.z0,
            s.z1
        );
    }
    let mut seen = vec![0; m.blocks.blocks.len()];
    for g in &m.blocks.groups {
        for &i in &g.blocks {
            seen[i] += 1;
            assert_eq!(g.bbox.union(&m.blocks.blocks[i].bbox), g.bbox);
        }
    }
    assert!(seen.iter().all(|&n| n == 1));
}

#[test]
fn corruption_names_the_first_bad_piece() {
    let (v, mask) = sample();
    let dir = tempfile::tempdir().expect("dir");
    let m = write(dir.path(), &v, &mask).expect("write");
    let p = dir.path().join("pieces.bin");
    let mut bytes = std::fs::read(&p).expect("read");
    let victim = &m.pieces[3];
    bytes[victim.offset as usize] ^= 0xff;
    std::fs::write(&p, &bytes).expect("write");
    let e = Store::open(dir.path()).expect_err("corrupt").to_string();
    assert!(
        e.contains("piece 3") && e.contains(&format!("z={}", victim.z)) && e.contains("checksum"),
        "{e}"
    );
    bytes.truncate(bytes.len() - 1);
    std::fs::write(&p, &bytes).expect("write");
    let e = Store::open(dir.path()).expect_err("short").to_string();
    assert!(
        e.contains("pieces.bin") && e.contains("past the end"),
        "{e}"
    );
}

#[test]
fn a_crash_midway_keeps_the_old_store_and_a_rerun_succeeds() {
    let (v, mask) = sample();
    let dir = tempfile::tempdir().expect("dir");
    // A first run that dies: nothing opens as complete.
    let failed = write_failing(dir.path(), &v, &mask, Some(5));
    assert!(failed
        .expect_err("injected")
        .to_string()
        .contains("injected failure"));
    let e = Store::open(dir.path()).expect_err("incomplete").to_string();
    assert!(
        e.contains("incomplete store") && e.contains("run prep again"),
        "{e}"
    );
    let first = write(dir.path(), &v, &mask).expect("first, complete run");
    assert_eq!(first.generation, 0);
    // A re-run that dies after 5 pieces writes beside the old store, which
    // stays valid.
    let failed = write_failing(dir.path(), &v, &mask, Some(5));
    assert!(failed
        .expect_err("injected")
        .to_string()
        .contains("injected failure"));
    let old = Store::open(dir.path()).expect("the old store still opens and verifies");
    assert_eq!(old.manifest, first);
    // A complete re-run publishes the other generation and removes the old.
    let second = write(dir.path(), &v, &mask).expect("re-run");
    assert_eq!(second.generation, 1);
    Store::open(dir.path()).expect("valid after re-run");
    assert!(
        !dir.path().join("pieces.bin").exists(),
        "the old generation is removed"
    );
    let third = write(dir.path(), &v, &mask).expect("re-run");
    assert_eq!(third.generation, 0);
    assert!(!dir.path().join("pieces.1.bin").exists());
    Store::open(dir.path()).expect("valid");
}

#[test]
fn missing_or_foreign_stores_are_clear_errors() {
    let dir = tempfile::tempdir().expect("dir");
    let e = Store::open(&dir.path().join("nope"))
        .expect_err("missing")
        .to_string();
    assert!(e.contains("no such store"), "{e}");
    std::fs::write(dir.path().join("manifest.json"), r#"{"format": "other"}"#).expect("write");
    assert!(Store::open(dir.path())
        .expect_err("foreign")
        .to_string()
        .contains("bad manifest"));
}

#[test]
fn manifests_are_checked_before_any_use() {
    let (v, mask) = sample();
    let dir = tempfile::tempdir().expect("dir");
    write(dir.path(), &v, &mask).expect("write");
    let mpath = dir.path().join("manifest.json");
    let good = std::fs::read_to_string(&mpath).expect("manifest");
    let edit = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut m: serde_json::Value = serde_json::from_str(&good).expect("json");
        f(&mut m);
        std::fs::write(&mpath, serde_json::to_string(&m).expect("json")).expect("write");
        Store::open_manifest(dir.path())
            .expect_err("a bad manifest")
            .to_string()
    };
    // A rectangle past the slice, one turned inside out, a length that
    // does not match, an offset past the file, a brick outside the volume.
    let e = edit(&|m| m["pieces"][0]["rect"]["x1"] = serde_json::json!(v.dims[0] + 5));
    assert!(
        e.contains("manifest.json") && e.contains("piece 0") && e.contains("not inside"),
        "{e}"
    );
    let e = edit(&|m| {
        m["pieces"][1]["rect"]["x0"] = serde_json::json!(5);
        m["pieces"][1]["rect"]["x1"] = serde_json::json!(2);
    });
    assert!(e.contains("piece 1"), "{e}");
    let e = edit(&|m| m["pieces"][2]["len"] = serde_json::json!(1));
    assert!(e.contains("piece 2") && e.contains("needs"), "{e}");
    let e = edit(&|m| m["pieces"][0]["offset"] = serde_json::json!(u64::MAX - 3));
    assert!(e.contains("past the end of pieces.bin"), "{e}");
    let e = edit(&|m| m["bricks"][0]["tile"] = serde_json::json!([9999, 0, 0]));
    assert!(e.contains("base brick 0"), "{e}");
    std::fs::write(&mpath, &good).expect("restore");
    Store::open(dir.path()).expect("the good manifest still opens");
}
