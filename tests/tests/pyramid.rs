//! The store's pyramid against the brute force of `flexblock_tests::pyramid`
//! (written apart from the downsampler), from the level-0 values the store
//! returns: random volumes with odd sides, every voxel type, NaN and ±∞
//! voxels, masked and unmasked; the value histogram against one computed
//! here; levels chosen or turned off; a missing level named.

use flexblock_partition::bricksrc::APRON;
use flexblock_partition::store::{Store, StoreBricks, StoreWriter, HISTOGRAM_BINS, VERSION};
use flexblock_partition::{BrickBuilder, BrickSource, SlabBuilder, VoxelData, VoxelType};
use flexblock_tests::pyramid::{halve, store_of};

/// Checks every record of level `level` against `want` (`dims` voxels):
/// payload and clamped apron, bit for bit (NaN as NaN).
fn check_level(dir: &std::path::Path, level: u32, dims: [u32; 3], want: &[u8]) {
    let src = StoreBricks::open_level(dir, level).expect("open level");
    let layout = *src.layout();
    assert_eq!(layout.dims, dims, "level {level} dims");
    let bpv = layout.voxel.bytes();
    let side = layout.record_side();
    let mut rec = vec![0u8; layout.record_bytes()];
    for i in 0..layout.tile_count() {
        let t = layout.tile_at(i);
        src.read_brick(t, &mut rec).expect("brick");
        for k in 0..side {
            for j in 0..side {
                for l in 0..side {
                    let p = [l, j, k].map(i64::from);
                    let v: [u32; 3] = std::array::from_fn(|a| {
                        (i64::from(t[a] * layout.tile) - i64::from(APRON) + p[a])
                            .clamp(0, i64::from(dims[a]) - 1) as u32
                    });
                    let wi = ((v[2] * dims[1] + v[1]) * dims[0] + v[0]) as usize * bpv;
                    let ri = ((k * side + j) * side + l) as usize * bpv;
                    assert_eq!(
                        &rec[ri..ri + bpv],
                        &want[wi..wi + bpv],
                        "level {level}, tile {t:?}, voxel {v:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn every_level_is_the_mean_of_its_children_for_every_type_masked_or_not() {
    let dims = [37, 29, 21];
    for (k, t) in VoxelType::ALL.iter().enumerate() {
        for masked in [false, true] {
            let dir = tempfile::tempdir().expect("dir");
            let level0 = store_of(dir.path(), *t, dims, masked, 977 + k as u64, None);
            let m = Store::open(dir.path()).expect("verifies").manifest;
            // 37 → 19 → 10 → 5: level 3 is the first within one 8³ tile.
            assert_eq!(m.levels.len(), 3, "{t} levels");
            assert_eq!(m.version, VERSION);
            let (mut d, mut v) = (dims, level0);
            for level in 1..=3 {
                (d, v) = halve(*t, d, &v);
                check_level(dir.path(), level, d, &v);
            }
            assert!(StoreBricks::open_level(dir.path(), 4).is_err());
        }
    }
}

/// A region of single voxels beside tile and level-voxel edges: every
/// level's tiles that hold any of them have records (none is taken for
/// empty), and the others read as 0.
#[test]
fn sparse_regions_keep_every_level_tile_that_holds_data() {
    let dims = [37u32, 29, 21];
    let n = (dims[0] * dims[1] * dims[2]) as usize;
    let bytes = flexblock_tests::pyramid::random_voxels(VoxelType::U16, n, 4242);
    let at = |x: u32, y: u32, z: u32| ((z * dims[1] + y) * dims[0] + x) as usize;
    let mut mask = vec![false; n];
    for (x, y, z) in [
        (7, 8, 15),
        (15, 0, 0),
        (31, 23, 7),
        (36, 28, 20),
        (8, 16, 3),
        (23, 7, 8),
    ] {
        mask[at(x, y, z)] = true;
    }
    let dir = tempfile::tempdir().expect("dir");
    let level0 = flexblock_tests::pyramid::write_store(
        dir.path(),
        VoxelType::U16,
        dims,
        &bytes,
        &mask,
        None,
    );
    let (mut d, mut v) = (dims, level0);
    for level in 1..=3 {
        (d, v) = halve(VoxelType::U16, d, &v);
        check_level(dir.path(), level, d, &v);
    }
}

#[test]
fn a_missing_level_names_the_levels_there_are_and_flexblock_pyramid() {
    let dir = tempfile::tempdir().expect("dir");
    store_of(dir.path(), VoxelType::U8, [9, 9, 9], false, 5, None);
    let e = StoreBricks::open_level(dir.path(), 3).expect_err("no level 3");
    assert!(
        e.to_string().contains("levels 0 to 1") && e.to_string().contains("flexblock pyramid"),
        "{e}"
    );
}

#[test]
fn the_histogram_counts_the_region_s_values() {
    let dir = tempfile::tempdir().expect("dir");
    let dims = [13, 11, 7];
    store_of(dir.path(), VoxelType::U16, dims, true, 31, None);
    let store = Store::open(dir.path()).expect("open");
    let h = store.manifest.histogram.clone().expect("histogram");
    assert_eq!(h.bins.len(), HISTOGRAM_BINS);
    // Brute force: the region's values, binned over their extremes.
    let mut vals = Vec::new();
    for z in 0..dims[2] {
        let (v, mask) = store.read_slice(z).expect("slice");
        let VoxelData::U16(v) = v else { panic!("u16") };
        vals.extend(
            v.iter()
                .zip(&mask)
                .filter(|(_, &m)| m)
                .map(|(&x, _)| f64::from(x)),
        );
    }
    let (lo, hi) = vals
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    assert_eq!((f64::from(h.min), f64::from(h.max)), (lo, hi));
    let mut want = vec![0u64; HISTOGRAM_BINS];
    for v in &vals {
        let b = (((v - lo) / (hi - lo)) * HISTOGRAM_BINS as f64) as usize;
        want[b.min(HISTOGRAM_BINS - 1)] += 1;
    }
    assert_eq!(h.bins, want);
    assert_eq!(h.bins.iter().sum::<u64>(), vals.len() as u64);
}

#[test]
fn levels_can_be_turned_off_and_chosen() {
    let dir = tempfile::tempdir().expect("dir");
    let [nx, ny, nz] = [20, 20, 20];
    for levels in [1u32, 0, 2] {
        let mut w = StoreWriter::create(
            dir.path(),
            [nx, ny, nz],
            VoxelType::U8,
            [1.0; 3],
            "test".into(),
            "mask".into(),
            8,
        )
        .expect("create");
        w.set_levels(levels).expect("levels");
        let mut bricks = BrickBuilder::new(nx, ny, 8);
        let mut slabs = SlabBuilder::new(nx, ny, 2, 6);
        let m = vec![true; (nx * ny) as usize];
        for z in 0..nz {
            w.add_slice(z, &VoxelData::U8(vec![7; (nx * ny) as usize]), &m)
                .expect("slice");
            slabs.push(z, &m);
            bricks.push(z, &m);
        }
        let (slabs, blocks) = slabs.finish_with_blocks();
        w.set_blocks(blocks);
        let m = w.finish(&slabs, bricks.finish()).expect("finish");
        assert_eq!(m.levels.len(), levels as usize);
        Store::open(dir.path()).expect("verifies");
        // Re-running replaces the other generation's level files too.
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .expect("ls")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        let level_files = names.iter().filter(|n| n.contains(".L")).count();
        assert_eq!(level_files, 2 * levels as usize, "{names:?}");
        assert!(!names.iter().any(|n| n.ends_with(".tmp")), "{names:?}");
    }
}
