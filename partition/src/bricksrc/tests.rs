//! Bricks against the volumes they came from, by direct indexing: in-memory
//! bricking, store version 2 records, version-1 row cutting, block ranges
//! against brute-force min/max, and corruption reported on first read.

use super::*;
use crate::prep::{prep, PrepParams, Segmentation};
use crate::store::StoreBricks;
use crate::{procedural, OwnedSlices, Volume, VoxelData};

/// A u16 volume with sides that are not multiples of the tile, so border
/// tiles are partial and the apron clamps.
fn odd_volume() -> Volume {
    let dims = [21u32, 17, 13];
    let n = dims.iter().product::<u32>() as usize;
    let data: Vec<u16> = (0..n)
        .map(|i| {
            let (x, y, z) = (i % 21, i / 21 % 17, i / (21 * 17));
            if (x + 2 * y + 3 * z) % 7 == 0 || x > 15 {
                0
            } else {
                (i * 37 % 1000) as u16 + 1
            }
        })
        .collect();
    Volume::new(dims, [1.0, 1.5, 2.0], VoxelData::U16(data)).expect("volume")
}

/// The record of tile `t` by direct indexing of `v` (the oracle).
fn expected_record(v: &Volume, tile: u32, t: [u32; 3]) -> Vec<u8> {
    let bytes = v.data.to_le_bytes();
    let bpv = v.data.voxel_type().bytes();
    let side = (tile + 2 * APRON) as i64;
    let mut out = Vec::new();
    for k in 0..side {
        for j in 0..side {
            for i in 0..side {
                let g = [i, j, k];
                let p: [u32; 3] = std::array::from_fn(|a| {
                    (i64::from(t[a] * tile) - i64::from(APRON) + g[a])
                        .clamp(0, i64::from(v.dims[a]) - 1) as u32
                });
                let at = v.index(p[0], p[1], p[2]) * bpv;
                out.extend_from_slice(&bytes[at..at + bpv]);
            }
        }
    }
    out
}

fn check_all_bricks(src: &dyn BrickSource, v: &Volume) {
    let l = *src.layout();
    let mut buf = vec![0u8; l.record_bytes()];
    for i in 0..l.tile_count() {
        let t = l.tile_at(i);
        src.read_brick(t, &mut buf).expect("read brick");
        assert!(buf == expected_record(v, l.tile, t), "tile {t:?} differs");
    }
}

fn brute_range(v: &Volume, lo: [i64; 3], hi: [i64; 3]) -> Range {
    let mut r = Range::EMPTY;
    for z in lo[2].max(0)..hi[2].min(i64::from(v.dims[2])) {
        for y in lo[1].max(0)..hi[1].min(i64::from(v.dims[1])) {
            for x in lo[0].max(0)..hi[0].min(i64::from(v.dims[0])) {
                let i = v.index(x as u32, y as u32, z as u32);
                r.include(v.data.scalar(i).expect("scalar"));
            }
        }
    }
    r
}

#[test]
fn volume_bricks_are_the_volume_with_clamped_aprons() {
    let v = odd_volume();
    let b = VolumeBricks::new(&v, 8, "odd".into()).expect("bricks");
    assert_eq!(b.layout().tiles(), [3, 3, 2]);
    check_all_bricks(&b, &v);
    let owned = VolumeBricks::from_volume(v.clone(), 8, "odd".into()).expect("bricks");
    check_all_bricks(&owned, &v);
    let u8v = procedural::demo(20);
    check_all_bricks(
        &VolumeBricks::from_volume(u8v.clone(), 8, "demo".into()).expect("bricks"),
        &u8v,
    );
}

#[test]
fn block_ranges_match_brute_force_and_cover_interpolation() {
    let v = odd_volume();
    let b = VolumeBricks::new(&v, 8, "odd".into()).expect("bricks");
    let r = b.ranges();
    let g = r.block_grid();
    for z in 0..g[2] {
        for y in 0..g[1] {
            for x in 0..g[0] {
                let lo = [x, y, z].map(|c| i64::from(c * BLOCK));
                let hi = lo.map(|c| c + i64::from(BLOCK));
                let bi = [x, y, z].map(i64::from);
                assert_eq!(r.block(bi), brute_range(&v, lo, hi), "block {bi:?}");
                // Any sample whose lower corner is in the block reads voxels
                // up to one past it.
                let grown = r.grown_block([x, y, z]);
                let need = brute_range(&v, lo, hi.map(|c| c + 1));
                assert!(grown.lo <= need.lo && grown.hi >= need.hi, "block {bi:?}");
            }
        }
    }
    assert_eq!(r.value_range(), v.value_range());
    // Tiles larger than the volume hold blocks wholly outside it (empty
    // ranges): they must not hide the range.
    let b = VolumeBricks::new(&v, 32, "odd in 32³".into()).expect("bricks");
    assert!(
        v.dims.iter().any(|&d| d % 32 != 0 && d % 32 <= 24),
        "{:?}",
        v.dims
    );
    assert_eq!(b.ranges().value_range(), v.value_range());
}

