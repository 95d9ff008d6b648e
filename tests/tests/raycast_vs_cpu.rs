//! The GPU ray-cast pass against the CPU reference integrator, on lavapipe
//! with the validation layer on: RMSE < 1e-3 and max abs error < 1e-2 per
//! channel on premultiplied RGBA, for orthographic and perspective views
//! including the numerically hard cases of docs/algorithms.md §9.

use flexblock_engine::Frame;
use flexblock_partition::{procedural, Volume, VoxelData};
use flexblock_raytrace::{
    Camera, ControlPoint, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use flexblock_tests::{assert_images_close, gpu};
use glam::Vec3;

const RMSE: f64 = 1e-3;
const MAX_ABS: f64 = 1e-2;

fn demo() -> Volume {
    procedural::demo(48)
}

/// The 48³ demo volume and its centred placement.
fn demo_placed() -> (Volume, VolumeGeometry) {
    let v = demo();
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    (v, geo)
}

fn tf_default() -> TransferFunction {
    TransferFunction::preset("default", 0.0, 255.0).expect("preset")
}

fn check(
    name: &str,
    volume: &Volume,
    spacing_geometry: VolumeGeometry,
    frame: &Frame<'_>,
) -> (u64, u64) {
    let mut g = gpu();
    let (gpu_img, cpu_img, gs, cs) = g.render_both(volume, spacing_geometry, frame);
    assert_images_close(name, &gpu_img, &cpu_img, RMSE, MAX_ABS);
    (gs, cs)
}

fn frame<'a>(
    camera: Camera,
    tf: &'a TransferFunction,
    settings: RaycastSettings,
    size: u32,
) -> Frame<'a> {
    Frame {
        camera,
        tf,
        settings,
        width: size,
        height: size,
    }
}

fn settings(shading: bool) -> RaycastSettings {
    let mut s = RaycastSettings::for_spacing(1.0);
    s.shading = shading.then(Phong::default);
    s
}

#[test]
fn orthographic_axis_parallel_rays() {
    // forward = (0, 0, −1) exactly: two direction components are exactly 0.
    let (v, geo) = demo_placed();
    let cam = Camera {
        eye: Vec3::new(0.0, 0.0, 60.0),
        target: Vec3::ZERO,
        up: Vec3::Y,
        projection: Projection::Orthographic { height: 56.0 },
    };
    let tf = tf_default();
    let (gs, cs) = check("ortho-axis", &v, geo, &frame(cam, &tf, settings(true), 64));
    assert_eq!(gs, cs, "GPU and CPU take the same samples");
    assert!(gs > 0);
}

#[test]
fn orthographic_oblique_with_shading() {
    let (v, geo) = demo_placed();
    let cam = Camera::orbit(
        Vec3::ZERO,
        80.0,
        35.0,
        25.0,
        Projection::Orthographic { height: 70.0 },
    );
    let tf = tf_default();
    check(
        "ortho-oblique-shaded",
        &v,
        geo,
        &frame(cam, &tf, settings(true), 64),
    );
}

#[test]
fn perspective_from_outside() {
    let (v, geo) = demo_placed();
    let cam = Camera::orbit(
        Vec3::ZERO,
        90.0,
        -50.0,
        30.0,
        Projection::Perspective { fovy_deg: 40.0 },
    );
    let tf = tf_default();
    check(
        "persp-outside",
        &v,
        geo,
        &frame(cam, &tf, settings(false), 64),
    );
    check(
        "persp-outside-shaded",
        &v,
        geo,
        &frame(cam, &tf, settings(true), 64),
    );
}

#[test]
fn perspective_camera_inside_volume() {
    let (v, geo) = demo_placed();
    let cam = Camera {
        eye: Vec3::new(3.0, -2.0, 5.0),
        target: Vec3::new(-10.0, -8.0, -15.0),
        up: Vec3::Y,
        projection: Projection::Perspective { fovy_deg: 70.0 },
    };
    let tf = tf_default();
    check(
        "persp-inside",
        &v,
        geo,
        &frame(cam, &tf, settings(true), 64),
    );
}

