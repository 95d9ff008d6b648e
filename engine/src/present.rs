//! Surface and swapchain for the viewer: the one place that acquires and
//! presents. A frame in flight owns an acquire semaphore and the timeline
//! value of the last submission that waited on it (reused only after that
//! completed); each swapchain image owns the semaphore its present waits
//! on (re-signalled only after the image is acquired again, so no
//! semaphore is reused while a present may still wait on it).
//!
//! What is drawn is copied, not rendered, into the image: lavapipe cannot
//! store to `B8G8R8A8_SRGB`, so the caller fills a buffer with
//! sRGB-encoded 8-bit texels in the target's [`TexelOrder`] and the copy
//! leaves the bytes as they are (for a `_SRGB` format the presentation
//! engine reads them as sRGB-encoded, which they are; for `_UNORM` it shows
//! them as is). A zero-sized (minimised) window has no swapchain: frames
//! are skipped until it has an area again.

use crate::device::{Device, Submission, SubmitSync};
use crate::error::{Error, Result, VkContext};
use crate::memory::{color_layers, color_range, Buffer};
use crate::Wait;
use ash::vk;

/// Frames the host may record ahead of the GPU.
pub const FRAMES_IN_FLIGHT: usize = 2;

/// Byte order of the 8-bit texels a swapchain image holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TexelOrder {
    Bgra,
    Rgba,
}

/// The surface format to use among those offered: 8-bit BGRA or RGBA,
/// sRGB or UNORM (the copy keeps the bytes; see the module note), with the
/// sRGB non-linear colour space. `None` when none is offered.
pub fn choose_format(
    formats: &[vk::SurfaceFormatKHR],
) -> Option<(vk::SurfaceFormatKHR, TexelOrder)> {
    let order = |f: vk::Format| match f {
        vk::Format::B8G8R8A8_UNORM | vk::Format::B8G8R8A8_SRGB => Some(TexelOrder::Bgra),
        vk::Format::R8G8B8A8_UNORM | vk::Format::R8G8B8A8_SRGB => Some(TexelOrder::Rgba),
        _ => None,
    };
    formats
        .iter()
        .filter(|f| f.color_space == vk::ColorSpaceKHR::SRGB_NONLINEAR)
        .find_map(|f| order(f.format).map(|o| (*f, o)))
}

/// The swapchain extent for a window of `window` pixels under `caps`: the
/// surface's current extent when it fixes one, else the window size
/// clamped to the supported range. `None` for a zero-sized (minimised)
/// window or surface: there is nothing to present to.
pub fn choose_extent(
    caps: &vk::SurfaceCapabilitiesKHR,
    window: (u32, u32),
) -> Option<vk::Extent2D> {
    let e = if caps.current_extent.width != u32::MAX {
        caps.current_extent
    } else {
        vk::Extent2D {
            width: window
                .0
                .clamp(caps.min_image_extent.width, caps.max_image_extent.width),
            height: window
                .1
                .clamp(caps.min_image_extent.height, caps.max_image_extent.height),
        }
    };
    (e.width > 0 && e.height > 0 && window.0 > 0 && window.1 > 0).then_some(e)
}

/// What became of a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Presented {
    /// Presented (the swapchain may be recreated before the next frame).
    Shown(Submission),
    /// Nothing to present to (zero-sized window), or the swapchain was out
    /// of date and has been recreated: draw again.
    Skipped,
}

/// One frame's target: the swapchain image, in `TRANSFER_DST_OPTIMAL`
/// while `record` runs.
#[derive(Clone, Copy, Debug)]
pub struct Target {
    pub image: vk::Image,
    pub extent: vk::Extent2D,
    pub order: TexelOrder,
    /// Which frame in flight this is (index per-frame resources with it).
    pub slot: usize,
}

/// Records reads of a filled swapchain image (see [`Swapchain::frame`]).
pub type ReadBack<'a> = &'a dyn Fn(vk::CommandBuffer, &Target) -> Result<()>;

/// Records drawing over a filled swapchain image through its view (see
/// [`Swapchain::frame_with_overlay`]).
pub type OverlayDraw<'a> =
    &'a mut dyn FnMut(vk::CommandBuffer, vk::ImageView, vk::Extent2D) -> Result<()>;

#[derive(Debug)]
struct Slot {
    acquired: vk::Semaphore,
    last: Submission,
}

