//! Regression tests for CPU tracer defects found in review (issue #11,
//! item 1). Each test failed before its fix; the failure it guards
//! against is named in its note.

use flexblock_raytrace::cells::{CellGrid, Place};
use flexblock_raytrace::scene::SceneFile;
use flexblock_raytrace::schedule::MaxWork;
use flexblock_raytrace::test_scenes::cloud_volume;
use flexblock_raytrace::tracer::kernel::{march, Out};
use flexblock_raytrace::tracer::{eye_ray, Frame, QueueTracer, RayKind, TraceOptions};
use flexblock_raytrace::world::World;
use flexblock_raytrace::Ray;
use glam::Vec3;
use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

fn world_in(toml: &str, base: &Path) -> World {
    let s = SceneFile::parse(toml, "test.toml").expect("scene");
    World::build(&s, base).expect("world")
}

fn world(toml: &str) -> World {
    world_in(toml, Path::new("."))
}

fn trace(w: &World) -> Frame {
    let opts = TraceOptions {
        audit: true,
        ..Default::default()
    };
    QueueTracer::new(w, CellGrid::new(w.bounds, [2; 3]), opts)
        .trace(&w.camera(0, 0.0), &mut MaxWork)
        .expect("trace")
}

/// Every ray created finished once and no two rays share an id.
fn assert_conserved(f: &Frame) {
    assert_eq!(f.created, f.finished, "rays created vs finished");
    let (mut c, mut d) = f.audit.clone().expect("audit");
    c.sort_unstable();
    d.sort_unstable();
    let n = c.len();
    c.dedup();
    assert_eq!(c.len(), n, "{} ray ids were created twice", n - c.len());
    assert_eq!(c, d, "finished rays differ from created rays");
}

/// Was: the sample index was an `f32`, so once a ray's samples lay past
/// 2²⁴ steps from its origin `next_k += 1.0` changed nothing and the march
/// never ended. The eye here is 2·10⁷ steps from the volume.
#[test]
fn a_ray_more_than_2_pow_24_steps_from_its_volume_finishes() {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let w = world(
            r#"
[image]
width = 2
height = 2
step = 0.001
[camera]
eye = [0, 0, 20000]
target = [0, 0, 0]
fov_deg = 0.01
[[volumes]]
source = "procedural:demo:8"
"#,
        );
        let f = trace(&w);
        let _ = tx.send((f.created, f.finished, f.image.pixels));
    });
    let (created, finished, pixels) = rx
        .recv_timeout(Duration::from_secs(120))
        .expect("the march must finish (it looped forever with an f32 sample index)");
    assert_eq!(created, finished);
    assert!(
        pixels.iter().all(|p| p.iter().all(|v| v.is_finite())),
        "{pixels:?}"
    );
    assert!(
        pixels.iter().any(|p| p[3] > 0.0),
        "the volume is seen: {pixels:?}"
    );
}

/// A faint cloud lit by one shadow-casting light, with a transfer function
/// written to `dir`; `shadows` turns volume shadows on.
fn faint_cloud(dir: &Path, shadows: bool, lights: usize) -> World {
    std::fs::write(
        dir.join("faint.json"),
        r#"{"name": "faint", "points": [{"value": 0, "rgba": [1, 1, 1, 0]}, {"value": 255, "rgba": [1, 0.8, 0.6, 0.0005]}]}"#,
    )
    .expect("tf");
    let mut text = cloud_volume(16, "faint.json", shadows);
    for i in 0..lights {
        let a = i as f32 * 0.7;
        text.push_str(&format!(
            "[[lights]]\nkind = \"point\"\nposition = [{}, 60, {}]\ncolor = [{}, {}, {}]\n",
            60.0 * a.cos(),
            60.0 * a.sin(),
            1.0 / lights as f32,
            0.5 / lights as f32,
            0.25 / lights as f32,
        ));
    }
    world_in(&text, dir)
}

fn brightness(f: &Frame) -> [f64; 3] {
    let mut s = [0.0f64; 3];
    for p in &f.image.pixels {
        for c in 0..3 {
            s[c] += f64::from(p[c]);
        }
    }
    s
}

/// Was: with volume shadows a sample kept its whole colour as ambient
/// *and* sent its whole colour towards each light, so an unoccluded sample
/// came out (ambient + Σ L)× as bright as without shadows (here 1.2×).
/// Now the shares sum to the sample's colour: a nearly transparent cloud
/// (transmittance to the light ≥ 0.97) looks as bright with shadows as
/// without, and never brighter.
#[test]
fn volume_shadows_never_add_energy() {
    let dir = tempfile::tempdir().expect("tmp");
    for lights in [1, 3] {
        let plain = trace(&faint_cloud(dir.path(), false, lights));
        let lit = trace(&faint_cloud(dir.path(), true, lights));
        assert!(lit.created.shadow > 0);
        assert_conserved(&lit);
        let (a, b) = (brightness(&plain), brightness(&lit));
        for c in 0..3 {
            let ratio = b[c] / a[c];
            assert!(
                (0.97..=1.0 + 1e-5).contains(&ratio),
                "{lights} light(s), channel {c}: shadowed/plain = {ratio}"
            );
        }
    }
}

