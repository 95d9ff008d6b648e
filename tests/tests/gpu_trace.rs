//! The GPU tracer's fixed-path kernel against the CPU queue tracer
//! (docs/algorithms.md §14, contract (a)), on lavapipe with validation on.
//!
//! A world whose volume is transparent and whose rays are queued in every
//! cell they cross (no passing through empty cells) makes the CPU tracer
//! a pure cell walk: each processed cell moves its rays on to the next.
//! The GPU walks the same eye rays through paged device queues and builds
//! the cell-tree in its hash; picks, fetches, the canonical cell-tree and
//! the ray counts must equal the CPU's exactly — under max-work, under a
//! peeled schedule, with one and two cells resident, for rays along cell
//! faces, edges and the box's faces, and for eyes inside a cell, on a face
//! and on the corner where all cells meet. Overflow of each device
//! structure is an error, not a lost ray.
//!
//! The march stage (the walk taking a volume's samples cell by cell) is
//! held to the CPU tracer's image (RMSE < 1e-4) and its picks and fetches,
//! shaded and unshaded, with early termination, for rays across cells and
//! along cell faces.

use flexblock_engine::trace::{
    placed_eye_rays, trace_frame, CanonicalTree, GpuTraced, GpuWalker, WalkFrame, WalkOptions,
};
use flexblock_raytrace::cells::{CellGrid, Place};
use flexblock_raytrace::scene::SceneFile;
use flexblock_raytrace::schedule::{MaxWork, Peeled, Scheduler};
use flexblock_raytrace::tracer::{Frame, QueueTracer, TraceOptions, TraceRay};
use flexblock_raytrace::world::World;
use flexblock_raytrace::{Camera, Projection};
use flexblock_tests::gpu;
use glam::Vec3;
use std::path::Path;

/// The demo volume (32³, box [−16, 16]³), transparent, walked cell by cell.
fn walk_world(size: u32) -> World {
    let text = format!(
        "[image]\nwidth = {size}\nheight = {size}\n[camera]\neye = [0, 0, 40]\ntarget = [0, 0, 0]\n\
         [[volumes]]\nsource = \"procedural:demo:32\"\ntransfer_function = \"transparent\"\n"
    );
    let scene = SceneFile::parse(&text, "walk.toml").expect("scene");
    let mut w = World::build(&scene, Path::new(".")).expect("world");
    w.pass_empty_cells = false;
    w
}

/// The CPU tracer's eye rays for `camera` in their first cells, and how
/// many missed the box.
fn placed(w: &World, g: &CellGrid, camera: &Camera) -> (Vec<(Place, TraceRay)>, u64) {
    let (rays, missed, _) = placed_eye_rays(w, g, camera).expect("eye rays");
    (rays, missed)
}

fn cpu(w: &World, g: CellGrid, camera: &Camera, s: &mut dyn Scheduler, k: usize) -> Frame {
    let opts = TraceOptions {
        capacity: k,
        ..Default::default()
    };
    QueueTracer::new(w, g, opts)
        .trace(camera, s)
        .expect("CPU trace")
}

fn gpu_walk(
    w: &World,
    g: CellGrid,
    camera: &Camera,
    s: &mut dyn Scheduler,
    options: WalkOptions,
) -> Result<WalkFrame, String> {
    let (rays, missed) = placed(w, &g, camera);
    let gpu = gpu();
    let walker = GpuWalker::new(&gpu.device).expect("walker");
    let f = walker.walk(&gpu.device, &g, &rays, s, options);
    gpu.device.wait_idle().expect("idle");
    walker.destroy(&gpu.device);
    gpu.assert_no_validation_messages();
    f.map(|mut f| {
        f.created += missed;
        f.finished += missed;
        f
    })
    .map_err(|e| e.to_string())
}

fn assert_same(name: &str, c: &Frame, g: &WalkFrame) {
    assert_eq!(g.picks, c.picks, "{name}: picks");
    assert_eq!(g.fetches, c.fetches, "{name}: fetches");
    assert_eq!(g.created, c.created.total(), "{name}: rays created");
    assert_eq!(g.finished, c.finished.total(), "{name}: rays finished");
    assert_eq!(g.created, g.finished, "{name}: every ray finished");
    let ct = CanonicalTree::of_cpu(&c.tree);
    assert!(
        g.tree == ct,
        "{name}: cell-trees differ ({} vs {} nodes): {:?}",
        g.tree.len(),
        ct.len(),
        g.tree.differences(&ct, 6)
    );
    assert!(!ct.is_empty(), "{name}: the rays went somewhere");
}

