//! Multipass orbits with the validation layer's QueueSubmit
//! synchronization check on as well (an alpha feature of layers 1.3.239,
//! enabled through `VK_LAYER_ENABLES` before the device exists; its own
//! test binary, so no other test's device shares the setting): hazards
//! between submissions — uploads into slots an earlier pass sampled, the
//! next frame's clear after this frame's readback, two frames in flight,
//! uploads on a lane of their own — must be synchronized.

use flexblock_engine::bricks::Region;
use flexblock_engine::{
    BrickOptions, BrickPool, BrickRenderer, Device, DeviceOptions, Frame, FrameStats, Rendered,
    UploadQueue,
};
use flexblock_partition::{procedural, Box3, BrickSource, Volume, VolumeBricks};
use flexblock_raytrace::{
    Camera, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use flexblock_tests::{assert_images_close, gpu, Gpu};
use glam::Vec3;
use std::sync::Arc;

/// The demo volume in 8³ bricks, its TF and shaded settings, with the
/// QueueSubmit check enabled (before any thread of this binary creates an
/// instance: every test calls this first).
struct Setup {
    volume: Volume,
    geometry: VolumeGeometry,
    source: Arc<dyn BrickSource>,
    tf: TransferFunction,
    settings: RaycastSettings,
}

fn setup() -> Setup {
    std::env::set_var(
        "VK_LAYER_ENABLES",
        "VK_VALIDATION_FEATURE_ENABLE_SYNCHRONIZATION_VALIDATION_EXT:VALIDATION_CHECK_ENABLE_SYNCHRONIZATION_VALIDATION_QUEUE_SUBMIT",
    );
    let volume = procedural::demo(32);
    let geometry = VolumeGeometry::centered(volume.dims, volume.spacing);
    let source: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&volume, 8, "demo".into()).expect("bricks"));
    let tf = TransferFunction::preset("default", 0.0, 255.0).expect("tf");
    let mut settings = RaycastSettings::for_spacing(1.0);
    settings.shading = Some(Phong::default());
    Setup {
        volume,
        geometry,
        source,
        tf,
        settings,
    }
}

impl Setup {
    /// A perspective orbit frame at `azimuth`, `elevation` degrees.
    fn frame(&self, azimuth: f32, elevation: f32, size: u32) -> Frame<'_> {
        Frame {
            camera: Camera::orbit(
                Vec3::ZERO,
                60.0,
                azimuth,
                elevation,
                Projection::Perspective { fovy_deg: 45.0 },
            ),
            tf: &self.tf,
            settings: self.settings,
            width: size,
            height: size,
        }
    }

    /// Options for a pool of `slots` slots on `device`.
    fn options(&self, device: &Device, slots: u32) -> BrickOptions {
        let format =
            flexblock_engine::conv::voxel_format(self.volume.data.voxel_type()).expect("scalar");
        let budget =
            BrickPool::budget_for(device, self.source.layout(), format, slots).expect("budget");
        BrickOptions {
            device_memory: Some(budget),
            host_memory: 4 * self.source.layout().record_bytes() as u64,
            skipping: true,
            readers: 2,
            ..BrickOptions::default()
        }
    }

    /// Checks every frame against the single-texture oracle, that it ran
    /// in more than `passes` passes, and that no ray met an earlier pass.
    fn check(
        &self,
        g: &mut Gpu,
        (name, passes): (&str, usize),
        frames: &[Frame<'_>],
        out: &[(Rendered, FrameStats)],
    ) {
        for (i, (f, (rendered, stats))) in frames.iter().zip(out).enumerate() {
            assert!(stats.passes > passes, "passes: {}", stats.passes);
            assert_eq!(stats.earlier_pass_hits, 0);
            let (single, _) = g.render_single(&self.volume, self.geometry, f);
            let label = format!("{name}-{i}");
            assert_images_close(&label, &rendered.image, &single, 1e-6, 1e-6);
        }
    }
}

