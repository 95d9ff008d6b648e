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

/// A pool beyond one allocation: with `FLEXBLOCK_MAX_ALLOCATION` capping
/// one allocation at a third of the budget, the pool is 3 or more atlases
/// (each bound on its own, chosen by a switch on the page entry), and a
/// shaded orbit — several passes and uploads, then resident — renders bit
/// for bit as with one atlas, with exact and with precomputed gradients
/// (filtered in the shader from fetched texels, so no weight depends on
/// an atlas's extent).
#[test]
fn a_pool_split_into_atlases_renders_bit_for_bit_as_one() {
    let v = procedural::demo(40);
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let src: Arc<dyn BrickSource> =
        Arc::new(VolumeBricks::new(&v, 8, "demo".into()).expect("bricks"));
    let tf = TransferFunction::preset("default", 0.0, 255.0).expect("tf");
    let mut settings = RaycastSettings::for_spacing(1.0);
    settings.shading = Some(Phong::default());
    // Two wide views (several passes each), then a narrow one twice (its
    // few tiles stay resident: one submission).
    let frames: Vec<Frame<'_>> = [(20.0f32, 40.0), (25.0, 40.0), (140.0, 2.0), (140.0, 2.0)]
        .iter()
        .map(|&(az, fovy_deg)| Frame {
            camera: Camera::orbit(
                Vec3::ZERO,
                75.0,
                az,
                20.0,
                Projection::Perspective { fovy_deg },
            ),
            tf: &tf,
            settings,
            width: 40,
            height: 32,
        })
        .collect();
    let render = |d: &flexblock_engine::Device, budget: u64, gradient: Gradient| {
        let options = BrickOptions {
            device_memory: Some(budget),
            host_memory: 64 * src.layout().record_bytes() as u64,
            gradient,
            ..BrickOptions::default()
        };
        let mut r = BrickRenderer::new(d, Arc::clone(&src), geo, options).expect("renderer");
        let out: Vec<_> = frames
            .iter()
            .map(|f| r.render(d, f).expect("frame"))
            .collect();
        r.destroy(d).expect("destroy");
        out
    };
    let modes = [Gradient::Exact, Gradient::Precomputed];
    let g = gpu();
    let budgets =
        modes.map(|m| slot_budget(&g.device, src.as_ref(), 24, m == Gradient::Precomputed));
    let one: Vec<_> = modes
        .iter()
        .zip(budgets)
        .map(|(&m, b)| render(&g.device, b, m))
        .collect();
    g.assert_no_validation_messages();
    drop(g);
    for ((&mode, budget), one) in modes.iter().zip(budgets).zip(&one) {
        std::env::set_var("FLEXBLOCK_MAX_ALLOCATION", (budget / 3).to_string());
        let split = flexblock_engine::Device::new(&flexblock_engine::DeviceOptions::for_tests());
        std::env::remove_var("FLEXBLOCK_MAX_ALLOCATION");
        let split = split.expect("device with capped allocations");
        let many = render(&split, budget, mode);
        for (i, ((a, sa), (b, sb))) in one.iter().zip(&many).enumerate() {
            assert_eq!(
                sa.pool_atlases, 1,
                "{mode:?} frame {i}: one atlas without the cap"
            );
            assert!(
                sb.pool_atlases >= 3,
                "{mode:?} frame {i}: {} atlases",
                sb.pool_atlases
            );
            assert_eq!(sa.earlier_pass_hits + sb.earlier_pass_hits, 0);
            // (Tiling may fit a slot or two more into one atlas: the
            // passes can differ, the images may not.)
            let max = a.image.compare(&b.image).expect("sizes").1;
            assert!(
                a.image.pixels == b.image.pixels,
                "{mode:?} frame {i}: differs by {max}"
            );
        }
        for (name, out) in [("one atlas", one), ("atlases", &many)] {
            assert!(out[0].1.passes > 2, "{mode:?}, {name}: a multipass frame");
            assert_eq!(out[3].1.uploaded, 0, "{mode:?}, {name}: a resident frame");
            assert_eq!(out[3].1.host.submissions, 1, "{mode:?}, {name}");
        }
        let msgs = split.take_validation_messages();
        assert!(msgs.is_empty(), "{}", msgs.join("\n"));
    }
}
