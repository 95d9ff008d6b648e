//! Getting a frame's image onto the window. A ray-cast frame stays on the
//! GPU: `PresentEncoder` encodes it with the PNG writer's formula, scaled
//! to the swapchain image by nearest pixel, into the swapchain image (no
//! readback). A frame made on the host (the CPU tracer's) is encoded here
//! into a per-frame-in-flight staging buffer and copied in. For a
//! screenshot, the swapchain image is copied back before present and
//! written as PNG.

use anyhow::{bail, Context, Result};
use flexblock_engine::present::{self, Presented, Swapchain, TexelOrder, FRAMES_IN_FLIGHT};
use flexblock_engine::{Buffer, BufferDesc, Device, GpuImage, PresentEncoder};
use flexblock_raytrace::Image;
use std::cell::RefCell;
use std::path::Path;

/// The buffers frames in flight fill.
#[derive(Debug, Default)]
pub struct Staging([Option<Buffer>; FRAMES_IN_FLIGHT]);

impl Staging {
    /// Frees the buffers (the GPU must be idle).
    pub fn destroy(&mut self, device: &Device) {
        for b in self.0.iter_mut().filter_map(Option::take) {
            device.destroy_buffer(b);
        }
    }
}

/// A frame to show: on the host, or still on the GPU (RGBA32F, `GENERAL`).
#[derive(Debug)]
pub enum Shown {
    Host(Image),
    Gpu(GpuImage),
}

impl Shown {
    /// Releases a GPU frame once the submissions so far (its presents)
    /// have completed.
    pub fn release(self, device: &Device) {
        if let Shown::Gpu(i) = self {
            device.release_image_after(i, device.last_submission());
        }
    }

    /// The frame on the host (a GPU frame is copied back: for saving it,
    /// never for presenting it).
    pub fn to_host(&self, device: &Device) -> Result<Image> {
        match self {
            Shown::Host(i) => Ok(i.clone()),
            Shown::Gpu(g) => {
                let [w, h, _] = g.desc.extent;
                let mut image = Image::new(w, h);
                image.pixels = device.download_rgba32f(g)?;
                Ok(image)
            }
        }
    }
}

/// What presenting a frame needs beside the frame.
pub struct Presenter<'a> {
    pub device: &'a Device,
    pub swapchain: &'a mut Swapchain,
    pub staging: &'a mut Staging,
    pub encoder: &'a mut PresentEncoder,
    /// The panel, drawn over the frame after `shot` is taken, and the
    /// screenshot with it (`shot-ui:`).
    pub panel: Option<(present::OverlayDraw<'a>, Option<&'a Path>)>,
}

