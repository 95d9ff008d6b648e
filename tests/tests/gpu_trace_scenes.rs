//! The GPU tracer on scenes with geometry and secondary rays against the
//! CPU queue tracer (docs/algorithms.md §14, contract (b)), on lavapipe with
//! validation on: the three asset scenes and the mixed test scene (two
//! volumes, one with a glass iso-surface, four kinds of primitive, two
//! lights) with the CPU's eye rays, under max-work and under the CPU frame's peeled
//! schedule. Rays created per kind, picks, fetches and the canonical
//! cell-tree must equal the CPU's; RMSE ≤ 1.5e-7. Clipped volumes
//! (`clip_box`, `clip_plane`) too. Effects: the shader variant has
//! exactly the stages the scene calls for, and kinds left out make zero
//! rays. Hard cases: parallel mirrors at depth 1, 3 and 7, total internal
//! reflection inside a glass sphere, eyes inside a cell, on a face, an edge
//! and the corner where all cells meet, rays along cell faces; volume
//! shadows (attenuated by the volume and by geometry) in waves of any size;
//! no NaN; finished rays' slots are reused; too few ray slots is an error,
//! not a lost ray.

use flexblock_engine::trace::{trace_frame, CanonicalTree, GpuTraced, GpuWalker, WalkOptions};
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::scene::SceneFile;
use flexblock_raytrace::schedule::{MaxWork, Peeled, Scheduler};
use flexblock_raytrace::test_scenes::{cloud, parallel_mirrors, GLASS_SPHERE, MIXED};
use flexblock_raytrace::tracer::{Frame, QueueTracer, RayCounts, TraceOptions};
use flexblock_raytrace::world::World;
use flexblock_raytrace::{Camera, Projection};
use flexblock_tests::gpu;
use glam::Vec3;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/scenes")
}

/// A scene file of `assets/scenes`, at `size`² (the MRI head's data
/// fetched first, as the real-data tests do).
fn asset_world(name: &str, size: u32) -> World {
    if name == "head-mirrors" {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let out = std::process::Command::new("bash")
            .arg(root.join("scripts/fetch-data.sh"))
            .output()
            .expect("run scripts/fetch-data.sh");
        assert!(out.status.success(), "fetch-data.sh failed");
    }
    let path = assets().join(format!("{name}.toml"));
    let mut w = World::load(&path).expect("scene");
    w.scene.image.width = size;
    w.scene.image.height = size;
    w
}

fn world(text: &str) -> World {
    let s = SceneFile::parse(text, "test.toml").expect("scene");
    World::build(&s, Path::new(".")).expect("world")
}

fn cpu(w: &World, g: CellGrid, camera: &Camera, s: &mut dyn Scheduler) -> Frame {
    QueueTracer::new(w, g, TraceOptions::default())
        .trace(camera, s)
        .expect("CPU trace")
}

/// One walker for the whole test binary: its pipelines, and each shader
/// variant it builds (slow to build under the validation layer), serve
/// every test.
static WALKER: OnceLock<Mutex<Option<GpuWalker>>> = OnceLock::new();

/// Traces on the GPU with the test binary's walker.
fn gpu_trace(
    w: &World,
    g: &CellGrid,
    camera: &Camera,
    s: &mut dyn Scheduler,
    options: WalkOptions,
) -> flexblock_engine::Result<GpuTraced> {
    with_walker(|walker, gpu| {
        let t = trace_frame(walker, &gpu.device, w, g, camera, s, options);
        gpu.device.wait_idle().expect("idle");
        gpu.assert_no_validation_messages();
        t
    })
}

/// Runs `f` with the test binary's walker and the GPU, no other test's
/// frames in between.
fn with_walker<T>(f: impl FnOnce(&GpuWalker, &flexblock_tests::Gpu) -> T) -> T {
    let gpu = gpu();
    let mut slot = WALKER
        .get_or_init(|| Mutex::new(None))
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    let walker = slot.get_or_insert_with(|| GpuWalker::new(&gpu.device).expect("walker"));
    f(walker, &gpu)
}

/// Makes the walker forget the cells its last frame left in the pool.
fn forget() {
    with_walker(|walker, gpu| walker.forget(&gpu.device));
}

fn kinds(c: &RayCounts) -> [u64; 4] {
    [c.eye, c.shadow, c.reflection, c.refraction]
}

