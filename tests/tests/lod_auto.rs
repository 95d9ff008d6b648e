//! `--lod auto`: every sample at the level its pixel footprint wants, in
//! one pass from what the pool holds, rays requesting what they miss.
//! Against the CPU reference with its own footprint and level code
//! (`flexblock_tests::lod_reference`) over brute-force levels: the
//! converged frame across four levels, the first frame with only the
//! pinned level resident, and the wanted set its rays request; against
//! the exact multipass renderer bit for bit where level 0 is wanted
//! everywhere; convergence under a small stream budget; and a one-voxel
//! feature that only level 0 shows.

use flexblock_engine::{BrickOptions, Frame, Gradient, LodOptions, LodRenderer, LodStats};
use flexblock_partition::store::StoreBricks;
use flexblock_partition::{procedural, BrickSource, Volume, VoxelData, VoxelType};
use flexblock_raytrace::{
    Camera, Image, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use flexblock_tests::lod_reference::Levels;
use flexblock_tests::pyramid::{halve, write_store};
use flexblock_tests::{assert_images_close, gpu, slot_budget};
use glam::Vec3;
use std::collections::BTreeSet;
use std::sync::Arc;

const N: u32 = 64;
const SIZE: (u32, u32) = (48, 40);

/// A store of `bytes` (N³ u8, mask: non-zero) with its levels, and the
/// brute-force level volumes.
fn store(dir: &std::path::Path, bytes: &[u8]) -> (Vec<Arc<dyn BrickSource>>, Vec<Volume>) {
    let mask: Vec<bool> = bytes.iter().map(|&b| b > 0).collect();
    let level0 = write_store(dir, VoxelType::U8, [N; 3], bytes, &mask, None);
    let levels = StoreBricks::open(dir)
        .expect("open")
        .manifest()
        .levels
        .len()
        + 1;
    let (mut d, mut v) = ([N; 3], level0);
    let mut volumes = Vec::new();
    let mut sources: Vec<Arc<dyn BrickSource>> = Vec::new();
    for l in 0..levels {
        volumes.push(Volume::new(d, [1.0; 3], VoxelData::U8(v.clone())).expect("volume"));
        sources.push(Arc::new(
            StoreBricks::open_level(dir, l as u32).expect("level"),
        ));
        (d, v) = halve(VoxelType::U8, d, &v);
    }
    (sources, volumes)
}

fn demo_bytes() -> Vec<u8> {
    match procedural::demo(N).data {
        VoxelData::U8(d) => d,
        _ => panic!("u8 demo"),
    }
}

/// The demo volume's store (with its levels) and level 0's placement.
fn demo_store(dir: &std::path::Path) -> (Vec<Arc<dyn BrickSource>>, VolumeGeometry) {
    let (sources, _) = store(dir, &demo_bytes());
    (sources, VolumeGeometry::centered([N; 3], [1.0; 3]))
}

/// The test view of `tf` at `distance`, shaded, early termination `ert`.
fn frame_at(tf: &TransferFunction, distance: f32, ert: f32) -> Frame<'_> {
    Frame {
        camera: camera(distance),
        tf,
        settings: settings(ert),
        width: SIZE.0,
        height: SIZE.1,
    }
}

fn tf() -> TransferFunction {
    TransferFunction::preset("default", 0.0, 255.0).expect("preset")
}

fn settings(ert: f32) -> RaycastSettings {
    let mut s = RaycastSettings::for_spacing(1.0);
    s.shading = Some(Phong::default());
    s.ert_threshold = ert;
    s
}

fn camera(distance: f32) -> Camera {
    Camera::orbit(
        Vec3::ZERO,
        distance,
        30.0,
        20.0,
        Projection::Perspective { fovy_deg: 40.0 },
    )
}

fn options(
    device: &flexblock_engine::Device,
    src: &dyn BrickSource,
    slots: u32,
    bias: f32,
) -> LodOptions {
    LodOptions {
        device_memory: Some(slot_budget(device, src, slots, false)),
        tf_table: None,
        bias,
        stream_bytes: 1 << 30,
        gradient: Gradient::Exact,
        ..LodOptions::default()
    }
}

/// A frame's image, figures and requests (level, tile).
type Shot = (Image, LodStats, Vec<(usize, usize)>);

/// Renders frames until one converges (at most `max`): every frame's
/// image, figures and requests.
fn converge(
    r: &mut LodRenderer,
    device: &flexblock_engine::Device,
    frame: &Frame<'_>,
    max: usize,
) -> Vec<Shot> {
    let mut out = Vec::new();
    for _ in 0..max {
        let (img, stats) = r.render(device, frame).expect("lod frame");
        let done = stats.converged;
        out.push((img.image, stats, r.last_requests()));
        if done {
            break;
        }
    }
    out
}