/// Presents `shown` (composited over `background`) to a window of
/// `window` pixels; with `shot`, also writes the presented image there.
pub fn show(
    p: Presenter<'_>,
    window: (u32, u32),
    shown: &Shown,
    background: [f32; 3],
    shot: Option<&Path>,
) -> Result<Presented> {
    let Presenter {
        device,
        swapchain,
        staging,
        encoder,
        panel,
    } = p;
    let image = match shown {
        Shown::Host(image) => image,
        Shown::Gpu(gpu) => {
            return present_gpu(
                device,
                (swapchain, encoder, panel),
                window,
                gpu,
                background,
                shot,
            )
        }
    };
    let rgb = image.to_rgb8(background);
    let readback: RefCell<Option<Shot>> = RefCell::default();
    let read = |cmd, t: &present::Target| copy_shot(device, cmd, t, &readback);
    let ui_readback: RefCell<Option<Shot>> = RefCell::default();
    let read_ui = |cmd, t: &present::Target| copy_shot(device, cmd, t, &ui_readback);
    let ui_shot = panel.as_ref().and_then(|p| p.1);
    let overlay = panel.map(|(draw, shot)| (draw, shot.map(|_| &read_ui as present::ReadBack<'_>)));
    let presented = swapchain.frame_with_overlay(
        device,
        window,
        |cmd, t| {
            let size = u64::from(t.extent.width) * u64::from(t.extent.height) * 4;
            let slot = &mut staging.0[t.slot];
            if slot.as_ref().is_none_or(|b| b.desc.size != size) {
                // The slot's last frame has completed (`Swapchain::frame`
                // waited for it), but release after everything to be sure.
                if let Some(old) = slot.take() {
                    device.release_buffer_after(old, device.last_submission());
                }
                *slot = Some(device.create_buffer("swapchain texels", BufferDesc::staging(size))?);
            }
            let Some(bytes) = slot.as_mut().and_then(|b| b.allocation.mapped_slice_mut()) else {
                return Err(flexblock_engine::Error::Unsupported(
                    "the staging buffer is not mapped".into(),
                ));
            };
            fill_texels(bytes, (image.width, image.height), &rgb, t);
            if let Some(buf) = slot.as_ref() {
                present::copy_texels(device, cmd, buf, t);
            }
            Ok(())
        },
        shot.is_some().then_some(&read as present::ReadBack<'_>),
        overlay,
    )?;
    finish_shot(device, presented, readback.into_inner(), shot)?;
    finish_shot(device, presented, ui_readback.into_inner(), ui_shot)?;
    Ok(presented)
}

/// Presents a frame still on the GPU: encoded into the swapchain image on
/// the GPU (no readback of the frame; a screenshot reads the swapchain
/// image back, as on the host path).
fn present_gpu<'a>(
    device: &Device,
    (swapchain, encoder, panel): (
        &mut Swapchain,
        &mut PresentEncoder,
        Option<(present::OverlayDraw<'a>, Option<&'a Path>)>,
    ),
    window: (u32, u32),
    gpu: &GpuImage,
    background: [f32; 3],
    shot: Option<&Path>,
) -> Result<Presented> {
    let readback: RefCell<Option<Shot>> = RefCell::default();
    let read = |cmd, t: &present::Target| copy_shot(device, cmd, t, &readback);
    let ui_readback: RefCell<Option<Shot>> = RefCell::default();
    let read_ui = |cmd, t: &present::Target| copy_shot(device, cmd, t, &ui_readback);
    let ui_shot = panel.as_ref().and_then(|p| p.1);
    let overlay = panel.map(|(draw, shot)| (draw, shot.map(|_| &read_ui as present::ReadBack<'_>)));
    let presented = swapchain.frame_with_overlay(
        device,
        window,
        |cmd, t| encoder.record(device, cmd, gpu, t, background),
        shot.is_some().then_some(&read as present::ReadBack<'_>),
        overlay,
    )?;
    finish_shot(device, presented, readback.into_inner(), shot)?;
    finish_shot(device, presented, ui_readback.into_inner(), ui_shot)?;
    Ok(presented)
}

/// A screenshot's buffer, extent and texel order.
type Shot = (Buffer, u32, u32, TexelOrder);

/// Records a copy of the presented image into a new buffer for a
/// screenshot, kept in `into`.
fn copy_shot(
    device: &Device,
    cmd: flexblock_engine::ash::vk::CommandBuffer,
    t: &present::Target,
    into: &RefCell<Option<Shot>>,
) -> flexblock_engine::Result<()> {
    let size = u64::from(t.extent.width) * u64::from(t.extent.height) * 4;
    let buf = device.create_buffer("screenshot", BufferDesc::readback(size))?;
    present::read_texels(device, cmd, t, &buf);
    *into.borrow_mut() = Some((buf, t.extent.width, t.extent.height, t.order));
    Ok(())
}

/// Writes a screenshot copied back by a presented frame.
fn finish_shot(
    device: &Device,
    presented: Presented,
    readback: Option<Shot>,
    shot: Option<&Path>,
) -> Result<()> {
    let Some((buf, w, h, order)) = readback else {
        return Ok(());
    };
    let result = match (presented, shot) {
        (Presented::Shown(sub), Some(path)) => device
            .wait(sub, flexblock_engine::Wait::Readback)
            .map_err(anyhow::Error::from)
            .and_then(|()| write_shot(&buf, w, h, order, path)),
        _ => Ok(()),
    };
    device.release_buffer_after(buf, device.last_submission());
    result
}

/// Fills a swapchain staging buffer from `rgb` (an image of `src` pixels),
/// scaled by nearest pixel to the target's extent, in its texel order.
pub fn fill_texels(bytes: &mut [u8], src: (u32, u32), rgb: &[u8], t: &present::Target) {
    let (tw, th) = (t.extent.width as usize, t.extent.height as usize);
    let (sw, sh) = (src.0 as usize, src.1 as usize);
    for y in 0..th {
        let sy = (y * sh / th).min(sh - 1);
        for x in 0..tw {
            let sx = (x * sw / tw).min(sw - 1);
            let s = &rgb[(sy * sw + sx) * 3..][..3];
            let d = &mut bytes[(y * tw + x) * 4..][..4];
            match t.order {
                TexelOrder::Rgba => d.copy_from_slice(&[s[0], s[1], s[2], 255]),
                TexelOrder::Bgra => d.copy_from_slice(&[s[2], s[1], s[0], 255]),
            }
        }
    }
}

fn write_shot(buf: &Buffer, w: u32, h: u32, order: TexelOrder, path: &Path) -> Result<()> {
    let Some(bytes) = buf.allocation.mapped_slice() else {
        bail!("the screenshot buffer is not mapped");
    };
    let mut rgb = Vec::with_capacity((w * h * 3) as usize);
    for p in bytes[..(w * h * 4) as usize].chunks_exact(4) {
        match order {
            TexelOrder::Rgba => rgb.extend_from_slice(&p[..3]),
            TexelOrder::Bgra => rgb.extend_from_slice(&[p[2], p[1], p[0]]),
        }
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    image::save_buffer_with_format(
        path,
        &rgb,
        w,
        h,
        image::ColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .with_context(|| format!("writing {}", path.display()))?;
    eprintln!(
        "wrote {} ({w}x{h}, the swapchain image before present)",
        path.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexblock_engine::ash::vk;

    #[test]
    fn texels_scale_by_nearest_pixel_in_the_swapchain_order() {
        // A 2×1 image (red, blue) onto a 4×2 BGRA target.
        let rgb = [255, 0, 0, 0, 0, 255];
        let t = present::Target {
            image: vk::Image::null(),
            extent: vk::Extent2D {
                width: 4,
                height: 2,
            },
            order: TexelOrder::Bgra,
            slot: 0,
        };
        let mut out = vec![0u8; 4 * 2 * 4];
        fill_texels(&mut out, (2, 1), &rgb, &t);
        let px = |i: usize| &out[i * 4..i * 4 + 4];
        assert_eq!(px(0), [0, 0, 255, 255]);
        assert_eq!(px(1), [0, 0, 255, 255]);
        assert_eq!(px(2), [255, 0, 0, 255]);
        assert_eq!(px(7), [255, 0, 0, 255]);
        let t = present::Target {
            order: TexelOrder::Rgba,
            ..t
        };
        fill_texels(&mut out, (2, 1), &rgb, &t);
        assert_eq!(&out[..4], [255, 0, 0, 255]);
    }
}
