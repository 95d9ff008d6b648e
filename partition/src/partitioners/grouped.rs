//! Brick grouping as a partition of a store: base bricks coarsened until
//! few enough remain for the exact DP, then one grouping per view octant
//! (orthographic only: grouping orders cells per octant, not by a tree).

use super::{group_bricks, BrickGraph, GroupingParams, PartitionInput, PartitionStats};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// The `format` of grouping files.
pub const GROUPING_FORMAT: &str = "flexblock-grouping";

/// A brick-grouping partition: coarse bricks and their cells per octant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupedPartition {
    pub format: String,
    pub version: u32,
    /// Base bricks per coarse brick side (the coarsening rule: the smallest
    /// integer factor leaving at most the bound of non-empty coarse tiles).
    pub factor: u32,
    /// Coarse tile index of each coarse brick.
    pub tiles: Vec<[u32; 3]>,
    /// Indices of the store's base bricks in each coarse brick.
    pub members: Vec<Vec<usize>>,
    /// Per octant (bit `a` set: `d[a] > 0`), cells as coarse-brick masks in
    /// front-to-back order; cell `k` goes to render node `k`.
    pub octants: Vec<Vec<u64>>,
    pub cost: Vec<f64>,
}

impl GroupedPartition {
    /// Groups the store's base bricks for `params.nodes` nodes, coarsening
    /// to at most `bound` bricks.
    pub fn build(
        input: &PartitionInput<'_>,
        params: &GroupingParams,
        bound: usize,
    ) -> Result<Self> {
        let Coarse {
            factor,
            tiles,
            members,
        } = coarsen(input, bound)?;
        let mut octants = Vec::with_capacity(8);
        let mut cost = Vec::with_capacity(8);
        // A coarse brick's work: its base bricks' (1 each without a profile).
        let work: Vec<u64> = members
            .iter()
            .map(|m| m.iter().map(|&b| input.work[b]).sum())
            .collect();
        for o in 0..8 {
            let g = BrickGraph::new(&tiles, [o & 1 != 0, o & 2 != 0, o & 4 != 0])?
                .with_work(work.clone())?;
            let r = group_bricks(&g, params)?;
            octants.push(r.cells);
            cost.push(r.cost);
        }
        Ok(Self {
            format: GROUPING_FORMAT.into(),
            version: 1,
            factor,
            tiles,
            members,
            octants,
            cost,
        })
    }

    /// The cells for a view direction; perspective views are refused.
    pub fn cells_for(&self, d: [f64; 3]) -> &[u64] {
        let o = (0..3)
            .filter(|&a| d[a] > 0.0)
            .map(|a| 1 << a)
            .sum::<usize>();
        &self.octants[o]
    }

    /// A clear refusal: brick grouping orders cells per octant only.
    pub fn perspective(&self) -> Result<()> {
        Err(Error::Invalid(
            "brick grouping supports orthographic views only (its cells are ordered per octant); use a tree partitioner for perspective views".into(),
        ))
    }

    /// Per-node data for the worst octant (largest node).
    pub fn stats(&self, input: &PartitionInput<'_>, nodes: usize) -> PartitionStats {
        let mut worst: Option<PartitionStats> = None;
        for cells in &self.octants {
            let (voxels, bytes) = node_loads(input, &self.members, cells, |k| k, nodes);
            let s = PartitionStats::from_loads(
                nodes,
                cells.len(),
                cells.len().saturating_sub(1),
                voxels,
                bytes,
            );
            if worst.as_ref().is_none_or(|w| s.max_bytes > w.max_bytes) {
                worst = Some(s);
            }
        }
        worst.unwrap_or_else(|| {
            PartitionStats::from_loads(nodes, 0, 0, vec![0; nodes], vec![0; nodes])
        })
    }

    /// Reads a grouping file.
    pub fn from_json(text: &str, name: &str) -> Result<Self> {
        let g: GroupedPartition =
            serde_json::from_str(text).map_err(|e| Error::Invalid(format!("{name}: {e}")))?;
        if g.format != GROUPING_FORMAT || g.version != 1 {
            return Err(Error::Invalid(format!(
                "{name}: format `{}` version {} (expected `{GROUPING_FORMAT}` 1)",
                g.format, g.version
            )));
        }
        Ok(g)
    }
}

/// Base bricks coarsened for the grouping DPs.
#[derive(Clone, Debug, PartialEq)]
pub struct Coarse {
    /// Base bricks per coarse brick side: the smallest integer factor that
    /// leaves at most the bound of non-empty coarse tiles.
    pub factor: u32,
    pub tiles: Vec<[u32; 3]>,
    /// Indices of the store's base bricks in each coarse brick.
    pub members: Vec<Vec<usize>>,
}

/// Coarsens the store's base bricks to at most `bound` (1..=64) bricks.
pub fn coarsen(input: &PartitionInput<'_>, bound: usize) -> Result<Coarse> {
    if input.bricks.is_empty() {
        return Err(Error::Invalid(
            "the store has no base brick: nothing to group".into(),
        ));
    }
    let bound = bound.clamp(1, 64);
    let mut factor = 1u32;
    loop {
        let mut map: std::collections::BTreeMap<[u32; 3], Vec<usize>> = Default::default();
        for (i, b) in input.bricks.iter().enumerate() {
            map.entry(b.tile.map(|t| t / factor)).or_default().push(i);
        }
        if map.len() <= bound {
            let (tiles, members) = map.into_iter().unzip();
            return Ok(Coarse {
                factor,
                tiles,
                members,
            });
        }
        factor += 1;
    }
}

/// Non-empty voxels and flex-block bytes per node of `cells` (coarse-brick
/// masks), cell `k` on node `node_of(k)`.
pub fn node_loads(
    input: &PartitionInput<'_>,
    members: &[Vec<usize>],
    cells: &[u64],
    node_of: impl Fn(usize) -> usize,
    nodes: usize,
) -> (Vec<u64>, Vec<u64>) {
    let (mut voxels, mut bytes) = (vec![0u64; nodes], vec![0u64; nodes]);
    for (k, &mask) in cells.iter().enumerate() {
        let node = node_of(k);
        for c in (0..members.len()).filter(|&c| mask >> c & 1 == 1) {
            for &b in &members[c] {
                voxels[node] += input.bricks[b].count;
                bytes[node] += input.bricks[b].bbox.volume() * input.bytes_per_voxel;
            }
        }
    }
    (voxels, bytes)
}