/// Contract (b) between a GPU and a CPU frame of the same rays and
/// schedule; returns the RMSE.
fn agree(case: &str, t: &GpuTraced, c: &Frame) -> f64 {
    let f = &t.walk;
    let (rmse, max) = t.image.compare(&c.image).expect("compare");
    println!(
        "{case}: RMSE {rmse:.3e}, max {max:.3e}, rays {:?} / CPU {:?}, fetches {} / {}",
        kinds(&f.created_kinds),
        kinds(&c.created),
        f.fetches,
        c.fetches
    );
    assert!(
        t.image.pixels.iter().flatten().all(|v| v.is_finite()),
        "{case}: no NaN"
    );
    // The bound the README states.
    assert!(rmse <= 1.5e-7, "{case}: RMSE {rmse}");
    let lit = c.image.pixels.iter().filter(|p| p[3] > 0.0).count();
    assert!(lit > 0, "{case}: something is seen");
    assert_eq!(
        f.created_kinds, f.finished_kinds,
        "{case}: every ray finished"
    );
    assert_eq!(
        f.pool_misses, 0,
        "{case}: every voxel read from the resident cell"
    );
    // The CPU's ray counts per kind, picks, fetches and cell-tree, always
    // (they were checked only when the counts happened to agree).
    let (g, k) = (kinds(&f.created_kinds), kinds(&c.created));
    assert_eq!(
        g, k,
        "{case}: rays per kind (eye, shadow, reflection, refraction)"
    );
    assert_eq!(f.picks, c.picks, "{case}: the CPU's picks");
    assert_eq!(f.fetches, c.fetches, "{case}: the CPU's fetches");
    let want = CanonicalTree::of_cpu(&c.tree);
    assert!(
        f.tree == want,
        "{case}: cell-trees differ: {:?}",
        f.tree.differences(&want, 6)
    );
    rmse
}

#[test]
fn the_three_scenes_and_the_mixed_scene_trace_as_on_the_cpu() {
    let mut cases: Vec<(String, World)> = ["lake", "tunnel", "head-mirrors"]
        .iter()
        .map(|n| (n.to_string(), asset_world(n, 40)))
        .collect();
    cases.push(("mixed".into(), world(MIXED)));
    for (name, w) in &cases {
        let g = CellGrid::new(w.bounds, [2, 2, 2]);
        let camera = w.camera(1, 3.0);
        let c = cpu(w, g, &camera, &mut MaxWork);
        let t = gpu_trace(w, &g, &camera, &mut MaxWork, WalkOptions::default()).expect("GPU");
        agree(&format!("{name}, max-work"), &t, &c);
        // The CPU frame's cell-tree, peeled, replayed on both.
        let schedule = c.tree.peel().schedule;
        let cp = cpu(w, g, &camera, &mut Peeled::new(schedule.clone()));
        let tp = gpu_trace(
            w,
            &g,
            &camera,
            &mut Peeled::new(schedule),
            WalkOptions::default(),
        )
        .expect("GPU");
        agree(&format!("{name}, cell-tree"), &tp, &cp);
        // Scheduled on the GPU: the host waits for one submission of
        // batches and the read-back, plus once per fetched cell whose
        // voxels it uploads (at most every fetch; none without volumes).
        for (s, traced) in [("max-work", &t), ("cell-tree", &tp)] {
            let data_fetches = if w.volumes.is_empty() {
                0
            } else {
                traced.walk.fetches
            };
            assert!(
                traced.host.host_waits <= 2 + data_fetches,
                "{name}, {s}: {:?} for {} fetches ({} batches)",
                traced.host,
                traced.walk.fetches,
                traced.walk.batches
            );
            assert_eq!(traced.host.waits_for(flexblock_engine::Wait::Readback), 0);
        }
        // Each ray's deposits are the same under any schedule, and the GPU
        // sums them in fixed point: the images are equal to the bit.
        assert!(
            tp.image.pixels == t.image.pixels,
            "{name}: the image depends on the schedule"
        );
        // The variant holds exactly the stages the scene calls for, and
        // kinds it leaves out make no rays.
        let v = t.walk.variant.expect("a traced frame's variant");
        let e = w.effects;
        assert_eq!(
            (v.shadows, v.reflection, v.refraction),
            (e.shadows, e.reflection, e.refraction),
            "{name}: {v:?} for {e:?}"
        );
        let r = t.walk.created_kinds;
        assert!(v.shadows || r.shadow == 0, "{name}");
        assert!(v.reflection || r.reflection == 0, "{name}");
        assert!(v.refraction || r.refraction == 0, "{name}");
    }
}

