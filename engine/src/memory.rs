//! GPU resources as plain `{ raw, desc, allocation }` structs, every
//! allocation named, all memory from gpu-allocator.
//!
//! Uploads write straight into device memory when it is host-visible
//! (unified memory, e.g. lavapipe) and go through a staging buffer
//! otherwise (discrete GPUs); images always take a staging copy because
//! their tiling is opaque. Nothing is destroyed implicitly: release is
//! explicit, or deferred until a submission completes (see `Device`).

use crate::device::{Device, Submission};
use crate::error::{Error, Result, VkContext};
use crate::Wait;
use ash::vk;
use gpu_allocator::vulkan::{Allocation, AllocationCreateDesc, AllocationScheme};
use gpu_allocator::MemoryLocation;

/// What a buffer is: size, usage, memory location. Keys caches and pools.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BufferDesc {
    pub size: u64,
    pub usage: vk::BufferUsageFlags,
    pub location: MemoryLocation,
}

impl BufferDesc {
    /// Device-local memory, filled by upload or by the GPU.
    pub fn gpu_only(size: u64, usage: vk::BufferUsageFlags) -> Self {
        Self {
            size,
            usage: usage | vk::BufferUsageFlags::TRANSFER_DST,
            location: MemoryLocation::GpuOnly,
        }
    }
    /// Host-visible memory the CPU writes each frame (uniforms, small tables).
    pub fn host_to_gpu(size: u64, usage: vk::BufferUsageFlags) -> Self {
        Self {
            size,
            usage,
            location: MemoryLocation::CpuToGpu,
        }
    }
    /// A staging buffer for uploads.
    pub fn staging(size: u64) -> Self {
        Self::host_to_gpu(size, vk::BufferUsageFlags::TRANSFER_SRC)
    }
    /// Host-visible memory the GPU copies results into.
    pub fn readback(size: u64) -> Self {
        Self {
            size,
            usage: vk::BufferUsageFlags::TRANSFER_DST,
            location: MemoryLocation::GpuToCpu,
        }
    }
}

/// A buffer and its memory.
#[derive(Debug)]
pub struct Buffer {
    pub raw: vk::Buffer,
    pub desc: BufferDesc,
    pub allocation: Allocation,
}

/// What an image is: extent (depth 1 for 2D), format, usage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ImageDesc {
    pub extent: [u32; 3],
    pub format: vk::Format,
    pub usage: vk::ImageUsageFlags,
    pub ty: vk::ImageType,
}

impl ImageDesc {
    /// A 3D volume texture, sampled and filled by copy.
    pub fn volume(extent: [u32; 3], format: vk::Format) -> Self {
        Self {
            extent,
            format,
            usage: vk::ImageUsageFlags::SAMPLED | vk::ImageUsageFlags::TRANSFER_DST,
            ty: vk::ImageType::TYPE_3D,
        }
    }
    /// A 2D RGBA32F storage image that can be copied out.
    pub fn storage_rgba32f(width: u32, height: u32) -> Self {
        Self {
            extent: [width, height, 1],
            format: vk::Format::R32G32B32A32_SFLOAT,
            usage: vk::ImageUsageFlags::STORAGE
                | vk::ImageUsageFlags::TRANSFER_SRC
                | vk::ImageUsageFlags::TRANSFER_DST,
            ty: vk::ImageType::TYPE_2D,
        }
    }
}

impl ImageDesc {
    /// The Vulkan create info: one mip, one layer, optimal tiling, exclusive.
    fn create_info(&self) -> vk::ImageCreateInfo<'static> {
        vk::ImageCreateInfo::default()
            .image_type(self.ty)
            .format(self.format)
            .extent(vk::Extent3D {
                width: self.extent[0],
                height: self.extent[1],
                depth: self.extent[2],
            })
            .mip_levels(1)
            .array_layers(1)
            .samples(vk::SampleCountFlags::TYPE_1)
            .tiling(vk::ImageTiling::OPTIMAL)
            .usage(self.usage)
            .sharing_mode(vk::SharingMode::EXCLUSIVE)
            .initial_layout(vk::ImageLayout::UNDEFINED)
    }
}