fn prep_store(dir: &std::path::Path, v: &Volume, tile: u32) -> std::path::PathBuf {
    let out = dir.join("s.store");
    let mut p = PrepParams::new(
        out.clone(),
        Segmentation::nonzero(v.clone()),
        dir.to_path_buf(),
    );
    p.brick_size = tile;
    prep(&mut OwnedSlices(v.clone()), p, None, &mut |_| {}).expect("prep");
    out
}

#[test]
fn store_v2_records_and_v1_rows_equal_the_volume() {
    // The mask is "non-zero", so the stored (masked) volume is the volume.
    let v = odd_volume();
    let dir = tempfile::tempdir().expect("dir");
    let store = prep_store(dir.path(), &v, 8);
    let b2 = StoreBricks::open(&store).expect("open v2");
    assert!(b2.has_records());
    check_all_bricks(&b2, &v);
    let mem = VolumeBricks::new(&v, 8, "mem".into()).expect("bricks");
    for t in (0..mem.layout().tile_count()).map(|i| mem.layout().tile_at(i)) {
        if b2.ranges().has_data(t) {
            assert_eq!(
                b2.ranges().grown_tile(t),
                mem.ranges().grown_tile(t),
                "{t:?}"
            );
        }
    }

    // The same store as version 1: no records, ranges computed and cached.
    let mpath = store.join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&mpath).expect("read")).expect("json");
    m["version"] = 1.into();
    m.as_object_mut().expect("object").remove("records");
    m.as_object_mut().expect("object").remove("ranges");
    std::fs::write(&mpath, serde_json::to_string(&m).expect("json")).expect("write");
    std::fs::remove_file(store.join("bricks.bin")).expect("rm");
    let b1 = StoreBricks::open(&store).expect("open v1");
    assert!(!b1.has_records());
    check_all_bricks(&b1, &v);
    assert!(store.join("ranges.cache").is_file());
    assert_eq!(b1.ranges(), b2.ranges());
    let again = StoreBricks::open(&store).expect("open v1 from the cache");
    assert_eq!(again.ranges(), b2.ranges());
}

#[test]
fn sparse_store_records_only_tiles_near_data() {
    let v = procedural::demo(40);
    let dir = tempfile::tempdir().expect("dir");
    let store = prep_store(dir.path(), &v, 8);
    let b = StoreBricks::open(&store).expect("open");
    let n = b.manifest().records.len();
    assert!(n > 0 && n < b.layout().tile_count(), "{n} records");
    // Tiles without a record read as zeros, which is what the volume holds there.
    check_all_bricks(&b, &v);
}

#[test]
fn corrupted_record_is_named_on_first_read() {
    let v = odd_volume();
    let dir = tempfile::tempdir().expect("dir");
    let store = prep_store(dir.path(), &v, 8);
    let b = StoreBricks::open(&store).expect("open");
    let r = b.manifest().records[3].clone();
    let path = store.join("bricks.bin");
    let mut bytes = std::fs::read(&path).expect("read");
    bytes[r.offset as usize + 100] ^= 0x55;
    std::fs::write(&path, bytes).expect("write");
    let b = StoreBricks::open(&store).expect("opening reads no data");
    let mut buf = vec![0u8; b.layout().record_bytes()];
    b.read_brick(b.manifest().records[0].tile, &mut buf)
        .expect("record 0 is fine");
    let err = b
        .read_brick(r.tile, &mut buf)
        .expect_err("corrupt")
        .to_string();
    assert!(
        err.contains("brick record 3") && err.contains("bricks.bin"),
        "{err}"
    );
    let err = crate::store::Store::open(&store)
        .expect_err("full verification")
        .to_string();
    assert!(err.contains("brick record 3"), "{err}");
}

#[test]
fn row_values_are_the_voxel_values() {
    // Every byte pattern class: small and large integers, negative i16,
    // and f32 NaN / ±Inf (sanitized to NaN), compared bit for bit.
    let mut bytes: Vec<u8> = (0..=255u8).collect();
    bytes.extend_from_slice(&f32::INFINITY.to_le_bytes());
    bytes.extend_from_slice(&f32::NEG_INFINITY.to_le_bytes());
    bytes.extend_from_slice(&f32::NAN.to_le_bytes());
    bytes.extend_from_slice(&(-3.5f32).to_le_bytes());
    for t in VoxelType::ALL {
        let n = bytes.len() / t.bytes();
        let row = &bytes[..n * t.bytes()];
        let mut out = vec![0.0f32; n + 3];
        super::voxel_values(t, row, &mut out);
        for (i, v) in row.chunks_exact(t.bytes()).enumerate() {
            assert_eq!(
                out[i].to_bits(),
                super::voxel_value(t, v).to_bits(),
                "{t} voxel {i}"
            );
        }
        assert_eq!(out[n..], [0.0; 3], "{t}: nothing written past the row");
    }
}
