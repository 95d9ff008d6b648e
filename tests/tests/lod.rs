//! Level-exact ray casting from the store's pyramid: `--lod N`'s path (a
//! level's bricks from the store, its grid `coarser`, samples 2^N times
//! farther apart) against the single-texture oracle of the level-N volume
//! the test builds with the brute-force mean (`flexblock_tests::pyramid`),
//! to 1e-6, for N = 0, 1, 2, perspective and orthographic, in several
//! passes; and three render nodes (a level-0 tree coarsened to the level)
//! against one node, early termination off.

use flexblock_engine::{
    BrickOptions, BrickRenderer, CompositeMethod, Device, Frame, Gradient, NodeRenderer,
};
use flexblock_partition::partitioners::TreeBuilder;
use flexblock_partition::store::StoreBricks;
use flexblock_partition::{procedural, Box3, BrickSource, Volume, VoxelData, VoxelType};
use flexblock_raytrace::{
    Camera, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use flexblock_tests::pyramid::{halve, write_store};
use flexblock_tests::{assert_images_close, gpu, slot_budget};
use glam::Vec3;
use std::sync::Arc;

const EXACT: f64 = 1e-6;
/// Odd sides: the last slice, row and column of each level average what
/// exists.
const DIMS: [u32; 3] = [41, 37, 35];

/// The demo volume cropped to `DIMS` as a store (mask: the non-zero
/// voxels) in `dir`; returns its level-0 bytes.
fn demo_store(dir: &std::path::Path) -> Vec<u8> {
    let v = procedural::demo(41);
    let VoxelData::U8(d) = &v.data else {
        panic!("u8 demo")
    };
    let [nx, ny, nz] = DIMS;
    let mut bytes = Vec::with_capacity((nx * ny * nz) as usize);
    for z in 0..nz {
        for y in 0..ny {
            let at = ((z * 41 + y) * 41) as usize;
            bytes.extend_from_slice(&d[at..at + nx as usize]);
        }
    }
    let mask: Vec<bool> = bytes.iter().map(|&b| b > 0).collect();
    write_store(dir, VoxelType::U8, DIMS, &bytes, &mask, None)
}

/// Level `level` of `level0` by the brute force, as a volume.
fn level_volume(level0: &[u8], level: u32) -> Volume {
    let (mut d, mut v) = (DIMS, level0.to_vec());
    for _ in 0..level {
        (d, v) = halve(VoxelType::U8, d, &v);
    }
    Volume::new(d, [1.0; 3], VoxelData::U8(v)).expect("volume")
}

fn tf() -> TransferFunction {
    TransferFunction::preset("default", 0.0, 255.0).expect("preset")
}

/// The frame of `--lod level`: the full-resolution view, samples `2^level`
/// times farther apart (opacity against the level-0 reference step).
fn frame(tf: &TransferFunction, projection: Projection, azimuth: f32, level: u32) -> Frame<'_> {
    let mut settings = RaycastSettings::for_spacing(1.0);
    settings.step *= (1u32 << level) as f32;
    settings.shading = Some(Phong::default());
    settings.ert_threshold = 1.0;
    Frame {
        camera: Camera::orbit(Vec3::ZERO, 80.0, azimuth, 25.0, projection),
        tf,
        settings,
        width: 40,
        height: 36,
    }
}

/// Exact options with room for `slots` bricks of `source` on `device`.
fn exact_slots(device: &Device, source: &dyn BrickSource, slots: u32) -> BrickOptions {
    BrickOptions {
        device_memory: Some(slot_budget(device, source, slots, false)),
        host_memory: 64 * source.layout().record_bytes() as u64,
        gradient: Gradient::Exact,
        ..BrickOptions::default()
    }
}

