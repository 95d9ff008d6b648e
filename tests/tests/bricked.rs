//! The bricked, multipass ray caster against the single-texture pass (its
//! oracle) on lavapipe with validation on: the same image to 1e-6 for
//! random orthographic and perspective views, a camera inside the volume,
//! axis-parallel rays and eyes on tile faces, under budgets forcing 1, 2
//! and many passes (down to 2 slots); skipping changes no pixel; the
//! earlier-pass counter stays zero; the pool stays within its budget.

use flexblock_engine::{BrickOptions, Frame, FrameStats, Wait};
use flexblock_partition::{procedural, BrickSource, Volume, VolumeBricks};
use flexblock_raytrace::{
    Camera, ControlPoint, Image, Phong, Projection, RaycastSettings, TransferFunction,
    VolumeGeometry,
};
use flexblock_tests::{assert_images_close, gpu, slot_budget};
use glam::Vec3;
use std::sync::Arc;

const EXACT: f64 = 1e-6;

fn settings(shading: bool) -> RaycastSettings {
    let mut s = RaycastSettings::for_spacing(1.0);
    s.shading = shading.then(Phong::default);
    s
}

fn frame(camera: Camera, tf: &TransferFunction, shading: bool, size: u32) -> Frame<'_> {
    Frame {
        camera,
        tf,
        settings: settings(shading),
        width: size,
        height: size,
    }
}

/// Options with room for `slots` bricks of `source`.
fn slots(source: &dyn BrickSource, slots: u32) -> BrickOptions {
    let l = source.layout();
    BrickOptions {
        device_memory: Some(slot_budget(&gpu().device, source, slots, false)),
        host_memory: 64 * l.record_bytes() as u64,
        skipping: true,
        readers: 2,
        ..BrickOptions::default()
    }
}

/// Renders `frames` bricked with `options` and as one texture, and checks
/// every image; returns the figures of each bricked frame.
fn check(
    name: &str,
    v: &Volume,
    tile: u32,
    frames: &[Frame<'_>],
    options: BrickOptions,
) -> Vec<FrameStats> {
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(v, tile, name.into()).expect("bricks"));
    let mut g = gpu();
    let bricked = g.render_bricked(src, geo, frames, options);
    let mut out = Vec::new();
    for (i, (f, (img, stats))) in frames.iter().zip(bricked).enumerate() {
        let (single, samples) = g.render_single(v, geo, f);
        assert_images_close(&format!("{name}-{i}"), &img, &single, EXACT, EXACT);
        assert_eq!(
            stats.earlier_pass_hits, 0,
            "{name}-{i}: a ray met a tile of an earlier pass"
        );
        if !options.skipping {
            assert_eq!(
                stats.samples, samples,
                "{name}-{i}: without skipping, the same samples"
            );
        }
        assert!(
            stats.pool_bytes <= options.device_memory.unwrap_or(u64::MAX),
            "{name}: pool over budget"
        );
        assert!(
            stats.passes >= 2,
            "{name}: a batch and the final pass at least"
        );
        out.push(stats);
    }
    out
}

fn rng(seed: &mut u64) -> f32 {
    *seed ^= *seed << 13;
    *seed ^= *seed >> 7;
    *seed ^= *seed << 17;
    (*seed >> 40) as f32 / (1u64 << 24) as f32
}

fn tf_default() -> TransferFunction {
    TransferFunction::preset("default", 0.0, 255.0).expect("preset")
}

