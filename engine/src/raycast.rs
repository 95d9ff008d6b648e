//! The ray-cast pass: one compute dispatch per frame over an RGBA32F
//! storage image, in variants (shading on/off × exact/hardware filtering)
//! selected by specialization constants, so an effect not asked for costs
//! nothing.

use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::{Buffer, BufferDesc, GpuImage, ImageDesc};
use crate::pipeline::ComputePipeline;
use crate::profiler::Profiler;
use crate::volume::GpuVolume;
use crate::Wait;
use ash::vk;
use flexblock_raytrace::{Camera, Filter, RaycastSettings, TransferFunction};
use flexblock_shaders::{RaycastParams, TfPoint, RAYCAST_SPV};
use std::collections::HashMap;

const BINDINGS: [vk::DescriptorType; 5] = [
    vk::DescriptorType::UNIFORM_BUFFER,
    vk::DescriptorType::COMBINED_IMAGE_SAMPLER,
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::STORAGE_IMAGE,
    vk::DescriptorType::STORAGE_BUFFER,
];
const GROUP: u32 = 8;

/// The result of one ray-cast frame, before it becomes an `Image`.
#[derive(Debug)]
pub struct RaycastFrame {
    /// Premultiplied RGBA, row 0 at the top.
    pub pixels: Vec<[f32; 4]>,
    pub width: u32,
    pub height: u32,
    /// GPU time of the dispatch (timestamps), when the queue has them.
    pub gpu_ms: Option<f64>,
    /// Samples taken over all rays.
    pub samples: u64,
}

/// Per-size resources kept between frames of the same image size.
#[derive(Debug)]
struct Targets {
    size: (u32, u32),
    image: GpuImage,
    counters: Buffer,
    readback: Buffer,
}

/// The ray-cast pass and its pipelines.
#[derive(Debug)]
pub struct RaycastPass {
    pipelines: HashMap<(bool, bool), ComputePipeline>,
    nearest: vk::Sampler,
    linear: vk::Sampler,
    params: Buffer,
    tf: Buffer,
    targets: Option<Targets>,
    profiler: Option<Profiler>,
}

impl RaycastPass {
    /// Creates the pass (pipelines are built on first use of a variant).
    pub fn new(device: &Device) -> Result<Self> {
        let sampler = |filter: vk::Filter, name: &str| device.create_sampler(filter, name);
        let params = device.create_buffer(
            "raycast params",
            BufferDesc::host_to_gpu(
                std::mem::size_of::<RaycastParams>() as u64,
                vk::BufferUsageFlags::UNIFORM_BUFFER,
            ),
        )?;
        let tf = device.create_buffer(
            "transfer function",
            BufferDesc::host_to_gpu(
                (flexblock_raytrace::MAX_CONTROL_POINTS * std::mem::size_of::<TfPoint>()) as u64,
                vk::BufferUsageFlags::STORAGE_BUFFER,
            ),
        )?;
        Ok(Self {
            pipelines: HashMap::new(),
            nearest: sampler(vk::Filter::NEAREST, "volume sampler (exact)")?,
            linear: sampler(vk::Filter::LINEAR, "volume sampler (hardware)")?,
            params,
            tf,
            targets: None,
            profiler: Profiler::new(device, 4)?,
        })
    }

    fn ensure_pipeline(&mut self, device: &Device, shading: bool, hw: bool) -> Result<()> {
        if let std::collections::hash_map::Entry::Vacant(e) = self.pipelines.entry((shading, hw)) {
            let name = format!(
                "raycast{}{}",
                if shading { "+shading" } else { "" },
                if hw { "+hwfilter" } else { "" }
            );
            e.insert(ComputePipeline::new(
                device,
                &name,
                RAYCAST_SPV,
                &BINDINGS,
                &[u32::from(shading), u32::from(hw)],
            )?);
        }
        Ok(())
    }