#[test]
fn lights_that_cast_no_shadows_compile_the_shadow_stage_out() {
    let text = MIXED.replace(
        "position = [20, 40, 30]\n",
        "position = [20, 40, 30]\ncast_shadows = false\n",
    );
    let text = text.replace(
        "color = [0.3, 0.3, 0.4]\n",
        "color = [0.3, 0.3, 0.4]\ncast_shadows = false\n",
    );
    let w = world(&text);
    assert!(!w.effects.shadows && w.effects.reflection && w.effects.refraction);
    let g = CellGrid::new(w.bounds, [2, 2, 2]);
    let camera = w.camera(0, 0.0);
    let c = cpu(&w, g, &camera, &mut MaxWork);
    let t = gpu_trace(&w, &g, &camera, &mut MaxWork, WalkOptions::default()).expect("GPU");
    agree("mixed, no shadow-casting light", &t, &c);
    let v = t.walk.variant.expect("variant");
    assert!(!v.shadows && v.reflection && v.refraction, "{v:?}");
    assert_eq!(t.walk.created_kinds.shadow, 0);
    assert!(t.walk.created_kinds.refraction > 0 && t.walk.created_kinds.reflection > 0);
}

#[test]
fn parallel_mirrors_stop_at_the_depth_limit_on_the_gpu() {
    for depth in [1u32, 3, 7] {
        let w = world(&parallel_mirrors(depth));
        let g = CellGrid::new(w.bounds, [2, 2, 2]);
        let camera = w.camera(0, 0.0);
        let c = cpu(&w, g, &camera, &mut MaxWork);
        let t = gpu_trace(&w, &g, &camera, &mut MaxWork, WalkOptions::default()).expect("GPU");
        agree(&format!("mirrors, depth {depth}"), &t, &c);
        assert_eq!(t.walk.created_kinds.reflection, 9 * u64::from(depth));
    }
}

#[test]
fn total_internal_reflection_inside_a_glass_sphere() {
    // The eye inside a glass sphere, off centre: rays meeting the inside
    // beyond the critical angle reflect totally (no refraction ray).
    let w = world(&format!(
        r#"
[image]
width = 24
height = 24
max_depth = 3
throughput_cutoff = 0.0
[camera]
eye = [0, -0.8, 0]
target = [1, -0.5, 0]
fov_deg = 90
[[volumes]]
source = "procedural:cloud:8:3"
center = [6, 0, 0]
{GLASS_SPHERE}"#
    ));
    let g = CellGrid::new(w.bounds, [2, 2, 2]);
    let camera = w.camera(0, 0.0);
    let c = cpu(&w, g, &camera, &mut MaxWork);
    let t = gpu_trace(&w, &g, &camera, &mut MaxWork, WalkOptions::default()).expect("GPU");
    agree("glass sphere, from inside", &t, &c);
    let r = t.walk.created_kinds;
    // Every eye ray meets the sphere; fewer refract than reflect.
    assert!(r.refraction > 0 && r.refraction < r.reflection, "{r:?}");
}

#[test]
fn eyes_on_cell_boundaries_and_rays_along_cell_faces() {
    let w = world(MIXED);
    let g = CellGrid::new(w.bounds, [2, 2, 2]);
    // The demo volume is 24³ about the origin: cell planes at −12, 0, 12.
    let mut cameras: Vec<(String, Camera)> = [
        [-5.0, 3.0, 4.0],
        [0.0, 3.0, 4.0],
        [0.0, 0.0, 4.0],
        [0.0, 0.0, 0.0],
    ]
    .iter()
    .map(|&eye| {
        (
            format!("eye {eye:?}"),
            Camera {
                eye: eye.into(),
                target: Vec3::new(1.0, 2.0, -3.0),
                up: Vec3::Y,
                projection: Projection::Perspective { fovy_deg: 70.0 },
            },
        )
    })
    .collect();
    // Orthographic, straight down the z axis: the middle rays run along
    // the cell faces x = 0 and y = 0.
    cameras.push((
        "along faces".into(),
        Camera {
            eye: Vec3::new(0.0, 0.0, 60.0),
            target: Vec3::ZERO,
            up: Vec3::Y,
            projection: Projection::Orthographic { height: 30.0 },
        },
    ));
    for (case, camera) in &cameras {
        let c = cpu(&w, g, camera, &mut MaxWork);
        let t = gpu_trace(&w, &g, camera, &mut MaxWork, WalkOptions::default()).expect("GPU");
        agree(case, &t, &c);
    }
}

