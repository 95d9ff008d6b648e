//! Render nodes and sort-last compositing (docs/algorithms.md §13) against the
//! one-node bricked render (itself tested against the single texture), on
//! lavapipe with validation on: random flex-block trees with cuts through
//! tiles and nodes holding non-contiguous cells, random views (orthographic,
//! perspective, the eye inside, the eye on a cut plane), budgets forcing
//! multipass; chain = tree; with early termination each node's error stays
//! within 1 − threshold; the order of images matters; a node off screen
//! costs no composite step.

use flexblock_engine::bricks::Region;
use flexblock_engine::{
    BrickOptions, BrickRenderer, CompositeMethod, Compositor, Frame, Gradient, Layer, NodeRenderer,
};
use flexblock_partition::partitioners::{FlexBlockTree, TreeBuilder};
use flexblock_partition::{procedural, Box3, BrickSource, Volume, VolumeBricks};
use flexblock_raytrace::{
    Camera, ControlPoint, Image, Phong, Projection, RaycastSettings, TransferFunction,
    VolumeGeometry,
};
use flexblock_tests::{assert_images_close, gpu, slot_budget};
use glam::Vec3;
use std::sync::Arc;

const EXACT: f64 = 1e-6;

fn rng(seed: &mut u64) -> u64 {
    *seed ^= *seed << 13;
    *seed ^= *seed >> 7;
    *seed ^= *seed << 17;
    *seed >> 16
}

fn unit(seed: &mut u64) -> f32 {
    (rng(seed) % (1 << 24)) as f32 / (1u64 << 24) as f32
}

/// A random flex-block tree of `cells` cells over `dims`, cut at any
/// voxel (through tiles or on their faces), cells dealt to `nodes` nodes
/// at random (so a node's cells need not be contiguous in the order).
fn random_tree(dims: [u32; 3], cells: usize, nodes: u32, seed: &mut u64) -> FlexBlockTree {
    fn split(
        tb: &mut TreeBuilder,
        b: Box3,
        cells: usize,
        nodes: u32,
        seed: &mut u64,
        next: &mut u32,
    ) -> u32 {
        let axes: Vec<usize> = (0..3).filter(|&a| b.hi[a] - b.lo[a] >= 2).collect();
        if cells <= 1 || axes.is_empty() {
            // Every node gets a cell first, then at random.
            let node = if *next < nodes {
                *next
            } else {
                (rng(seed) % u64::from(nodes)) as u32
            };
            *next += 1;
            return tb.leaf(b, node, Vec::new());
        }
        let a = axes[(rng(seed) % axes.len() as u64) as usize];
        let cut = b.lo[a] + 1 + (rng(seed) % u64::from(b.hi[a] - b.lo[a] - 1)) as u32;
        let (mut l, mut h) = (b, b);
        l.hi[a] = cut;
        h.lo[a] = cut;
        let left = cells / 2;
        let lo = split(tb, l, left, nodes, seed, next);
        let hi = split(tb, h, cells - left, nodes, seed, next);
        tb.inner(a as u8, cut, lo, hi)
    }
    let mut tb = TreeBuilder::new();
    let bounds = Box3::from_dims(dims);
    let mut next = 0;
    let root = split(&mut tb, bounds, cells, nodes, seed, &mut next);
    tb.finish(bounds, root, "random".into()).expect("tree")
}

fn settings(shading: bool, ert: f32) -> RaycastSettings {
    let mut s = RaycastSettings::for_spacing(1.0);
    s.shading = shading.then(Phong::default);
    s.ert_threshold = ert;
    s
}

/// Room for `slots` bricks per node (many passes when small).
fn options(d: &flexblock_engine::Device, source: &dyn BrickSource, slots: u32) -> BrickOptions {
    let l = source.layout();
    let budget = slot_budget(d, source, slots, false);
    BrickOptions {
        device_memory: Some(budget),
        host_memory: 64 * l.record_bytes() as u64,
        skipping: true,
        readers: 1,
        gradient: Gradient::Exact,
        ..BrickOptions::default()
    }
}

fn tf_soft() -> TransferFunction {
    TransferFunction::new(
        "soft",
        vec![
            ControlPoint {
                value: 0.0,
                rgba: [0.0, 0.0, 0.0, 0.0],
            },
            ControlPoint {
                value: 60.0,
                rgba: [0.9, 0.5, 0.2, 0.05],
            },
            ControlPoint {
                value: 255.0,
                rgba: [0.3, 0.6, 1.0, 0.3],
            },
        ],
    )
    .expect("tf")
}

