//! One multipass orbit with the validation layer's QueueSubmit
//! synchronization check on as well (an alpha feature of layers 1.3.239,
//! enabled through `VK_LAYER_ENABLES` before the device exists; its own
//! test binary, so no other test's device shares the setting): hazards
//! between submissions — uploads into slots an earlier pass sampled, the
//! next frame's clear after this frame's readback — must be barriered.

use flexblock_engine::{BrickOptions, BrickPool, Frame};
use flexblock_partition::{procedural, BrickSource, VolumeBricks};
use flexblock_raytrace::{
    Camera, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use flexblock_tests::{assert_images_close, gpu};
use glam::Vec3;
use std::sync::Arc;

#[test]
fn multipass_orbit_is_clean_under_queue_submit_validation() {
    // SAFETY of the process environment: set before any thread of this
    // test binary creates the Vulkan instance.
    std::env::set_var(
        "VK_LAYER_ENABLES",
        "VK_VALIDATION_FEATURE_ENABLE_SYNCHRONIZATION_VALIDATION_EXT:VALIDATION_CHECK_ENABLE_SYNCHRONIZATION_VALIDATION_QUEUE_SUBMIT",
    );
    let v = procedural::demo(32);
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 8, "demo".into()).expect("bricks"));
    let tf = TransferFunction::preset("default", 0.0, 255.0).expect("tf");
    let mut s = RaycastSettings::for_spacing(1.0);
    s.shading = Some(Phong::default());
    let frames: Vec<Frame<'_>> = (0..3)
        .map(|i| Frame {
            camera: Camera::orbit(
                Vec3::ZERO,
                60.0,
                20.0 + 40.0 * i as f32,
                25.0,
                Projection::Perspective { fovy_deg: 45.0 },
            ),
            tf: &tf,
            settings: s,
            width: 32,
            height: 32,
        })
        .collect();
    let format = flexblock_engine::conv::voxel_format(v.data.voxel_type()).expect("scalar");
    let budget = BrickPool::budget_for(&gpu().device, src.layout(), format, 3).expect("budget");
    let options = BrickOptions {
        device_memory: Some(budget),
        host_memory: 4 * src.layout().record_bytes() as u64,
        skipping: true,
        readers: 2,
        ..BrickOptions::default()
    };
    let mut g = gpu();
    assert!(
        g.device.info().validation,
        "validation must be on for this test"
    );
    let out = g.render_bricked(src, geo, &frames, options);
    for (i, (f, (img, stats))) in frames.iter().zip(out).enumerate() {
        assert!(stats.passes > 3, "several passes: {}", stats.passes);
        let (single, _) = g.render_single(&v, geo, f);
        assert_images_close(&format!("submit-sync-{i}"), &img, &single, 1e-6, 1e-6);
    }
}