/// A swapchain on the device's window surface.
pub struct Swapchain {
    loader: ash::khr::swapchain::Device,
    raw: vk::SwapchainKHR,
    images: Vec<vk::Image>,
    /// Per image, a colour-attachment view (the panel draws through it);
    /// empty when the surface cannot render into its images.
    views: Vec<vk::ImageView>,
    format: vk::SurfaceFormatKHR,
    order: TexelOrder,
    extent: vk::Extent2D,
    /// Per image: signalled by the frame's submission, waited on by present.
    rendered: Vec<vk::Semaphore>,
    slots: Vec<Slot>,
    next: usize,
    stale: bool,
}

impl std::fmt::Debug for Swapchain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Swapchain")
            .field("images", &self.images.len())
            .field("format", &self.format)
            .field("extent", &self.extent)
            .finish_non_exhaustive()
    }
}

impl Swapchain {
    /// A swapchain for the device's window, sized for a window of `window`
    /// pixels once it has an area (see [`Swapchain::frame`]).
    pub fn new(device: &Device) -> Result<Self> {
        if device.surface().is_none() {
            return Err(Error::Unsupported(
                "the device has no window surface (use Device::for_window)".into(),
            ));
        }
        let loader = ash::khr::swapchain::Device::new(&device.instance, &device.raw);
        let mut slots = Vec::with_capacity(FRAMES_IN_FLIGHT);
        for _ in 0..FRAMES_IN_FLIGHT {
            slots.push(Slot {
                acquired: semaphore(device)?,
                last: Submission(0),
            });
        }
        Ok(Self {
            loader,
            raw: vk::SwapchainKHR::null(),
            images: Vec::new(),
            views: Vec::new(),
            format: vk::SurfaceFormatKHR::default(),
            order: TexelOrder::Bgra,
            extent: vk::Extent2D::default(),
            rendered: Vec::new(),
            slots,
            next: 0,
            stale: true,
        })
    }

    /// The current image size (zero before the first frame).
    pub fn extent(&self) -> vk::Extent2D {
        self.extent
    }

    /// The surface format in use.
    pub fn format(&self) -> vk::SurfaceFormatKHR {
        self.format
    }

    /// Marks the swapchain for recreation before the next frame (the
    /// window was resized).
    pub fn invalidate(&mut self) {
        self.stale = true;
    }

    /// (Re)creates the swapchain for `window`; false when the window has
    /// no area (nothing is created).
    fn recreate(&mut self, device: &Device, window: (u32, u32)) -> Result<bool> {
        let Some(s) = device.surface() else {
            return Err(Error::Unsupported("no window surface".into()));
        };
        // SAFETY: plain queries on the device's own surface.
        let caps = unsafe {
            s.loader
                .get_physical_device_surface_capabilities(device.physical, s.raw)
        }
        .vk("vkGetPhysicalDeviceSurfaceCapabilitiesKHR")?;
        let Some(extent) = choose_extent(&caps, window) else {
            return Ok(false);
        };
        let formats = unsafe {
            s.loader
                .get_physical_device_surface_formats(device.physical, s.raw)
        }
        .vk("vkGetPhysicalDeviceSurfaceFormatsKHR")?;
        let (format, order) = choose_format(&formats).ok_or_else(|| {
            Error::Unsupported(format!(
                "the surface offers no 8-bit BGRA/RGBA sRGB format (offered: {:?})",
                formats.iter().map(|f| f.format).collect::<Vec<_>>()
            ))
        })?;
        let mut usage = vk::ImageUsageFlags::TRANSFER_DST | vk::ImageUsageFlags::TRANSFER_SRC;
        if !caps.supported_usage_flags.contains(usage) {
            return Err(Error::Unsupported(format!(
                "swapchain images cannot be copied to and from here (usage {:?})",
                caps.supported_usage_flags
            )));
        }
        let attach = device.info().dynamic_rendering
            && caps
                .supported_usage_flags
                .contains(vk::ImageUsageFlags::COLOR_ATTACHMENT);
        if attach {
            usage |= vk::ImageUsageFlags::COLOR_ATTACHMENT;
        }
        let mut count = caps.min_image_count + 1;
        if caps.max_image_count > 0 {
            count = count.min(caps.max_image_count);
        }
        // The old swapchain's images may still be in use by a present.
        device.wait_idle()?;
        let old = self.raw;
        let info = vk::SwapchainCreateInfoKHR::default()
            .surface(s.raw)
            .min_image_count(count)
            .image_format(format.format)
            .image_color_space(format.color_space)
            .image_extent(extent)
            .image_array_layers(1)
            .image_usage(usage)
            .image_sharing_mode(vk::SharingMode::EXCLUSIVE)
            .pre_transform(caps.current_transform)
            .composite_alpha(vk::CompositeAlphaFlagsKHR::OPAQUE)
            .present_mode(vk::PresentModeKHR::FIFO)
            .clipped(true)
            .old_swapchain(old);
        // SAFETY: valid create info for the device's surface.
        let raw =
            unsafe { self.loader.create_swapchain(&info, None) }.vk("vkCreateSwapchainKHR")?;
        if old != vk::SwapchainKHR::null() {
            // SAFETY: the device is idle; nothing uses the old swapchain.
            unsafe { self.loader.destroy_swapchain(old, None) };
        }
        self.raw = raw;
        self.images =
            unsafe { self.loader.get_swapchain_images(raw) }.vk("vkGetSwapchainImagesKHR")?;
        for (i, &img) in self.images.iter().enumerate() {
            device.set_name(img, &format!("swapchain image {i}"));
        }
        for v in self.views.drain(..) {
            // SAFETY: the device is idle; no frame uses the old views.
            unsafe { device.raw.destroy_image_view(v, None) };
        }
        if attach {
            for &img in &self.images {
                let info = vk::ImageViewCreateInfo::default()
                    .image(img)
                    .view_type(vk::ImageViewType::TYPE_2D)
                    .format(format.format)
                    .subresource_range(color_range());
                // SAFETY: a live swapchain image of this format.
                let v =
                    unsafe { device.raw.create_image_view(&info, None) }.vk("vkCreateImageView")?;
                self.views.push(v);
            }
        }
        for sem in self.rendered.drain(..) {
            // SAFETY: the device is idle; no present waits on it.
            unsafe { device.raw.destroy_semaphore(sem, None) };
        }
        for _ in 0..self.images.len() {
            self.rendered.push(semaphore(device)?);
        }
        self.format = format;
        self.order = order;
        self.extent = extent;
        self.stale = false;
        log::debug!(
            "swapchain: {}x{} {:?}, {} images",
            extent.width,
            extent.height,
            format.format,
            self.images.len()
        );
        Ok(true)
    }