#[test]
fn random_views_equal_single_texture_at_one_two_and_many_passes() {
    let v = procedural::demo(40);
    let tf = tf_default();
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let cams: Vec<Camera> = (0..4)
        .map(|i| {
            let projection = if i % 2 == 0 {
                Projection::Perspective { fovy_deg: 40.0 }
            } else {
                Projection::Orthographic { height: 70.0 }
            };
            Camera::orbit(
                Vec3::ZERO,
                70.0 + 30.0 * rng(&mut seed),
                360.0 * rng(&mut seed),
                160.0 * rng(&mut seed) - 80.0,
                projection,
            )
        })
        .collect();
    let frames: Vec<Frame<'_>> = cams
        .iter()
        .enumerate()
        .map(|(i, &c)| frame(c, &tf, i < 2, 48))
        .collect();
    let src = VolumeBricks::new(&v, 16, "demo".into()).expect("bricks");
    let many = check("random-2-slots", &v, 16, &frames, slots(&src, 2));
    assert!(
        many.iter().all(|s| s.passes > 3),
        "2 slots: many passes {:?}",
        many.iter().map(|s| s.passes).collect::<Vec<_>>()
    );
    let two = check("random-half", &v, 16, &frames, slots(&src, 14));
    assert!(two.iter().any(|s| s.passes >= 3));
    let one = check("random-all", &v, 16, &frames, slots(&src, 64));
    assert!(
        one.iter().all(|s| s.passes <= 2),
        "one batch + the final pass"
    );
    // Residency carries over: with the whole volume in the pool, later
    // frames upload nothing, and each is one submission with at most one
    // host wait (for its image).
    assert!(
        one[1..].iter().all(|s| s.uploaded == 0),
        "{:?}",
        one.iter().map(|s| s.uploaded).collect::<Vec<_>>()
    );
    for s in &one[1..] {
        assert_eq!(s.host.submissions, 1, "a resident frame: {:?}", s.host);
        assert!(s.host.host_waits <= 1, "{:?}", s.host);
        assert_eq!(s.host.host_waits, s.host.waits_for(Wait::Readback));
    }
    // Streaming frames wait for staging space or the image, never for a
    // pass of their own.
    for s in many.iter().chain(&two) {
        let other =
            s.host.host_waits - s.host.waits_for(Wait::Staging) - s.host.waits_for(Wait::Readback);
        assert_eq!(other, 0, "{} passes: {:?}", s.passes, s.host);
    }
}

#[test]
fn without_skipping_the_same_samples_and_pixels() {
    let v = procedural::demo(40);
    let tf = tf_default();
    let cam = Camera::orbit(
        Vec3::ZERO,
        80.0,
        20.0,
        30.0,
        Projection::Perspective { fovy_deg: 45.0 },
    );
    let src = VolumeBricks::new(&v, 16, "demo".into()).expect("bricks");
    let mut o = slots(&src, 5);
    o.skipping = false;
    check("no-skip", &v, 16, &[frame(cam, &tf, true, 48)], o);
}

#[test]
fn camera_inside_axis_parallel_and_eyes_on_tile_faces() {
    let v = procedural::demo(48);
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let tf = tf_default();
    // Tile faces of 16³ tiles lie at voxel coordinates 15.5 and 31.5, i.e.
    // at world −8 and +8 on every axis of the centred 48³ volume.
    let face = geo.origin + Vec3::splat(15.5);
    let cams = [
        Camera {
            eye: Vec3::new(3.0, -2.0, 5.0),
            target: Vec3::new(-10.0, -8.0, -15.0),
            up: Vec3::Y,
            projection: Projection::Perspective { fovy_deg: 70.0 },
        },
        Camera {
            eye: Vec3::new(0.0, 0.0, 60.0),
            target: Vec3::ZERO,
            up: Vec3::Y,
            projection: Projection::Orthographic { height: 56.0 },
        },
        Camera {
            eye: Vec3::new(face.x, face.y, 40.0),
            target: Vec3::new(face.x, face.y, 0.0),
            up: Vec3::Y,
            projection: Projection::Perspective { fovy_deg: 60.0 },
        },
        Camera {
            eye: Vec3::new(face.x, 2.0, face.z),
            target: Vec3::new(face.x + 20.0, -3.0, face.z - 10.0),
            up: Vec3::Y,
            projection: Projection::Perspective { fovy_deg: 80.0 },
        },
    ];
    let frames: Vec<Frame<'_>> = cams.iter().map(|&c| frame(c, &tf, true, 33)).collect();
    let src = VolumeBricks::new(&v, 16, "demo".into()).expect("bricks");
    let mut frames = frames;
    // A narrow view of one corner: tiles out of view are not bricked.
    let corner = Camera {
        eye: Vec3::new(70.0, 60.0, 50.0),
        target: Vec3::splat(18.0),
        up: Vec3::Y,
        projection: Projection::Perspective { fovy_deg: 8.0 },
    };
    frames.push(frame(corner, &tf, true, 33));
    let stats = check("inside-axis-faces", &v, 16, &frames, slots(&src, 3));
    let s = &stats[4];
    assert!(
        s.tiles_visible < s.tiles_total,
        "a narrow view of a corner: {} of {}",
        s.tiles_visible,
        s.tiles_total
    );
}

