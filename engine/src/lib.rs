//! The GPU side of flexblock, on ash + gpu-allocator.
//!
//! A [`Device`] owns the instance (with the Khronos validation layer in
//! debug builds and tests), the chosen physical device, one compute queue,
//! the allocator and a timeline semaphore on which every [`Submission`] is
//! tracked; resources are `{ raw, desc, allocation }` structs released
//! explicitly or after a submission. A [`GpuVolume`] is a volume from
//! `partition` in a 3D texture; the [`RaycastPass`] renders it with the
//! math of `raytrace`'s reference integrator, timed by the [`Profiler`];
//! the [`Renderer`] turns one [`Frame`] into a `raytrace::Image`. That
//! single-texture path is the test oracle; volumes are rendered from
//! bricks by the [`BrickRenderer`] ([`bricks`]): a bounded device pool fed
//! from a `partition::BrickSource`, one ray-cast pass per batch of bricks
//! in visibility order, empty space skipped.
//! `ash` and `gpu_allocator` are re-exported so every crate uses the same
//! versions.

#![warn(clippy::too_many_lines)]

pub use ash;
pub use gpu_allocator;

pub mod bricks;
pub mod composite;
pub mod conv;
pub mod cost;
mod counters;
mod debug;
mod device;
mod encode;
mod error;
mod fault;
pub mod lane;
pub mod lod;
mod memory;
pub mod nodes;
pub mod overlay;
mod pipeline;
pub mod present;
mod profiler;
mod queues;
mod raycast;
mod renderer;
pub mod sync;
pub mod trace;
pub mod view_cost;
mod volume;

pub use bricks::{
    BrickOptions, BrickPool, BrickRenderer, ColourOpacity, FrameStats, Gradient, PendingFrame,
};
pub use composite::{CompositeMethod, CompositeStats, Compositor, Layer};
pub use counters::{HostCounters, Wait};
pub use debug::MessageCounts;
pub use device::{Device, DeviceInfo, DeviceOptions, Submission, SubmitSync, Validation};
pub use encode::PresentEncoder;
pub use error::{Error, Result};
pub use lane::{UploadLane, UploadSubmission};
pub use lod::{LodNodeStats, LodNodes, LodOptions, LodRenderer, LodStats};
pub use memory::{Buffer, BufferDesc, GpuImage, ImageDesc};
pub use nodes::{NodeFrameStats, NodeRenderer, NodeStats, OwnImages, RunImage, RunStats};
pub use pipeline::ComputePipeline;
pub use profiler::{PassTime, Profiler};
pub use queues::UploadQueue;
pub use raycast::{RaycastFrame, RaycastPass};
pub use renderer::{Frame, Rendered, Renderer};
pub use volume::GpuVolume;