/// Renders `frames` with one node and with `tree`'s nodes (chain and
/// tree compositing); checks both against the one node and each other.
/// Returns the node renders' image counts.
fn check(
    name: &str,
    v: &Volume,
    tree: &FlexBlockTree,
    frames: &[Frame<'_>],
    slots: u32,
) -> Vec<usize> {
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(v, 16, name.into()).expect("bricks"));
    let nodes = tree
        .cells
        .iter()
        .map(|c| c.node as u64 + 1)
        .max()
        .unwrap_or(1);
    let g = gpu();
    let d = &g.device;
    let per_node = options(d, src.as_ref(), slots);
    let mut one = BrickRenderer::new(d, Arc::clone(&src), geo, per_node).expect("one node");
    let total = BrickOptions {
        device_memory: per_node.device_memory.map(|b| b * nodes),
        host_memory: per_node.host_memory * nodes,
        ..per_node
    };
    let mut many = NodeRenderer::new(
        d,
        Arc::clone(&src),
        geo,
        total,
        tree.clone(),
        CompositeMethod::Chain,
    )
    .expect("nodes");
    let mut images = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        let (reference, _) = one.render(d, f).expect("one-node render");
        many.set_method(CompositeMethod::Chain);
        let (chain, stats) = many.render(d, f).expect("chain");
        many.set_method(CompositeMethod::Tree);
        let (treed, tstats) = many.render(d, f).expect("tree");
        let tag = format!("{name}-{i}");
        assert_images_close(
            &format!("{tag}-chain"),
            &chain.image,
            &reference.image,
            EXACT,
            1e-5,
        );
        assert_images_close(
            &format!("{tag}-tree"),
            &treed.image,
            &reference.image,
            EXACT,
            1e-5,
        );
        assert_images_close(
            &format!("{tag}-chain-vs-tree"),
            &chain.image,
            &treed.image,
            EXACT,
            1e-5,
        );
        assert_eq!(stats.images, tstats.images);
        assert_eq!(
            stats.composite.steps, stats.images,
            "{tag}: chain, one step per image"
        );
        assert_eq!(
            tstats.composite.steps,
            tstats.images.saturating_sub(1),
            "{tag}: tree, one step per pair"
        );
        // The frame's GPU figures, recomputed from its images' own times
        // (not from the per-node sums they are made of).
        let mut per_node = vec![0.0f64; stats.nodes.len()];
        for r in &stats.runs {
            per_node[r.node as usize] += r.gpu_ms;
        }
        for (n, (node, want)) in stats.nodes.iter().zip(&per_node).enumerate() {
            assert!(
                (node.gpu_ms - want).abs() < 1e-9,
                "{tag}: node {n}'s GPU ms"
            );
        }
        let comp = stats.composite.gpu_ms.unwrap_or(0.0);
        let serial = stats.runs.iter().map(|r| r.gpu_ms).sum::<f64>() + comp;
        let slowest = per_node.iter().copied().fold(0.0, f64::max);
        let parallel = slowest + stats.composite.critical_ms.unwrap_or(0.0);
        assert!(
            (stats.serial_gpu_ms - serial).abs() < 1e-9,
            "{tag}: serial GPU ms"
        );
        assert!(
            (stats.parallel_gpu_ms - parallel).abs() < 1e-9,
            "{tag}: parallel GPU ms"
        );
        assert_eq!(stats.runs.len(), stats.images, "{tag}: one run per image");
        images.push(stats.images);
    }
    one.destroy(d).expect("destroy");
    many.destroy(d).expect("destroy");
    g.assert_no_validation_messages();
    images
}