/// A TF with TF(0) > 0: empty space is not transparent, every zero tile is
/// a constant sampled without upload, and the image still equals the
/// single texture.
#[test]
fn tf_with_visible_zero_and_data_next_to_empty_tiles() {
    let v = procedural::demo(40);
    let tf = TransferFunction::new(
        "fog",
        vec![
            ControlPoint {
                value: 0.0,
                rgba: [0.2, 0.3, 0.9, 0.02],
            },
            ControlPoint {
                value: 100.0,
                rgba: [1.0, 0.6, 0.2, 0.5],
            },
            ControlPoint {
                value: 255.0,
                rgba: [1.0, 1.0, 1.0, 0.9],
            },
        ],
    )
    .expect("tf");
    let cam = Camera::orbit(
        Vec3::ZERO,
        75.0,
        40.0,
        -20.0,
        Projection::Perspective { fovy_deg: 45.0 },
    );
    let src = VolumeBricks::new(&v, 8, "demo".into()).expect("bricks");
    let stats = check(
        "visible-zero",
        &v,
        8,
        &[frame(cam, &tf, true, 48)],
        slots(&src, 6),
    );
    assert!(stats[0].tiles_constant > 0, "zero tiles are constants");
    assert_eq!(stats[0].tiles_skipped, 0, "nothing is transparent");
}

#[test]
fn skipping_changes_no_pixel_and_never_uploads_skipped_tiles() {
    let v = procedural::demo(40);
    let tf = tf_default();
    let cam = Camera::orbit(
        Vec3::ZERO,
        80.0,
        110.0,
        15.0,
        Projection::Perspective { fovy_deg: 40.0 },
    );
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 8, "demo".into()).expect("bricks"));
    let f = frame(cam, &tf, true, 48);
    let mut o = slots(src.as_ref(), 7);
    let mut g = gpu();
    let on = g.render_bricked(Arc::clone(&src), geo, std::slice::from_ref(&f), o);
    o.skipping = false;
    let off = g.render_bricked(src, geo, std::slice::from_ref(&f), o);
    let (a, sa) = &on[0];
    let (b, sb) = &off[0];
    assert_identical("skipping", a, b);
    assert!(sa.tiles_skipped > 0);
    assert_eq!(
        sa.uploaded + sa.resident_hits,
        sa.tiles_bricked,
        "only bricked tiles are uploaded"
    );
    assert!(
        sa.uploaded < sb.uploaded,
        "skipping uploads less: {} vs {}",
        sa.uploaded,
        sb.uploaded
    );
    assert!(
        sa.samples < sb.samples,
        "skipping samples less: {} vs {}",
        sa.samples,
        sb.samples
    );
}

/// Seams: a linear ramp (constant gradient) and a sphere, shaded, across
/// many tile faces: bricked equals the single texture.
#[test]
fn seams_on_a_ramp_and_a_sphere() {
    let ramp = procedural::from_fn_u8([37, 29, 33], [1.0; 3], |x, y, z| 2.0 * x + 3.0 * y + z);
    let sphere = procedural::from_fn_u8([40, 40, 40], [1.0, 1.2, 0.8], |x, y, z| {
        let d = ((x - 19.5).powi(2) + (y - 19.5).powi(2) + (z - 19.5).powi(2)).sqrt();
        (255.0 - 14.0 * d).max(0.0)
    });
    let tf = TransferFunction::preset("ramp", 0.0, 255.0).expect("preset");
    let cam = Camera::orbit(
        Vec3::ZERO,
        70.0,
        33.0,
        27.0,
        Projection::Perspective { fovy_deg: 50.0 },
    );
    for (name, v) in [("seam-ramp", ramp), ("seam-sphere", sphere)] {
        let src = VolumeBricks::new(&v, 8, name.into()).expect("bricks");
        check(name, &v, 8, &[frame(cam, &tf, true, 48)], slots(&src, 4));
    }
}

#[test]
fn device_memory_below_one_slot_is_a_clear_error() {
    let v = procedural::demo(16);
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 8, "demo".into()).expect("bricks"));
    let g = gpu();
    let o = BrickOptions {
        device_memory: Some(1000),
        ..BrickOptions::default()
    };
    let err = flexblock_engine::BrickRenderer::new(&g.device, src, geo, o)
        .expect_err("too small")
        .to_string();
    assert!(
        err.contains("--device-memory") && err.contains("slot"),
        "{err}"
    );
    g.assert_no_validation_messages();
}

/// Fails unless both images hold the same bits, naming how many pixels
/// differ and by how much (never printing the images).
fn assert_identical(name: &str, a: &Image, b: &Image) {
    let diff: Vec<f32> = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .map(|(p, q)| (0..4).map(|c| (p[c] - q[c]).abs()).fold(0.0, f32::max))
        .filter(|&d| d != 0.0)
        .collect();
    assert!(
        diff.is_empty(),
        "{name}: skipping must not change a pixel; {} differ, by up to {:e}",
        diff.len(),
        diff.iter().copied().fold(0.0, f32::max)
    );
}

