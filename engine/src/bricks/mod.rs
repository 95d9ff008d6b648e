//! Out-of-core ray casting from bricks (docs/algorithms.md §12): the frame's
//! plan ([`schedule`]: what is skipped, constant or uploaded, in what
//! order, cut into batches), the device [`pool`] and its residency,
//! [`stream`]ing from a `BrickSource` through reader threads and a staging
//! ring, the bricked ray-cast [`pass`], and the [`BrickRenderer`] that
//! drives one multipass frame.

mod descriptors;
mod frame_data;
mod options;
pub mod pass;
mod planner;
pub mod pool;
pub(crate) mod record;
pub mod region;
mod renderer;
pub mod schedule;
mod screen;
pub mod stream;
mod targets;

pub use descriptors::PoolUsage;
pub use options::{BrickOptions, ColourOpacity, FrameStats, Gradient};
pub use pool::{BrickPool, Residency};
pub use region::{Overlap, Region};
pub use renderer::{BrickRenderer, PendingFrame, RegionImage, FRAMES_IN_FLIGHT};
pub use schedule::{FramePlan, TileClass, Viewpoint};