#[test]
fn each_level_renders_as_the_single_texture_of_its_brute_force_volume() {
    let dir = tempfile::tempdir().expect("dir");
    let level0 = demo_store(dir.path());
    let tf = tf();
    let base = VolumeGeometry::centered(DIMS, [1.0; 3]);
    for level in 0..=2u32 {
        let oracle = level_volume(&level0, level);
        // Voxel i of the level at (i + ½)·2^level − ½ full-resolution
        // voxels, written out here (the renderer's grid comes from
        // `coarser`).
        let f = (1u32 << level) as f32;
        let geo = VolumeGeometry {
            dims: oracle.dims,
            spacing: Vec3::splat(f),
            origin: base.origin + Vec3::splat(0.5 * f - 0.5),
        };
        let coarse = base.coarser(level, oracle.dims);
        let src: Arc<dyn BrickSource> =
            Arc::new(StoreBricks::open_level(dir.path(), level).expect("level"));
        assert_eq!(src.layout().dims, oracle.dims);
        let frames: Vec<Frame<'_>> = [
            (Projection::Perspective { fovy_deg: 40.0 }, 30.0),
            (Projection::Orthographic { height: 60.0 }, 200.0),
        ]
        .into_iter()
        .map(|(p, az)| frame(&tf, p, az, level))
        .collect();
        let mut g = gpu();
        let options = exact_slots(&g.device, src.as_ref(), 2);
        let bricked = g.render_bricked(Arc::clone(&src), coarse, &frames, options);
        for (i, (f, (img, stats))) in frames.iter().zip(bricked).enumerate() {
            let (single, _) = g.render_single(&oracle, geo, f);
            assert!(
                single.pixels.iter().any(|p| p[3] > 0.1),
                "level {level}: something drawn"
            );
            assert_images_close(&format!("lod{level}-{i}"), &img, &single, EXACT, EXACT);
            let bricks = src.ranges().data_tiles().len();
            assert!(
                bricks <= 2 || stats.passes > 2,
                "level {level}: several passes ({} for {bricks} bricks)",
                stats.passes
            );
            assert_eq!(stats.earlier_pass_hits, 0);
        }
    }
}

#[test]
fn three_nodes_at_a_level_equal_one_node() {
    let dir = tempfile::tempdir().expect("dir");
    demo_store(dir.path());
    let tf = tf();
    // Slabs across x at level 0, coarsened to each level: node 1's thin
    // cell x 13..14 is empty at level 2 (⌈13/4⌉ = ⌈14/4⌉ = 4).
    let full = Box3::from_dims(DIMS);
    let cut = |lo: u32, hi: u32| {
        let mut c = full;
        c.lo[0] = lo;
        c.hi[0] = hi;
        c
    };
    let slabs = |cells: &[(u32, u32, u32)]| {
        let mut tb = TreeBuilder::new();
        let leaves: Vec<u32> = cells
            .iter()
            .map(|&(lo, hi, node)| tb.leaf(cut(lo, hi), node, Vec::new()))
            .collect();
        let mut root = leaves[leaves.len() - 1];
        for k in (0..leaves.len() - 1).rev() {
            root = tb.inner(0, cells[k + 1].0, leaves[k], root);
        }
        tb.finish(full, root, "slabs".into()).expect("tree")
    };
    let tree = slabs(&[(0, 13, 0), (13, 14, 1), (14, 27, 1), (27, DIMS[0], 2)]);
    let thin = slabs(&[(0, 13, 0), (13, 14, 1), (14, DIMS[0], 2)]);
    let e = thin
        .coarsened(2)
        .expect_err("node 1 has nothing at level 2");
    assert!(e.to_string().contains("render node 1"), "{e}");
    let base = VolumeGeometry::centered(DIMS, [1.0; 3]);
    for level in 1..=2u32 {
        let src: Arc<dyn BrickSource> =
            Arc::new(StoreBricks::open_level(dir.path(), level).expect("level"));
        let geo = base.coarser(level, src.layout().dims);
        let g = gpu();
        let d = &g.device;
        let per_node = exact_slots(d, src.as_ref(), 2);
        let mut one = BrickRenderer::new(d, Arc::clone(&src), geo, per_node).expect("one");
        let total = BrickOptions {
            device_memory: per_node.device_memory.map(|b| b * 3),
            host_memory: per_node.host_memory * 3,
            ..per_node
        };
        let coarse = tree.coarsened(level).expect("coarsened");
        let mut many = NodeRenderer::new(
            d,
            Arc::clone(&src),
            geo,
            total,
            coarse,
            CompositeMethod::Chain,
        )
        .expect("nodes");
        for (i, p) in [
            Projection::Perspective { fovy_deg: 40.0 },
            Projection::Orthographic { height: 60.0 },
        ]
        .into_iter()
        .enumerate()
        {
            let f = frame(&tf, p, 70.0 + 90.0 * i as f32, level);
            let (reference, _) = one.render(d, &f).expect("one node");
            let (composite, _) = many.render(d, &f).expect("three nodes");
            assert_images_close(
                &format!("lod{level}-nodes-{i}"),
                &composite.image,
                &reference.image,
                EXACT,
                1e-5,
            );
        }
        one.destroy(d).expect("destroy");
        many.destroy(d).expect("destroy");
        g.assert_no_validation_messages();
    }
}