    fn ensure_targets(&mut self, device: &Device, width: u32, height: u32) -> Result<()> {
        if self
            .targets
            .as_ref()
            .is_some_and(|t| t.size == (width, height))
        {
            return Ok(());
        }
        if let Some(old) = self.targets.take() {
            let after = device.last_submission();
            device.release_image_after(old.image, after);
            device.release_buffer_after(old.counters, after);
            device.release_buffer_after(old.readback, after);
        }
        let max = device.info().max_image_dimension_2d;
        if width > max || height > max {
            return Err(Error::Unsupported(format!(
                "image {width}x{height} exceeds this device's limit of {max} per side"
            )));
        }
        let image =
            device.create_image("raycast output", ImageDesc::storage_rgba32f(width, height))?;
        let counters = device.create_buffer(
            "raycast sample counters",
            BufferDesc::gpu_only(
                u64::from(height) * 4,
                vk::BufferUsageFlags::STORAGE_BUFFER | vk::BufferUsageFlags::TRANSFER_SRC,
            ),
        )?;
        let readback = device.create_buffer(
            "raycast readback",
            BufferDesc::readback(u64::from(width) * u64::from(height) * 16 + u64::from(height) * 4),
        )?;
        self.targets = Some(Targets {
            size: (width, height),
            image,
            counters,
            readback,
        });
        Ok(())
    }

    /// Ray casts `volume` from `camera` into a `width × height` image.
    #[allow(clippy::too_many_arguments, reason = "one frame's full description")]
    pub fn render(
        &mut self,
        device: &Device,
        volume: &GpuVolume,
        camera: &Camera,
        tf: &TransferFunction,
        settings: &RaycastSettings,
        width: u32,
        height: u32,
    ) -> Result<RaycastFrame> {
        settings.validate()?;
        settings.check_range(&volume.geometry, camera.eye)?;
        tf.validate()?;
        let hw = settings.filter == Filter::Hardware;
        if hw && !device.supports_linear_filter(volume.format.format) {
            return Err(Error::Unsupported(format!(
                "hardware filtering of {:?} is not supported on {}; use exact filtering",
                volume.format.format,
                device.info().name
            )));
        }
        let params = frame_params(
            &volume.geometry,
            &volume.format,
            camera,
            tf,
            settings,
            width,
            height,
        )?;
        write_mapped(&mut self.params, bytemuck::bytes_of(&params))?;
        write_mapped(&mut self.tf, bytemuck::cast_slice(&tf_points(tf)))?;

        let key = (settings.shading.is_some(), hw);
        self.ensure_targets(device, width, height)?;
        self.ensure_pipeline(device, key.0, key.1)?;
        let (Some(pipeline), Some(t)) = (self.pipelines.get(&key), self.targets.as_ref()) else {
            return Err(Error::Unsupported(
                "ray-cast resources missing after creation".into(),
            ));
        };
        let sampler = if hw { self.linear } else { self.nearest };
        let (pool, set) =
            descriptor_set(device, pipeline, &self.params, &self.tf, volume, sampler, t)?;
        let profiler = &mut self.profiler;
        let sub = device.submit("raycast frame", |cmd| {
            let d = &device.raw;
            if let Some(p) = profiler.as_mut() {
                p.reset(device, cmd);
            }
            // The previous frame wrote the counters and copied the image
            // and counters into the readback buffer.
            crate::sync::memory(
                device,
                cmd,
                crate::sync::PREVIOUS_FRAME,
                crate::sync::TRANSFER_WRITE,
            );
            // SAFETY: recording into `cmd`; every resource is live and sized for this frame.
            unsafe {
                d.cmd_fill_buffer(cmd, t.counters.raw, 0, vk::WHOLE_SIZE, 0);
            }
            crate::sync::discard_to_general(
                device,
                cmd,
                t.image.raw,
                crate::sync::PREVIOUS_FRAME,
                crate::sync::COMPUTE_RW,
            );
            device.memory_barrier(
                cmd,
                (
                    vk::PipelineStageFlags::TRANSFER,
                    vk::AccessFlags::TRANSFER_WRITE,
                ),
                (
                    vk::PipelineStageFlags::COMPUTE_SHADER,
                    vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE,
                ),
            );
            Profiler::scoped(profiler, device, cmd, "raycast", || {
                pipeline.dispatch(
                    device,
                    cmd,
                    set,
                    [width.div_ceil(GROUP), height.div_ceil(GROUP), 1],
                );
            });
            record_readback(device, cmd, t, (width, height));
            Ok(())
        });
        let sub = match sub {
            Ok(s) => s,
            Err(e) => {
                unsafe { device.raw.destroy_descriptor_pool(pool, None) };
                return Err(e);
            }
        };
        device.release_descriptor_pool_after(pool, sub);
        device.wait(sub, Wait::Readback)?;
        let gpu_ms = match &self.profiler {
            Some(p) => p.read(device)?.first().map(|t| t.ms),
            None => None,
        };
        let bytes = t
            .readback
            .allocation
            .mapped_slice()
            .ok_or_else(|| Error::Unsupported("readback memory is not host-visible".into()))?;
        let n = width as usize * height as usize;
        let pixels: Vec<[f32; 4]> = bytemuck::cast_slice::<u8, [f32; 4]>(&bytes[..n * 16]).to_vec();
        let samples = bytemuck::cast_slice::<u8, u32>(&bytes[n * 16..n * 16 + height as usize * 4])
            .iter()
            .map(|&c| u64::from(c))
            .sum();
        Ok(RaycastFrame {
            pixels,
            width,
            height,
            gpu_ms,
            samples,
        })
    }