fn ortho(eye: Vec3, height: f32) -> Camera {
    Camera {
        eye,
        target: Vec3::ZERO,
        up: if eye.cross(Vec3::Y).length() < 1e-6 {
            Vec3::Z
        } else {
            Vec3::Y
        },
        projection: Projection::Orthographic { height },
    }
}

fn perspective(eye: Vec3, target: Vec3) -> Camera {
    Camera {
        eye,
        target,
        up: Vec3::Y,
        projection: Projection::Perspective { fovy_deg: 70.0 },
    }
}

#[test]
fn axis_aligned_rays_on_faces_edges_and_box_faces_walk_as_on_the_cpu() {
    // 17 pixels over a view 34 high: pixel centres at −16, −14, …, 16 —
    // on the planes x, y = 0 (faces, and their edge x = y = 0) and on the
    // box's own faces ±16.
    let w = walk_world(17);
    for n in [[2, 2, 2], [4, 2, 1], [3, 3, 3]] {
        let g = CellGrid::new(w.bounds, n);
        for (name, cam) in [
            ("along -z", ortho(Vec3::new(0.0, 0.0, 40.0), 34.0)),
            ("along +x", ortho(Vec3::new(-40.0, 0.0, 0.0), 34.0)),
            ("along -y", ortho(Vec3::new(0.0, 40.0, 0.0), 34.0)),
        ] {
            let name = format!("{name}, {n:?} cells");
            let c = cpu(&w, g, &cam, &mut MaxWork, 1);
            let f = gpu_walk(&w, g, &cam, &mut MaxWork, WalkOptions::default()).expect("walk");
            assert_same(&name, &c, &f);
            assert!(
                f.batches as usize > c.picks.len(),
                "{name}: a batch per pick"
            );
        }
    }
}

#[test]
fn eyes_inside_on_a_face_and_on_the_corner_walk_as_on_the_cpu() {
    let w = walk_world(24);
    let g = CellGrid::new(w.bounds, [2; 3]);
    let target = Vec3::new(1.0, 2.0, -3.0);
    for (name, cam) in [
        (
            "eye inside a cell",
            perspective(Vec3::new(-5.0, 3.0, 4.0), target),
        ),
        (
            "eye on a face",
            perspective(Vec3::new(0.0, 3.0, 4.0), target),
        ),
        (
            "eye on an edge",
            perspective(Vec3::new(0.0, 0.0, 4.0), target),
        ),
        ("eye on the corner", perspective(Vec3::ZERO, target)),
        (
            "eye outside",
            perspective(Vec3::new(30.0, 14.0, 52.0), Vec3::ZERO),
        ),
    ] {
        let c = cpu(&w, g, &cam, &mut MaxWork, 1);
        let f = gpu_walk(&w, g, &cam, &mut MaxWork, WalkOptions::default()).expect("walk");
        assert_same(name, &c, &f);
    }
}

#[test]
fn a_peeled_schedule_and_two_resident_cells_give_the_cpu_picks_and_fetches() {
    let w = walk_world(20);
    let g = CellGrid::new(w.bounds, [3; 3]);
    let cam = perspective(Vec3::new(30.0, 14.0, 52.0), Vec3::ZERO);
    let next = perspective(Vec3::new(32.0, 14.0, 50.0), Vec3::ZERO);
    let schedule = cpu(&w, g, &cam, &mut MaxWork, 1).tree.peel().schedule;
    for k in [1usize, 2] {
        let c = cpu(&w, g, &next, &mut Peeled::new(schedule.clone()), k);
        let options = WalkOptions {
            capacity: k,
            ..Default::default()
        };
        let f = gpu_walk(&w, g, &next, &mut Peeled::new(schedule.clone()), options).expect("walk");
        assert_same(&format!("peeled, K = {k}"), &c, &f);
    }
}

#[test]
fn small_pages_spread_a_queue_over_many_pages_without_loss() {
    // Pages of 3 rays: every queue spans pages, freed and reused as cells
    // are processed; the walk is unchanged.
    let w = walk_world(17);
    let g = CellGrid::new(w.bounds, [2; 3]);
    let cam = perspective(Vec3::new(30.0, 14.0, 52.0), Vec3::ZERO);
    let c = cpu(&w, g, &cam, &mut MaxWork, 1);
    let options = WalkOptions {
        page_size: 3,
        ..Default::default()
    };
    let f = gpu_walk(&w, g, &cam, &mut MaxWork, options).expect("walk");
    assert_same("pages of 3", &c, &f);
}