    /// Draws and presents one frame to a window of `window` pixels:
    /// acquires an image, submits `record` (which fills the image, in
    /// `TRANSFER_DST_OPTIMAL`, by transfer commands; `after_copy`, when
    /// given, records reads of the filled image in `TRANSFER_SRC_OPTIMAL`,
    /// e.g. a screenshot copy), and presents it.
    pub fn frame(
        &mut self,
        device: &Device,
        window: (u32, u32),
        record: impl FnOnce(vk::CommandBuffer, &Target) -> Result<()>,
        after_copy: Option<ReadBack<'_>>,
    ) -> Result<Presented> {
        self.frame_with_overlay(device, window, record, after_copy, None)
    }

    /// Makes the swapchain for a window of `window` pixels now if it is
    /// missing, stale or of another size; false when the window has no
    /// area (as [`Swapchain::frame`] would find).
    pub fn ensure(&mut self, device: &Device, window: (u32, u32)) -> Result<bool> {
        let size_changed = (self.extent.width, self.extent.height) != window;
        if self.stale || size_changed || self.raw == vk::SwapchainKHR::null() {
            return self.recreate(device, window);
        }
        Ok(true)
    }

    /// True when the images can be drawn into (the panel's overlay).
    pub fn renders(&self) -> bool {
        !self.views.is_empty()
    }