#[test]
fn too_few_ray_slots_is_an_error_naming_them() {
    let w = world(MIXED);
    let g = CellGrid::new(w.bounds, [2, 2, 2]);
    let camera = w.camera(0, 0.0);
    let options = WalkOptions {
        ray_slots: Some(40 * 32 + 16),
        ..Default::default()
    };
    let e = gpu_trace(&w, &g, &camera, &mut MaxWork, options)
        .expect_err("the frame spawns more rays than that")
        .to_string();
    assert!(
        e.contains("ray slots") && e.contains("no ray was dropped"),
        "{e}"
    );
}

/// The CPU tracer's cloud with volume shadows, lit from above, with an
/// opaque slab that can hang between it and the light.
fn cloud_scene(slab: bool, casts: bool) -> World {
    world(&cloud(true, slab, casts))
}

#[test]
fn volume_shadows_in_waves_of_any_size() {
    for (slab, casts) in [(false, true), (true, true), (false, false)] {
        let w = cloud_scene(slab, casts);
        let g = CellGrid::new(w.bounds, [2, 2, 2]);
        let camera = w.camera(0, 0.0);
        let c = cpu(&w, g, &camera, &mut MaxWork);
        let mut batches = Vec::new();
        // The default wave, and waves of 64 and 8 shadow requests per batch.
        for wave in [None, Some(64), Some(8)] {
            let options = WalkOptions {
                wave,
                ..Default::default()
            };
            let t = gpu_trace(&w, &g, &camera, &mut MaxWork, options).expect("GPU");
            let case = format!("cloud, slab {slab}, casts {casts}, wave {wave:?}");
            agree(&case, &t, &c);
            let v = t.walk.variant.expect("variant");
            assert_eq!(v.volume_shadows, casts, "{case}");
            batches.push(t.walk.batches);
        }
        if casts && !slab {
            assert!(c.created.shadow > 100, "shadow rays from the samples");
            assert!(
                batches[2] > batches[1] && batches[1] > batches[0],
                "smaller waves take more batches: {batches:?}"
            );
        }
    }
}

#[test]
fn finished_rays_give_their_slots_to_new_ones() {
    // The mixed scene makes five times as many rays as it has eye rays;
    // with slots for three times the eye rays it needs the freed ones.
    let w = world(MIXED);
    let g = CellGrid::new(w.bounds, [2, 2, 2]);
    let camera = w.camera(0, 0.0);
    let c = cpu(&w, g, &camera, &mut MaxWork);
    let slots = 3 * 40 * 32;
    let options = WalkOptions {
        ray_slots: Some(slots),
        ..Default::default()
    };
    let t = gpu_trace(&w, &g, &camera, &mut MaxWork, options).expect("GPU");
    agree("mixed, few ray slots", &t, &c);
    let (used, had) = t.walk.ray_slots;
    assert_eq!(had, slots);
    assert!(
        used <= slots && t.walk.created > u64::from(slots),
        "{used} of {had}, {} rays",
        t.walk.created
    );
}

#[test]
fn cells_reach_the_device_when_fetched_and_only_then() {
    // The head behind its mirrors at 1, 2 and 4 resident cells: the CPU's
    // fetches under each; every fetch copies the cell's voxels in (so
    // fewer fetches copy fewer bytes), and every voxel the march reads
    // comes from the resident cell (pool_misses, checked by agree).
    let w = asset_world("head-mirrors", 32);
    let g = CellGrid::new(w.bounds, [2, 2, 2]);
    let camera = w.camera(0, 0.0);
    let mut seen = Vec::new();
    for k in [1usize, 2, 4] {
        let c = QueueTracer::new(
            &w,
            g,
            TraceOptions {
                capacity: k,
                ..Default::default()
            },
        )
        .trace(&camera, &mut MaxWork)
        .expect("CPU trace");
        let options = WalkOptions {
            capacity: k,
            ..Default::default()
        };
        let t = gpu_trace(&w, &g, &camera, &mut MaxWork, options).expect("GPU");
        agree(&format!("head-mirrors, {k} resident"), &t, &c);
        assert!(t.walk.uploaded_bytes > 0);
        seen.push((t.walk.fetches, t.walk.uploaded_bytes));
    }
    println!("(fetches, bytes uploaded) at 1, 2, 4 cells: {seen:?}");
    for w in seen.windows(2) {
        assert!(w[1].0 <= w[0].0 && w[1].1 <= w[0].1, "{seen:?}");
    }
    assert!(seen[2].0 < seen[0].0, "residency saves fetches: {seen:?}");
}

