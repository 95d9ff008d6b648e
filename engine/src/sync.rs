//! Barriers by hazard, for images that live in `GENERAL` layout (the brick
//! atlas, accumulation and resume images): each names the producer and the
//! consumer it orders, so a reader sees which hazard a barrier covers.

use crate::device::Device;
use ash::vk;

/// A stage and the accesses of it a barrier orders.
pub type Scope = (vk::PipelineStageFlags, vk::AccessFlags);

/// Compute-shader reads and writes (ray-cast passes).
pub const COMPUTE_RW: Scope = (
    vk::PipelineStageFlags::COMPUTE_SHADER,
    vk::AccessFlags::from_raw(
        vk::AccessFlags::SHADER_READ.as_raw() | vk::AccessFlags::SHADER_WRITE.as_raw(),
    ),
);
/// Compute-shader reads (sampling the atlas).
pub const COMPUTE_READ: Scope = (
    vk::PipelineStageFlags::COMPUTE_SHADER,
    vk::AccessFlags::SHADER_READ,
);
/// Transfer writes (copies and clears).
pub const TRANSFER_WRITE: Scope = (
    vk::PipelineStageFlags::TRANSFER,
    vk::AccessFlags::TRANSFER_WRITE,
);
/// Transfer reads (readback copies).
pub const TRANSFER_READ: Scope = (
    vk::PipelineStageFlags::TRANSFER,
    vk::AccessFlags::TRANSFER_READ,
);
/// Everything a previous frame did to its targets: ray-cast writes and
/// transfer writes (clears, readback copies are reads, ordered by stage).
pub const PREVIOUS_FRAME: Scope = (
    vk::PipelineStageFlags::from_raw(
        vk::PipelineStageFlags::COMPUTE_SHADER.as_raw() | vk::PipelineStageFlags::TRANSFER.as_raw(),
    ),
    vk::AccessFlags::from_raw(
        vk::AccessFlags::SHADER_WRITE.as_raw() | vk::AccessFlags::TRANSFER_WRITE.as_raw(),
    ),
);
/// Nothing earlier (a resource no submitted work has used).
pub const NONE: Scope = (
    vk::PipelineStageFlags::TOP_OF_PIPE,
    vk::AccessFlags::empty(),
);
/// Indirect dispatch arguments and compute reads (a dispatch sized by
/// what an earlier stage wrote, reading what it wrote).
pub const INDIRECT_AND_COMPUTE: Scope = (
    vk::PipelineStageFlags::from_raw(
        vk::PipelineStageFlags::DRAW_INDIRECT.as_raw()
            | vk::PipelineStageFlags::COMPUTE_SHADER.as_raw(),
    ),
    vk::AccessFlags::from_raw(
        vk::AccessFlags::INDIRECT_COMMAND_READ.as_raw()
            | vk::AccessFlags::SHADER_READ.as_raw()
            | vk::AccessFlags::SHADER_WRITE.as_raw(),
    ),
);
/// Host reads of mapped memory.
pub const HOST_READ: Scope = (vk::PipelineStageFlags::HOST, vk::AccessFlags::HOST_READ);

/// Orders `src` before `dst` on `image` (whole, colour, `GENERAL` layout).
pub fn general_image(
    device: &Device,
    cmd: vk::CommandBuffer,
    image: vk::Image,
    src: Scope,
    dst: Scope,
) {
    image_barrier(device, cmd, image, vk::ImageLayout::GENERAL, src, dst);
}

/// Moves `image` into `GENERAL`, discarding its contents, after `src`
/// (the earlier work that touched it; a host wait on the timeline is not
/// a memory dependency) and before `dst`.
pub fn discard_to_general(
    device: &Device,
    cmd: vk::CommandBuffer,
    image: vk::Image,
    src: Scope,
    dst: Scope,
) {
    image_barrier(device, cmd, image, vk::ImageLayout::UNDEFINED, src, dst);
}

fn image_barrier(
    device: &Device,
    cmd: vk::CommandBuffer,
    image: vk::Image,
    old: vk::ImageLayout,
    src: Scope,
    dst: Scope,
) {
    let barrier = vk::ImageMemoryBarrier::default()
        .old_layout(old)
        .new_layout(vk::ImageLayout::GENERAL)
        .src_access_mask(src.1)
        .dst_access_mask(dst.1)
        .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
        .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
        .image(image)
        .subresource_range(crate::memory::color_range());
    // SAFETY: recording into a command buffer in the recording state.
    unsafe {
        device.raw.cmd_pipeline_barrier(
            cmd,
            src.0,
            dst.0,
            vk::DependencyFlags::empty(),
            &[],
            &[],
            &[barrier],
        )
    };
}

/// Orders `src` before `dst` for all memory (buffers).
pub fn memory(device: &Device, cmd: vk::CommandBuffer, src: Scope, dst: Scope) {
    device.memory_barrier(cmd, src, dst);
}