    /// [`Swapchain::frame`], then `overlay` draws over the filled image
    /// (in `COLOR_ATTACHMENT_OPTIMAL`, through its view) after
    /// `after_copy`'s reads, and `overlay`'s own reads see the result (in
    /// `TRANSFER_SRC_OPTIMAL`): a screenshot without the panel, then one
    /// with it.
    pub fn frame_with_overlay(
        &mut self,
        device: &Device,
        window: (u32, u32),
        record: impl FnOnce(vk::CommandBuffer, &Target) -> Result<()>,
        after_copy: Option<ReadBack<'_>>,
        overlay: Option<(OverlayDraw<'_>, Option<ReadBack<'_>>)>,
    ) -> Result<Presented> {
        let size_changed = (self.extent.width, self.extent.height) != window;
        if (self.stale || size_changed || self.raw == vk::SwapchainKHR::null())
            && !self.recreate(device, window)?
        {
            return Ok(Presented::Skipped);
        }
        let slot_index = self.next;
        let slot = &self.slots[slot_index];
        // The acquire semaphore is free once the frame that waited on it is.
        device.wait(slot.last, Wait::Present)?;
        // SAFETY: live swapchain; the semaphore is unsignalled and unwaited.
        let acquired = unsafe {
            self.loader
                .acquire_next_image(self.raw, u64::MAX, slot.acquired, vk::Fence::null())
        };
        let index = match acquired {
            Ok((i, suboptimal)) => {
                self.stale |= suboptimal;
                i
            }
            Err(vk::Result::ERROR_OUT_OF_DATE_KHR) => {
                self.stale = true;
                return Ok(Presented::Skipped);
            }
            Err(e) => {
                return Err(Error::Vk {
                    call: "vkAcquireNextImageKHR",
                    result: e,
                })
            }
        };
        let target = Target {
            image: self.images[index as usize],
            extent: self.extent,
            order: self.order,
            slot: slot_index,
        };
        let rendered = self.rendered[index as usize];
        let views = &self.views;
        let sub = after_acquire(device, "present frame", slot.acquired, rendered, |cmd| {
            // After the acquire (its wait is at the transfer stage), before
            // the copies; the old contents are discarded.
            barrier(
                device,
                cmd,
                target.image,
                (
                    vk::ImageLayout::UNDEFINED,
                    vk::PipelineStageFlags::TRANSFER,
                    vk::AccessFlags::empty(),
                ),
                (
                    vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                    vk::PipelineStageFlags::TRANSFER,
                    vk::AccessFlags::TRANSFER_WRITE,
                ),
            );
            record(cmd, &target)?;
            let mut layout = (
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                vk::PipelineStageFlags::TRANSFER,
                vk::AccessFlags::TRANSFER_WRITE,
            );
            if let Some(read) = after_copy {
                let src = (
                    vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                    vk::PipelineStageFlags::TRANSFER,
                    vk::AccessFlags::TRANSFER_READ,
                );
                barrier(device, cmd, target.image, layout, src);
                read(cmd, &target)?;
                layout = (src.0, src.1, vk::AccessFlags::empty());
            }
            if let Some(overlay) = overlay {
                layout = record_overlay(
                    device,
                    cmd,
                    &target,
                    views.get(index as usize),
                    layout,
                    overlay,
                )?;
            }
            // Presentation is ordered by the semaphore; the layout change
            // happens before it is signalled.
            barrier(
                device,
                cmd,
                target.image,
                layout,
                (
                    vk::ImageLayout::PRESENT_SRC_KHR,
                    vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                    vk::AccessFlags::empty(),
                ),
            );
            Ok(())
        });
        let sub = match sub {
            Ok(sub) => sub,
            Err(e) => {
                // Nothing was submitted: the acquire semaphore is still
                // signalled and the image still ours. Hand both back (a
                // submission that waits on the semaphore and moves the
                // image to PRESENT_SRC, then a present), so the slot can
                // acquire again; the error is the record's.
                self.give_back(device, slot_index, index, rendered);
                return Err(e);
            }
        };
        self.slots[slot_index].last = sub;
        self.next = (self.next + 1) % self.slots.len();
        self.present(device, index, rendered)?;
        Ok(Presented::Shown(sub))
    }

    /// Presents image `index` once `rendered` is signalled; an out-of-date
    /// or suboptimal swapchain is marked for recreation.
    fn present(&mut self, device: &Device, index: u32, rendered: vk::Semaphore) -> Result<()> {
        let (swapchains, indices, waits) = ([self.raw], [index], [rendered]);
        let info = vk::PresentInfoKHR::default()
            .wait_semaphores(&waits)
            .swapchains(&swapchains)
            .image_indices(&indices);
        match device.queue_present(&self.loader, &info) {
            Ok(suboptimal) => self.stale |= suboptimal,
            Err(vk::Result::ERROR_OUT_OF_DATE_KHR) => self.stale = true,
            Err(e) => {
                return Err(Error::Vk {
                    call: "vkQueuePresentKHR",
                    result: e,
                })
            }
        }
        Ok(())
    }