    /// Destroys the pass's resources after all submitted work completes.
    pub fn destroy(mut self, device: &Device) -> Result<()> {
        device.wait_idle()?;
        for (_, p) in self.pipelines.drain() {
            p.destroy(device);
        }
        unsafe {
            device.raw.destroy_sampler(self.nearest, None);
            device.raw.destroy_sampler(self.linear, None);
        }
        device.destroy_buffer(self.params);
        device.destroy_buffer(self.tf);
        if let Some(t) = self.targets.take() {
            device.destroy_image(t.image);
            device.destroy_buffer(t.counters);
            device.destroy_buffer(t.readback);
        }
        if let Some(p) = self.profiler.take() {
            p.destroy(device);
        }
        Ok(())
    }
}

/// The transfer function as the shaders read it.
pub(crate) fn tf_points(tf: &TransferFunction) -> Vec<TfPoint> {
    tf.points
        .iter()
        .map(|p| TfPoint {
            rgba: p.rgba,
            value: [p.value, 0.0, 0.0, 0.0],
        })
        .collect()
}

/// Writes `bytes` at the start of host-visible `buffer`.
pub(crate) fn write_mapped(buffer: &mut Buffer, bytes: &[u8]) -> Result<()> {
    let dst = buffer
        .allocation
        .mapped_slice_mut()
        .ok_or_else(|| Error::Unsupported("host-to-GPU memory is not host-visible".into()))?;
    dst.get_mut(..bytes.len())
        .ok_or_else(|| Error::Unsupported("buffer too small".into()))?
        .copy_from_slice(bytes);
    Ok(())
}

/// The shared per-frame parameters of both ray-cast passes.
pub(crate) fn frame_params(
    geo: &flexblock_raytrace::VolumeGeometry,
    format: &crate::conv::VoxelFormat,
    camera: &Camera,
    tf: &TransferFunction,
    s: &RaycastSettings,
    width: u32,
    height: u32,
) -> Result<RaycastParams> {
    let g = camera.rays(width, height)?;
    let mut p = volume_params(geo, [format.scale, format.bias], tf, s);
    let v3 = |v: glam::Vec3, w: f32| [v.x, v.y, v.z, w];
    p.eye = v3(g.eye, if g.perspective { 1.0 } else { 0.0 });
    p.forward = v3(g.forward, p.forward[3]);
    p.right = v3(g.right, p.right[3]);
    p.up = v3(g.up, p.up[3]);
    p.image = [width, height, 0, 0];
    Ok(p)
}

/// The parameters that describe the volume (box, voxel placement, texel
/// `scale` and `bias`), its transfer function's size and the sample
/// settings (step, opacity exponent, termination, shading), with no camera
/// or image: what the ray casters' frames and the GPU tracer's march share.
pub(crate) fn volume_params(
    geo: &flexblock_raytrace::VolumeGeometry,
    [scale, bias]: [f32; 2],
    tf: &TransferFunction,
    s: &RaycastSettings,
) -> RaycastParams {
    let b = geo.bounds();
    let v4 = |v: glam::Vec3, w: f32| [v.x, v.y, v.z, w];
    let phong = s.shading.unwrap_or_default();
    RaycastParams {
        eye: [0.0; 4],
        forward: [0.0, 0.0, 0.0, s.step],
        right: [0.0, 0.0, 0.0, s.step / s.step_ref],
        up: [0.0, 0.0, 0.0, s.ert_threshold],
        box_lo: v4(b.lo, scale),
        box_hi: v4(b.hi, bias),
        origin: v4(geo.origin, 0.0),
        spacing: v4(geo.spacing, phong.min_gradient),
        phong: [phong.ka, phong.kd, phong.ks, phong.shininess],
        dims: [
            geo.dims[0],
            geo.dims[1],
            geo.dims[2],
            tf.points.len() as u32,
        ],
        image: [0; 4],
        clip_lo: s.clip.keep_box.map_or([0.0; 4], |b| v4(b.lo, 1.0)),
        clip_hi: [
            s.clip.keep_box.map_or(0.0, |b| b.hi.x),
            s.clip.keep_box.map_or(0.0, |b| b.hi.y),
            s.clip.keep_box.map_or(0.0, |b| b.hi.z),
            if s.clip.plane.is_some() { 1.0 } else { 0.0 },
        ],
        clip_plane: s.clip.plane.map_or([0.0; 4], |(n, d)| v4(n, d)),
    }
}