/// An image, its default view and its memory.
#[derive(Debug)]
pub struct GpuImage {
    pub raw: vk::Image,
    pub view: vk::ImageView,
    pub desc: ImageDesc,
    pub allocation: Allocation,
}

impl Device {
    /// Creates a buffer named `name`.
    pub fn create_buffer(&self, name: &str, desc: BufferDesc) -> Result<Buffer> {
        let info = vk::BufferCreateInfo::default()
            .size(desc.size.max(4))
            .usage(desc.usage)
            .sharing_mode(vk::SharingMode::EXCLUSIVE);
        // SAFETY: valid create info on a live device.
        let raw = unsafe { self.raw.create_buffer(&info, None) }.vk("vkCreateBuffer")?;
        let requirements = unsafe { self.raw.get_buffer_memory_requirements(raw) };
        let bound =
            self.allocate_bound(name, requirements, desc.location, true, |memory, offset| {
                // SAFETY: fresh allocation that satisfies the buffer's requirements.
                unsafe { self.raw.bind_buffer_memory(raw, memory, offset) }.vk("vkBindBufferMemory")
            });
        let allocation = bound.inspect_err(|_| unsafe { self.raw.destroy_buffer(raw, None) })?;
        self.set_name(raw, name);
        Ok(Buffer {
            raw,
            desc,
            allocation,
        })
    }

    /// Allocates named memory and binds it with `bind`; on a failed bind the
    /// memory is freed again, so nothing leaks.
    fn allocate_bound(
        &self,
        name: &str,
        requirements: vk::MemoryRequirements,
        location: MemoryLocation,
        linear: bool,
        bind: impl FnOnce(vk::DeviceMemory, u64) -> Result<()>,
    ) -> Result<Allocation> {
        let allocation = self
            .allocator()
            .allocate(&AllocationCreateDesc {
                name,
                requirements,
                location,
                linear,
                allocation_scheme: AllocationScheme::GpuAllocatorManaged,
            })
            .map_err(|source| Error::Alloc {
                name: name.to_string(),
                source,
            })?;
        // SAFETY: the memory handle of a live allocation.
        match bind(unsafe { allocation.memory() }, allocation.offset()) {
            Ok(()) => Ok(allocation),
            Err(e) => {
                let _ = self.allocator().free(allocation);
                Err(e)
            }
        }
    }

    /// A sampler named `name` with `filter`, clamped to the edge, one mip.
    pub fn create_sampler(&self, filter: vk::Filter, name: &str) -> Result<vk::Sampler> {
        let info = vk::SamplerCreateInfo::default()
            .mag_filter(filter)
            .min_filter(filter)
            .mipmap_mode(vk::SamplerMipmapMode::NEAREST)
            .address_mode_u(vk::SamplerAddressMode::CLAMP_TO_EDGE)
            .address_mode_v(vk::SamplerAddressMode::CLAMP_TO_EDGE)
            .address_mode_w(vk::SamplerAddressMode::CLAMP_TO_EDGE)
            .max_lod(0.0);
        // SAFETY: valid create info.
        let s = unsafe { self.raw.create_sampler(&info, None) }.vk("vkCreateSampler")?;
        self.set_name(s, name);
        Ok(s)
    }

    /// Destroys `buffer` now; the caller guarantees the GPU is done with it.
    pub fn destroy_buffer(&self, buffer: Buffer) {
        let _ = self.allocator().free(buffer.allocation);
        // SAFETY: per the contract, no pending GPU work uses the buffer.
        unsafe { self.raw.destroy_buffer(buffer.raw, None) };
    }

    /// Creates an image (optimal tiling) and its view, named `name`. Fails
    /// with a clear message when the format lacks what `desc.usage` needs.
    pub fn create_image(&self, name: &str, desc: ImageDesc) -> Result<GpuImage> {
        self.create_image_in(name, desc, &[])
    }

