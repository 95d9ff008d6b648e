//! The GPU ray tracer (docs/algorithms.md §14), built up stage by stage against
//! the CPU queue tracer in `raytrace`, its oracle.
//!
//! What is here: the ray record in structure-of-arrays streams
//! ([`rays`]); paged per-cell ray queues in device memory with an explicit
//! overflow error; the cell-tree built on the GPU by a wait-free hash and
//! compared canonically with the CPU's ([`tree`]); and the *fixed-path
//! kernel* ([`walker`]): rays walking the cell grid under host scheduling
//! from queue lengths read back after each batch, with indirect dispatches
//! sized by queue length — the frame loop of the wavefront tracer with a
//! march stage that takes no samples: rays step through the cell grid, or
//! follow given paths of cells (which may come back to a cell). Contract
//! (a) of §14 checks both exactly: the same picks, fetches, canonical tree
//! and ray counts as the CPU tracer, and as the path simulation. The march
//! stage proper ([`scene`] says what of a world it traces) runs the CPU
//! tracer's kernel on the GPU: volume samples composited cell by cell,
//! iso-surfaces and geometry shaded, shadow, reflection and refraction rays
//! spawned into recycled ray slots, volume-sample shadow rays made by a
//! new-ray stage in bounded waves, the outside region drained in the
//! invocation, and every finished ray's deposit added into its pixel on the
//! GPU in fixed point, independent of invocation order ([`frame`]). The volumes reach the device cell by cell: a
//! pool of `K` cell slots, a cell's voxels copied in when it is fetched
//! ([`cells`]).

pub mod cells;
pub mod frame;
pub mod rays;
pub mod scene;
pub mod tree;
pub mod walker;

/// Cells a grid may have (fewer than this) on the GPU.
pub use flexblock_shaders::trace::consts::MAX_CELLS;
pub use frame::{placed_eye_rays, trace_frame, GpuTraced};
pub use scene::{SceneJob, Variant};
pub use tree::CanonicalTree;
pub use walker::{GpuWalker, WalkFrame, WalkOptions};