#[test]
fn random_trees_and_views_composite_to_the_one_node_image() {
    let v = procedural::demo(40);
    let tf = tf_soft();
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    for (t, &(cells, nodes)) in [(2usize, 2u32), (5, 3), (7, 4)].iter().enumerate() {
        let tree = random_tree(v.dims, cells, nodes, &mut seed);
        // A cut plane of the tree, in world units, for an eye on it.
        let (axis, cut) = tree
            .nodes
            .iter()
            .find_map(|n| match *n {
                flexblock_partition::partitioners::TreeNode::Inner { axis, cut, .. } => {
                    Some((axis as usize, cut))
                }
                _ => None,
            })
            .expect("an inner node");
        let mut on_plane = Vec3::new(5.0, -3.0, 60.0);
        on_plane[axis] = geo.origin[axis] + (cut as f32 - 0.5) * geo.spacing[axis];
        let mut target = Vec3::ZERO;
        target[axis] = on_plane[axis];
        let mut cams = vec![
            Camera::orbit(
                Vec3::ZERO,
                75.0,
                360.0 * unit(&mut seed),
                120.0 * unit(&mut seed) - 60.0,
                Projection::Perspective { fovy_deg: 45.0 },
            ),
            Camera::orbit(
                Vec3::ZERO,
                80.0,
                360.0 * unit(&mut seed),
                120.0 * unit(&mut seed) - 60.0,
                Projection::Orthographic { height: 70.0 },
            ),
            // Inside the volume.
            Camera {
                eye: Vec3::new(2.0, -3.0, 4.0),
                target: Vec3::new(-12.0, 6.0, -15.0),
                up: Vec3::Y,
                projection: Projection::Perspective { fovy_deg: 75.0 },
            },
        ];
        if axis != 2 || on_plane.z != target.z {
            cams.push(Camera {
                eye: on_plane,
                target,
                up: if axis == 1 { Vec3::X } else { Vec3::Y },
                projection: Projection::Perspective { fovy_deg: 50.0 },
            });
        }
        let frames: Vec<Frame<'_>> = cams
            .iter()
            .enumerate()
            .map(|(i, &camera)| Frame {
                camera,
                tf: &tf,
                settings: settings(i % 2 == 0, 1.0),
                width: 40,
                height: 40,
            })
            .collect();
        // 2 slots per node: many passes.
        let images = check(&format!("random-tree-{t}"), &v, &tree, &frames, 2);
        assert!(images.iter().any(|&n| n >= 2), "{images:?}");
    }
}

/// Reads a region image back through a one-layer chain composite.
fn host_image(
    d: &flexblock_engine::Device,
    c: &mut Compositor,
    img: flexblock_engine::bricks::RegionImage,
    size: u32,
) -> Image {
    c.composite(
        d,
        vec![Layer {
            image: img.image,
            rect: img.rect,
        }],
        (size, size),
        CompositeMethod::Chain,
    )
    .expect("composite")
    .0
}

#[test]
fn with_early_termination_each_node_stays_within_one_minus_threshold() {
    let v = procedural::demo(40);
    let dense = TransferFunction::preset("default", 0.0, 255.0).expect("preset");
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 16, "ert".into()).expect("bricks"));
    let g = gpu();
    let d = &g.device;
    let o = options(d, src.as_ref(), 8);
    let mut r = BrickRenderer::new(d, Arc::clone(&src), geo, o).expect("renderer");
    let mut c = Compositor::new(d).expect("compositor");
    let camera = Camera::orbit(
        Vec3::ZERO,
        75.0,
        30.0,
        20.0,
        Projection::Perspective { fovy_deg: 45.0 },
    );
    let halves = [
        Region::new(vec![Box3::new([0, 0, 0], [17, 40, 40])]).expect("region"),
        Region::new(vec![Box3::new([17, 0, 0], [40, 40, 40])]).expect("region"),
    ];
    let mut changed = false;
    for threshold in [0.9f32, 0.6] {
        for (h, region) in halves.iter().enumerate() {
            let mut images = Vec::new();
            for ert in [1.0, threshold] {
                let f = Frame {
                    camera,
                    tf: &dense,
                    settings: settings(false, ert),
                    width: 40,
                    height: 40,
                };
                let img = r
                    .render_region(d, &f, region)
                    .expect("render")
                    .expect("on screen");
                images.push(host_image(d, &mut c, img, 40));
            }
            let max = images[0]
                .pixels
                .iter()
                .zip(&images[1].pixels)
                .flat_map(|(a, b)| (0..4).map(move |k| (a[k] - b[k]).abs()))
                .fold(0.0f32, f32::max);
            println!("half {h}, threshold {threshold}: max error {max:.4}");
            assert!(
                max <= 1.0 - threshold + 1e-5,
                "half {h}: error {max} over 1 - {threshold}"
            );
            changed |= max > 0.0;
        }
    }
    assert!(changed, "termination changed nothing (the test is void)");
    r.destroy(d).expect("destroy");
    c.destroy(d);
    g.assert_no_validation_messages();
}

