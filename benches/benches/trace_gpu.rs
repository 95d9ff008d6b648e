//! The GPU tracer against the CPU queue tracer on the same frames, and
//! what each effect costs (issue #11's benchmarks; a benchmark, not a
//! test).
//!
//! For the three asset scenes at 128², 2×2×2 cells, capacity one cell,
//! max-work: each scene with all the effects it calls for, then with each
//! effect turned off in turn (`World::effects`: the CPU tracer makes no
//! rays of that kind and the GPU compiles the stage out). Per case: rays
//! per kind, GPU seconds (median of 3 frames after one warm-up frame that
//! builds the variant's pipeline), CPU seconds (median of 3), rays per
//! second on each, and the RMSE between the two images. Writes
//! `out/bench/trace_gpu_effects.json`.
//! `FLEXBLOCK_BENCH_QUICK=1`: 64², one timed frame.

use flexblock_benches::{median, out_dir};
use flexblock_engine::trace::{trace_frame, GpuWalker, WalkOptions};
use flexblock_engine::{Device, DeviceOptions};
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::schedule::MaxWork;
use flexblock_raytrace::tracer::{QueueTracer, TraceOptions};
use flexblock_raytrace::world::World;
use std::path::PathBuf;
use std::time::Instant;

fn main() {
    let quick = std::env::var_os("FLEXBLOCK_BENCH_QUICK").is_some();
    let (size, runs) = if quick { (64, 1) } else { (128, 3) };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let device = Device::new(&DeviceOptions::from_env()).expect("Vulkan device");
    let walker = GpuWalker::new(&device).expect("GPU tracer");
    println!(
        "GPU tracer on {}, {size}², 2³ cells, max-work",
        device.info().name
    );
    println!(
        "{:<13} {:<14} {:>7} {:>7} {:>7} {:>7} {:>8} {:>8} {:>9} {:>9} {:>9}",
        "scene",
        "effects",
        "eye",
        "shadow",
        "reflect",
        "refract",
        "gpu s",
        "cpu s",
        "gpu kr/s",
        "cpu kr/s",
        "rmse"
    );
    let mut results = Vec::new();
    for scene in ["lake", "tunnel", "head-mirrors"] {
        let path = root.join(format!("assets/scenes/{scene}.toml"));
        let mut world = World::load(&path).expect("scene");
        world.scene.image.width = size;
        world.scene.image.height = size;
        let all = world.effects;
        let mut cases = vec![("all", all)];
        if all.shadows {
            cases.push(("no shadows", {
                let mut e = all;
                e.shadows = false;
                e
            }));
        }
        if all.reflection {
            cases.push(("no reflection", {
                let mut e = all;
                e.reflection = false;
                e
            }));
        }
        if all.refraction {
            cases.push(("no refraction", {
                let mut e = all;
                e.refraction = false;
                e
            }));
        }
        for (name, effects) in cases {
            world.effects = effects;
            let grid = CellGrid::new(world.bounds, [2, 2, 2]);
            let camera = world.camera(0, 0.0);
            let gpu = |w: &World| {
                trace_frame(
                    &walker,
                    &device,
                    w,
                    &grid,
                    &camera,
                    &mut MaxWork,
                    WalkOptions::default(),
                )
                .expect("GPU trace")
            };
            let warm = gpu(&world);
            let mut gpu_s: Vec<f64> = (0..runs).map(|_| gpu(&world).walk.seconds).collect();
            let tracer = QueueTracer::new(&world, grid, TraceOptions::default());
            let mut cpu_s = Vec::new();
            let mut cpu_frame = None;
            for _ in 0..runs {
                let clock = Instant::now();
                let f = tracer.trace(&camera, &mut MaxWork).expect("CPU trace");
                cpu_s.push(clock.elapsed().as_secs_f64());
                cpu_frame = Some(f);
            }
            let c = cpu_frame.expect("a CPU frame");
            let (g, s) = (median(&mut gpu_s), median(&mut cpu_s));
            let rays = warm.walk.created_kinds;
            let (rmse, _) = warm.image.compare(&c.image).expect("compare");
            println!(
                "{:<13} {:<14} {:>7} {:>7} {:>7} {:>7} {:>8.3} {:>8.3} {:>9.1} {:>9.1} {:>9.2e}{}",
                scene,
                name,
                rays.eye,
                rays.shadow,
                rays.reflection,
                rays.refraction,
                g,
                s,
                rays.total() as f64 / g / 1e3,
                c.created.total() as f64 / s / 1e3,
                rmse,
                if rays == c.created {
                    ""
                } else {
                    "  (ray counts differ)"
                }
            );
            results.push(serde_json::json!({
                "scene": scene, "effects": name, "size": size, "rays": rays,
                "cpu_rays": c.created, "gpu_seconds": g, "cpu_seconds": s, "rmse": rmse,
                "gpu_stages": warm.walk.variant.map(|v| v.names()),
                "batches": warm.walk.batches, "device": device.info().name,
            }));
        }
    }
    device.wait_idle().expect("idle");
    walker.destroy(&device);
    let out = out_dir().join("trace_gpu_effects.json");
    std::fs::write(&out, serde_json::to_string_pretty(&results).expect("json")).expect("write");
    println!("wrote {}", out.display());
}
