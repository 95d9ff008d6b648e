//! A frame's descriptor pools hold every set the frame takes: multipass
//! frames with liveness, precomputed gradients and a region (a render
//! node's) allocate their ray-cast, liveness and gradient sets from one
//! pool sized from the frame's plan, never past its `maxSets` or its
//! per-type sizes — which the Vulkan spec lets a driver refuse (RADV
//! does; lavapipe does not, so the count is checked here, not the driver).
//! Their page tables are one table over the tiles plus a header per pass.

use flexblock_engine::bricks::Region;
use flexblock_engine::{BrickOptions, BrickRenderer, Frame, Gradient};
use flexblock_partition::{procedural, Box3, BrickSource, VolumeBricks};
use flexblock_raytrace::{
    Camera, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use flexblock_tests::{gpu, slot_budget};
use glam::Vec3;
use std::sync::Arc;

#[test]
fn multipass_frames_take_every_set_from_one_pool_that_holds_them() {
    let v = procedural::demo(40);
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 8, "demo".into()).expect("bricks"));
    let tf = TransferFunction::preset("default", 0.0, 255.0).expect("tf");
    let g = gpu();
    let d = &g.device;
    let l = src.layout();
    let options = BrickOptions {
        // Six slots of voxels and their precomputed gradients.
        device_memory: Some(slot_budget(d, src.as_ref(), 6, true)),
        host_memory: 64 * l.record_bytes() as u64,
        gradient: Gradient::Precomputed,
        ..BrickOptions::default()
    };
    let mut r = BrickRenderer::new(d, Arc::clone(&src), geo, options).expect("renderer");
    let region = Region::new(vec![Box3::new([0, 0, 0], [40, 24, 40])]).expect("region");
    let mut settings = RaycastSettings::for_spacing(1.0);
    settings.shading = Some(Phong::default());
    let mut checked = 0;
    for az in [20.0f32, 140.0] {
        let frame = Frame {
            camera: Camera::orbit(
                Vec3::ZERO,
                75.0,
                az,
                20.0,
                Projection::Perspective { fovy_deg: 40.0 },
            ),
            tf: &tf,
            settings,
            width: 48,
            height: 40,
        };
        let whole = r.render(d, &frame).expect("frame").1;
        let part = r
            .render_region(d, &frame, &region)
            .expect("region")
            .expect("on screen");
        for st in [&whole, &part.stats] {
            let pools = &st.descriptor_pools;
            assert_eq!(pools.len(), 1, "one pool sized from the plan: {pools:?}");
            let p = pools[0];
            assert!(p.fits(), "sets and descriptors within the pool: {p:?}");
            assert!(st.passes > 3, "several passes: {}", st.passes);
            // One page table over the tiles, not one per pass.
            let table = (l.tile_count() * 8) as u64;
            assert!(
                st.page_table_bytes >= table
                    && st.page_table_bytes <= table + 256 * st.passes as u64,
                "{} bytes of page tables for {} tiles in {} passes",
                st.page_table_bytes,
                l.tile_count(),
                st.passes
            );
            // Ray-cast sets, and liveness and gradient sets beside them.
            assert!(
                p.sets as usize > st.passes,
                "{p:?} for {} passes",
                st.passes
            );
            checked += 1;
        }
        d.release_image_after(part.image, d.last_submission());
    }
    assert_eq!(checked, 4);
    r.destroy(d).expect("destroy");
    g.assert_no_validation_messages();
}