#[test]
fn swapping_two_node_images_changes_the_composite() {
    // A cloud through the middle: the halves overlap on screen.
    let v = procedural::cloud(40, 7);
    let tf = tf_soft();
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 16, "swap".into()).expect("bricks"));
    let g = gpu();
    let d = &g.device;
    let mut r = BrickRenderer::new(d, Arc::clone(&src), geo, options(d, src.as_ref(), 16))
        .expect("renderer");
    let mut c = Compositor::new(d).expect("compositor");
    // Looking down −z: the near half (z ≥ 20) is in front.
    let f = Frame {
        camera: Camera {
            eye: Vec3::new(0.0, 0.0, 90.0),
            target: Vec3::ZERO,
            up: Vec3::Y,
            projection: Projection::Orthographic { height: 50.0 },
        },
        tf: &tf,
        settings: settings(false, 1.0),
        width: 32,
        height: 32,
    };
    let near = Region::new(vec![Box3::new([0, 0, 20], [40, 40, 40])]).expect("near");
    let far = Region::new(vec![Box3::new([0, 0, 0], [40, 40, 20])]).expect("far");
    let mut composite = |first: &Region, second: &Region| {
        let a = r
            .render_region(d, &f, first)
            .expect("a")
            .expect("on screen");
        let b = r
            .render_region(d, &f, second)
            .expect("b")
            .expect("on screen");
        let layers = vec![
            Layer {
                image: a.image,
                rect: a.rect,
            },
            Layer {
                image: b.image,
                rect: b.rect,
            },
        ];
        c.composite(d, layers, (32, 32), CompositeMethod::Tree)
            .expect("composite")
            .0
    };
    let right = composite(&near, &far);
    let wrong = composite(&far, &near);
    let (one, _) = r.render(d, &f).expect("one");
    assert_images_close("in-order", &right, &one.image, EXACT, 1e-5);
    let (rmse, _) = wrong.compare(&one.image).expect("same size");
    println!("swapped order: RMSE {rmse:.3e} against the right image");
    assert!(
        rmse > 1e-3,
        "the swapped order gave the same image (RMSE {rmse:.3e})"
    );
    r.destroy(d).expect("destroy");
    c.destroy(d);
    g.assert_no_validation_messages();
}

#[test]
fn a_node_off_screen_costs_no_composite_step() {
    let v = procedural::demo(40);
    let tf = tf_soft();
    // Four slabs along x, one per node.
    let mut tb = TreeBuilder::new();
    let b = Box3::from_dims(v.dims);
    let slab = |x0: u32, x1: u32| Box3::new([x0, 0, 0], [x1, 40, 40]);
    let l0 = tb.leaf(slab(0, 10), 0, Vec::new());
    let l1 = tb.leaf(slab(10, 20), 1, Vec::new());
    let l2 = tb.leaf(slab(20, 30), 2, Vec::new());
    let l3 = tb.leaf(slab(30, 40), 3, Vec::new());
    let a = tb.inner(0, 10, l0, l1);
    let c = tb.inner(0, 30, l2, l3);
    let root = tb.inner(0, 20, a, c);
    let tree = tb.finish(b, root, "slabs".into()).expect("tree");
    // A narrow view down −z of the high-x edge: the low slabs are off screen.
    let camera = Camera {
        eye: Vec3::new(16.0, 0.0, 80.0),
        target: Vec3::new(16.0, 0.0, 0.0),
        up: Vec3::Y,
        projection: Projection::Perspective { fovy_deg: 8.0 },
    };
    let frames = [Frame {
        camera,
        tf: &tf,
        settings: settings(true, 1.0),
        width: 32,
        height: 32,
    }];
    let images = check("off-screen", &v, &tree, &frames, 4);
    assert!(images[0] < 4, "every slab composited: {images:?}");
    assert!(images[0] >= 1, "{images:?}");
}