fn descriptor_set(
    device: &Device,
    pipeline: &ComputePipeline,
    params: &Buffer,
    tf: &Buffer,
    volume: &GpuVolume,
    sampler: vk::Sampler,
    t: &Targets,
) -> Result<(vk::DescriptorPool, vk::DescriptorSet)> {
    let sizes = [
        vk::DescriptorPoolSize::default()
            .ty(vk::DescriptorType::UNIFORM_BUFFER)
            .descriptor_count(1),
        vk::DescriptorPoolSize::default()
            .ty(vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
            .descriptor_count(1),
        vk::DescriptorPoolSize::default()
            .ty(vk::DescriptorType::STORAGE_BUFFER)
            .descriptor_count(2),
        vk::DescriptorPoolSize::default()
            .ty(vk::DescriptorType::STORAGE_IMAGE)
            .descriptor_count(1),
    ];
    let (pool, sets) = crate::pipeline::pool_with_sets(device, &sizes, &[pipeline.set_layout])?;
    let set = sets[0];
    let ubo = [vk::DescriptorBufferInfo::default()
        .buffer(params.raw)
        .range(vk::WHOLE_SIZE)];
    let tex = [vk::DescriptorImageInfo::default()
        .sampler(sampler)
        .image_view(volume.image.view)
        .image_layout(vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL)];
    let tfb = [vk::DescriptorBufferInfo::default()
        .buffer(tf.raw)
        .range(vk::WHOLE_SIZE)];
    let out = [vk::DescriptorImageInfo::default()
        .image_view(t.image.view)
        .image_layout(vk::ImageLayout::GENERAL)];
    let cnt = [vk::DescriptorBufferInfo::default()
        .buffer(t.counters.raw)
        .range(vk::WHOLE_SIZE)];
    let write = |binding: u32, ty: vk::DescriptorType| {
        vk::WriteDescriptorSet::default()
            .dst_set(set)
            .dst_binding(binding)
            .descriptor_type(ty)
    };
    let writes = [
        write(0, BINDINGS[0]).buffer_info(&ubo),
        write(1, BINDINGS[1]).image_info(&tex),
        write(2, BINDINGS[2]).buffer_info(&tfb),
        write(3, BINDINGS[3]).image_info(&out),
        write(4, BINDINGS[4]).buffer_info(&cnt),
    ];
    unsafe { device.raw.update_descriptor_sets(&writes, &[]) };
    Ok((pool, set))
}

/// Records the copy of the image and the counters of targets `t` into
/// their readback buffer, visible to the host.
fn record_readback(
    device: &Device,
    cmd: vk::CommandBuffer,
    t: &Targets,
    (width, height): (u32, u32),
) {
    let d = &device.raw;
    device.transition(
        cmd,
        t.image.raw,
        vk::ImageLayout::GENERAL,
        vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
    );
    device.memory_barrier(
        cmd,
        (
            vk::PipelineStageFlags::COMPUTE_SHADER,
            vk::AccessFlags::SHADER_WRITE,
        ),
        (
            vk::PipelineStageFlags::TRANSFER,
            vk::AccessFlags::TRANSFER_READ,
        ),
    );
    let region = crate::memory::whole_image_copy(width, height);
    let pixel_bytes = u64::from(width) * u64::from(height) * 16;
    let counts = vk::BufferCopy::default()
        .dst_offset(pixel_bytes)
        .size(u64::from(height) * 4);
    // SAFETY: recording; the readback buffer holds the image and counters.
    unsafe {
        d.cmd_copy_image_to_buffer(
            cmd,
            t.image.raw,
            vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
            t.readback.raw,
            &[region],
        );
        d.cmd_copy_buffer(cmd, t.counters.raw, t.readback.raw, &[counts]);
        device.count_image_readback(pixel_bytes);
    }
    device.memory_barrier(
        cmd,
        (
            vk::PipelineStageFlags::TRANSFER,
            vk::AccessFlags::TRANSFER_WRITE,
        ),
        (vk::PipelineStageFlags::HOST, vk::AccessFlags::HOST_READ),
    );
}
