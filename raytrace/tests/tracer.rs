//! The queue tracer against the direct recursive tracer, schedules against
//! each other, ray conservation, effect analysis and the hard cases of
//! docs/algorithms.md §10.

use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::scene::SceneFile;
use flexblock_raytrace::schedule::{MaxWork, MaxWorkResident, Peeled, RandomOrder};
use flexblock_raytrace::test_scenes::{cloud, parallel_mirrors, GLASS_SPHERE, MIXED};
use flexblock_raytrace::tracer::{trace_recursive, Frame, QueueTracer, RayCounts, TraceOptions};
use flexblock_raytrace::world::World;
use flexblock_raytrace::{Camera, Projection};
use std::path::Path;

fn world(toml: &str) -> World {
    let s = SceneFile::parse(toml, "test.toml").expect("scene");
    World::build(&s, Path::new(".")).expect("world")
}

fn grid(w: &World, n: u32) -> CellGrid {
    CellGrid::new(w.bounds, [n; 3])
}

fn audit() -> TraceOptions {
    TraceOptions {
        audit: true,
        ..Default::default()
    }
}

/// Every ray created finished exactly once, and no ray id repeats.
fn conserved(f: &Frame) -> Vec<u64> {
    assert_eq!(f.created, f.finished, "rays created vs finished");
    let (mut c, mut d) = f.audit.clone().expect("audit");
    c.sort_unstable();
    d.sort_unstable();
    let n = c.len();
    c.dedup();
    assert_eq!(c.len(), n, "a ray id was created twice");
    assert_eq!(c, d, "finished rays differ from created rays");
    assert_eq!(n as u64, f.created.total());
    c
}

/// MIXED without its iso-surface: rays pass through cells where they see
/// nothing (which iso-surfaces turn off).
fn no_iso(s: &str) -> String {
    s.replace("iso_surface = 90\niso_material = 1\n", "")
}

#[test]
fn every_schedule_and_the_recursive_tracer_make_the_same_image() {
    for (text, n) in [
        (MIXED.to_string(), 2),
        (MIXED.to_string(), 3),
        (no_iso(MIXED), 3),
    ] {
        let w = world(&text);
        let cam = w.camera(0, 0.0);
        let g = grid(&w, n);
        let reference = trace_recursive(&w, &g, &cam, true).expect("recursive");
        let ids = conserved(&reference);
        let e = reference.created;
        assert!(
            e.shadow > 0 && e.reflection > 0 && e.refraction > 0,
            "{e:?}"
        );
        let t = QueueTracer::new(&w, g, audit());
        let mw = t.trace(&cam, &mut MaxWork).expect("max-work");
        let peel = mw.tree.peel();
        let ct = t
            .trace(&cam, &mut Peeled::new(peel.schedule.clone()))
            .expect("cell-tree");
        assert_eq!(
            ct.leftover_picks, 0,
            "its own frame's schedule needs no max-work"
        );
        // Next frame's camera, this frame's schedule: leftovers allowed.
        let next = t
            .trace(&w.camera(1, 3.0), &mut Peeled::new(peel.schedule))
            .expect("next frame");
        conserved(&next);
        for seed in [1u64, 99] {
            let rnd = t.trace(&cam, &mut RandomOrder(seed)).expect("random");
            let (rmse, max) = rnd.image.compare(&reference.image).expect("compare");
            assert!(max < 1e-5, "{n}³ random {seed}: rmse {rmse} max {max}");
            assert!(conserved(&rnd) == ids, "random {seed}: other rays");
        }
        for (name, f) in [("max-work", &mw), ("cell-tree", &ct)] {
            let (rmse, max) = f.image.compare(&reference.image).expect("compare");
            assert!(max < 1e-5, "{n}³ {name}: rmse {rmse} max {max}");
            assert!(!f.image.has_nan());
            assert_eq!(
                conserved(f),
                ids,
                "{name}: the same rays as the recursive tracer"
            );
            assert!(f.fetches >= f.tree.fetch_bound(), "{name} below the bound");
        }
        assert!(
            ct.fetches <= mw.fetches,
            "own schedule {} vs max-work {}",
            ct.fetches,
            mw.fetches
        );
        // The tree does not depend on the schedule.
        assert_eq!(mw.tree.len(), ct.tree.len());
        assert_eq!(mw.tree.fetch_bound(), ct.tree.fetch_bound());
        assert!(
            reference.image.pixels.iter().any(|p| p[0] > 0.05),
            "something is visible"
        );
    }
}