    /// After a frame whose recording failed: consumes slot `slot`'s
    /// acquire semaphore and presents image `index` unchanged, so neither
    /// stays pending. Best effort: if this fails too the swapchain is
    /// marked stale and recreated on the next frame.
    fn give_back(&mut self, device: &Device, slot: usize, index: u32, rendered: vk::Semaphore) {
        let image = self.images[index as usize];
        let acquired = self.slots[slot].acquired;
        let sub = after_acquire(
            device,
            "present frame (record failed)",
            acquired,
            rendered,
            |cmd| {
                barrier(
                    device,
                    cmd,
                    image,
                    (
                        vk::ImageLayout::UNDEFINED,
                        vk::PipelineStageFlags::TRANSFER,
                        vk::AccessFlags::empty(),
                    ),
                    (
                        vk::ImageLayout::PRESENT_SRC_KHR,
                        vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                        vk::AccessFlags::empty(),
                    ),
                );
                Ok(())
            },
        );
        let Ok(sub) = sub else {
            self.stale = true;
            return;
        };
        self.slots[slot].last = sub;
        self.next = (self.next + 1) % self.slots.len();
        if self.present(device, index, rendered).is_err() {
            self.stale = true;
        }
    }

    /// Destroys the swapchain and its semaphores once the GPU is idle.
    pub fn destroy(self, device: &Device) -> Result<()> {
        device.wait_idle()?;
        // SAFETY: the device is idle; nothing uses these any more.
        unsafe {
            for s in self
                .rendered
                .iter()
                .chain(self.slots.iter().map(|s| &s.acquired))
            {
                device.raw.destroy_semaphore(*s, None);
            }
            for v in &self.views {
                device.raw.destroy_image_view(*v, None);
            }
            if self.raw != vk::SwapchainKHR::null() {
                self.loader.destroy_swapchain(self.raw, None);
            }
        }
        Ok(())
    }
}

/// An image's layout, the stage and the access that last touched it.
type Layout = (vk::ImageLayout, vk::PipelineStageFlags, vk::AccessFlags);

/// Records the overlay's drawing over the filled `target` (through `view`)
/// and its reads of the result; returns the image's layout after them.
fn record_overlay(
    device: &Device,
    cmd: vk::CommandBuffer,
    target: &Target,
    view: Option<&vk::ImageView>,
    mut layout: Layout,
    (draw, read): (OverlayDraw<'_>, Option<ReadBack<'_>>),
) -> Result<Layout> {
    let Some(&view) = view else {
        return Err(Error::Unsupported(
            "the swapchain's images cannot be drawn into".into(),
        ));
    };
    let attachment = (
        vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL,
        vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT,
        vk::AccessFlags::COLOR_ATTACHMENT_READ | vk::AccessFlags::COLOR_ATTACHMENT_WRITE,
    );
    barrier(device, cmd, target.image, layout, attachment);
    draw(cmd, view, target.extent)?;
    layout = (
        attachment.0,
        attachment.1,
        vk::AccessFlags::COLOR_ATTACHMENT_WRITE,
    );
    if let Some(read) = read {
        let src = (
            vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
            vk::PipelineStageFlags::TRANSFER,
            vk::AccessFlags::TRANSFER_READ,
        );
        barrier(device, cmd, target.image, layout, src);
        read(cmd, target)?;
        layout = (src.0, src.1, vk::AccessFlags::empty());
    }
    Ok(layout)
}

/// Records a copy of `bytes` of 8-bit texels (tightly packed rows of
/// `target.extent.width`) into the target image.
pub fn copy_texels(device: &Device, cmd: vk::CommandBuffer, from: &Buffer, target: &Target) {
    let region = whole_image(target);
    // SAFETY: `from` holds width·height·4 bytes; the image is in
    // TRANSFER_DST_OPTIMAL (see `Swapchain::frame`).
    unsafe {
        device.raw.cmd_copy_buffer_to_image(
            cmd,
            from.raw,
            target.image,
            vk::ImageLayout::TRANSFER_DST_OPTIMAL,
            &[region],
        )
    };
}

/// Records a copy of the target image (in `TRANSFER_SRC_OPTIMAL`) into
/// `to`, tightly packed 8-bit texels in the target's order.
pub fn read_texels(device: &Device, cmd: vk::CommandBuffer, target: &Target, to: &Buffer) {
    let region = whole_image(target);
    device
        .count_image_readback(u64::from(target.extent.width) * u64::from(target.extent.height) * 4);
    // SAFETY: `to` holds width·height·4 bytes.
    unsafe {
        device.raw.cmd_copy_image_to_buffer(
            cmd,
            target.image,
            vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
            to.raw,
            &[region],
        )
    };
}

/// A copy of the whole target image to or from tightly packed texels.
fn whole_image(target: &Target) -> vk::BufferImageCopy {
    vk::BufferImageCopy::default()
        .image_subresource(color_layers())
        .image_extent(vk::Extent3D {
            width: target.extent.width,
            height: target.extent.height,
            depth: 1,
        })
}