#[allow(dead_code, reason = "used when debugging a failing comparison")]
fn save(name: &str, img: &Image) {
    let _ = img.save(
        &flexblock_tests::failure_dir().join(format!("{name}.exr")),
        [0.0; 3],
    );
}

/// The accuracy knobs against the exact path: filtered and precomputed
/// gradients, and the transfer function as a table, stay close (bounds
/// below, many times what lavapipe gives) and skipping stays exact with
/// each: identical pixels with the table; with hardware-filtered gradients
/// within 1e-6, because the texture unit's fixed-point weights depend on
/// where in the atlas a brick's slot lies, and skipping changes the slots.
#[test]
fn knobs_stay_close_to_the_exact_path_and_skipping_stays_exact() {
    use flexblock_engine::Gradient;
    let v = procedural::demo(40);
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let tf = tf_default();
    let cam = Camera::orbit(
        Vec3::ZERO,
        75.0,
        50.0,
        25.0,
        Projection::Perspective { fovy_deg: 45.0 },
    );
    let f = frame(cam, &tf, true, 48);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 16, "demo".into()).expect("bricks"));
    let base = slots(src.as_ref(), 30);
    let mut g = gpu();
    let exact = g
        .render_bricked(Arc::clone(&src), geo, std::slice::from_ref(&f), base)
        .remove(0)
        .0;
    for (name, gradient, table, bound) in [
        ("gradient-filtered", Gradient::Filtered, None, 1e-3),
        ("gradient-precomputed", Gradient::Precomputed, None, 1e-4),
        ("tf-table-4096", Gradient::Exact, Some(4096), 1e-5),
    ] {
        let mut o = base;
        o.gradient = gradient;
        o.tf_table = table;
        let on = g
            .render_bricked(Arc::clone(&src), geo, std::slice::from_ref(&f), o)
            .remove(0)
            .0;
        assert_images_close(name, &on, &exact, bound, 10.0 * bound);
        o.skipping = false;
        let off = g
            .render_bricked(Arc::clone(&src), geo, std::slice::from_ref(&f), o)
            .remove(0)
            .0;
        if gradient == Gradient::Exact {
            assert_identical(name, &on, &off);
        } else {
            assert_images_close(&format!("{name}-skip"), &on, &off, 1e-6, 1e-6);
        }
    }
}

/// Bricked and multipass against the CPU reference directly (the wave-1
/// bounds: RMSE < 1e-3, max abs < 1e-2), shaded, both projections.
#[test]
fn bricked_matches_the_cpu_reference() {
    use flexblock_raytrace::integrator::Reference;
    let v = procedural::demo(40);
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let tf = tf_default();
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 8, "demo".into()).expect("bricks"));
    let o = slots(src.as_ref(), 4);
    let cams = [
        Camera::orbit(
            Vec3::ZERO,
            70.0,
            120.0,
            -30.0,
            Projection::Perspective { fovy_deg: 45.0 },
        ),
        Camera::orbit(
            Vec3::ZERO,
            70.0,
            10.0,
            60.0,
            Projection::Orthographic { height: 60.0 },
        ),
    ];
    let frames: Vec<Frame<'_>> = cams.iter().map(|&c| frame(c, &tf, true, 48)).collect();
    let out = gpu().render_bricked(src, geo, &frames, o);
    let reference = Reference::new(&v, geo).expect("reference");
    for (i, (f, (img, stats))) in frames.iter().zip(out).enumerate() {
        assert!(stats.passes > 2);
        let cpu = reference
            .render(&f.camera, f.tf, &f.settings, f.width, f.height)
            .expect("cpu");
        assert_images_close(&format!("bricked-vs-cpu-{i}"), &img, &cpu.image, 1e-3, 1e-2);
    }
}

