//! Rays on the CPU, with no GPU.
//!
//! This crate owns what the CPU tracer and the GPU passes share: the
//! [`Camera`] that turns pixels into rays, the [`TransferFunction`] that turns
//! data values into colour and opacity, the volume's world placement
//! ([`VolumeGeometry`]), the [`RaycastSettings`] of a frame, and the [`Image`]
//! type with its EXR (with metadata) and PNG writers. Its reference volume
//! integrator ([`integrator::Reference`]) implements docs/algorithms.md §9 in plain
//! Rust (rayon over rows) and is the oracle the GPU ray-cast pass is tested
//! against. [`celltree`] and [`schedule`] hold the cell-tree, its peeling
//! and the fetch schedulers of §10, [`bounds`] and [`residency`] the lower
//! bounds and residency replays of §14; [`scene`] parses scene files, [`world`]
//! builds them, and [`tracer`] traces them with per-cell ray queues;
//! [`test_scenes`] are the scenes both tracers' tests trace.

pub mod bounds;
pub mod bricked;
mod camera;
pub mod cells;
pub mod celltree;
pub mod celltree_ranks;
mod clip;
mod error;
mod geometry;
mod image;
pub mod integrator;
pub mod paraview;
pub mod residency;
pub mod scene;
pub mod schedule;
pub mod search;
pub mod search_lru;
mod settings;
pub mod surfaces;
#[cfg(test)]
mod test_paths;
pub mod test_scenes;
pub mod tracer;
mod transfer;
pub mod world;

pub use camera::{Camera, Projection, RayGenerator};
pub use clip::Clip;
pub use error::{Error, Result};
pub use geometry::{Aabb, Ray, VolumeGeometry};
pub use image::{Image, ImageMetadata};
pub use settings::{Filter, Phong, RaycastSettings};
pub use transfer::{ControlPoint, TransferFunction, MAX_CONTROL_POINTS};