#[test]
fn a_volume_only_scene_is_plain_ray_casting() {
    let w = world(
        r#"
[image]
width = 48
height = 40
[camera]
eye = [20, 30, 60]
target = [0, 0, 0]
[[volumes]]
source = "procedural:demo:32"
shading = true
"#,
    );
    assert!(w.effects.eye_rays_only());
    let cam = w.camera(0, 0.0);
    let g = grid(&w, 3);
    let f = QueueTracer::new(&w, g, audit())
        .trace(&cam, &mut MaxWork)
        .expect("trace");
    assert_eq!(
        f.created,
        RayCounts {
            eye: 48 * 40,
            ..Default::default()
        }
    );
    conserved(&f);
    let v = &w.volumes[0];
    let mut s = v.settings;
    s.ert_threshold = 1.0 - w.scene.image.throughput_cutoff;
    let cast = v.data.render(&cam, &v.tf, &s, 48, 40).expect("ray cast");
    let (rmse, max) = f.image.compare(&cast.image).expect("compare");
    assert!(
        max < 1e-6,
        "tracer vs the ray caster: rmse {rmse} max {max}"
    );
    assert!(f.fetches > 1);
}

fn without_shadows(s: &str) -> String {
    s.replace(
        "[[lights]]\nkind = \"point\"",
        "[[lights]]\ncast_shadows = false\nkind = \"point\"",
    )
    .replace(
        "color = [0.3, 0.3, 0.4]",
        "color = [0.3, 0.3, 0.4]\ncast_shadows = false",
    )
}

fn without_mirrors_and_glass(s: &str) -> String {
    s.replace("reflect = 0.7", "reflect = 0.0")
        .replace("transmit = 0.6", "transmit = 0.0")
        .replace("reflect = 0.1", "reflect = 0.0")
}

#[test]
fn effect_analysis_creates_only_the_rays_a_scene_calls_for() {
    type Check = fn(&RayCounts) -> bool;
    let cases: [(&str, String, Check); 5] = [
        ("all of them", MIXED.to_string(), |c| {
            c.shadow > 0 && c.reflection > 0 && c.refraction > 0
        }),
        ("no shadow-casting light", without_shadows(MIXED), |c| {
            c.shadow == 0 && c.reflection > 0 && c.refraction > 0
        }),
        (
            "no mirrors and no glass",
            without_mirrors_and_glass(MIXED),
            |c| c.reflection == 0 && c.refraction == 0 && c.shadow > 0,
        ),
        (
            "no transmitting material",
            MIXED.replace("transmit = 0.6", "transmit = 0.0"),
            |c| c.refraction == 0 && c.reflection > 0,
        ),
        (
            "none of them",
            without_shadows(&without_mirrors_and_glass(MIXED)),
            |c| c.eye == c.total(),
        ),
    ];
    for (name, text, ok) in cases {
        let w = world(&text);
        let f = QueueTracer::new(&w, grid(&w, 2), audit())
            .trace(&w.camera(0, 0.0), &mut MaxWork)
            .expect("trace");
        conserved(&f);
        assert!(
            ok(&f.created),
            "{name}: {:?} (effects {:?})",
            f.created,
            w.effects
        );
        // The kinds made are a subset of the effects analysed: a check that
        // fails if the analysis says off where the tracer makes rays (the
        // counts above alone would pass with every effect forced on).
        let (c, e) = (f.created, w.effects);
        assert!(
            c.shadow == 0 || e.shadows || e.volume_shadows,
            "{name}: {c:?} {e:?}"
        );
        assert!(c.reflection == 0 || e.reflection, "{name}: {c:?} {e:?}");
        assert!(c.refraction == 0 || e.refraction, "{name}: {c:?} {e:?}");
        // …and every effect analysed on is one the frame needs.
        assert!(
            !e.shadows || e.volume_shadows || c.shadow > 0,
            "{name}: {c:?} {e:?}"
        );
        assert!(!e.reflection || c.reflection > 0, "{name}: {c:?} {e:?}");
        assert!(!e.refraction || c.refraction > 0, "{name}: {c:?} {e:?}");
    }
}