#[test]
fn cells_that_all_fit_stay_on_the_device_from_frame_to_frame() {
    // Every cell fits the pool: an orbit's later frames fetch what the CPU
    // fetches (it counts from an empty pool every frame), but the slots
    // still hold those cells, so nothing is uploaded and the host waits
    // twice a frame: for the submission of batches and the read-back.
    let w = asset_world("head-mirrors", 40);
    let g = CellGrid::new(w.bounds, [2, 2, 2]);
    let k = g.len();
    let cpu_options = TraceOptions {
        capacity: k,
        ..Default::default()
    };
    let options = WalkOptions {
        capacity: k,
        ..Default::default()
    };
    // The orbit's frames hold the walker: no other test's frame between.
    let (gpu, mut slot) = (
        gpu(),
        WALKER
            .get_or_init(|| Mutex::new(None))
            .lock()
            .unwrap_or_else(|p| p.into_inner()),
    );
    let walker = slot.get_or_insert_with(|| GpuWalker::new(&gpu.device).expect("walker"));
    let orbit = |s: &mut dyn Scheduler, camera: &Camera| {
        let t = trace_frame(walker, &gpu.device, &w, &g, camera, s, options).expect("GPU");
        gpu.device.wait_idle().expect("idle");
        gpu.assert_no_validation_messages();
        t
    };
    let mut plan: Option<Vec<u32>> = None;
    for f in 0..3 {
        let camera = w.camera(f, 10.0);
        let cpu_trace = |s: &mut dyn Scheduler| {
            QueueTracer::new(&w, g, cpu_options)
                .trace(&camera, s)
                .expect("CPU trace")
        };
        let (c, t) = match plan.take() {
            None => (cpu_trace(&mut MaxWork), orbit(&mut MaxWork, &camera)),
            Some(p) => (
                cpu_trace(&mut Peeled::new(p.clone())),
                orbit(&mut Peeled::new(p), &camera),
            ),
        };
        agree(&format!("head-mirrors, frame {f}, all cells fit"), &t, &c);
        plan = Some(c.tree.peel().schedule);
        let wk = &t.walk;
        println!(
            "frame {f}: {} picks, {} batches, {} fetches, {} kept, {} bytes uploaded, {:?}",
            wk.picks.len(),
            wk.batches,
            wk.fetches,
            wk.fetches_kept,
            wk.uploaded_bytes,
            t.host
        );
        assert!(wk.fetches > 0, "frame {f}: cells are fetched");
        if f == 0 {
            assert_eq!(wk.fetches_kept, 0, "a new world's cells are uploaded");
            assert!(wk.uploaded_bytes > 0);
            assert!(t.host.host_waits <= 2 + wk.fetches, "{:?}", t.host);
        } else {
            assert_eq!(wk.fetches_kept, wk.fetches, "frame {f}: every cell kept");
            assert_eq!(wk.uploaded_bytes, 0, "frame {f}: nothing uploaded");
            assert!(t.host.host_waits <= 2, "frame {f}: {:?}", t.host);
        }
    }
}

/// A store `prep` writes of the demo volume (masked by "non-zero", so the
/// stored voxels are the volume's, cropped to its data), in `dir`, and a
/// scene of it.
fn store_scene(dir: &Path) -> (PathBuf, World) {
    use flexblock_partition::prep::{prep, PrepParams, Segmentation};
    use flexblock_partition::{procedural, OwnedSlices};
    let v = procedural::demo(40);
    let store = dir.join("demo.store");
    let mut p = PrepParams::new(store.clone(), Segmentation::nonzero(v.clone()), dir.into());
    p.brick_size = 8;
    prep(&mut OwnedSlices(v), p, None, &mut |_| {}).expect("prep");
    let text = "[image]\nwidth = 40\nheight = 40\n[camera]\neye = [10, 25, 70]\n\
                target = [0, 0, 0]\nfov_deg = 40\n[[lights]]\nkind = \"point\"\n\
                position = [0, 2, 2]\n[[volumes]]\nsource = \"demo.store\"\nshading = true\n\
                transfer_function = \"default\"\n";
    let s = SceneFile::parse(text, "store.toml").expect("scene");
    (store, World::build(&s, dir).expect("world"))
}