#[test]
fn auto_equals_the_cpu_reference_across_levels_from_the_pinned_level_up() {
    let dir = tempfile::tempdir().expect("dir");
    let (sources, volumes) = store(dir.path(), &demo_bytes());
    assert_eq!(sources.len(), 4, "64³ in 8³ tiles: levels 0..=3");
    let base = VolumeGeometry::centered([N; 3], [1.0; 3]);
    let reference = Levels::new(&volumes, base, 8);
    let (tf, s, cam, bias) = (tf(), settings(1.0), camera(50.0), 2.8);
    let frame = Frame {
        camera: cam,
        tf: &tf,
        settings: s,
        width: SIZE.0,
        height: SIZE.1,
    };
    let converged = reference.render(&cam, &tf, &s, SIZE, bias, None);
    let levels_in_view = converged.per_level.iter().filter(|&&n| n > 0).count();
    assert!(
        levels_in_view >= 3,
        "the view spans 3 levels: {:?}",
        converged.per_level
    );
    let g = gpu();
    let device = &g.device;
    let mut r = LodRenderer::new(
        device,
        sources.clone(),
        base,
        options(device, sources[0].as_ref(), 700, bias),
    )
    .expect("renderer");
    let pinned = r.pinned_level();
    assert!(
        pinned >= 2,
        "a sixteenth of 700 slots pins levels 2 and 3 (8 + 1 bricks)"
    );
    let frames = converge(&mut r, device, &frame, 8);
    r.destroy(device).expect("destroy");
    // Frame 0: only the pinned levels are resident; positions and opacity
    // follow the wanted level, the data is the finest pinned level's.
    let pinned_only = reference.render(&cam, &tf, &s, SIZE, bias, Some(pinned));
    let (_, apart) = pinned_only
        .image
        .compare(&converged.image)
        .expect("same size");
    assert!(
        apart > 1e-2,
        "the pinned levels alone look different: max abs {apart}"
    );
    let (first, first_stats, first_requests) = &frames[0];
    assert_images_close("lod-auto-pinned", first, &pinned_only.image, 1e-5, 1e-5);
    assert!(first_stats.samples_fallback > 0);
    let requested: BTreeSet<(usize, usize)> = first_requests.iter().copied().collect();
    let wanted: BTreeSet<(usize, usize)> = converged
        .wanted
        .iter()
        .copied()
        .filter(|&(l, _)| l < pinned)
        .collect();
    assert_eq!(
        requested, wanted,
        "the first frame requests the reference's wanted set"
    );
    assert_eq!(first_stats.lod_requests_dropped, 0);
    let (last, last_stats, _) = frames.last().expect("a frame");
    assert!(
        last_stats.converged,
        "converged within {} frames",
        frames.len()
    );
    assert_eq!(last_stats.samples_fallback, 0);
    let sampled = last_stats.levels_sampled.iter().filter(|&&n| n > 0).count();
    assert!(
        sampled >= 3,
        "levels sampled {:?}",
        last_stats.levels_sampled
    );
    assert!(
        converged.image.pixels.iter().any(|p| p[3] > 0.2),
        "something drawn"
    );
    assert_images_close("lod-auto-converged", last, &converged.image, 1e-5, 1e-5);
    g.assert_no_validation_messages();
}

#[test]
fn auto_wanting_level_0_everywhere_equals_the_exact_multipass_render_bit_for_bit() {
    let dir = tempfile::tempdir().expect("dir");
    let (sources, base) = demo_store(dir.path());
    let tf = tf();
    let frame = frame_at(&tf, 90.0, 0.99);
    let mut g = gpu();
    let mut r = {
        let device = &g.device;
        LodRenderer::new(
            device,
            sources.clone(),
            base,
            options(device, sources[0].as_ref(), 700, -30.0),
        )
        .expect("renderer")
    };
    let frames = converge(&mut r, &g.device, &frame, 6);
    r.destroy(&g.device).expect("destroy");
    let (img, stats, _) = frames.last().expect("a frame");
    assert!(stats.converged);
    assert!(
        stats.levels_sampled[1..].iter().all(|&n| n == 0),
        "{:?}",
        stats.levels_sampled
    );
    let exact = BrickOptions {
        device_memory: Some(slot_budget(&g.device, sources[0].as_ref(), 3, false)),
        gradient: Gradient::Exact,
        tf_table: None,
        ..BrickOptions::default()
    };
    let multipass = g.render_bricked(
        Arc::clone(&sources[0]),
        base,
        std::slice::from_ref(&frame),
        exact,
    );
    let (oracle, ostats) = &multipass[0];
    assert!(ostats.passes > 2, "the oracle ran in several passes");
    assert_images_close("lod-auto-level0", img, oracle, 1e-300, 1e-300);
    g.assert_no_validation_messages();
}