#[test]
fn overflowing_pages_or_the_tree_hash_is_an_error_not_a_lost_ray() {
    let w = walk_world(17);
    let g = CellGrid::new(w.bounds, [2; 3]);
    let cam = ortho(Vec3::new(0.0, 0.0, 40.0), 34.0);
    let few_pages = WalkOptions {
        page_size: 4,
        max_pages: Some(2),
        ..Default::default()
    };
    let e = gpu_walk(&w, g, &cam, &mut MaxWork, few_pages).expect_err("pages overflow");
    assert!(e.contains("overflow") && e.contains("page pool"), "{e}");
    let tiny_tree = WalkOptions {
        tree_capacity: Some(2),
        ..Default::default()
    };
    let e = gpu_walk(&w, g, &cam, &mut MaxWork, tiny_tree).expect_err("tree overflow");
    assert!(e.contains("cell-tree hash"), "{e}");
}

/// Random fixed paths over a few cells, coming back to cells (so the
/// cell-tree has generations above 1), walked on the GPU: fetches and
/// picks as the path simulation gives them, the canonical tree as
/// `record_path` builds it — under max-work and the tree's own peeling.
#[test]
fn fixed_paths_that_revisit_cells_give_the_simulated_fetches_and_tree() {
    use flexblock_raytrace::celltree::CellTree;
    use flexblock_raytrace::schedule::simulate;
    let mut s = 0x5151_2023_u64;
    let mut rnd = move |n: u64| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s % n
    };
    let gpu = gpu();
    let walker = GpuWalker::new(&gpu.device).expect("walker");
    let mut deep = 0;
    for round in 0..24 {
        let cells = 2 + rnd(6) as u32;
        let paths: Vec<Vec<u32>> = (0..1 + rnd(300))
            .map(|_| {
                let mut p = vec![rnd(u64::from(cells)) as u32];
                for _ in 0..rnd(9) {
                    let mut c = rnd(u64::from(cells)) as u32;
                    if Some(&c) == p.last() {
                        c = (c + 1) % cells;
                    }
                    p.push(c);
                }
                p
            })
            .collect();
        let mut tree = CellTree::new();
        for p in &paths {
            tree.record_path(p);
        }
        deep += usize::from(tree.max_generations().values().any(|&g| g > 1));
        let want = CanonicalTree::of_cpu(&tree);
        let peel = tree.peel().schedule;
        let make = |peeled: bool| -> Box<dyn Scheduler> {
            if peeled {
                Box::new(Peeled::new(peel.clone()))
            } else {
                Box::new(MaxWork)
            }
        };
        for (name, peeled) in [("max-work", false), ("peeled", true)] {
            let make = || make(peeled);
            let sim = simulate(&paths, cells as usize, make().as_mut());
            let options = WalkOptions {
                page_size: 1 + rnd(8) as u32,
                ..Default::default()
            };
            let f = walker
                .walk_paths(&gpu.device, cells, &paths, make().as_mut(), options)
                .expect("walk");
            let what = format!(
                "round {round}, {name}, {cells} cells, {} paths",
                paths.len()
            );
            assert_eq!(f.fetches, sim.fetches, "{what}: fetches");
            assert_eq!(f.picks.len() as u64, sim.steps, "{what}: cells processed");
            assert_eq!(f.created, paths.len() as u64, "{what}");
            assert_eq!(f.finished, f.created, "{what}: every ray finished");
            assert!(
                f.tree == want,
                "{what}: trees differ: {:?}",
                f.tree.differences(&want, 6)
            );
        }
    }
    gpu.device.wait_idle().expect("idle");
    walker.destroy(&gpu.device);
    gpu.assert_no_validation_messages();
    assert!(deep >= 12, "only {deep} rounds had generations above 1");
}

/// The demo volume seen through transfer function `tf`, `shading` as
/// asked, and empty-space skipping (blocks while marching, and passing
/// through cells with only empty samples) on or off.
fn march_world(size: u32, tf: &str, shading: bool, skip: bool) -> World {
    let text = format!(
        "[image]\nwidth = {size}\nheight = {size}\n[camera]\neye = [30, 20, 40]\ntarget = [0, 0, 0]\n\
         [[volumes]]\nsource = \"procedural:demo:32\"\ntransfer_function = \"{tf}\"\nshading = {shading}\n"
    );
    let scene = SceneFile::parse(&text, "march.toml").expect("scene");
    let mut w = World::build(&scene, Path::new(".")).expect("world");
    w.pass_empty_cells = skip;
    w.skip_empty = skip;
    w
}