type State = (vk::ImageLayout, vk::PipelineStageFlags, vk::AccessFlags);

/// Submits `record` waiting for the swapchain image's acquire semaphore
/// (at the transfer stage, where its first use is) and signalling
/// `rendered`, which the present waits for.
fn after_acquire(
    device: &Device,
    name: &str,
    acquired: vk::Semaphore,
    rendered: vk::Semaphore,
    record: impl FnOnce(vk::CommandBuffer) -> Result<()>,
) -> Result<Submission> {
    let waits = [(acquired, vk::PipelineStageFlags::TRANSFER)];
    let signals = [rendered];
    let sync = SubmitSync {
        wait: &waits,
        signal: &signals,
        ..Default::default()
    };
    device.submit_synced(name, sync, record)
}

fn barrier(device: &Device, cmd: vk::CommandBuffer, image: vk::Image, from: State, to: State) {
    let b = vk::ImageMemoryBarrier::default()
        .old_layout(from.0)
        .new_layout(to.0)
        .src_access_mask(from.2)
        .dst_access_mask(to.2)
        .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
        .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
        .image(image)
        .subresource_range(color_range());
    // SAFETY: recording into a command buffer in the recording state.
    unsafe {
        device.raw.cmd_pipeline_barrier(
            cmd,
            from.1,
            to.1,
            vk::DependencyFlags::empty(),
            &[],
            &[],
            &[b],
        )
    };
}

fn semaphore(device: &Device) -> Result<vk::Semaphore> {
    // SAFETY: plain create on a live device.
    unsafe {
        device
            .raw
            .create_semaphore(&vk::SemaphoreCreateInfo::default(), None)
    }
    .vk("vkCreateSemaphore")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn caps(current: (u32, u32), min: (u32, u32), max: (u32, u32)) -> vk::SurfaceCapabilitiesKHR {
        vk::SurfaceCapabilitiesKHR {
            current_extent: vk::Extent2D {
                width: current.0,
                height: current.1,
            },
            min_image_extent: vk::Extent2D {
                width: min.0,
                height: min.1,
            },
            max_image_extent: vk::Extent2D {
                width: max.0,
                height: max.1,
            },
            ..Default::default()
        }
    }

    #[test]
    fn minimised_windows_get_no_swapchain() {
        // X11 reports the window's extent; a minimised window reports 0×0.
        assert_eq!(choose_extent(&caps((0, 0), (0, 0), (0, 0)), (0, 0)), None);
        assert_eq!(
            choose_extent(&caps((640, 0), (1, 1), (4096, 4096)), (640, 0)),
            None
        );
        // Wayland-like surfaces leave the extent to the window: a zero-sized
        // window still has none, even though the minimum would be 1.
        let free = caps((u32::MAX, u32::MAX), (1, 1), (4096, 4096));
        assert_eq!(choose_extent(&free, (0, 480)), None);
        assert_eq!(
            choose_extent(&free, (640, 480)),
            Some(vk::Extent2D {
                width: 640,
                height: 480
            })
        );
        assert_eq!(
            choose_extent(&free, (9000, 480)).map(|e| e.width),
            Some(4096)
        );
        let fixed = caps((800, 600), (1, 1), (4096, 4096));
        assert_eq!(
            choose_extent(&fixed, (640, 480)),
            Some(vk::Extent2D {
                width: 800,
                height: 600
            })
        );
    }

    #[test]
    fn formats_prefer_8_bit_srgb_encoded_bgra_or_rgba() {
        let f = |format, color_space| vk::SurfaceFormatKHR {
            format,
            color_space,
        };
        let srgb = vk::ColorSpaceKHR::SRGB_NONLINEAR;
        let offered = [
            f(vk::Format::A2B10G10R10_UNORM_PACK32, srgb),
            f(
                vk::Format::B8G8R8A8_SRGB,
                vk::ColorSpaceKHR::EXTENDED_SRGB_LINEAR_EXT,
            ),
            f(vk::Format::R8G8B8A8_SRGB, srgb),
            f(vk::Format::B8G8R8A8_UNORM, srgb),
        ];
        let (chosen, order) = choose_format(&offered).expect("a format");
        assert_eq!(chosen.format, vk::Format::R8G8B8A8_SRGB);
        assert_eq!(order, TexelOrder::Rgba);
        assert_eq!(
            choose_format(&offered[3..]).map(|c| c.1),
            Some(TexelOrder::Bgra)
        );
        assert!(choose_format(&offered[..2]).is_none());
    }
}
