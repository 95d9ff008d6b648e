//! A volume resident on the GPU as a 3D texture in its native voxel width.

use crate::conv::{voxel_format, VoxelFormat};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::{GpuImage, ImageDesc};
use flexblock_partition::{sanitize_f32, Volume, VoxelData};
use flexblock_raytrace::VolumeGeometry;

/// A scalar volume uploaded to a 3D texture, with its world placement.
#[derive(Debug)]
pub struct GpuVolume {
    pub image: GpuImage,
    pub format: VoxelFormat,
    pub geometry: VolumeGeometry,
}

impl GpuVolume {
    /// Uploads `volume` placed by `geometry`. `i16` is biased to unsigned
    /// and `f32` follows [`sanitize_f32`] (non-finite → NaN, missing), exactly
    /// as the CPU reference samples it.
    pub fn upload(device: &Device, volume: &Volume, geometry: VolumeGeometry) -> Result<Self> {
        let t = volume.data.voxel_type();
        let format = voxel_format(t).ok_or_else(|| {
            Error::Unsupported(format!(
                "{t} volumes cannot be rendered yet: choose a channel"
            ))
        })?;
        let max = device.info().max_image_dimension_3d;
        if volume.dims.iter().any(|&d| d > max) {
            return Err(Error::Unsupported(format!(
                "volume {}x{}x{} exceeds this device's 3D texture limit of {max} per side \
                 (bricking arrives with the streaming renderer)",
                volume.dims[0], volume.dims[1], volume.dims[2]
            )));
        }
        let bytes: Vec<u8> = match &volume.data {
            VoxelData::U8(v) => v.clone(),
            VoxelData::U16(v) => v.iter().flat_map(|x| x.to_ne_bytes()).collect(),
            VoxelData::I16(v) => v
                .iter()
                .flat_map(|&x| ((i32::from(x) + 32768) as u16).to_ne_bytes())
                .collect(),
            VoxelData::F32(v) => v
                .iter()
                .flat_map(|&x| sanitize_f32(x).to_ne_bytes())
                .collect(),
            VoxelData::Rgb8(_) | VoxelData::Rgba8(_) => unreachable!("rejected above"),
        };
        let image = device.create_image("volume", ImageDesc::volume(volume.dims, format.format))?;
        if let Err(e) = device.upload_image(&image, &bytes) {
            device.destroy_image(image);
            return Err(e);
        }
        Ok(Self {
            image,
            format,
            geometry,
        })
    }

    /// Releases the texture once all submitted work has completed.
    pub fn release(self, device: &Device) {
        device.release_image_after(self.image, device.last_submission());
    }
}