#[test]
fn grazing_rays_along_face_and_edge() {
    // Odd image size: the middle row and column have sx = sy = 0 exactly, so
    // those rays start exactly on the top face (y = hi) and the middle ray
    // runs exactly along the edge y = hi, z = hi, with d = (1, 0, 0).
    let (v, geo) = demo_placed();
    let hi = geo.bounds().hi;
    let cam = Camera {
        eye: Vec3::new(-40.0, hi.y, hi.z),
        target: Vec3::new(0.0, hi.y, hi.z),
        up: Vec3::Y,
        projection: Projection::Orthographic { height: 8.0 },
    };
    let tf = TransferFunction::preset("ramp", 0.0, 60.0).expect("preset");
    let (gs, cs) = check(
        "graze-face-edge",
        &v,
        geo,
        &frame(cam, &tf, settings(false), 33),
    );
    assert_eq!(gs, cs);
}

#[test]
fn rays_through_a_corner_and_misses() {
    let (v, geo) = demo_placed();
    let b = geo.bounds();
    let cam = Camera {
        eye: b.hi + Vec3::splat(30.0),
        target: b.hi,
        up: Vec3::Y,
        projection: Projection::Perspective { fovy_deg: 50.0 },
    };
    let tf = TransferFunction::preset("ramp", 0.0, 80.0).expect("preset");
    check("corner", &v, geo, &frame(cam, &tf, settings(true), 33));
}

#[test]
fn transparent_and_opaque_transfer_functions() {
    let (v, geo) = demo_placed();
    let cam = Camera::orbit(
        Vec3::ZERO,
        90.0,
        20.0,
        10.0,
        Projection::Perspective { fovy_deg: 40.0 },
    );
    let clear = TransferFunction::preset("transparent", 0.0, 255.0).expect("preset");
    let mut g = gpu();
    let (gi, ci, _, _) = g.render_both(&v, geo, &frame(cam, &clear, settings(true), 32));
    assert!(
        gi.pixels.iter().all(|p| *p == [0.0; 4]),
        "transparent TF leaves nothing"
    );
    assert_images_close("tf-transparent", &gi, &ci, RMSE, MAX_ABS);
    let opaque = TransferFunction::preset("opaque", 0.0, 255.0).expect("preset");
    let (gi, ci, gs, _) = g.render_both(&v, geo, &frame(cam, &opaque, settings(false), 32));
    assert_images_close("tf-opaque", &gi, &ci, RMSE, MAX_ABS);
    // Every ray that hits the box stops after exactly one sample.
    let hit = gi.pixels.iter().filter(|p| p[3] == 1.0).count() as u64;
    assert_eq!(gs, hit);
}

#[test]
fn steep_transfer_function() {
    // Opacity 0 → 1 within one data unit.
    let (v, geo) = demo_placed();
    let tf = TransferFunction::new(
        "steep",
        vec![
            ControlPoint {
                value: 100.0,
                rgba: [0.2, 0.4, 1.0, 0.0],
            },
            ControlPoint {
                value: 101.0,
                rgba: [1.0, 0.8, 0.3, 1.0],
            },
        ],
    )
    .expect("tf");
    let cam = Camera::orbit(
        Vec3::ZERO,
        80.0,
        120.0,
        -20.0,
        Projection::Orthographic { height: 70.0 },
    );
    check("tf-steep", &v, geo, &frame(cam, &tf, settings(true), 64));
}

#[test]
fn very_small_step() {
    let v = procedural::demo(16);
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let mut s = settings(false);
    s.step = 1.0 / 64.0;
    let cam = Camera::orbit(
        Vec3::ZERO,
        30.0,
        30.0,
        30.0,
        Projection::Perspective { fovy_deg: 40.0 },
    );
    let tf = tf_default();
    check("step-1/64", &v, geo, &frame(cam, &tf, s, 24));
}

#[test]
fn constant_region_with_shading_has_zero_gradient() {
    let v = procedural::from_fn_u8(
        [24; 3],
        [1.0; 3],
        |x, _, _| if x < 12.0 { 90.0 } else { 0.0 },
    );
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let tf = TransferFunction::preset("ramp", 0.0, 120.0).expect("preset");
    let cam = Camera::orbit(
        Vec3::ZERO,
        50.0,
        70.0,
        20.0,
        Projection::Perspective { fovy_deg: 45.0 },
    );
    check(
        "zero-gradient-shaded",
        &v,
        geo,
        &frame(cam, &tf, settings(true), 48),
    );
}