/// Colour volumes against the closed form: a uniform colour `c` crossed by
/// `n` samples of step opacity `α_s` gives premultiplied `(c·A, A)` with
/// `A = 1 − (1 − α_s)^n`; opacity from the TF over the luminance (rgb8) or
/// from the alpha channel (rgba8); several passes.
#[test]
fn colour_volumes_match_the_closed_form() {
    use flexblock_engine::ColourOpacity;
    let dims = [24u32, 20, 16];
    let n = (dims[0] * dims[1] * dims[2]) as usize;
    let geo = VolumeGeometry::centered(dims, [1.0; 3]);
    let cam = Camera {
        eye: Vec3::new(0.5, -0.25, 40.0),
        target: Vec3::new(0.5, -0.25, 0.0),
        up: Vec3::Y,
        projection: Projection::Orthographic { height: 14.0 },
    };
    let alpha_tf = 0.05f32;
    let tf = TransferFunction::new(
        "flat",
        vec![
            ControlPoint {
                value: 0.0,
                rgba: [1.0, 1.0, 1.0, alpha_tf],
            },
            ControlPoint {
                value: 255.0,
                rgba: [1.0, 1.0, 1.0, alpha_tf],
            },
        ],
    )
    .expect("tf");
    let mut s = RaycastSettings::for_spacing(1.0);
    s.ert_threshold = 1.0;
    let f = Frame {
        camera: cam,
        tf: &tf,
        settings: s,
        width: 16,
        height: 16,
    };
    let rgb = [200u8, 100, 50];
    let cases = [
        (
            "rgb8-luminance",
            flexblock_partition::VoxelData::Rgb8(rgb.repeat(n)),
            ColourOpacity::Luminance,
            alpha_tf,
        ),
        (
            "rgba8-alpha",
            flexblock_partition::VoxelData::Rgba8([200, 100, 50, 64].repeat(n)),
            ColourOpacity::Alpha,
            64.0 / 255.0,
        ),
        // Black (luminance 0 everywhere) but not transparent: its tiles
        // must be sampled, not taken for the constant 0.
        (
            "rgba8-black-alpha",
            flexblock_partition::VoxelData::Rgba8([0, 0, 0, 64].repeat(n)),
            ColourOpacity::Alpha,
            64.0 / 255.0,
        ),
    ];
    for (name, data, opacity, a) in cases {
        let rgb = if name.contains("black") {
            [0u8; 3]
        } else {
            rgb
        };
        let v = Volume::new(dims, [1.0; 3], data).expect("volume");
        let src: Arc<dyn BrickSource> =
            Arc::new(VolumeBricks::new(&v, 8, name.into()).expect("bricks"));
        let mut o = slots(src.as_ref(), 2);
        o.colour_opacity = opacity;
        let (img, stats) = gpu()
            .render_bricked(src, geo, std::slice::from_ref(&f), o)
            .remove(0);
        assert!(stats.passes > 2, "{name}: several passes");
        assert!(
            img.pixels.iter().any(|p| p[3] > 0.3),
            "{name}: opaque enough to see"
        );
        let step_alpha = 1.0 - (1.0 - a).powf(s.step / s.step_ref);
        let rays = cam.rays(16, 16).expect("rays");
        let mut expected = Image::new(16, 16);
        for y in 0..16 {
            for x in 0..16 {
                let ray = rays.ray(x, y);
                let mut acc = 0.0f32;
                if let Some((t0, t1)) = geo.bounds().clip(&ray) {
                    let mut k = (t0.max(0.0) / s.step).ceil();
                    while k * s.step < t1 {
                        acc += (1.0 - acc) * step_alpha;
                        k += 1.0;
                    }
                }
                let c = rgb.map(|v| f32::from(v) / 255.0 * acc);
                expected.pixels[(y * 16 + x) as usize] = [c[0], c[1], c[2], acc];
            }
        }
        assert!(
            expected.pixels.iter().any(|p| p[3] > 0.3),
            "{name}: the rays cross the volume"
        );
        assert_images_close(name, &img, &expected, 1e-5, 1e-4);
    }
}