#[test]
fn parallel_mirrors_stop_at_the_depth_limit() {
    // Two facing mirrors, the eye between them looking straight at one:
    // every ray bounces exactly max_depth times.
    for depth in [1u32, 3, 7] {
        let w = world(&parallel_mirrors(depth));
        let f = QueueTracer::new(&w, grid(&w, 2), audit())
            .trace(&w.camera(0, 0.0), &mut MaxWork)
            .expect("trace");
        conserved(&f);
        assert_eq!(f.created.reflection, 9 * u64::from(depth), "depth {depth}");
        assert!(f.image.pixels.iter().all(|p| p[0] <= 1.0 && p[0] >= 0.0));
    }
}

#[test]
fn camera_inside_a_cell_and_on_cell_boundaries() {
    // The demo volume is 24³ centred on the origin; with 2³ cells the
    // planes are at −12, 0, 12. Eyes inside a cell, on a face, on an edge
    // and on the corner where all eight cells meet.
    for eye in [
        [-5.0, 3.0, 4.0],
        [0.0, 3.0, 4.0],
        [0.0, 0.0, 4.0],
        [0.0, 0.0, 0.0],
    ] {
        let w = world(MIXED);
        let g = grid(&w, 2);
        let cam = Camera {
            eye: eye.into(),
            target: glam::Vec3::new(1.0, 2.0, -3.0),
            up: glam::Vec3::Y,
            projection: Projection::Perspective { fovy_deg: 70.0 },
        };
        let reference = trace_recursive(&w, &g, &cam, true).expect("recursive");
        let f = QueueTracer::new(&w, g, audit())
            .trace(&cam, &mut MaxWork)
            .expect("trace");
        assert!(
            conserved(&f) == conserved(&reference),
            "eye {eye:?}: not the same rays as the recursive tracer"
        );
        let (_, max) = f.image.compare(&reference.image).expect("compare");
        assert!(max < 1e-5, "eye {eye:?}: max {max}");
        assert!(f.fetches >= f.tree.fetch_bound());
    }
}

/// A cloud lit from above by a point light, with an opaque slab that can
/// hang between them; the camera sees the cloud, not the slab.
fn cloud_scene(volume_shadows: bool, slab: bool, casts: bool) -> World {
    world(&cloud(volume_shadows, slab, casts))
}

