//! The viewer's present path without a readback: a frame's RGBA32F image,
//! still on the GPU, is encoded into 8-bit sRGB texels of the swapchain
//! image's size and byte order by a compute pass (`glsl/present.comp`, the
//! PNG writer's formula) and copied into the swapchain image. The copy
//! keeps the bytes, as the host path's buffer copy does (lavapipe cannot
//! store to `B8G8R8A8_SRGB`, so the pass writes an `R32_UINT` image of the
//! same texel size, see `present`).

use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::{color_layers, Buffer, BufferDesc, GpuImage, ImageDesc};
use crate::pipeline::{pool_with_sets, ComputePipeline};
use crate::present::{Target, TexelOrder, FRAMES_IN_FLIGHT};
use crate::raycast::write_mapped;
use crate::sync;
use ash::vk;

const BINDINGS: [vk::DescriptorType; 3] = [
    vk::DescriptorType::STORAGE_IMAGE,
    vk::DescriptorType::STORAGE_IMAGE,
    vk::DescriptorType::UNIFORM_BUFFER,
];

/// One frame in flight's encoded image, parameters and descriptor set.
#[derive(Debug)]
struct Slot {
    encoded: GpuImage,
    params: Buffer,
    pool: vk::DescriptorPool,
    set: vk::DescriptorSet,
}

/// Encodes GPU images into swapchain images (see the module note).
#[derive(Debug)]
pub struct PresentEncoder {
    pipeline: ComputePipeline,
    slots: Vec<Option<Slot>>,
}

impl PresentEncoder {
    /// The encoding pipeline; slots are made on first use.
    pub fn new(device: &Device) -> Result<Self> {
        let pipeline = ComputePipeline::new(
            device,
            "present encoding",
            flexblock_shaders::PRESENT_SPV,
            &BINDINGS,
            &[],
        )?;
        Ok(Self {
            pipeline,
            slots: (0..FRAMES_IN_FLIGHT).map(|_| None).collect(),
        })
    }

    /// Records, into `cmd` of [`crate::present::Swapchain::frame`] (the
    /// target in `TRANSFER_DST_OPTIMAL`, this frame slot's previous use
    /// complete), `src` (a frame's image in `GENERAL`, written and made
    /// visible to compute reads by an earlier submission) composited over
    /// `background`, encoded and copied into the target.
    pub fn record(
        &mut self,
        device: &Device,
        cmd: vk::CommandBuffer,
        src: &GpuImage,
        target: &Target,
        background: [f32; 3],
    ) -> Result<()> {
        let (w, h) = (target.extent.width, target.extent.height);
        let slot = self.slot(device, target.slot, (w, h))?;
        let bgra = u32::from(target.order == TexelOrder::Bgra);
        let params: [u32; 8] = [
            background[0].to_bits(),
            background[1].to_bits(),
            background[2].to_bits(),
            0,
            bgra,
            0,
            0,
            0,
        ];
        write_mapped(&mut slot.params, bytemuck::cast_slice(&params))?;
        let storage = |image: &GpuImage| {
            [vk::DescriptorImageInfo::default()
                .image_view(image.view)
                .image_layout(vk::ImageLayout::GENERAL)]
        };
        let (from, to) = (storage(src), storage(&slot.encoded));
        let params_info = [vk::DescriptorBufferInfo::default()
            .buffer(slot.params.raw)
            .range(vk::WHOLE_SIZE)];
        let w_ = |binding: u32| {
            vk::WriteDescriptorSet::default()
                .dst_set(slot.set)
                .dst_binding(binding)
                .descriptor_type(BINDINGS[binding as usize])
        };
        let writes = [
            w_(0).image_info(&from),
            w_(1).image_info(&to),
            w_(2).buffer_info(&params_info),
        ];
        // SAFETY: the set is not in use (its slot's last frame completed).
        unsafe { device.raw.update_descriptor_sets(&writes, &[]) };
        let (encoded, set) = (slot.encoded.raw, slot.set);
        // The slot's previous frame copied out of the encoded image.
        sync::discard_to_general(device, cmd, encoded, sync::TRANSFER_READ, sync::COMPUTE_RW);
        self.pipeline
            .dispatch(device, cmd, set, [w.div_ceil(8), h.div_ceil(8), 1]);
        sync::general_image(device, cmd, encoded, sync::COMPUTE_RW, sync::TRANSFER_READ);
        let copy = vk::ImageCopy::default()
            .src_subresource(color_layers())
            .dst_subresource(color_layers())
            .extent(vk::Extent3D {
                width: w,
                height: h,
                depth: 1,
            });
        // SAFETY: recording; both images have the target's extent and 32-bit
        // texels (size-compatible formats), the target in TRANSFER_DST.
        unsafe {
            device.raw.cmd_copy_image(
                cmd,
                encoded,
                vk::ImageLayout::GENERAL,
                target.image,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                &[copy],
            )
        };
        Ok(())
    }

    /// Frame slot `i`'s resources for a target of `size` (remade when the
    /// size changed; the old ones are released after the last submission).
    fn slot(&mut self, device: &Device, i: usize, size: (u32, u32)) -> Result<&mut Slot> {
        let fits = self.slots[i]
            .as_ref()
            .is_some_and(|s| (s.encoded.desc.extent[0], s.encoded.desc.extent[1]) == size);
        if !fits {
            if let Some(old) = self.slots[i].take() {
                release(device, old);
            }
            self.slots[i] = Some(self.make_slot(device, size)?);
        }
        self.slots[i]
            .as_mut()
            .ok_or_else(|| Error::Unsupported("present encoding slot missing".into()))
    }

    fn make_slot(&self, device: &Device, (w, h): (u32, u32)) -> Result<Slot> {
        let desc = ImageDesc {
            extent: [w, h, 1],
            format: vk::Format::R32_UINT,
            usage: vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::TRANSFER_SRC,
            ty: vk::ImageType::TYPE_2D,
        };
        let encoded = device.create_image("encoded swapchain texels", desc)?;
        let params = match device.create_buffer(
            "present encoding params",
            BufferDesc::host_to_gpu(32, vk::BufferUsageFlags::UNIFORM_BUFFER),
        ) {
            Ok(b) => b,
            Err(e) => {
                device.destroy_image(encoded);
                return Err(e);
            }
        };
        let sizes = [
            vk::DescriptorPoolSize::default()
                .ty(vk::DescriptorType::STORAGE_IMAGE)
                .descriptor_count(2),
            vk::DescriptorPoolSize::default()
                .ty(vk::DescriptorType::UNIFORM_BUFFER)
                .descriptor_count(1),
        ];
        match pool_with_sets(device, &sizes, &[self.pipeline.set_layout]) {
            Ok((pool, sets)) => Ok(Slot {
                encoded,
                params,
                pool,
                set: sets[0],
            }),
            Err(e) => {
                device.destroy_image(encoded);
                device.destroy_buffer(params);
                Err(e)
            }
        }
    }

    /// Destroys the pipeline and releases the slots; the caller
    /// guarantees no pending work uses them (the GPU is idle).
    pub fn destroy(self, device: &Device) {
        for s in self.slots.into_iter().flatten() {
            release(device, s);
        }
        self.pipeline.destroy(device);
    }
}

fn release(device: &Device, s: Slot) {
    let last = device.last_submission();
    device.release_image_after(s.encoded, last);
    device.release_buffer_after(s.params, last);
    device.release_descriptor_pool_after(s.pool, last);
}
