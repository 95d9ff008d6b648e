//! The view-dependent predictor's features (docs/algorithms.md §18) against
//! what the ray caster counts itself, on a generated volume with a known
//! cost structure: two halves, one node each, the right one deeper along
//! the view. The estimated samples per node image follow the ray caster's
//! own sample counts (within 3 % without early termination, measured
//! ±1.1 %; within 8 % with it on an opaque function, measured −4.1 % to
//! +1.3 %: blocks' opacities are their voxels' means), its lookups (loop
//! iterations: jumps and runs of samples) within 30 % (measured −11 % to
//! −27 %); and times built from those counts with known per-image,
//! per-pixel, per-sample and per-lookup costs are fitted back to the built
//! costs (no timing: the costs are made, so the check is repeatable).

use flexblock_engine::nodes::{frame_runs, Partition};
use flexblock_engine::view_cost::ViewCost;
use flexblock_engine::{BrickOptions, CompositeMethod, Frame, Gradient, NodeRenderer};
use flexblock_partition::partitioners::{fit_nonneg, TreeBuilder};
use flexblock_partition::{procedural, Box3, BrickSource, VolumeBricks};
use flexblock_raytrace::{
    Camera, ControlPoint, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use flexblock_tests::{gpu, slot_budget};
use glam::Vec3;
use std::sync::Arc;

/// How far the march's lookups may be from the ray caster's.
const LOOKUP_TOLERANCE: f64 = 0.3;

fn tf(alpha: f32) -> TransferFunction {
    let p = |value: f32, a: f32| ControlPoint {
        value,
        rgba: [0.9, 0.6, 0.3, a],
    };
    TransferFunction::new(
        "test",
        vec![p(0.0, 0.0), p(60.0, 0.0), p(100.0, alpha), p(255.0, alpha)],
    )
    .expect("tf")
}

#[test]
fn estimated_samples_follow_the_ray_caster_and_fits_recover_built_costs() {
    // Left half: data z in [16, 32); right half: z in [16, 48).
    let v = procedural::from_fn_u8([64, 32, 64], [1.0; 3], |x, _y, z| {
        let deep = if x < 32.0 { 32.0 } else { 48.0 };
        if (16.0..deep).contains(&z) {
            120.0
        } else {
            0.0
        }
    });
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 16, "halves".into()).expect("bricks"));
    let mut tb = TreeBuilder::new();
    let bounds = Box3::from_dims(v.dims);
    let (l, r) = (
        Box3::new([0, 0, 0], [32, 32, 64]),
        Box3::new([32, 0, 0], [64, 32, 64]),
    );
    let (a, b) = (tb.leaf(l, 0, Vec::new()), tb.leaf(r, 1, Vec::new()));
    let root = tb.inner(0, 32, a, b);
    let tree = tb.finish(bounds, root, "halves".into()).expect("tree");
    let partition = Partition::Tree(tree.clone());
    let g = gpu();
    let d = &g.device;
    let options = BrickOptions {
        device_memory: Some(2 * slot_budget(d, src.as_ref(), 16, false)),
        host_memory: 64 * src.layout().record_bytes() as u64,
        skipping: true,
        readers: 1,
        gradient: Gradient::Exact,
        ..BrickOptions::default()
    };
    let mut nodes = NodeRenderer::new(
        d,
        Arc::clone(&src),
        geo,
        options,
        tree,
        CompositeMethod::Chain,
    )
    .expect("nodes");
    let (mut points, mut translucent) = (Vec::new(), 0);
    let (per_image, per_pixel, per_sample, per_lookup) = (0.4, 3e-5, 2e-6, 1e-6);
    for (alpha, ert) in [(0.02f32, 1.0f32), (0.6, 0.99)] {
        let tf = tf(alpha);
        let mut settings = RaycastSettings::for_spacing(1.0);
        settings.ert_threshold = ert;
        let cost = ViewCost::new(src.as_ref(), &tf, &settings, geo).expect("view cost");
        let mut ratios = Vec::new();
        for (i, (az, el, projection)) in [
            (0.0f32, 89.0f32, Projection::Orthographic { height: 70.0 }),
            (20.0, 70.0, Projection::Perspective { fovy_deg: 45.0 }),
            (200.0, 60.0, Projection::Perspective { fovy_deg: 40.0 }),
            (110.0, 40.0, Projection::Orthographic { height: 80.0 }),
            (300.0, 20.0, Projection::Perspective { fovy_deg: 50.0 }),
        ]
        .into_iter()
        .enumerate()
        {
            let mut camera = Camera::orbit(Vec3::ZERO, 110.0, az, el, projection);
            if i == 0 {
                // Straight down z: the right half is 1.5x as deep in blocks.
                camera = Camera {
                    eye: Vec3::new(0.0, 0.0, 110.0),
                    target: Vec3::ZERO,
                    up: Vec3::Y,
                    projection,
                };
            }
            let frame = Frame {
                camera,
                tf: &tf,
                settings,
                width: 64,
                height: 48,
            };
            let (_, stats) = nodes.render(d, &frame).expect("render");
            let runs = frame_runs(&partition, &geo, &frame).expect("runs");
            let boxes: Vec<Vec<Box3>> = runs.iter().map(|r| r.2.clone()).collect();
            let est = cost.features(&camera, 64, 48, &boxes).expect("features");
            assert_eq!(stats.runs.len(), runs.len(), "every run on screen");
            for (k, run) in stats.runs.iter().enumerate() {
                assert_eq!(run.cells, runs[k].1, "the same runs in the same order");
                let (want, got) = (run.samples as f64, est[k].samples);
                let what = format!("alpha {alpha}, view {i}, node {}", run.node);
                assert!(want > 0.0, "{what}: samples");
                let err = (got - want) / want;
                // Without termination the march counts what the ray caster
                // samples; with it, the blocks' mean voxel opacities stand
                // for the samples' own.
                let ok = if ert >= 1.0 {
                    err.abs() <= 0.03
                } else {
                    err.abs() <= 0.08
                };
                assert!(
                    ok,
                    "{what}: estimated {got:.0}, ray caster {want:.0} ({:+.1} %)",
                    100.0 * err
                );
                assert!(
                    (est[k].pixels - run.pixels as f64).abs() <= 0.02 * run.pixels as f64,
                    "{what}: pixels {} vs {}",
                    est[k].pixels,
                    run.pixels
                );
                // Lookups: the march's jumps and runs against the ray
                // caster's loop iterations.
                let (lw, lg) = (run.lookups as f64, est[k].lookups);
                assert!(lw > 0.0, "{what}: lookups");
                let lerr = (lg - lw) / lw;
                println!(
                    "{what}: samples {:+.1} %, lookups {:+.1} %",
                    100.0 * err,
                    100.0 * lerr
                );
                assert!(
                    lerr.abs() <= LOOKUP_TOLERANCE,
                    "{what}: estimated lookups {lg:.0}, ray caster {lw:.0} ({:+.1} %)",
                    100.0 * lerr
                );
                let time =
                    per_image + per_pixel * run.pixels as f64 + per_sample * want + per_lookup * lw;
                points.push((vec![est[k].pixels, got, lg], time));
            }
            if i == 0 {
                let s = |n: u32| {
                    stats
                        .runs
                        .iter()
                        .find(|r| r.node == n)
                        .expect("run")
                        .samples as f64
                };
                let e =
                    |n: u32| est[stats.runs.iter().position(|r| r.node == n).expect("run")].samples;
                ratios.push((s(1) / s(0), e(1) / e(0)));
            }
        }
        if ert >= 1.0 {
            translucent = points.len();
        }
        let (measured, estimated) = ratios[0];
        if ert >= 1.0 {
            // Deeper data, more visible blocks along each ray (the blocks'
            // grown ranges add a margin on both sides, so less than 2×).
            assert!(measured > 1.25, "ray caster's ratio {measured}");
        } else {
            // Opaque: rays stop early in either half.
            assert!(
                measured < 1.2,
                "with termination the depth matters little: {measured}"
            );
        }
        assert!(
            (estimated - measured).abs() < 0.25 * measured,
            "ratio {estimated} vs {measured}"
        );
    }
    // Fitted on the translucent views (estimates follow the ray caster)
    // the built costs come back within 10 %; on every view, with the
    // opaque views' estimates, within 15 %.
    let rel = |got: f64, want: f64| (got - want).abs() / want;
    for (name, pts, tol) in [
        ("translucent", &points[..translucent], 0.10),
        ("all", &points[..], 0.15),
    ] {
        let c = fit_nonneg(pts, 3);
        println!(
            "{name}: per image {:.4}, per pixel {:.3e}, per sample {:.3e}, per lookup {:.3e}",
            c[0], c[1], c[2], c[3]
        );
        assert!(
            rel(c[3], per_lookup) < tol,
            "{name}: per lookup {} vs {per_lookup}",
            c[3]
        );
        assert!(
            rel(c[2], per_sample) < tol,
            "{name}: per sample {} vs {per_sample}",
            c[2]
        );
        assert!(
            rel(c[1], per_pixel) < tol,
            "{name}: per pixel {} vs {per_pixel}",
            c[1]
        );
        assert!(
            rel(c[0], per_image) < tol,
            "{name}: per image {} vs {per_image}",
            c[0]
        );
    }
    nodes.destroy(d).expect("destroy");
    g.assert_no_validation_messages();
}