/// Renders `frames` with two in flight (`BrickRenderer::render_pipelined`).
fn pipelined(
    r: &mut BrickRenderer,
    device: &Device,
    frames: &[Frame<'_>],
) -> Vec<(Rendered, FrameStats)> {
    let mut out = Vec::new();
    r.render_pipelined(device, frames, |i, rendered, stats| {
        assert_eq!(i, out.len(), "frames reach the host in order");
        out.push((rendered, stats));
        Ok(())
    })
    .expect("pipelined frames");
    out
}

#[test]
fn multipass_orbit_is_clean_under_queue_submit_validation() {
    let s = setup();
    let frames: Vec<Frame<'_>> = (0..3)
        .map(|i| s.frame(20.0 + 40.0 * i as f32, 25.0, 32))
        .collect();
    let mut g = gpu();
    assert!(
        g.device.info().validation,
        "validation must be on for this test"
    );
    let options = s.options(&g.device, 3);
    let out: Vec<(Rendered, FrameStats)> = {
        let device = &g.device;
        let mut r = BrickRenderer::new(device, Arc::clone(&s.source), s.geometry, options)
            .expect("renderer");
        let out = frames
            .iter()
            .map(|f| r.render(device, f).expect("render"))
            .collect();
        r.destroy(device).expect("destroy");
        out
    };
    g.assert_no_validation_messages();
    s.check(&mut g, ("submit-sync", 3), &frames, &out);
}

#[test]
fn frames_in_flight_are_clean_under_queue_submit_validation() {
    let s = setup();
    let frames: Vec<Frame<'_>> = (0..4).map(|i| s.frame(35.0 * i as f32, 20.0, 32)).collect();
    let mut g = gpu();
    let options = s.options(&g.device, 3);
    let device = &g.device;
    let mut r =
        BrickRenderer::new(device, Arc::clone(&s.source), s.geometry, options).expect("renderer");
    // Refused before planning: the pool and readers are untouched, so the
    // frames after it still match the oracle.
    let first = r.submit(device, &frames[0]).expect("submit");
    let err = r
        .submit(device, &s.frame(0.0, 20.0, 16))
        .expect_err("a new size");
    assert!(err.to_string().contains("another size"), "{err}");
    let second = r.submit(device, &frames[1]).expect("submit");
    let err = r
        .submit(device, &frames[2])
        .expect_err("a third pending frame");
    assert!(err.to_string().contains("already pending"), "{err}");
    // A region render would take the oldest pending frame's slot.
    let region = Region::new(vec![Box3::new([0, 0, 0], [16, 32, 32])]).expect("region");
    let err = r
        .render_region(device, &frames[2], &region)
        .expect_err("a region render while two frames are pending");
    assert!(err.to_string().contains("already pending"), "{err}");
    let mut out = vec![
        r.finish(device, &frames[0], first).expect("finish"),
        r.finish(device, &frames[1], second).expect("finish"),
    ];
    out.extend(pipelined(&mut r, device, &frames[2..]));
    r.destroy(device).expect("destroy");
    g.assert_no_validation_messages();
    s.check(&mut g, ("in-flight", 3), &frames, &out);
}

#[test]
fn upload_lane_is_clean_under_queue_submit_validation() {
    let s = setup();
    let frames: Vec<Frame<'_>> = (0..4)
        .map(|i| s.frame(10.0 + 30.0 * i as f32, -15.0, 32))
        .collect();
    let mut g = gpu();
    // A device of its own whose uploads go to the lane: lavapipe has no
    // transfer-only family, so the lane runs on the compute queue with its
    // own timeline, semaphores both ways and transfer-stage barriers.
    let device = Device::new(&DeviceOptions {
        upload_queue: UploadQueue::Separate,
        ..DeviceOptions::for_tests()
    })
    .expect("device with an upload lane");
    assert!(device.info().validation, "validation must be on");
    // 3 slots (uploads evict what the pass before sampled), 12 (bricks
    // stay resident across frames, so later frames sample slots that
    // earlier frames' lane submissions filled), and room for every brick
    // over 8 frames of one view (nothing uploads after the first: the
    // semaphores passes signal for the lane must not pile up).
    let still: Vec<Frame<'_>> = (0..8).map(|_| s.frame(10.0, -15.0, 32)).collect();
    for (slots, frames) in [(3, &frames), (12, &frames), (80, &still)] {
        let options = s.options(&device, slots);
        let mut r = BrickRenderer::new(&device, Arc::clone(&s.source), s.geometry, options)
            .expect("renderer");
        assert!(r.uses_upload_lane(&device));
        let out = pipelined(&mut r, &device, frames);
        r.destroy(&device).expect("destroy");
        let msgs = device.take_validation_messages();
        assert!(
            msgs.is_empty(),
            "{slots} slots, {} messages:\n{}",
            msgs.len(),
            msgs.join("\n")
        );
        assert!(out.iter().all(|(_, st)| st.upload_lane));
        let lane = device.upload_lane().expect("lane");
        assert!(lane.pending_pass_signals() <= 8, "bounded pass semaphores");
        assert!(out[0].1.uploaded > 0, "frame 0 uploads");
        if slots >= 12 {
            let hits: usize = out.iter().map(|(_, st)| st.resident_hits).sum();
            assert!(hits > 0, "{slots} slots: some bricks stay resident");
        }
        let passes = if slots < 64 { 3 } else { 1 };
        s.check(&mut g, (&format!("lane-{slots}"), passes), frames, &out);
    }
}