    pub(crate) fn create_image_in(
        &self,
        name: &str,
        desc: ImageDesc,
        families: &[u32],
    ) -> Result<GpuImage> {
        self.check_format(desc.format, desc.usage, name)?;
        let mut info = desc.create_info();
        if families.len() > 1 {
            info = info
                .sharing_mode(vk::SharingMode::CONCURRENT)
                .queue_family_indices(families);
        }
        // SAFETY: valid create info.
        let raw = unsafe { self.raw.create_image(&info, None) }.vk("vkCreateImage")?;
        let requirements = unsafe { self.raw.get_image_memory_requirements(raw) };
        let bound = self.allocate_bound(
            name,
            requirements,
            MemoryLocation::GpuOnly,
            false,
            |memory, offset| {
                // SAFETY: fresh allocation that satisfies the image's requirements.
                unsafe { self.raw.bind_image_memory(raw, memory, offset) }.vk("vkBindImageMemory")
            },
        );
        let allocation = bound.inspect_err(|_| unsafe { self.raw.destroy_image(raw, None) })?;
        let view_type = if desc.ty == vk::ImageType::TYPE_3D {
            vk::ImageViewType::TYPE_3D
        } else {
            vk::ImageViewType::TYPE_2D
        };
        let view_info = vk::ImageViewCreateInfo::default()
            .image(raw)
            .view_type(view_type)
            .format(desc.format)
            .subresource_range(color_range());
        let view =
            unsafe { self.raw.create_image_view(&view_info, None) }.vk("vkCreateImageView")?;
        self.set_name(raw, name);
        self.set_name(view, name);
        Ok(GpuImage {
            raw,
            view,
            desc,
            allocation,
        })
    }

    /// Bytes of memory an image of `desc` would take (tiling and alignment
    /// included), asked of the driver with a throwaway image.
    pub fn image_memory_size(&self, desc: &ImageDesc) -> Result<u64> {
        let info = desc.create_info();
        // SAFETY: valid create info; the image is destroyed before return.
        let raw = unsafe { self.raw.create_image(&info, None) }.vk("vkCreateImage")?;
        let size = unsafe { self.raw.get_image_memory_requirements(raw) }.size;
        unsafe { self.raw.destroy_image(raw, None) };
        Ok(size)
    }

    /// Destroys `image` now; the caller guarantees the GPU is done with it.
    pub fn destroy_image(&self, image: GpuImage) {
        // SAFETY: per the contract, no pending GPU work uses the image.
        unsafe { self.raw.destroy_image_view(image.view, None) };
        let _ = self.allocator().free(image.allocation);
        unsafe { self.raw.destroy_image(image.raw, None) };
    }

    fn check_format(
        &self,
        format: vk::Format,
        usage: vk::ImageUsageFlags,
        name: &str,
    ) -> Result<()> {
        // SAFETY: plain query.
        let props = unsafe {
            self.instance
                .get_physical_device_format_properties(self.physical, format)
        };
        let f = props.optimal_tiling_features;
        let mut need = vk::FormatFeatureFlags::empty();
        if usage.contains(vk::ImageUsageFlags::SAMPLED) {
            need |= vk::FormatFeatureFlags::SAMPLED_IMAGE;
        }
        if usage.contains(vk::ImageUsageFlags::STORAGE) {
            need |= vk::FormatFeatureFlags::STORAGE_IMAGE;
        }
        if !f.contains(need) {
            return Err(Error::Unsupported(format!(
                "`{name}`: {} does not support {format:?} with {usage:?}",
                self.info().name
            )));
        }
        Ok(())
    }

    /// True when `format` can be linearly filtered (hardware filtering).
    pub fn supports_linear_filter(&self, format: vk::Format) -> bool {
        let props = unsafe {
            self.instance
                .get_physical_device_format_properties(self.physical, format)
        };
        props
            .optimal_tiling_features
            .contains(vk::FormatFeatureFlags::SAMPLED_IMAGE_FILTER_LINEAR)
    }

    /// Writes `bytes` at the start of `buffer`: directly when its memory is
    /// mapped (and staging is not forced), else through a staging buffer
    /// and a copy, waited for.
    pub fn upload_buffer(&self, buffer: &mut Buffer, bytes: &[u8]) -> Result<()> {
        self.upload_buffer_at(buffer, 0, bytes)
    }