/// Batches behind opaque matter are not ray cast: every ray terminates in
/// the first tile layer, so every pass after that layer's but the last
/// (the constant tiles') is skipped — on the GPU, its indirect dispatch left at
/// 0 groups by the liveness of the pass before, or by the host, which also
/// saves its uploads when the rays' state two passes back is already on
/// the host (never waited for) — and the image still equals the single
/// texture.
#[test]
fn batches_behind_opaque_matter_are_left_out() {
    let v = procedural::from_fn_u8([32, 32, 32], [1.0; 3], |x, y, z| {
        40.0 + 2.0 * x + y + 3.0 * z
    });
    let tf = TransferFunction::preset("opaque", 0.0, 255.0).expect("opaque");
    let cam = Camera {
        eye: Vec3::new(0.0, 0.0, 60.0),
        target: Vec3::ZERO,
        up: Vec3::Y,
        projection: Projection::Orthographic { height: 30.0 },
    };
    let src = VolumeBricks::new(&v, 8, "ramp".into()).expect("bricks");
    let stats = check(
        "opaque-front",
        &v,
        8,
        &[frame(cam, &tf, true, 32)],
        slots(&src, 4),
    );
    let s = &stats[0];
    assert!(s.passes > 3, "{s:?}");
    // The front layer (16 of the 64 tiles) takes the first batches; every
    // middle pass after them is skipped.
    let front = 16usize.div_ceil(s.pool_slots);
    assert!(
        s.batches_left_out + s.batches_skipped_on_gpu >= s.passes - 2 - front,
        "the middle passes behind the front layer skipped: {s:?}"
    );
    assert!(s.uploaded + s.uploads_left_out + s.resident_hits == s.tiles_bricked);
    // The host waited only for staging, a frame slot or the image.
    for why in s.host.host_wait_reasons.keys() {
        assert!(
            ["staging", "frame_slot", "readback", "setup"].contains(&why.as_str()),
            "{why}: {:?}",
            s.host
        );
    }
}

/// Alternating frames: odd frames run back to front (composited under, no
/// early termination), so each frame begins with the bricks the previous
/// one ended with. With termination off both directions equal the single
/// texture (to float rounding, as the two operators round differently),
/// and a pool smaller than the visible set gets hits across frames.
#[test]
fn alternating_frames_match_and_reuse_the_last_batch() {
    let v = procedural::demo(40);
    let tf = tf_default();
    let cams: Vec<Camera> = (0..4)
        .map(|i| {
            Camera::orbit(
                Vec3::ZERO,
                75.0,
                30.0 + 2.0 * i as f32,
                20.0,
                Projection::Perspective { fovy_deg: 45.0 },
            )
        })
        .collect();
    let mut frames: Vec<Frame<'_>> = cams.iter().map(|&c| frame(c, &tf, true, 40)).collect();
    for f in &mut frames {
        f.settings.ert_threshold = 1.0;
    }
    let src = VolumeBricks::new(&v, 8, "demo".into()).expect("bricks");
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let mut o = slots(&src, 12);
    o.alternate = true;
    let src: Arc<dyn BrickSource> = Arc::new(src);
    let mut g = gpu();
    let out = g.render_bricked(src, geo, &frames, o);
    for (i, (f, (img, s))) in frames.iter().zip(&out).enumerate() {
        assert_eq!(s.back_to_front, i % 2 == 1);
        assert!(s.passes > 2, "frame {i}: several passes");
        assert_eq!(s.earlier_pass_hits, 0);
        let (single, _) = g.render_single(&v, geo, f);
        assert_images_close(&format!("alternate-{i}"), img, &single, 1e-5, 1e-4);
    }
    let hits: Vec<usize> = out.iter().map(|(_, s)| s.resident_hits).collect();
    assert!(
        hits[1..].iter().all(|&h| h > 0),
        "each frame reuses the previous one's last batch: {hits:?}"
    );
}

/// Every scalar voxel type through bricks: u16 and biased i16 in data
/// units, and f32 with NaN and ±Inf voxels (missing data, transparent),
/// equal to the single texture in several passes; skipping stays exact
/// with missing data next to the region.
#[test]
fn u16_i16_and_f32_with_missing_data_through_bricks() {
    let (u16v, i16v) = flexblock_tests::volumes::u16_and_i16_demo();
    let f32v = flexblock_tests::volumes::f32_ball_with_missing_data();
    let cam = Camera::orbit(
        Vec3::ZERO,
        60.0,
        200.0,
        20.0,
        Projection::Perspective { fovy_deg: 40.0 },
    );
    let cases = [
        (
            "bricked-u16",
            u16v,
            TransferFunction::preset("default", 0.0, 63750.0).expect("tf"),
        ),
        (
            "bricked-i16",
            i16v,
            TransferFunction::preset("default", -32768.0, 30982.0).expect("tf"),
        ),
        (
            "bricked-f32-nan",
            f32v,
            TransferFunction::preset("default", 0.0, 12.0).expect("tf"),
        ),
    ];
    for (name, v, tf) in cases {
        let src = VolumeBricks::new(&v, 8, name.into()).expect("bricks");
        let mut o = slots(&src, 5);
        check(name, &v, 8, &[frame(cam, &tf, true, 40)], o);
        o.skipping = false;
        check(
            &format!("{name}-no-skip"),
            &v,
            8,
            &[frame(cam, &tf, true, 40)],
            o,
        );
    }
}
