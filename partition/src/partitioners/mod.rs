//! Load-balanced partitioners (ALGORITHMS.md §7–§8). This first part holds
//! the cost model, the brick graph and the exact brick-grouping DP (one
//! tier); grid, kd-tree, slab-projected kd-tree, moving walls, the
//! flex-block tree and the `Partitioner` trait follow (issue #4).

mod cost;
mod graph;
mod grouping;

pub use cost::{Composite, CostModel};
pub use graph::BrickGraph;
pub use grouping::{group_bricks, Grouping, GroupingParams};

#[cfg(test)]
mod tests;