#[test]
fn nodes_take_turns_on_one_pool_when_their_shares_are_too_small() {
    let v = procedural::demo(40);
    let tf = tf_soft();
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 16, "turns".into()).expect("bricks"));
    let mut seed = 0x1234_5678_9abc_def1u64;
    let tree = random_tree(v.dims, 6, 6, &mut seed);
    let g = gpu();
    let d = &g.device;
    // Room for 5 slots in all: under 4 per node for 6 nodes.
    let o = options(d, src.as_ref(), 5);
    let mut one = BrickRenderer::new(d, Arc::clone(&src), geo, o).expect("one");
    let mut many =
        NodeRenderer::new(d, Arc::clone(&src), geo, o, tree, CompositeMethod::Tree).expect("nodes");
    assert!(many.takes_turns());
    let f = Frame {
        camera: Camera::orbit(
            Vec3::ZERO,
            75.0,
            130.0,
            35.0,
            Projection::Perspective { fovy_deg: 45.0 },
        ),
        tf: &tf,
        settings: settings(true, 1.0),
        width: 36,
        height: 36,
    };
    let (reference, _) = one.render(d, &f).expect("one");
    let (img, stats) = many.render(d, &f).expect("nodes");
    assert!(stats.turns);
    assert_eq!(stats.nodes.len(), 6);
    assert_images_close("turns", &img.image, &reference.image, EXACT, 1e-5);
    one.destroy(d).expect("destroy");
    many.destroy(d).expect("destroy");
    g.assert_no_validation_messages();
}

/// A brick grouping over every 16³ tile of a 40³ volume: two cells split at
/// x = 16 (so nothing is left out and the image is exact), ordered per
/// octant by the sign of the view's x.
fn halves_grouping() -> flexblock_partition::partitioners::GroupedPartition {
    let mut tiles = Vec::new();
    for z in 0..3u32 {
        for y in 0..3u32 {
            for x in 0..3u32 {
                tiles.push([x, y, z]);
            }
        }
    }
    let a: u64 = tiles
        .iter()
        .enumerate()
        .filter(|(_, t)| t[0] == 0)
        .map(|(i, _)| 1u64 << i)
        .sum();
    let b = ((1u64 << tiles.len()) - 1) & !a;
    flexblock_partition::partitioners::GroupedPartition {
        format: flexblock_partition::partitioners::GROUPING_FORMAT.into(),
        version: 1,
        factor: 1,
        members: (0..tiles.len()).map(|i| vec![i]).collect(),
        tiles,
        octants: (0..8)
            .map(|o| if o & 1 == 1 { vec![a, b] } else { vec![b, a] })
            .collect(),
        cost: vec![0.0; 8],
    }
}

#[test]
fn brick_grouping_renders_orthographic_views_and_refuses_perspective() {
    use flexblock_engine::nodes::Partition;
    let v = procedural::demo(40);
    let tf = tf_soft();
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 16, "grouping".into()).expect("bricks"));
    let g = gpu();
    let d = &g.device;
    let o = options(d, src.as_ref(), 8);
    let mut one = BrickRenderer::new(d, Arc::clone(&src), geo, o).expect("one");
    let p = Partition::Grouping {
        grouping: halves_grouping(),
        side: 16,
    };
    let total = BrickOptions {
        device_memory: o.device_memory.map(|b| b * 2),
        ..o
    };
    let mut many = NodeRenderer::new(d, Arc::clone(&src), geo, total, p, CompositeMethod::Chain)
        .expect("nodes");
    let ortho = |eye: Vec3| Frame {
        camera: Camera {
            eye,
            target: Vec3::ZERO,
            up: Vec3::Y,
            projection: Projection::Orthographic { height: 70.0 },
        },
        tf: &tf,
        settings: settings(false, 1.0),
        width: 32,
        height: 32,
    };
    // +x, then −x (an octant crossing on x: every brick moves), then −x
    // with the other y (a crossing that moves nothing).
    let eyes = [
        Vec3::new(-70.0, 20.0, 30.0),
        Vec3::new(70.0, 20.0, 30.0),
        Vec3::new(70.0, -20.0, 30.0),
    ];
    let mut moved = Vec::new();
    for (i, &eye) in eyes.iter().enumerate() {
        let f = ortho(eye);
        let (reference, _) = one.render(d, &f).expect("one");
        let (img, stats) = many.render(d, &f).expect("grouping");
        assert_images_close(
            &format!("grouping-{i}"),
            &img.image,
            &reference.image,
            EXACT,
            1e-5,
        );
        moved.push(stats.reassigned_bytes);
    }
    assert_eq!(moved[0], 0, "first frame");
    assert!(moved[1] > 0, "crossing x re-assigns: {moved:?}");
    assert_eq!(moved[2], 0, "crossing y moves nothing here: {moved:?}");
    let persp = Frame {
        camera: Camera::orbit(
            Vec3::ZERO,
            80.0,
            30.0,
            20.0,
            Projection::Perspective { fovy_deg: 40.0 },
        ),
        ..ortho(eyes[0])
    };
    let e = many.render(d, &persp).expect_err("perspective").to_string();
    assert!(e.contains("orthographic"), "{e}");
    one.destroy(d).expect("destroy");
    many.destroy(d).expect("destroy");
    g.assert_no_validation_messages();
}

