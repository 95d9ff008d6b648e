//! The discrete-GPU memory path on unified memory: with staging forced,
//! buffer uploads go through a staging buffer and a copy, and a volume
//! rendered that way equals the CPU reference exactly as on the direct path.

use flexblock_engine::ash::vk;
use flexblock_engine::{BufferDesc, Device, DeviceOptions, Frame, GpuVolume, Renderer};
use flexblock_partition::procedural;
use flexblock_raytrace::integrator::Reference;
use flexblock_raytrace::{Camera, Projection, RaycastSettings, TransferFunction, VolumeGeometry};
use glam::Vec3;

#[test]
fn staged_uploads_round_trip_and_render() {
    let mut opts = DeviceOptions::for_tests();
    opts.force_staging = true;
    let device = Device::new(&opts).expect("device");

    let data: Vec<u8> = (0..4096u32).map(|i| (i * 7 % 251) as u8).collect();
    let mut gpu = device
        .create_buffer(
            "staged",
            BufferDesc::gpu_only(4096, vk::BufferUsageFlags::TRANSFER_SRC),
        )
        .expect("buffer");
    device.upload_buffer(&mut gpu, &data).expect("upload");
    let back = device
        .create_buffer("readback", BufferDesc::readback(4096))
        .expect("readback");
    let (src, dst) = (gpu.raw, back.raw);
    let sub = device
        .submit("copy back", |cmd| {
            let region = vk::BufferCopy::default().size(4096);
            unsafe { device.raw.cmd_copy_buffer(cmd, src, dst, &[region]) };
            Ok(())
        })
        .expect("submit");
    device
        .wait(sub, flexblock_engine::Wait::Readback)
        .expect("wait");
    assert_eq!(back.allocation.mapped_slice().expect("mapped"), &data[..]);
    device.destroy_buffer(gpu);
    device.destroy_buffer(back);

    let v = procedural::demo(32);
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let tf = TransferFunction::preset("default", 0.0, 255.0).expect("tf");
    let frame = Frame {
        camera: Camera::orbit(
            Vec3::ZERO,
            60.0,
            30.0,
            20.0,
            Projection::Perspective { fovy_deg: 40.0 },
        ),
        tf: &tf,
        settings: RaycastSettings::for_spacing(1.0),
        width: 32,
        height: 32,
    };
    let mut renderer = Renderer::new(&device).expect("renderer");
    let gv = GpuVolume::upload(&device, &v, geo).expect("upload volume");
    let out = renderer.render(&device, &gv, &frame).expect("render");
    let cpu = Reference::new(&v, geo)
        .expect("reference")
        .render(&frame.camera, &tf, &frame.settings, 32, 32)
        .expect("cpu");
    let (rmse, max) = out.image.compare(&cpu.image).expect("same size");
    println!("staged path: RMSE {rmse:.2e}, max {max:.2e}");
    assert!(rmse < 1e-3 && max < 1e-2);
    gv.release(&device);
    renderer.destroy(&device).expect("destroy");
    let msgs = device.take_validation_messages();
    assert!(msgs.is_empty(), "{msgs:?}");
}

/// A frame of more scopes than the profiler starts with is timed whole:
/// 600 scopes from a profiler made for 512 give 600 times, each of a
/// dispatch-free scope (so 0 ≤ t, and finite).
#[test]
fn a_frame_of_600_scopes_gets_600_times() {
    let g = flexblock_tests::gpu();
    let device = &g.device;
    let Some(mut profiler) = flexblock_engine::Profiler::new(device, 512).expect("profiler") else {
        // No timestamps on this queue: nothing is timed, nothing to count.
        assert_eq!(device.info().timestamp_valid_bits, 0);
        return;
    };
    // One frame of `n` scopes, submitted and waited for; their times.
    let mut frame = |n: usize| {
        let sub = device
            .submit("scopes", |cmd| {
                profiler.reset(device, cmd);
                for i in 0..n {
                    let s = profiler
                        .begin(device, cmd, &format!("scope {i}"))
                        .expect("the profiler grows");
                    profiler.end(device, cmd, s);
                }
                Ok(())
            })
            .expect("submit");
        device
            .wait(sub, flexblock_engine::Wait::Readback)
            .expect("wait");
        profiler.read(device).expect("times")
    };
    let times = frame(600);
    assert_eq!(times.len(), 600);
    for (i, t) in times.iter().enumerate() {
        assert_eq!(t.name, format!("scope {i}"));
        assert!(t.ms.is_finite() && t.ms >= 0.0, "{t:?}");
    }
    // The next frame reuses the grown pools.
    assert_eq!(frame(1).len(), 1);
    assert!(profiler.capacity() >= 600);
    profiler.destroy(device);
    g.assert_no_validation_messages();
}
