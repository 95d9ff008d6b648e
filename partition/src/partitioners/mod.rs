//! Load-balanced partitioners (docs/algorithms.md §7–§8): the cost model
//! and its calibrated profile, the brick graph, grid, kd-tree,
//! slab-projected kd-tree, moving walls and the exact brick-grouping DP
//! (one and two tiers), all behind the `Partitioner` trait, and the
//! flex-block tree with visibility order and neighbours.

mod cost;
mod fine;
mod graph;
mod grouped;
mod grouping;
mod kd;
mod profile;
mod tree;
mod two_tier;
mod walls;

pub use cost::{Composite, CostModel, LoadUnit};
pub use fine::{FineWork, WallGrain};
pub use graph::BrickGraph;
pub use grouped::{coarsen, node_loads, Coarse, GroupedPartition, GROUPING_FORMAT};
pub use grouping::{group_bricks, Grouping, GroupingParams};
pub use kd::{stats, Grid, KdTree, PartitionInput, PartitionStats, Partitioner, SlabKd};
pub use profile::{
    fit_line, fit_nonneg, fit_plane, relative_error, CostProfile, Fit, Predictor, ViewFit,
    PROFILE_FORMAT, PROFILE_VERSION,
};
pub use tree::{Cell, FlexBlock, FlexBlockTree, TreeBuilder, TreeNode, TREE_FORMAT, TREE_VERSION};
pub use two_tier::{group_bricks_two_tier, TwoTierGrouping, TwoTierParams};
pub use walls::MovingWalls;

#[cfg(test)]
mod kd_tests;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tree_tests;
#[cfg(test)]
mod walls_tests;