    /// Like [`upload_buffer`](Self::upload_buffer) without waiting for a
    /// staged copy: later work on the queue that begins with a barrier
    /// from [`crate::sync::PREVIOUS_FRAME`] sees the bytes (the GPU
    /// tracer's per-frame uploads, ordered before its first batch).
    pub fn upload_buffer_unwaited(&self, buffer: &mut Buffer, bytes: &[u8]) -> Result<()> {
        let direct = !self.force_staging || buffer.desc.location != MemoryLocation::GpuOnly;
        if direct {
            if let Some(dst) = buffer.allocation.mapped_slice_mut() {
                dst.get_mut(..bytes.len())
                    .ok_or_else(|| Error::Unsupported("upload larger than its buffer".into()))?
                    .copy_from_slice(bytes);
                return Ok(());
            }
        }
        if bytes.len() as u64 > buffer.desc.size {
            return Err(Error::Unsupported("upload larger than its buffer".into()));
        }
        self.copy_through_staging(buffer.raw, 0, bytes).map(|_| ())
    }

    /// Writes `bytes` into `buffer` from byte `offset`, as
    /// [`upload_buffer`](Self::upload_buffer) does. The caller guarantees
    /// no GPU work in flight touches those bytes.
    pub fn upload_buffer_at(&self, buffer: &mut Buffer, offset: u64, bytes: &[u8]) -> Result<()> {
        if offset + bytes.len() as u64 > buffer.desc.size {
            return Err(Error::Unsupported(format!(
                "upload of {} bytes at {offset} into a buffer of {}",
                bytes.len(),
                buffer.desc.size
            )));
        }
        let direct = !self.force_staging || buffer.desc.location != MemoryLocation::GpuOnly;
        if direct {
            if let Some(dst) = buffer.allocation.mapped_slice_mut() {
                let at = offset as usize;
                dst[at..at + bytes.len()].copy_from_slice(bytes);
                return Ok(());
            }
        }
        let sub = self.copy_through_staging(buffer.raw, offset, bytes)?;
        self.wait(sub, Wait::Setup)
    }

    /// Submits a copy of `bytes` into `dst` from byte `offset` through a
    /// staging buffer (freed once the copy completes), after all earlier
    /// work on the queue (for device-local buffers, and for buffers held
    /// where only their handle is at hand), and returns without waiting:
    /// later work on the queue that begins with a barrier from
    /// [`crate::sync::PREVIOUS_FRAME`] sees the bytes. The caller
    /// guarantees `dst` is large enough.
    pub fn copy_through_staging(
        &self,
        dst: vk::Buffer,
        offset: u64,
        bytes: &[u8],
    ) -> Result<Submission> {
        if bytes.is_empty() {
            return Ok(self.last_submission());
        }
        let staging = self.staging_with(bytes)?;
        let (src, size) = (staging.raw, bytes.len() as u64);
        let sub = self.submit("upload buffer", |cmd| {
            // Earlier batches' reads of `dst` before it is overwritten.
            crate::sync::memory(
                self,
                cmd,
                crate::sync::PREVIOUS_FRAME,
                crate::sync::TRANSFER_WRITE,
            );
            let region = vk::BufferCopy::default().dst_offset(offset).size(size);
            // SAFETY: both buffers are live and large enough.
            unsafe { self.raw.cmd_copy_buffer(cmd, src, dst, &[region]) };
            Ok(())
        });
        let sub = match sub {
            Ok(sub) => sub,
            Err(e) => {
                self.destroy_buffer(staging);
                return Err(e);
            }
        };
        self.release_buffer_after(staging, sub);
        Ok(sub)
    }

    /// Fills a whole image (all texels, tightly packed) from `bytes` and
    /// leaves it in `SHADER_READ_ONLY_OPTIMAL`. Waits for the copy.
    pub fn upload_image(&self, image: &GpuImage, bytes: &[u8]) -> Result<Submission> {
        let staging = self.staging_with(bytes)?;
        let (src, dst) = (staging.raw, image.raw);
        let [w, h, d] = image.desc.extent;
        let sub = self.submit("upload image", |cmd| {
            self.transition(
                cmd,
                dst,
                vk::ImageLayout::UNDEFINED,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
            );
            let region = vk::BufferImageCopy::default()
                .image_subresource(color_layers())
                .image_extent(vk::Extent3D {
                    width: w,
                    height: h,
                    depth: d,
                });
            // SAFETY: staging holds exactly the image's texels.
            unsafe {
                self.raw.cmd_copy_buffer_to_image(
                    cmd,
                    src,
                    dst,
                    vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                    &[region],
                )
            };
            self.transition(
                cmd,
                dst,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL,
            );
            Ok(())
        })?;
        self.release_buffer_after(staging, sub);
        self.wait(sub, Wait::Setup)?;
        Ok(sub)
    }