/// Was: a volume sample's shadow ray started at the sample with sample
/// index 0, so it took the sample it came from and was attenuated by it.
#[test]
fn a_volume_shadow_ray_does_not_sample_its_own_origin() {
    let dir = tempfile::tempdir().expect("tmp");
    let w = faint_cloud(dir.path(), true, 1);
    let grid = CellGrid::new(w.bounds, [1; 3]);
    let ray = Ray {
        origin: Vec3::new(0.0, 0.0, 40.0),
        dir: -Vec3::Z,
    };
    let (_, mut r) = eye_ray(&w, &grid, ray, 0);
    let mut out = Out::new(false);
    let end = r.box_out;
    march(&w, &grid, &mut r, end, &mut out);
    let shadows: Vec<_> = out
        .next
        .iter()
        .filter(|(_, s)| s.kind == RayKind::Shadow)
        .collect();
    assert!(!shadows.is_empty(), "the sample sends shadow rays");
    for (_, s) in shadows {
        let first = s.next_k as f64 * f64::from(w.step);
        assert!(
            first > 0.5 * f64::from(w.step),
            "the shadow ray's first sample is at t = {first}, its own origin"
        );
    }
}

/// Was: a volume's iso-surface uses material 0 when `iso_material` is not
/// given, but effect analysis skipped such volumes: a reflecting material
/// 0 made no reflection rays (silently), and a scene with an iso-surface
/// and no materials parsed, then panicked while tracing.
#[test]
fn the_iso_material_default_counts_for_effects_and_is_checked() {
    let base = r#"
[image]
width = 8
height = 8
[camera]
eye = [0, 0, 40]
target = [0, 0, 0]
[[volumes]]
source = "procedural:demo:16"
iso_surface = 100
"#;
    let mirror = SceneFile::parse(&format!("{base}[[materials]]\nreflect = 0.5\n"), "m.toml")
        .expect("scene");
    assert!(mirror.effects().reflection, "{:?}", mirror.effects());
    let w = World::build(&mirror, Path::new(".")).expect("world");
    let f = trace(&w);
    assert!(f.created.reflection > 0, "{:?}", f.created);
    let e = SceneFile::parse(base, "none.toml")
        .expect_err("an iso-surface needs a material")
        .to_string();
    assert!(e.contains("none.toml") && e.contains("iso_material"), "{e}");
}

/// Was: `max_depth` had no cap while a ray's depth is a `u8`: past 255
/// bounces the depth overflowed.
#[test]
fn max_depth_is_capped_with_an_error_naming_the_field() {
    let text = |d: u32| {
        format!(
            "[image]\nwidth = 4\nheight = 4\nmax_depth = {d}\n[camera]\neye = [0, 0, 5]\ntarget = [0, 0, 0]\n"
        )
    };
    let e = SceneFile::parse(&text(1000), "deep.toml")
        .expect_err("too deep")
        .to_string();
    assert!(e.contains("deep.toml") && e.contains("max_depth"), "{e}");
    let cap = flexblock_raytrace::scene::MAX_DEPTH;
    SceneFile::parse(&text(cap), "deep.toml").expect("the cap itself is allowed");
}

/// Was: a volume sample's shadow rays were numbered `(sample << 4) + light`,
/// so with more than 16 lights two rays of one parent shared an id.
#[test]
fn more_than_16_lights_give_distinct_shadow_ray_ids() {
    let dir = tempfile::tempdir().expect("tmp");
    let f = trace(&faint_cloud(dir.path(), true, 20));
    assert!(f.created.shadow > 0);
    assert_conserved(&f);
}

/// The walk the tracer uses ([`CellGrid::step`]) moves to another place at
/// every step, through neighbouring cells in order, and ends outside.
#[test]
fn every_step_of_the_tracer_walk_changes_cell() {
    let g = CellGrid::new(
        flexblock_raytrace::Aabb {
            lo: Vec3::splat(-1.0),
            hi: Vec3::splat(2.0),
        },
        [3; 3],
    );
    let mut s = 0x1234_5678_u64;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    };
    for k in 0..4000 {
        let o = Vec3::new(rnd(), rnd(), rnd()) * 3.0 - 1.0;
        let mut d = Vec3::new(rnd() - 0.5, rnd() - 0.5, rnd() - 0.5);
        if k % 5 == 0 {
            d[k % 3] = 0.0;
        }
        if d.length() < 1e-3 {
            continue;
        }
        let d = d.normalize();
        let Place::Cell(mut c) = g.place(o, d) else {
            continue;
        };
        let (mut p, mut t) = (o, 0.0f32);
        for steps in 0.. {
            assert!(steps <= 9, "ray {k}: more steps than planes crossed");
            let (t1, p1, next) = g.step(c, p, t, d);
            assert!(t1 >= t, "ray {k}: t goes back");
            assert_ne!(next, Place::Cell(c), "ray {k}: the step stays in cell {c}");
            let Place::Cell(n) = next else { break };
            let (a, b) = (g.coords(c), g.coords(n));
            assert!(
                (0..3).all(|i| a[i].abs_diff(b[i]) <= 1),
                "ray {k}: {a:?} → {b:?} are not neighbours"
            );
            let bx = g.cell_box(n);
            assert!(
                (0..3).all(|i| bx.lo[i] <= p1[i] && p1[i] <= bx.hi[i]),
                "ray {k}: point {p1:?} not in its new cell {bx:?}"
            );
            (c, p, t) = (n, p1, t1);
        }
    }
}
