//! Every mapping from flexblock types to Vulkan enums and formats, in one
//! place.

use ash::vk;
use flexblock_partition::VoxelType;

/// How a voxel type is stored in a 3D texture: the format, and the affine
/// map from the texel the shader reads back to data units
/// (`value = texel · scale + bias`). `i16` is stored biased by +32768 as
/// `R16_UNORM` so that every value, −32768 included, maps back exactly and
/// hardware filtering stays linear; UNORM formats are chosen over integer
/// ones because they can be filtered by the texture unit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VoxelFormat {
    pub format: vk::Format,
    pub scale: f32,
    pub bias: f32,
    pub bytes: usize,
}

/// The texture format of scalar voxel type `t` (`None` for multichannel).
pub fn voxel_format(t: VoxelType) -> Option<VoxelFormat> {
    Some(match t {
        VoxelType::U8 => VoxelFormat {
            format: vk::Format::R8_UNORM,
            scale: 255.0,
            bias: 0.0,
            bytes: 1,
        },
        VoxelType::U16 => VoxelFormat {
            format: vk::Format::R16_UNORM,
            scale: 65535.0,
            bias: 0.0,
            bytes: 2,
        },
        VoxelType::I16 => VoxelFormat {
            format: vk::Format::R16_UNORM,
            scale: 65535.0,
            bias: -32768.0,
            bytes: 2,
        },
        VoxelType::F32 => VoxelFormat {
            format: vk::Format::R32_SFLOAT,
            scale: 1.0,
            bias: 0.0,
            bytes: 4,
        },
        VoxelType::Rgb8 | VoxelType::Rgba8 => return None,
    })
}

/// The brick-atlas format of voxel type `t`: [`voxel_format`] for scalar
/// types; RGBA8 (UNORM, rgb8 widened with alpha 255) for colour volumes,
/// whose data values (for the transfer function and skipping) are the
/// luminance 0.299 r + 0.587 g + 0.114 b in 0..255.
pub fn brick_format(t: VoxelType) -> VoxelFormat {
    voxel_format(t).unwrap_or(VoxelFormat {
        format: vk::Format::R8G8B8A8_UNORM,
        scale: 255.0,
        bias: 0.0,
        bytes: 4,
    })
}

/// A readable name of a physical-device type.
pub fn device_type_name(t: vk::PhysicalDeviceType) -> &'static str {
    match t {
        vk::PhysicalDeviceType::DISCRETE_GPU => "discrete GPU",
        vk::PhysicalDeviceType::INTEGRATED_GPU => "integrated GPU",
        vk::PhysicalDeviceType::VIRTUAL_GPU => "virtual GPU",
        vk::PhysicalDeviceType::CPU => "CPU",
        _ => "other",
    }
}

/// Preference rank of a device type: lower is better (discrete first).
pub fn device_type_rank(t: vk::PhysicalDeviceType) -> u32 {
    match t {
        vk::PhysicalDeviceType::DISCRETE_GPU => 0,
        vk::PhysicalDeviceType::INTEGRATED_GPU => 1,
        vk::PhysicalDeviceType::VIRTUAL_GPU => 2,
        vk::PhysicalDeviceType::CPU => 3,
        _ => 4,
    }
}