/// Each node as its own process would be (docs/algorithms.md §15): a one-node
/// renderer per node renders only its runs and reads them back; the
/// images are exchanged over the thread transport by every exchange; the
/// frame on rank 0 equals the in-process chain composite, for 1–8 nodes
/// (powers of two and not), nodes holding several runs, both projections.
#[test]
fn nodes_as_ranks_exchange_to_the_in_process_chain() {
    use flexblock_cluster::{composite, Composition, Exchange, Piece, ThreadTransport, Transport};
    let v = procedural::demo(40);
    let tf = tf_soft();
    let mut seed = 0x51ed_2701_a3c4_9b1du64;
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 16, "ranks".into()).expect("bricks"));
    let g = gpu();
    let d = &g.device;
    let per_node = options(d, src.as_ref(), 3);
    let mut several_runs = false;
    for (cells, nodes) in [
        (1usize, 1u32),
        (3, 2),
        (5, 3),
        (6, 4),
        (7, 5),
        (8, 6),
        (9, 7),
        (11, 8),
    ] {
        let tree = random_tree(v.dims, cells, nodes, &mut seed);
        let total = BrickOptions {
            device_memory: per_node.device_memory.map(|b| b * u64::from(nodes)),
            host_memory: per_node.host_memory * u64::from(nodes),
            ..per_node
        };
        let mut chain = NodeRenderer::new(
            d,
            Arc::clone(&src),
            geo,
            total,
            tree.clone(),
            CompositeMethod::Chain,
        )
        .expect("nodes");
        let mut ranks: Vec<NodeRenderer> = (0..nodes)
            .map(|n| {
                NodeRenderer::for_node(d, Arc::clone(&src), geo, per_node, tree.clone(), n)
                    .expect("one node")
            })
            .collect();
        assert!(
            ranks[0]
                .render(
                    d,
                    &frame_of(&tf, Projection::Orthographic { height: 70.0 }, 0.0)
                )
                .is_err(),
            "a one-node renderer refuses to render every node"
        );
        for (i, projection) in [
            Projection::Perspective { fovy_deg: 45.0 },
            Projection::Orthographic { height: 70.0 },
        ]
        .into_iter()
        .enumerate()
        {
            let frame = frame_of(&tf, projection, 360.0 * unit(&mut seed));
            let (reference, stats) = chain.render(d, &frame).expect("chain");
            let own: Vec<_> = ranks
                .iter_mut()
                .map(|r| r.render_own(d, &frame).expect("own runs"))
                .collect();
            let owners: Vec<usize> = own[0].owners.iter().map(|&o| o as usize).collect();
            assert!(
                own.iter().all(|o| o.owners == own[0].owners),
                "same runs on every node"
            );
            assert_eq!(
                own.iter().map(|o| o.images.len()).sum::<usize>(),
                stats.images,
                "as many images as the in-process render"
            );
            several_runs |=
                (0..nodes as usize).any(|n| owners.iter().filter(|&&o| o == n).count() > 1);
            let job = Composition {
                width: frame.width,
                height: frame.height,
                owners,
            };
            for method in Exchange::ALL {
                let out = ThreadTransport::run(nodes as usize, |t| {
                    let mine = own[t.rank()]
                        .images
                        .iter()
                        .map(|im| {
                            let p = Piece::new(im.rect, im.pixels.clone()).expect("piece");
                            (im.run, p)
                        })
                        .collect();
                    composite(t, &job, mine, method).expect("exchange").0
                });
                let frame_piece = out
                    .into_iter()
                    .next()
                    .expect("rank 0")
                    .expect("no panic")
                    .expect("rank 0 has the frame");
                let image = Image {
                    width: frame.width,
                    height: frame.height,
                    pixels: frame_piece.pixels,
                    metadata: Default::default(),
                };
                let name = format!("ranks-{nodes}-{i}-{}", method.name());
                assert_images_close(&name, &image, &reference.image, EXACT, 1e-5);
            }
        }
        for r in ranks {
            r.destroy(d).expect("destroy");
        }
        chain.destroy(d).expect("destroy");
    }
    assert!(several_runs, "some node sent more than one image");
    g.assert_no_validation_messages();
}

