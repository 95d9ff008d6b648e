//! Clipping (`render --clip-box`, `--clip-plane`): each ray's sample
//! interval is cut by one shared `clip` before any sample is taken. The
//! GPU pass against the CPU reference, whose cut (`Clip::cut`) is written
//! apart (images within the ray caster's bounds, sample counts within one
//! sample at each boundary of each ray); the bricked pass in several passes
//! against the single-texture pass with the same clip; tiles the clip
//! keeps nothing of are neither sampled nor uploaded.

use flexblock_engine::{BrickOptions, Frame, Gradient};
use flexblock_partition::{procedural, BrickSource, VolumeBricks};
use flexblock_raytrace::{
    Camera, Clip, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use flexblock_tests::{assert_images_close, gpu, slot_budget};
use glam::Vec3;
use std::sync::Arc;

fn settings(clip: Clip) -> RaycastSettings {
    let mut s = RaycastSettings::for_spacing(1.0);
    s.shading = Some(Phong::default());
    s.ert_threshold = 1.0;
    s.clip = clip;
    s
}

#[test]
fn clipped_passes_equal_the_cpu_reference_and_each_other() {
    let volume = procedural::demo(48);
    let geo = VolumeGeometry::centered(volume.dims, volume.spacing);
    // Faces off the voxel and sample grids, and a plane across all axes.
    let clip = Clip::from_voxels(
        &geo,
        Some([[8.3, 40.7], [5.2, 44.9], [10.1, 37.6]]),
        Some([1.0, 0.5, -0.3, 30.2]),
    )
    .expect("clip");
    let tf = TransferFunction::preset("default", 0.0, 255.0).expect("tf");
    let size = 64u32;
    let mut g = gpu();
    for (i, projection) in [
        Projection::Perspective { fovy_deg: 40.0 },
        Projection::Orthographic { height: 80.0 },
    ]
    .into_iter()
    .enumerate()
    {
        let camera = Camera::orbit(Vec3::ZERO, 110.0, 35.0 + 60.0 * i as f32, 25.0, projection);
        let frame = |s| Frame {
            camera,
            tf: &tf,
            settings: s,
            width: size,
            height: size,
        };
        let clipped = frame(settings(clip));
        let (gpu_img, cpu_img, gs, cs) = g.render_both(&volume, geo, &clipped);
        assert_images_close(&format!("clip-cpu-{i}"), &gpu_img, &cpu_img, 1e-3, 1e-2);
        let rays = u64::from(size * size);
        println!("clip-{i}: GPU {gs} samples, CPU {cs}");
        assert!(
            gs.abs_diff(cs) <= 3 * rays,
            "within one sample at each of the three boundaries"
        );
        let (_, _, whole, _) = g.render_both(&volume, geo, &frame(settings(Clip::default())));
        assert!(
            gs < whole * 3 / 4,
            "the clip removed samples: {gs} of {whole}"
        );
        assert!(
            gpu_img.pixels.iter().any(|p| p[3] > 0.1),
            "something is kept"
        );
        // The bricked pass in several passes, with the same clip.
        let bricks: Arc<dyn BrickSource> =
            Arc::new(VolumeBricks::new(&volume, 8, "demo".into()).expect("bricks"));
        let options = BrickOptions {
            device_memory: Some(slot_budget(&g.device, bricks.as_ref(), 6, false)),
            gradient: Gradient::Exact,
            tf_table: None,
            ..BrickOptions::default()
        };
        let frames = [clipped.clone(), frame(settings(Clip::default()))];
        let out = g.render_bricked(Arc::clone(&bricks), geo, &frames, options);
        let (img, stats) = &out[0];
        assert!(stats.passes > 2, "several passes: {}", stats.passes);
        assert_images_close(&format!("clip-bricked-{i}"), img, &gpu_img, 1e-6, 1e-5);
        let (_, unclipped) = &out[1];
        assert!(
            stats.tiles_skipped > unclipped.tiles_skipped && stats.uploaded < unclipped.uploaded,
            "tiles outside the clip are skipped: {} vs {} skipped, {} vs {} uploads",
            stats.tiles_skipped,
            unclipped.tiles_skipped,
            stats.uploaded,
            unclipped.uploaded
        );
    }
}
