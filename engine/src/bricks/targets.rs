//! The per-size images of a brick renderer's frames: the accumulation and
//! resume images and the counters (shared by the frames in flight, ordered
//! on the GPU), and one readback buffer per frame in flight (the host reads
//! one while the next frame copies into the other).

use super::renderer::FRAMES_IN_FLIGHT;
use crate::device::{Device, Submission};
use crate::error::{Error, Result};
use crate::memory::{Buffer, BufferDesc, GpuImage, ImageDesc};
use crate::renderer::Rendered;
use ash::vk;
use flexblock_raytrace::Image;
use std::time::Instant;

/// The targets of frames of one size.
#[derive(Debug)]
pub(super) struct Targets {
    pub(super) size: (u32, u32),
    pub(super) accum: GpuImage,
    pub(super) resume: GpuImage,
    pub(super) counters: Buffer,
    pub(super) readback: Vec<Buffer>,
}

/// Bytes of the counters: rays that met an earlier pass, three spare
/// words, then samples per image row.
pub(super) fn counter_bytes(h: u32) -> u64 {
    16 + u64::from(h) * 4
}

impl Targets {
    /// Targets for `w`×`h` frames.
    pub(super) fn new(device: &Device, w: u32, h: u32) -> Result<Self> {
        let max = device.info().max_image_dimension_2d;
        if w > max || h > max {
            return Err(Error::Unsupported(format!(
                "image {w}x{h} exceeds this device's limit of {max} per side"
            )));
        }
        let accum = device.create_image("accumulation", ImageDesc::storage_rgba32f(w, h))?;
        let resume = device.create_image(
            "resume sample index",
            ImageDesc {
                extent: [w, h, 1],
                format: vk::Format::R32_UINT,
                usage: vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::TRANSFER_DST,
                ty: vk::ImageType::TYPE_2D,
            },
        )?;
        let counters = device.create_buffer(
            "bricked counters",
            BufferDesc::gpu_only(
                counter_bytes(h),
                vk::BufferUsageFlags::STORAGE_BUFFER | vk::BufferUsageFlags::TRANSFER_SRC,
            ),
        )?;
        let readback = (0..FRAMES_IN_FLIGHT)
            .map(|_| {
                device.create_buffer(
                    "bricked readback",
                    BufferDesc::readback(u64::from(w) * u64::from(h) * 16 + counter_bytes(h)),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            size: (w, h),
            accum,
            resume,
            counters,
            readback,
        })
    }

    /// Releases the targets once submission `after` has completed.
    pub(super) fn release_after(self, device: &Device, after: Submission) {
        device.release_image_after(self.accum, after);
        device.release_image_after(self.resume, after);
        device.release_buffer_after(self.counters, after);
        for b in self.readback {
            device.release_buffer_after(b, after);
        }
    }

    /// Destroys the targets (the device is idle).
    pub(super) fn destroy(self, device: &Device) {
        device.destroy_image(self.accum);
        device.destroy_image(self.resume);
        device.destroy_buffer(self.counters);
        for b in self.readback {
            device.destroy_buffer(b);
        }
    }

    /// The image (when `pixels`) and counters frame-in-flight `slot` copied
    /// back: the render, its samples and lookups, and the rays that met an
    /// earlier pass.
    pub(super) fn read_back(
        &self,
        slot: usize,
        start: Instant,
        pixels: bool,
    ) -> Result<(Rendered, [u64; 2], u32)> {
        let bytes = self.readback[slot]
            .allocation
            .mapped_slice()
            .ok_or_else(|| Error::Unsupported("readback memory is not host-visible".into()))?;
        let (w, h) = self.size;
        let n = w as usize * h as usize;
        let pixels: Vec<[f32; 4]> = if pixels {
            bytemuck::cast_slice::<u8, [f32; 4]>(&bytes[..n * 16]).to_vec()
        } else {
            Vec::new()
        };
        let counters: &[u32] =
            bytemuck::cast_slice(&bytes[n * 16..n * 16 + counter_bytes(h) as usize]);
        let samples = counters[4..].iter().map(|&c| u64::from(c)).sum();
        let image = Image {
            width: w,
            height: h,
            pixels,
            metadata: Default::default(),
        };
        Ok((
            Rendered {
                image,
                gpu_ms: None,
                wall_ms: start.elapsed().as_secs_f64() * 1e3,
                samples,
            },
            [samples, u64::from(counters[1])],
            counters[0],
        ))
    }
}