fn frame_of<'a>(tf: &'a TransferFunction, projection: Projection, azimuth: f32) -> Frame<'a> {
    Frame {
        camera: Camera::orbit(Vec3::ZERO, 78.0, azimuth, 23.0, projection),
        tf,
        settings: settings(true, 1.0),
        width: 44,
        height: 36,
    }
}

/// Moving walls at the grain of 8³ blocks (`WallGrain::Block`) on a store
/// of 16³ tiles: the walls cut through tiles, and the nodes' images
/// composite (chain and tree) to the one-node image, early termination
/// off, orthographic and perspective, through multipass pools.
#[test]
fn walls_through_tiles_render_the_one_node_image() {
    use flexblock_partition::partitioners::{
        CostModel, LoadUnit, MovingWalls, PartitionInput, Partitioner, Predictor, WallGrain,
    };
    use flexblock_partition::prep::{prep, PrepParams, Segmentation};
    use flexblock_partition::store::{Store, StoreBricks};
    use flexblock_partition::OwnedSlices;
    // Data everywhere (the store is not cropped), denser towards a corner.
    let v = procedural::from_fn_u8([40; 3], [1.0; 3], |x, y, z| {
        let r2 = (x - 8.0).powi(2) + (y - 10.0).powi(2) + (z - 12.0).powi(2);
        10.0 + 230.0 * (-r2 / 200.0).exp()
    });
    let dir = tempfile::tempdir().expect("dir");
    let out = dir.path().join("walls.store");
    let mut p = PrepParams::new(
        out.clone(),
        Segmentation::nonzero(v.clone()),
        dir.path().into(),
    );
    p.brick_size = 16;
    prep(&mut OwnedSlices(v.clone()), p, None, &mut |_| {}).expect("prep");
    let store = Store::open(&out).expect("store");
    assert_eq!(store.manifest.dims, v.dims, "not cropped");
    let source = StoreBricks::open(&out).expect("bricks");
    let tf = tf_soft();
    let work = flexblock_engine::cost::brick_work(
        &source,
        &store.manifest.bricks,
        Predictor::Samples,
        &tf,
        1.0,
    );
    let (grid, weights) = flexblock_engine::cost::block_weights(&source, &tf, 1.0);
    let input = PartitionInput::from_store(&store)
        .expect("input")
        .with_work(work)
        .expect("work")
        .with_block_weights(grid, &weights)
        .expect("block work");
    for nodes in [3usize, 4] {
        let walls = MovingWalls {
            stages: 4,
            spacing: 8,
            cost: CostModel {
                render: 1e-6,
                network: 1e-6,
                unit: LoadUnit::Work,
                ..Default::default()
            },
            one_cell_per_node: true,
            grain: WallGrain::Block,
            axes: None,
        };
        let tree = walls.partition(&input, nodes).expect("walls");
        let through = tree
            .cells
            .iter()
            .flat_map(|c| (0..3).flat_map(move |a| [c.bounds.lo[a], c.bounds.hi[a]]))
            .filter(|&f| f % 16 != 0 && f != 40)
            .count();
        assert!(
            through > 0,
            "{nodes} nodes: no wall through a tile: {}",
            tree.made_by
        );
        let frames: Vec<Frame<'_>> = [
            Projection::Perspective { fovy_deg: 45.0 },
            Projection::Orthographic { height: 70.0 },
        ]
        .iter()
        .enumerate()
        .map(|(i, &projection)| Frame {
            camera: Camera::orbit(Vec3::ZERO, 80.0, 35.0 + 100.0 * i as f32, 20.0, projection),
            tf: &tf,
            settings: settings(i == 0, 1.0),
            width: 40,
            height: 40,
        })
        .collect();
        check(&format!("walls-block-{nodes}"), &v, &tree, &frames, 2);
    }
}