    /// Copies a 2D RGBA32F image (in `GENERAL`, written and made visible
    /// to compute reads by an earlier submission) back to the host: its
    /// pixels, row by row. For a frame a user asks to save; the viewer's
    /// present path never calls it.
    pub fn download_rgba32f(&self, image: &GpuImage) -> Result<Vec<[f32; 4]>> {
        let [w, h, _] = image.desc.extent;
        let bytes = u64::from(w) * u64::from(h) * 16;
        let buffer = self.create_buffer("image download", BufferDesc::readback(bytes))?;
        let (src, dst) = (image.raw, buffer.raw);
        let sub = self.submit("image download", |cmd| {
            crate::sync::general_image(
                self,
                cmd,
                src,
                crate::sync::COMPUTE_RW,
                crate::sync::TRANSFER_READ,
            );
            let region = whole_image_copy(w, h);
            // SAFETY: recording; the buffer holds the whole image.
            unsafe {
                self.raw.cmd_copy_image_to_buffer(
                    cmd,
                    src,
                    vk::ImageLayout::GENERAL,
                    dst,
                    &[region],
                )
            };
            self.count_image_readback(bytes);
            crate::sync::memory(
                self,
                cmd,
                crate::sync::TRANSFER_WRITE,
                crate::sync::HOST_READ,
            );
            Ok(())
        });
        let result = sub
            .and_then(|s| self.wait(s, Wait::Readback))
            .and_then(|()| {
                let mapped = buffer.allocation.mapped_slice().ok_or_else(|| {
                    Error::Unsupported("readback memory is not host-visible".into())
                })?;
                Ok(bytemuck::cast_slice::<u8, [f32; 4]>(&mapped[..bytes as usize]).to_vec())
            });
        self.release_buffer_after(buffer, self.last_submission());
        result
    }

    fn staging_with(&self, bytes: &[u8]) -> Result<Buffer> {
        let mut staging = self.create_buffer("staging", BufferDesc::staging(bytes.len() as u64))?;
        match staging.allocation.mapped_slice_mut() {
            Some(dst) => {
                dst[..bytes.len()].copy_from_slice(bytes);
                Ok(staging)
            }
            None => {
                self.destroy_buffer(staging);
                Err(Error::Unsupported(
                    "staging memory is not host-visible".into(),
                ))
            }
        }
    }

    /// Records a layout transition of a whole colour image with a full
    /// barrier between the stages that typically touch each layout.
    pub fn transition(
        &self,
        cmd: vk::CommandBuffer,
        image: vk::Image,
        from: vk::ImageLayout,
        to: vk::ImageLayout,
    ) {
        let (src_access, src_stage) = access_for(from);
        let (dst_access, dst_stage) = access_for(to);
        let barrier = vk::ImageMemoryBarrier::default()
            .old_layout(from)
            .new_layout(to)
            .src_access_mask(src_access)
            .dst_access_mask(dst_access)
            .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
            .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
            .image(image)
            .subresource_range(color_range());
        // SAFETY: recording into a command buffer in the recording state.
        unsafe {
            self.raw.cmd_pipeline_barrier(
                cmd,
                src_stage,
                dst_stage,
                vk::DependencyFlags::empty(),
                &[],
                &[],
                &[barrier],
            )
        };
    }

    /// Records a global memory barrier between two stages.
    pub fn memory_barrier(
        &self,
        cmd: vk::CommandBuffer,
        (src_stage, src_access): (vk::PipelineStageFlags, vk::AccessFlags),
        (dst_stage, dst_access): (vk::PipelineStageFlags, vk::AccessFlags),
    ) {
        let barrier = vk::MemoryBarrier::default()
            .src_access_mask(src_access)
            .dst_access_mask(dst_access);
        unsafe {
            self.raw.cmd_pipeline_barrier(
                cmd,
                src_stage,
                dst_stage,
                vk::DependencyFlags::empty(),
                &[barrier],
                &[],
                &[],
            )
        };
    }
}

