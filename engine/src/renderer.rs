//! One frame, start to finish: the front ends (batch EXR, benchmarks, and
//! later the viewer) call [`Renderer::render`] and get an [`Image`] with its
//! metadata filled in.

use crate::device::Device;
use crate::error::Result;
use crate::raycast::RaycastPass;
use crate::volume::GpuVolume;
use flexblock_raytrace::{Camera, Filter, Image, RaycastSettings, TransferFunction};
use std::time::Instant;

/// What to render in one frame.
#[derive(Clone, Debug)]
pub struct Frame<'a> {
    pub camera: Camera,
    pub tf: &'a TransferFunction,
    pub settings: RaycastSettings,
    pub width: u32,
    pub height: u32,
}

/// A rendered frame and its measurements.
#[derive(Debug)]
pub struct Rendered {
    pub image: Image,
    pub gpu_ms: Option<f64>,
    /// Host time from recording to readback.
    pub wall_ms: f64,
    pub samples: u64,
}

/// Drives the passes of a frame. Frames are synchronous: `render` returns
/// once the image is read back.
#[derive(Debug)]
pub struct Renderer {
    raycast: RaycastPass,
}

impl Renderer {
    /// A renderer on `device`.
    pub fn new(device: &Device) -> Result<Self> {
        Ok(Self {
            raycast: RaycastPass::new(device)?,
        })
    }

    /// Renders `frame` of `volume`.
    pub fn render(
        &mut self,
        device: &Device,
        volume: &GpuVolume,
        frame: &Frame<'_>,
    ) -> Result<Rendered> {
        let start = Instant::now();
        let out = self.raycast.render(
            device,
            volume,
            &frame.camera,
            frame.tf,
            &frame.settings,
            frame.width,
            frame.height,
        )?;
        let wall_ms = start.elapsed().as_secs_f64() * 1e3;
        let mut image = Image {
            width: out.width,
            height: out.height,
            pixels: out.pixels,
            metadata: Default::default(),
        };
        fill_metadata(
            &mut image.metadata,
            device,
            frame,
            out.samples,
            wall_ms,
            out.gpu_ms,
        );
        Ok(Rendered {
            image,
            gpu_ms: out.gpu_ms,
            wall_ms,
            samples: out.samples,
        })
    }

    /// Destroys the renderer's GPU resources.
    pub fn destroy(self, device: &Device) -> Result<()> {
        self.raycast.destroy(device)
    }
}

/// The metadata every rendered frame carries (camera, step, TF, effects,
/// samples, device, times).
pub(crate) fn fill_metadata(
    m: &mut flexblock_raytrace::ImageMetadata,
    device: &Device,
    frame: &Frame<'_>,
    samples: u64,
    wall_ms: f64,
    gpu_ms: Option<f64>,
) {
    let s = &frame.settings;
    m.set("camera", frame.camera.describe())
        .set("step", s.step)
        .set("step_ref", s.step_ref)
        .set("ert_threshold", s.ert_threshold)
        .set(
            "filter",
            match s.filter {
                Filter::Exact => "exact",
                Filter::Hardware => "hardware",
            },
        )
        .set("transfer_function", &frame.tf.name)
        .set("effects", s.effects().join(","))
        .set("samples", samples)
        .set("device", &device.info().name)
        .set("wall_ms", format!("{wall_ms:.3}"));
    if let Some(ms) = gpu_ms {
        m.set("gpu_ms", format!("{ms:.3}"));
    }
    if !s.clip.is_none() {
        m.set("clip", s.clip.describe());
    }
}