#[test]
fn volume_shadows_are_opt_in_attenuated_and_schedule_independent() {
    let sum = |f: &Frame| f.image.pixels.iter().map(|p| p[0] as f64).sum::<f64>();
    let trace = |w: &World, seed: Option<u64>| {
        let t = QueueTracer::new(w, grid(w, 2), audit());
        let cam = w.camera(0, 0.0);
        match seed {
            Some(s) => t.trace(&cam, &mut RandomOrder(s)),
            None => t.trace(&cam, &mut MaxWork),
        }
        .expect("trace")
    };
    // Not asked for: no shadow rays from samples.
    let plain = trace(&cloud_scene(false, false, true), None);
    assert_eq!(plain.created.shadow, 0);
    // Asked for, but no light casts shadows: none either.
    let w = cloud_scene(true, false, false);
    assert!(!w.effects.volume_shadows);
    assert_eq!(trace(&w, None).created.shadow, 0);
    // Asked for: shadow rays, the same image under any order and in the
    // recursive tracer, and self-shadowing darkens the cloud.
    let w = cloud_scene(true, false, true);
    let lit = trace(&w, None);
    conserved(&lit);
    assert!(lit.created.shadow > 0);
    let rnd = trace(&w, Some(7));
    let rec = trace_recursive(&w, &grid(&w, 2), &w.camera(0, 0.0), true).expect("recursive");
    assert!(conserved(&rnd) == conserved(&rec));
    assert!(lit.image.compare(&rnd.image).expect("cmp").1 < 1e-5);
    assert!(lit.image.compare(&rec.image).expect("cmp").1 < 1e-5);
    assert!(sum(&lit) < sum(&plain), "{} vs {}", sum(&lit), sum(&plain));
    // An opaque slab between the light and the cloud leaves only the
    // ambient share: ambient / (ambient + light) = 0.2 / 1.2 of the colour.
    let shaded = trace(&cloud_scene(true, true, true), None);
    let ambient_only = sum(&plain) * 0.2 / 1.2;
    assert!(sum(&shaded) < sum(&lit));
    assert!(
        (sum(&shaded) - ambient_only).abs() < 1e-3 * ambient_only,
        "{} vs ambient {}",
        sum(&shaded),
        ambient_only
    );
}

#[test]
fn empty_space_skipping_changes_no_pixel_and_no_ray() {
    // The mixed scene (two volumes, an iso-surface), without shadows, and
    // with the iso-surface's volume otherwise transparent (so only the
    // iso-surface keeps its blocks from being empty).
    let glass_only = MIXED.replace(
        "iso_material = 1\n",
        "iso_material = 1\ntransfer_function = \"transparent\"\n",
    );
    assert_ne!(glass_only, MIXED);
    let iso_alone = r#"
[image]
width = 32
height = 32
[camera]
eye = [10, 20, 40]
target = [0, 0, 0]
[[volumes]]
source = "procedural:cloud:32:3"
transfer_function = "transparent"
iso_surface = 60
[[materials]]
diffuse = [0.9, 0.9, 0.9]
[[lights]]
kind = "directional"
direction = [0, -1, -1]
"#;
    for text in [
        MIXED.to_string(),
        without_shadows(MIXED),
        glass_only,
        iso_alone.into(),
    ] {
        unchanged_by(
            &mut world(&text),
            (2, 20.0),
            |w| w.skip_empty = false,
            "skipping",
        );
    }
}

/// Traces frame `view.0` of an orbit of `view.1`° per frame with 3³ cells
/// and max-work, then again after `off` turns an optimisation off: the same
/// rays and the same pixels. Returns both frames (on, off).
fn unchanged_by(
    w: &mut World,
    view: (u32, f32),
    off: fn(&mut World),
    what: &str,
) -> (Frame, Frame) {
    let g = grid(w, 3);
    let cam = w.camera(view.0, view.1);
    let on = QueueTracer::new(w, g, audit())
        .trace(&cam, &mut MaxWork)
        .expect("on");
    off(w);
    let without = QueueTracer::new(w, g, audit())
        .trace(&cam, &mut MaxWork)
        .expect("off");
    assert!(conserved(&on) == conserved(&without), "{what}: other rays");
    let (rmse, max) = on.image.compare(&without.image).expect("compare");
    assert!(
        max < 1e-5,
        "{what} changed the image: rmse {rmse} max {max}"
    );
    (on, without)
}