#[test]
fn a_small_stream_budget_converges_on_what_was_requested_and_equals_a_preloaded_render() {
    let dir = tempfile::tempdir().expect("dir");
    let (sources, base) = demo_store(dir.path());
    let tf = tf();
    let frame = frame_at(&tf, 50.0, 1.0);
    let brick = sources[0].layout().record_voxels() as u64;
    let per_frame = 6u64;
    let g = gpu();
    let device = &g.device;
    let mut small = options(device, sources[0].as_ref(), 700, 2.8);
    small.stream_bytes = per_frame * brick;
    let mut r = LodRenderer::new(device, sources.clone(), base, small).expect("renderer");
    let frames = converge(&mut r, device, &frame, 64);
    let pinned = r.pinned_level();
    let resident: BTreeSet<(usize, usize)> = r
        .resident()
        .into_iter()
        .filter(|&(l, _)| l < pinned)
        .collect();
    r.destroy(device).expect("destroy");
    let (img, stats, _) = frames.last().expect("a frame");
    assert!(stats.converged);
    let wanted = resident.len() as u64;
    let bound = wanted.div_ceil(per_frame) + 3;
    assert!(
        frames.len() as u64 <= bound,
        "{} frames to converge on {wanted} bricks at {per_frame} a frame",
        frames.len()
    );
    assert!(
        frames[1..]
            .iter()
            .all(|f| f.1.lod_bytes_uploaded <= per_frame * brick),
        "the pinned levels' first upload aside, at most {per_frame} bricks a frame"
    );
    let requested: BTreeSet<(usize, usize)> =
        frames.iter().flat_map(|f| f.2.iter().copied()).collect();
    assert!(
        resident.is_subset(&requested),
        "every resident brick was requested"
    );
    let mut r = LodRenderer::new(
        device,
        sources.clone(),
        base,
        options(device, sources[0].as_ref(), 700, 2.8),
    )
    .expect("renderer");
    let preloaded = converge(&mut r, device, &frame, 4);
    r.destroy(device).expect("destroy");
    assert_eq!(
        preloaded.len(),
        2,
        "all requested at once: pinned only, then converged"
    );
    assert_images_close("lod-auto-budget", img, &preloaded[1].0, 1e-300, 1e-300);
    g.assert_no_validation_messages();
}

#[test]
fn a_one_voxel_feature_invisible_at_level_1_appears_once_converged() {
    let dir = tempfile::tempdir().expect("dir");
    // A plane one voxel thin at x = 33 of 250, all else 0: level 1 averages
    // it to 125, which the transfer function leaves transparent.
    let mut bytes = vec![0u8; (N * N * N) as usize];
    for z in 8..56 {
        for y in 8..56 {
            bytes[((z * N + y) * N + 33) as usize] = 250;
        }
    }
    let (sources, _) = store(dir.path(), &bytes);
    let base = VolumeGeometry::centered([N; 3], [1.0; 3]);
    let tf = TransferFunction::preset("ramp", 200.0, 255.0).expect("preset");
    let cam = Camera::orbit(
        Vec3::ZERO,
        80.0,
        90.0,
        0.0,
        Projection::Perspective { fovy_deg: 40.0 },
    );
    let frame = Frame {
        camera: cam,
        tf: &tf,
        settings: settings(1.0),
        width: SIZE.0,
        height: SIZE.1,
    };
    let g = gpu();
    let device = &g.device;
    // Level 0 wanted over the whole volume (bias −30).
    let mut r = LodRenderer::new(
        device,
        sources.clone(),
        base,
        options(device, sources[0].as_ref(), 700, -30.0),
    )
    .expect("renderer");
    let frames = converge(&mut r, device, &frame, 8);
    r.destroy(device).expect("destroy");
    let alpha = |i: &Image| i.pixels.iter().map(|p| p[3]).fold(0.0f32, f32::max);
    assert!(
        alpha(&frames[0].0) < 1e-6,
        "level 3 shows nothing: {}",
        alpha(&frames[0].0)
    );
    let (img, stats, _) = frames.last().expect("a frame");
    assert!(stats.converged);
    assert!(alpha(img) > 0.5, "the plane appears: {}", alpha(img));
    g.assert_no_validation_messages();
}