#[test]
fn a_volume_marched_cell_by_cell_on_the_gpu_gives_the_cpu_tracers_image() {
    // A perspective view across the cells, and an orthographic one whose
    // rays run along the cell faces x = 0 and y = 0; a faint transfer
    // function, and one opaque enough that most rays terminate early.
    let cases = [
        (
            perspective(Vec3::new(30.0, 20.0, 40.0), Vec3::ZERO),
            "default",
        ),
        (perspective(Vec3::new(30.0, 20.0, 40.0), Vec3::ZERO), "ramp"),
        (ortho(Vec3::new(0.0, 0.0, 40.0), 34.0), "ramp"),
    ];
    let mut unshaded: Vec<[f32; 4]> = Vec::new();
    let runs = cases
        .iter()
        .flat_map(|c| [(c, false), (c, true)])
        .flat_map(|c| [(c, false), (c, true)]);
    for (((camera, tf), shading), skip) in runs {
        let camera = *camera;
        let w = march_world(33, tf, shading, skip);
        let g = CellGrid::new(w.bounds, [2, 2, 2]);
        let c = cpu(&w, g, &camera, &mut MaxWork, 1);
        let traced = gpu_frame(&w, &g, &camera).expect("GPU trace");
        let (f, pixels) = (traced.walk, traced.image.pixels);
        let n = pixels.len() as f64 * 4.0;
        let (mut sq, mut max, mut lit) = (0.0f64, 0.0f32, 0);
        for (a, b) in pixels.iter().zip(&c.image.pixels) {
            assert!(a.iter().all(|v| v.is_finite()), "no NaN");
            lit += usize::from(b[3] > 0.05);
            for k in 0..4 {
                let d = a[k] - b[k];
                sq += f64::from(d * d);
                max = max.max(d.abs());
            }
        }
        let rmse = (sq / n).sqrt();
        let case = format!(
            "{tf}, shading {shading}, skip {skip}, {:?}",
            camera.projection
        );
        println!(
            "{case}: RMSE {rmse:.3e}, max {max:.3e}, {lit} lit pixels, picks {:?} / CPU {:?}",
            f.picks, c.picks
        );
        assert!(lit > 25, "{case}: the volume is visible ({lit} pixels)");
        // The bound the README states.
        assert!(rmse <= 1.5e-7, "{case}: RMSE {rmse}");
        assert_eq!(f.created, f.finished, "{case}: every ray finished");
        assert_eq!(f.created_kinds, c.created, "{case}: the CPU's rays");
        assert_eq!(f.picks, c.picks, "{case}: the CPU's picks");
        assert_eq!(f.fetches, c.fetches, "{case}: the CPU's fetches");
        // Shading is on where asked: the shaded image is another image.
        if shading {
            let d = pixels
                .iter()
                .zip(&unshaded)
                .map(|(a, b)| (a[0] - b[0]).abs())
                .fold(0.0, f32::max);
            assert!(d > 0.05, "{case}: shading changes the image (max {d})");
        } else if !skip {
            unshaded = pixels;
        }
    }
}

/// `w` traced on the GPU under max-work (validation messages fail).
fn gpu_frame(w: &World, g: &CellGrid, camera: &Camera) -> flexblock_engine::Result<GpuTraced> {
    let gpu = gpu();
    let walker = GpuWalker::new(&gpu.device).expect("walker");
    let traced = trace_frame(
        &walker,
        &gpu.device,
        w,
        g,
        camera,
        &mut MaxWork,
        WalkOptions::default(),
    );
    gpu.device.wait_idle().expect("idle");
    walker.destroy(&gpu.device);
    gpu.assert_no_validation_messages();
    traced
}

#[test]
fn a_grid_of_more_cells_than_the_gpu_holds_is_refused_by_name() {
    let w = march_world(8, "default", false, true);
    let g = CellGrid::new(w.bounds, [8, 8, 8]);
    let camera = perspective(Vec3::new(30.0, 20.0, 40.0), Vec3::ZERO);
    let e = gpu_frame(&w, &g, &camera)
        .expect_err("512 cells refused")
        .to_string();
    assert!(e.contains("512 cells") && e.contains("at most 511"), "{e}");
}