#[test]
fn passing_through_empty_cells_changes_no_pixel_and_no_ray() {
    let text = no_iso(MIXED);
    assert_ne!(text, MIXED);
    let (pass, stay) = unchanged_by(
        &mut world(&text),
        (1, 15.0),
        |w| w.pass_empty_cells = false,
        "passing through",
    );
    // Fewer cell visits per ray: the tree holds fewer ray-entries.
    assert!(pass.tree.fetch_bound() <= stay.tree.fetch_bound());
    assert!(
        pass.tree.len() < stay.tree.len(),
        "{} vs {}",
        pass.tree.len(),
        stay.tree.len()
    );
}

/// Fetches of least-recently-used residency of `capacity` cells over
/// `picks`, counted independently of the tracer.
fn lru_fetches(picks: &[u32], capacity: usize) -> u64 {
    let mut resident: std::collections::VecDeque<u32> = Default::default();
    let mut fetches = 0;
    for &c in picks {
        if let Some(i) = resident.iter().position(|&x| x == c) {
            resident.remove(i);
        } else {
            fetches += 1;
            if resident.len() == capacity {
                resident.pop_front();
            }
        }
        resident.push_back(c);
    }
    fetches
}

#[test]
fn residency_above_one_cell_evicts_the_least_recently_used() {
    // Max-work's picks do not depend on residency, so every capacity sees
    // the same picks; its fetches are those of LRU over them, fall as the
    // capacity grows, and with every cell resident each cell is fetched
    // once. The image never changes.
    let w = world(MIXED);
    let g = grid(&w, 3);
    let cam = w.camera(0, 0.0);
    let one = QueueTracer::new(&w, g, audit())
        .trace(&cam, &mut MaxWork)
        .expect("trace");
    let mut last = one.fetches;
    for capacity in [2usize, 3, 5, 27] {
        let t = QueueTracer::new(
            &w,
            g,
            TraceOptions {
                capacity,
                ..audit()
            },
        );
        let f = t.trace(&cam, &mut MaxWork).expect("trace");
        assert_eq!(f.picks, one.picks, "capacity {capacity}: other picks");
        assert_eq!(
            f.fetches,
            lru_fetches(&f.picks, capacity),
            "capacity {capacity}"
        );
        assert!(f.fetches <= last);
        last = f.fetches;
        assert!(f.image.compare(&one.image).expect("compare").1 < 1e-6);
    }
    let distinct: std::collections::BTreeSet<u32> = one.picks.iter().copied().collect();
    assert_eq!(last, distinct.len() as u64);
    assert!(one.fetches > last, "one cell at a time needs more fetches");
    // Max-work preferring resident cells: the same image and rays; its
    // fetches are LRU's over its own picks, and Belady's over them (the
    // best eviction for those picks) is never more.
    for capacity in [2usize, 4] {
        let t = QueueTracer::new(
            &w,
            g,
            TraceOptions {
                capacity,
                ..audit()
            },
        );
        let f = t.trace(&cam, &mut MaxWorkResident).expect("trace");
        conserved(&f);
        assert!(f.image.compare(&one.image).expect("compare").1 < 1e-5);
        assert_eq!(f.fetches, lru_fetches(&f.picks, capacity));
        let r = flexblock_raytrace::residency::Replay::of(&f.picks, capacity);
        assert!(r.belady <= f.fetches && r.compulsory <= r.belady, "{r:?}");
    }
}