#[test]
fn three_nodes_converged_equal_one_node_converged() {
    use flexblock_engine::{CompositeMethod, LodNodes};
    use flexblock_partition::partitioners::TreeBuilder;
    use flexblock_partition::Box3;
    let dir = tempfile::tempdir().expect("dir");
    let (sources, base) = demo_store(dir.path());
    // Slabs across x (faces at 21 and 40 cut level-0 tiles and every
    // coarser one), and a y cut inside node 1's slab: nodes 0, 1, 2.
    let full = Box3::from_dims([N; 3]);
    let mut tb = TreeBuilder::new();
    let b = |lo: [u32; 3], hi: [u32; 3]| Box3::new(lo, hi);
    let a = tb.leaf(b([0, 0, 0], [21, N, N]), 0, Vec::new());
    let m0 = tb.leaf(b([21, 0, 0], [40, 30, N]), 1, Vec::new());
    let m1 = tb.leaf(b([21, 30, 0], [40, N, N]), 1, Vec::new());
    let c = tb.leaf(b([40, 0, 0], [N, N, N]), 2, Vec::new());
    let mid = tb.inner(1, 30, m0, m1);
    let right = tb.inner(0, 40, mid, c);
    let root = tb.inner(0, 21, a, right);
    let tree = tb.finish(full, root, "slabs".into()).expect("tree");
    let tf = tf();
    let g = gpu();
    let device = &g.device;
    for (i, projection) in [
        Projection::Perspective { fovy_deg: 40.0 },
        Projection::Orthographic { height: 90.0 },
    ]
    .into_iter()
    .enumerate()
    {
        let cam = Camera::orbit(Vec3::ZERO, 50.0, 70.0 + 90.0 * i as f32, 20.0, projection);
        let frame = Frame {
            camera: cam,
            tf: &tf,
            settings: settings(1.0),
            width: SIZE.0,
            height: SIZE.1,
        };
        let opts = options(device, sources[0].as_ref(), 700, 2.8);
        let mut one = LodRenderer::new(device, sources.clone(), base, opts).expect("one");
        let single = converge(&mut one, device, &frame, 16);
        one.destroy(device).expect("destroy");
        let total = LodOptions {
            device_memory: opts.device_memory.map(|m| m * 3),
            ..opts
        };
        let mut many = LodNodes::new(
            device,
            &sources,
            base,
            total,
            tree.clone(),
            CompositeMethod::Chain,
        )
        .expect("nodes");
        let mut last = None;
        for _ in 0..16 {
            let (img, stats) = many.render(device, &frame).expect("three nodes");
            let done = stats.converged;
            last = Some((img.image, stats));
            if done {
                break;
            }
        }
        many.destroy(device).expect("destroy");
        let (img, stats) = last.expect("a frame");
        assert!(stats.converged, "three nodes converged");
        assert!(
            stats.images >= 3,
            "every node drew: {} images",
            stats.images
        );
        let (reference, rstats, _) = single.last().expect("a frame");
        assert!(rstats.converged);
        let sampled = stats.levels_sampled.iter().filter(|&&n| n > 0).count();
        assert!(
            i == 1 || sampled >= 2,
            "perspective spans levels: {:?}",
            stats.levels_sampled
        );
        assert_images_close(&format!("lod-auto-nodes-{i}"), &img, reference, 1e-6, 1e-5);
    }
    g.assert_no_validation_messages();
}

/// The viewer alternates sizes (coarse frames while the camera moves):
/// every frame of a size equals the first of that size, however often the
/// targets were remade (their freed handles come back, so the descriptor
/// sets must be keyed by the targets' generation, not by a handle).
#[test]
fn frames_of_alternating_sizes_keep_their_own_targets() {
    let dir = tempfile::tempdir().expect("dir");
    let (sources, base) = demo_store(dir.path());
    let tf = tf();
    let g = gpu();
    let device = &g.device;
    let mut r = LodRenderer::new(
        device,
        sources.clone(),
        base,
        options(device, sources[0].as_ref(), 700, -30.0),
    )
    .expect("renderer");
    let frame = |w: u32, h: u32| Frame {
        camera: camera(90.0),
        tf: &tf,
        settings: settings(0.99),
        width: w,
        height: h,
    };
    let sizes = [(48u32, 40u32), (24, 20)];
    // Converge once at each size, then alternate.
    let mut first: Vec<Image> = Vec::new();
    for &(w, h) in &sizes {
        let shots = converge(&mut r, device, &frame(w, h), 8);
        first.push(shots.last().expect("a frame").0.clone());
    }
    for k in 0..12 {
        let (w, h) = sizes[k % 2];
        // As the viewer does: frames left on the GPU (a new image each),
        // and what earlier frames released freed as it goes.
        let (gpu_image, _) = r.render_on_gpu(device, &frame(w, h)).expect("frame");
        let mut img = Image::new(w, h);
        img.pixels = device.download_rgba32f(&gpu_image).expect("download");
        device.release_image_after(gpu_image, device.last_submission());
        device.wait_idle().expect("idle");
        device.collect_garbage();
        assert_images_close(
            &format!("lod-sizes-{k}"),
            &img,
            &first[k % 2],
            1e-300,
            1e-300,
        );
    }
    r.destroy(device).expect("destroy");
    g.assert_no_validation_messages();
}
