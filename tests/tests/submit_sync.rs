//! One multipass orbit with the validation layer's QueueSubmit
//! synchronization check on as well (an alpha feature of layers 1.3.239,
//! enabled through `VK_LAYER_ENABLES` before the device exists; its own
//! test binary, so no other test's device shares the setting): hazards
//! between submissions — uploads into slots an earlier pass sampled, the
//! next frame's clear after this frame's readback — must be barriered.

use flexblock_engine::{
    BrickOptions, BrickPool, BrickRenderer, Device, DeviceOptions, Frame, UploadQueue,
};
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

#[test]
fn frames_in_flight_are_clean_under_queue_submit_validation() {
    // As above: set before any thread of this binary creates the instance.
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
    let frame = |i: usize, size: u32| Frame {
        camera: Camera::orbit(
            Vec3::ZERO,
            60.0,
            35.0 * i as f32,
            20.0,
            Projection::Perspective { fovy_deg: 45.0 },
        ),
        tf: &tf,
        settings: s,
        width: size,
        height: size,
    };
    let frames: Vec<Frame<'_>> = (0..4).map(|i| frame(i, 32)).collect();
    let format = flexblock_engine::conv::voxel_format(v.data.voxel_type()).expect("scalar");
    let mut g = gpu();
    let budget = BrickPool::budget_for(&g.device, src.layout(), format, 3).expect("budget");
    let options = BrickOptions {
        device_memory: Some(budget),
        host_memory: 4 * src.layout().record_bytes() as u64,
        skipping: true,
        readers: 2,
        ..BrickOptions::default()
    };
    let device = &g.device;
    let mut r = BrickRenderer::new(device, src, geo, options).expect("renderer");
    // Two frames pending at a time: frame i + 1 is planned, uploaded and
    // submitted before frame i is read back.
    let mut pending = std::collections::VecDeque::new();
    let mut out = Vec::new();
    for f in &frames {
        if pending.len() == 1 {
            // Refused before planning: the pool and readers are untouched,
            // so the frames after it still match the oracle.
            let err = r.submit(device, &frame(0, 16)).expect_err("a new size");
            assert!(err.to_string().contains("another size"), "{err}");
        }
        pending.push_back(r.submit(device, f).expect("submit"));
        if pending.len() == 2 {
            let err = r.submit(device, f).expect_err("a third pending frame");
            assert!(err.to_string().contains("already pending"), "{err}");
            let first = pending.pop_front().expect("pending");
            out.push(r.finish(device, &frames[out.len()], first).expect("finish"));
        }
    }
    while let Some(p) = pending.pop_front() {
        out.push(r.finish(device, &frames[out.len()], p).expect("finish"));
    }
    r.destroy(device).expect("destroy");
    g.assert_no_validation_messages();
    for (i, (f, (rendered, stats))) in frames.iter().zip(out).enumerate() {
        assert!(stats.passes > 3, "several passes: {}", stats.passes);
        assert_eq!(stats.earlier_pass_hits, 0);
        let (single, _) = g.render_single(&v, geo, f);
        assert_images_close(
            &format!("in-flight-{i}"),
            &rendered.image,
            &single,
            1e-6,
            1e-6,
        );
    }
}

#[test]
fn upload_lane_is_clean_under_queue_submit_validation() {
    // As above: set before any thread of this binary creates an instance.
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
    let frames: Vec<Frame<'_>> = (0..4)
        .map(|i| Frame {
            camera: Camera::orbit(
                Vec3::ZERO,
                60.0,
                10.0 + 30.0 * i as f32,
                -15.0,
                Projection::Perspective { fovy_deg: 45.0 },
            ),
            tf: &tf,
            settings: s,
            width: 32,
            height: 32,
        })
        .collect();
    let mut g = gpu();
    // A device of its own whose uploads go to the lane: lavapipe has no
    // transfer-only family, so the lane runs on the compute queue with its
    // own timeline, semaphore waits both ways and transfer-stage barriers.
    let device = Device::new(&DeviceOptions {
        upload_queue: UploadQueue::Separate,
        ..DeviceOptions::for_tests()
    })
    .expect("device with an upload lane");
    assert!(device.info().validation, "validation must be on");
    let format = flexblock_engine::conv::voxel_format(v.data.voxel_type()).expect("scalar");
    // 3 slots (uploads evict what the pass before sampled) and 12 (bricks
    // stay resident across frames, so later frames hit slots uploaded by
    // earlier frames' lane submissions).
    for slots in [3, 12] {
        let budget = BrickPool::budget_for(&device, src.layout(), format, slots).expect("budget");
        let options = BrickOptions {
            device_memory: Some(budget),
            host_memory: 4 * src.layout().record_bytes() as u64,
            skipping: true,
            readers: 2,
            ..BrickOptions::default()
        };
        let mut r = BrickRenderer::new(&device, Arc::clone(&src), geo, options).expect("renderer");
        assert!(r.uses_upload_lane(&device));
        let mut pending = std::collections::VecDeque::new();
        let mut out = Vec::new();
        for f in &frames {
            pending.push_back(r.submit(&device, f).expect("submit"));
            if pending.len() == 2 {
                let p = pending.pop_front().expect("pending");
                out.push(r.finish(&device, &frames[out.len()], p).expect("finish"));
            }
        }
        while let Some(p) = pending.pop_front() {
            out.push(r.finish(&device, &frames[out.len()], p).expect("finish"));
        }
        r.destroy(&device).expect("destroy");
        let msgs = device.take_validation_messages();
        assert!(
            msgs.is_empty(),
            "{} messages:\n{}",
            msgs.len(),
            msgs.join("\n")
        );
        let hits: usize = out.iter().map(|(_, st)| st.resident_hits).sum();
        for (i, (f, (rendered, stats))) in frames.iter().zip(out).enumerate() {
            assert!(stats.upload_lane);
            assert!(stats.uploaded > 0 || i > 0, "frame 0 uploads");
            assert_eq!(stats.earlier_pass_hits, 0);
            let (single, _) = g.render_single(&v, geo, f);
            assert_images_close(
                &format!("lane-{slots}-{i}"),
                &rendered.image,
                &single,
                1e-6,
                1e-6,
            );
        }
        if slots == 12 {
            assert!(hits > 0, "{slots} slots: some bricks stay resident");
        }
    }
}