#[test]
fn surfaces_never_create_energy_and_total_internal_reflection_keeps_it() {
    use flexblock_raytrace::tracer::kernel::{run_whole, Out};
    use flexblock_raytrace::tracer::{RayKind, TraceRay};
    use flexblock_raytrace::Ray;
    use glam::Vec3;
    // A glass sphere (reflect 0.1, transmit 0.6, ior 1.5) and nothing else.
    let w = world(&format!(
        "[image]\nwidth = 4\nheight = 4\nmax_depth = 8\nthroughput_cutoff = 0.0\n\
         [camera]\neye = [0, 0, 10]\ntarget = [0, 0, 0]\n{GLASS_SPHERE}"
    ));
    let g = grid(&w, 2);
    let children = |ray: Ray| {
        let (_, r) = TraceRay::new(&w, &g, ray, RayKind::Eye, 0, 0, 1, Vec3::ONE, 0.0);
        let mut out = Out::new(false);
        run_whole(&w, &g, r, &mut out);
        out.next
            .into_iter()
            .map(|(_, c)| (c.kind, c.weight.x))
            .collect::<Vec<_>>()
    };
    // From outside, at many angles: reflected 0.1 + transmitted 0.6.
    for k in 0..20 {
        let y = k as f32 / 20.0;
        let kids = children(Ray {
            origin: Vec3::new(0.0, y, 10.0),
            dir: -Vec3::Z,
        });
        let total: f32 = kids.iter().map(|k| k.1).sum();
        assert!(total <= 0.7 + 1e-6, "offset {y}: {kids:?}");
        assert!(
            (total - 0.7).abs() < 1e-6,
            "no energy lost either: {kids:?}"
        );
    }
    // From inside, beyond the critical angle (asin(1/1.5) ≈ 41.8°): total
    // internal reflection, all 0.7 reflected, no refraction ray.
    let inside = Ray {
        origin: Vec3::new(0.0, 0.0, 0.0) + Vec3::new(0.0, -0.8, 0.0),
        dir: Vec3::new(1.0, 0.3, 0.0).normalize(),
    };
    let kids = children(inside);
    assert_eq!(kids.len(), 1, "{kids:?}");
    assert_eq!(kids[0].0, RayKind::Reflection);
    assert!((kids[0].1 - 0.7).abs() < 1e-6, "{kids:?}");
}

/// A frame traced as 1–5 ranks' parts (rays routed between them by hand,
/// through the wire encoding, in bulk-synchronous rounds) has the
/// single-process ray counts and ids, and its summed image equals the
/// single-process image to the rounding of the sum.
#[test]
fn parts_over_ranks_trace_the_single_process_frame() {
    let w = world(MIXED);
    let cam = w.camera(0, 0.0);
    let g = grid(&w, 2);
    let t = QueueTracer::new(&w, g, audit());
    let single = t.trace(&cam, &mut MaxWork).expect("single");
    let ids = conserved(&single);
    let pixels = (single.image.width * single.image.height) as usize;
    for ranks in 1..=5usize {
        let mut schedulers: Vec<Box<dyn flexblock_raytrace::schedule::Scheduler>> = (0..ranks)
            .map(|_| Box::new(MaxWork) as Box<dyn flexblock_raytrace::schedule::Scheduler>)
            .collect();
        // Routing checks (a ray only to its cell's owner, never to oneself)
        // are errors of trace_parts.
        let run =
            flexblock_raytrace::tracer::trace_parts(&t, &cam, &mut schedulers).expect("parts");
        let rounds = run.rounds;
        let mut image = vec![[0.0f32; 4]; pixels];
        let (mut created, mut all_ids) = (RayCounts::default(), Vec::new());
        for f in run.frames {
            created.merge(&f.created);
            all_ids.extend(f.audit.expect("audit").0);
            for (a, b) in image.iter_mut().zip(&f.image.pixels) {
                for c in 0..4 {
                    a[c] += b[c];
                }
            }
        }
        assert_eq!(created, single.created, "{ranks} ranks: ray counts");
        all_ids.sort_unstable();
        assert_eq!(all_ids, ids, "{ranks} ranks: the same rays");
        let max = image
            .iter()
            .zip(&single.image.pixels)
            .flat_map(|(a, b)| (0..4).map(move |c| (a[c] - b[c]).abs()))
            .fold(0.0f32, f32::max);
        assert!(max < 1e-5, "{ranks} ranks: max pixel difference {max}");
        assert!(
            ranks == 1 || rounds > 1,
            "{ranks} ranks: rays crossed ranks"
        );
    }
}