#[test]
fn anisotropic_spacing() {
    let mut v = demo();
    v.spacing = [1.0, 2.0, 0.5];
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let mut s = settings(true);
    s.step = 0.25;
    s.step_ref = 0.5;
    let cam = Camera::orbit(
        Vec3::ZERO,
        120.0,
        40.0,
        35.0,
        Projection::Perspective { fovy_deg: 50.0 },
    );
    let tf = tf_default();
    check("anisotropic", &v, geo, &frame(cam, &tf, s, 64));
}

#[test]
fn f32_volume_with_nan_and_inf_voxels() {
    let v = flexblock_tests::volumes::f32_ball_with_missing_data();
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let tf = TransferFunction::preset("default", 0.0, 12.0).expect("preset");
    let cam = Camera::orbit(
        Vec3::ZERO,
        60.0,
        10.0,
        15.0,
        Projection::Perspective { fovy_deg: 40.0 },
    );
    check("f32-nan-inf", &v, geo, &frame(cam, &tf, settings(true), 48));
}

#[test]
fn u16_and_i16_volumes_in_data_units() {
    let (u16v, i16v) = flexblock_tests::volumes::u16_and_i16_demo();
    let geo = VolumeGeometry::centered(u16v.dims, u16v.spacing);
    let cam = Camera::orbit(
        Vec3::ZERO,
        60.0,
        200.0,
        20.0,
        Projection::Perspective { fovy_deg: 40.0 },
    );
    let tf16 = TransferFunction::preset("default", 0.0, 63750.0).expect("preset");
    check("u16", &u16v, geo, &frame(cam, &tf16, settings(true), 48));
    let tfi = TransferFunction::preset("default", -32768.0, 30982.0).expect("preset");
    check("i16", &i16v, geo, &frame(cam, &tfi, settings(true), 48));
}

#[test]
fn homogeneous_slab_matches_closed_form_on_gpu() {
    // Independent of the CPU reference: α = 1 − (1 − α_tf)^(n·Δs/Δs_ref).
    let v =
        Volume::new([8, 8, 20], [1.0; 3], VoxelData::F32(vec![1.0; 8 * 8 * 20])).expect("volume");
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let a_tf = 0.07f32;
    let tf = TransferFunction::new(
        "flat",
        vec![ControlPoint {
            value: 0.0,
            rgba: [1.0, 1.0, 1.0, a_tf],
        }],
    )
    .expect("tf");
    let cam = Camera {
        eye: Vec3::new(0.0, 0.0, 40.0),
        target: Vec3::ZERO,
        up: Vec3::Y,
        projection: Projection::Orthographic { height: 6.0 },
    };
    let mut s = settings(false);
    s.ert_threshold = 1.0;
    s.step = 0.3;
    let mut guard = gpu();
    let g = &mut *guard;
    let gv = flexblock_engine::GpuVolume::upload(&g.device, &v, geo).expect("upload");
    let out = g
        .renderer
        .render(&g.device, &gv, &frame(cam, &tf, s, 8))
        .expect("render");
    gv.release(&g.device);
    g.assert_no_validation_messages();
    // Box z in [−10, 10]; t in [30, 50): samples k = ceil(30/0.3) .. while k·0.3 < 50.
    let n = (0..1000)
        .filter(|k| {
            let t = *k as f32 * 0.3;
            (30.0..50.0).contains(&t)
        })
        .count() as u64;
    assert_eq!(out.samples, n * 64, "every ray takes n samples");
    let expected = 1.0 - (1.0 - a_tf).powf(n as f32 * s.step / s.step_ref);
    let mut worst = 0.0f32;
    for p in &out.image.pixels {
        worst = worst.max((p[3] - expected).abs());
    }
    println!(
        "closed form: n = {n}, alpha = {expected:.6}, worst |GPU − closed form| = {worst:.2e}"
    );
    assert!(worst < 1e-4);
}

#[test]
fn hardware_filtering_stays_close_to_exact() {
    let (v, geo) = demo_placed();
    let cam = Camera::orbit(
        Vec3::ZERO,
        80.0,
        35.0,
        25.0,
        Projection::Perspective { fovy_deg: 45.0 },
    );
    let tf = tf_default();
    let mut s = settings(false);
    s.filter = flexblock_raytrace::Filter::Hardware;
    let mut g = gpu();
    let (gi, ci, _, _) = g.render_both(&v, geo, &frame(cam, &tf, s, 48));
    // Fixed-point weights (lavapipe: 8 sub-texel bits) cost accuracy; the
    // bound is loose on purpose, the figure is the point.
    assert_images_close("hardware-filter", &gi, &ci, 2e-2, 2e-1);
}
