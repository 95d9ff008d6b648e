//! The viewer's panel on the GPU: egui's triangles drawn over the volume in
//! the swapchain image (dynamic rendering; the image is loaded, the panel
//! blended on top), with egui's textures kept in step. It records into
//! the present submission ([`crate::present::Swapchain::frame_with_overlay`]);
//! the frame submits. The volume is written before the panel, so a
//! screenshot taken between the two has no panel.

use crate::device::Device;
use crate::error::{Error, Result};
use ash::vk;
use egui_ash_renderer::allocator::DefaultAllocator;
use egui_ash_renderer::{DynamicRendering, Options, RenderMode, Renderer};

/// egui's renderer and the command pool its texture uploads use.
pub struct Overlay {
    renderer: Renderer<DefaultAllocator>,
    pool: vk::CommandPool,
}

impl std::fmt::Debug for Overlay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Overlay").finish_non_exhaustive()
    }
}

fn renderer_error(e: egui_ash_renderer::RendererError) -> Error {
    Error::Unsupported(format!("panel renderer: {e}"))
}

impl Overlay {
    /// A panel renderer for swapchain images of `format` (sRGB formats get
    /// linear output, others sRGB-encoded, as egui expects).
    pub fn new(device: &Device, format: vk::Format) -> Result<Self> {
        if !device.info().dynamic_rendering {
            return Err(Error::Unsupported(format!(
                "{} has no dynamic rendering (Vulkan 1.3): the panel cannot be drawn",
                device.info().name
            )));
        }
        let pool = crate::device::create_command_pool(&device.raw, device.queue_family())?;
        let srgb = matches!(
            format,
            vk::Format::B8G8R8A8_SRGB | vk::Format::R8G8B8A8_SRGB
        );
        let renderer = Renderer::with_default_allocator(
            &device.instance,
            device.physical,
            device.raw.clone(),
            RenderMode::DynamicRendering(DynamicRendering {
                color_attachment_format: format,
                depth_attachment_format: None,
                stencil_attachment_format: None,
            }),
            Options {
                in_flight_frames: crate::present::FRAMES_IN_FLIGHT,
                srgb_framebuffer: srgb,
                ..Options::default()
            },
        );
        match renderer {
            Ok(renderer) => Ok(Self { renderer, pool }),
            Err(e) => {
                // SAFETY: the pool is new and unused.
                unsafe { device.raw.destroy_command_pool(pool, None) };
                Err(renderer_error(e))
            }
        }
    }

    /// Applies egui's texture changes (before the frame that draws with
    /// them): each upload is its own submission, waited for.
    pub fn set_textures(&mut self, device: &Device, delta: &egui::TexturesDelta) -> Result<()> {
        if delta.set.is_empty() {
            return Ok(());
        }
        let _queue = device.queue_lock();
        for (id, changes) in &delta.set {
            for change in changes {
                self.renderer
                    .set_texture(device.queue, self.pool, *id, change)
                    .map_err(renderer_error)?;
            }
        }
        Ok(())
    }

    /// Frees the textures egui is done with (after the frames that drew
    /// with them: waits for the device).
    pub fn free_textures(&mut self, device: &Device, ids: &[egui::TextureId]) -> Result<()> {
        if ids.is_empty() {
            return Ok(());
        }
        device.wait_idle()?;
        for &id in ids {
            self.renderer.free_texture(id).map_err(renderer_error)?;
        }
        Ok(())
    }

    /// Records the panel's `primitives` over `view` (in
    /// `COLOR_ATTACHMENT_OPTIMAL`, its contents kept) of `extent` pixels.
    pub fn record(
        &mut self,
        device: &Device,
        cmd: vk::CommandBuffer,
        (view, extent): (vk::ImageView, vk::Extent2D),
        pixels_per_point: f32,
        primitives: &[egui::ClippedPrimitive],
    ) -> Result<()> {
        let attachment = [vk::RenderingAttachmentInfo::default()
            .image_view(view)
            .image_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
            .load_op(vk::AttachmentLoadOp::LOAD)
            .store_op(vk::AttachmentStoreOp::STORE)];
        let info = vk::RenderingInfo::default()
            .render_area(vk::Rect2D {
                offset: vk::Offset2D::default(),
                extent,
            })
            .layer_count(1)
            .color_attachments(&attachment);
        let rendering = ash::khr::dynamic_rendering::Device::new(&device.instance, &device.raw);
        // SAFETY: recording; the view's image is in the attachment layout.
        unsafe { rendering.cmd_begin_rendering(cmd, &info) };
        let drawn = self
            .renderer
            .cmd_draw(cmd, extent, pixels_per_point, primitives)
            .map_err(renderer_error);
        // SAFETY: inside the rendering begun above.
        unsafe { rendering.cmd_end_rendering(cmd) };
        drawn
    }

    /// Destroys the renderer (the device is idle).
    pub fn destroy(self, device: &Device) {
        drop(self.renderer);
        // SAFETY: the device is idle; the pool's buffers are done.
        unsafe { device.raw.destroy_command_pool(self.pool, None) };
    }
}