#[test]
fn cells_are_read_from_the_store_s_bricks() {
    // The GPU's cells come from the store's brick records on disk (the
    // CPU tracer holds the volume whole): the contract holds, only tiles
    // with data are read, and a record corrupted on disk after the scene
    // was loaded is reported when its cell is first fetched, naming it.
    let dir = tempfile::tempdir().expect("dir");
    let (store, w) = store_scene(dir.path());
    // Built now, traced only once the store is damaged.
    let late = World::build(&w.scene, dir.path()).expect("world");
    assert_eq!(w.volumes[0].store.as_deref(), Some(store.as_path()));
    let g = CellGrid::new(w.bounds, [2, 2, 2]);
    let camera = w.camera(0, 0.0);
    let c = cpu(&w, g, &camera, &mut MaxWork);
    let t = gpu_trace(&w, &g, &camera, &mut MaxWork, WalkOptions::default()).expect("GPU");
    agree("demo store", &t, &c);
    let b = w.volumes[0].bricks().expect("bricks");
    let tiles = b.layout().tile_count() as u64;
    let with_data = b.ranges().data_tiles().len() as u64;
    println!(
        "{} fetches read {} bricks ({with_data} of {tiles} tiles hold data), waited {:.4} s",
        t.walk.fetches, t.walk.bricks_read, t.walk.brick_wait_s
    );
    assert!(with_data < tiles, "the demo volume has empty tiles");
    assert!(t.walk.bricks_read > 0 && t.walk.bricks_read <= t.walk.fetches * with_data);

    // A cell-tree schedule names the cells it will fetch, so their bricks
    // are read ahead: the same image and bricks.
    let mut peeled = Peeled::new(c.picks.clone());
    // From an empty pool again, as the first frame started.
    forget();
    let ahead = gpu_trace(&w, &g, &camera, &mut peeled, WalkOptions::default()).expect("GPU");
    assert_eq!(ahead.image.pixels, t.image.pixels);
    assert_eq!(ahead.walk.bricks_read, t.walk.bricks_read);

    let m = flexblock_partition::store::Store::open_manifest(&store).expect("manifest");
    let r = m.manifest.records[m.manifest.records.len() / 2].clone();
    let path = store.join("bricks.bin");
    let mut bytes = std::fs::read(&path).expect("read");
    bytes[r.offset as usize + 7] ^= 0x55;
    std::fs::write(&path, bytes).expect("write");
    assert!(
        World::build(&w.scene, dir.path()).is_err(),
        "loading the whole store verifies every record"
    );
    // A world loaded before the damage opens the store's bricks when first
    // traced: the damage is found on the first read of that record.
    let err = gpu_trace(&late, &g, &camera, &mut MaxWork, WalkOptions::default())
        .expect_err("a corrupted brick")
        .to_string();
    assert!(
        err.contains("bricks.bin") && err.contains("brick record"),
        "{err}"
    );
}

#[test]
fn clipped_volumes_trace_as_on_the_cpu() {
    // A tilted plane through the shaded volume and a box through the one
    // with a glass iso-surface: the GPU's per-sample test (trace_volume.glsl
    // `keeps`) against the CPU's (`SceneVolume::keeps`).
    let text = MIXED
        .replace(
            "shading = true\n",
            "shading = true\nclip_plane = [1, 0.4, -0.3, 13.7]\n",
        )
        .replace(
            "iso_material = 1\n",
            "iso_material = 1\nclip_box = [[2.3, 12.6], [0, 15], [3.1, 15]]\n",
        );
    let clipped = world(&text);
    assert!(
        !clipped.volumes[0].settings.clip.is_none() && !clipped.volumes[1].settings.clip.is_none()
    );
    let whole = world(MIXED);
    let g = CellGrid::new(clipped.bounds, [2, 2, 2]);
    let camera = clipped.camera(1, 3.0);
    let c = cpu(&clipped, g, &camera, &mut MaxWork);
    let t = gpu_trace(&clipped, &g, &camera, &mut MaxWork, WalkOptions::default()).expect("GPU");
    agree("mixed, clipped", &t, &c);
    let u = cpu(&whole, g, &camera, &mut MaxWork);
    let (cut, _) = c.image.compare(&u.image).expect("compare");
    assert!(cut > 1e-3, "the clips remove something: RMSE {cut}");
}