fn access_for(layout: vk::ImageLayout) -> (vk::AccessFlags, vk::PipelineStageFlags) {
    match layout {
        vk::ImageLayout::UNDEFINED => (
            vk::AccessFlags::empty(),
            vk::PipelineStageFlags::TOP_OF_PIPE,
        ),
        vk::ImageLayout::TRANSFER_DST_OPTIMAL => (
            vk::AccessFlags::TRANSFER_WRITE,
            vk::PipelineStageFlags::TRANSFER,
        ),
        vk::ImageLayout::TRANSFER_SRC_OPTIMAL => (
            vk::AccessFlags::TRANSFER_READ,
            vk::PipelineStageFlags::TRANSFER,
        ),
        vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL => (
            vk::AccessFlags::SHADER_READ,
            vk::PipelineStageFlags::COMPUTE_SHADER,
        ),
        _ => (
            vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE,
            vk::PipelineStageFlags::COMPUTE_SHADER,
        ),
    }
}

pub(crate) fn color_range() -> vk::ImageSubresourceRange {
    vk::ImageSubresourceRange::default()
        .aspect_mask(vk::ImageAspectFlags::COLOR)
        .level_count(1)
        .layer_count(1)
}

pub(crate) fn color_layers() -> vk::ImageSubresourceLayers {
    vk::ImageSubresourceLayers::default()
        .aspect_mask(vk::ImageAspectFlags::COLOR)
        .layer_count(1)
}

/// The copy of a whole `width × height` 2D colour image to the start of a
/// buffer, tightly packed.
pub(crate) fn whole_image_copy(width: u32, height: u32) -> vk::BufferImageCopy {
    vk::BufferImageCopy::default()
        .image_subresource(color_layers())
        .image_extent(vk::Extent3D {
            width,
            height,
            depth: 1,
        })
}

/// The copy of pixels `rect` (`[x0, y0, x1, y1)`) of a 2D colour image
/// to the origin of another image of the rectangle's size.
pub(crate) fn rect_copy(rect: [u32; 4]) -> vk::ImageCopy {
    vk::ImageCopy::default()
        .src_subresource(color_layers())
        .dst_subresource(color_layers())
        .src_offset(vk::Offset3D {
            x: rect[0] as i32,
            y: rect[1] as i32,
            z: 0,
        })
        .extent(vk::Extent3D {
            width: rect[2] - rect[0],
            height: rect[3] - rect[1],
            depth: 1,
        })
}

/// `FLEXBLOCK_MAX_ALLOCATION=SIZE` (bytes, or with a K, M or G suffix):
/// a lower cap on one allocation than the device's, so that tests on a
/// small device see the pool split into atlases as a large one would.
pub(crate) fn allocation_cap() -> Result<Option<u64>> {
    let Ok(v) = std::env::var("FLEXBLOCK_MAX_ALLOCATION") else {
        return Ok(None);
    };
    parse_size(&v).map(Some).ok_or_else(|| {
        Error::Unsupported(format!(
            "FLEXBLOCK_MAX_ALLOCATION=`{v}`: a size in bytes, with an optional K, M or G suffix, of at least 4K"
        ))
    })
}

fn parse_size(v: &str) -> Option<u64> {
    let v = v.trim();
    let (digits, shift) = match v.chars().last()?.to_ascii_uppercase() {
        'K' => (&v[..v.len() - 1], 10),
        'M' => (&v[..v.len() - 1], 20),
        'G' => (&v[..v.len() - 1], 30),
        _ => (v, 0),
    };
    let n: u64 = digits.parse().ok()?;
    n.checked_mul(1 << shift).filter(|&b| b >= 4096)
}

#[cfg(test)]
mod size_tests {
    #[test]
    fn allocation_caps_parse_with_suffixes() {
        assert_eq!(super::parse_size("64K"), Some(64 << 10));
        assert_eq!(super::parse_size("3m"), Some(3 << 20));
        assert_eq!(super::parse_size("1G"), Some(1 << 30));
        assert_eq!(super::parse_size("5000"), Some(5000));
        assert_eq!(super::parse_size("1K"), None);
        assert_eq!(super::parse_size("lots"), None);
        assert_eq!(super::parse_size(""), None);
    }
}
