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
        g.check()
            .map_err(|e| Error::Invalid(format!("{name}: {e}")))?;
        Ok(g)
    }

    /// What every use of a grouping relies on: 8 octants (one per view
    /// octant) of cells that are masks over the coarse bricks (at most 64),
    /// one tile and one member list per coarse brick, a positive factor.
    fn check(&self) -> std::result::Result<(), String> {
        if self.octants.len() != 8 {
            return Err(format!(
                "`octants` holds {} cell lists, not 8 (one per view octant)",
                self.octants.len()
            ));
        }
        if self.factor == 0 {
            return Err("`factor` is 0".into());
        }
        let bricks = self.tiles.len();
        if bricks > 64 || self.members.len() != bricks {
            return Err(format!(
                "{bricks} coarse tiles and {} member lists: one of each per coarse brick, at most 64",
                self.members.len()
            ));
        }
        let all = if bricks == 64 {
            u64::MAX
        } else {
            (1u64 << bricks) - 1
        };
        for (o, cells) in self.octants.iter().enumerate() {
            if let Some(k) = cells.iter().position(|&m| m & !all != 0) {
                return Err(format!(
                    "octant {o}, cell {k}: a mask names coarse bricks past the {bricks} there are"
                ));
            }
        }
        if self.cost.len() != 8 || self.cost.iter().any(|c| !c.is_finite()) {
            return Err(format!(
                "`cost`: {} values, not 8 finite ones",
                self.cost.len()
            ));
        }
        Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    fn grouping() -> GroupedPartition {
        GroupedPartition {
            format: GROUPING_FORMAT.into(),
            version: 1,
            factor: 1,
            tiles: vec![[0, 0, 0], [1, 0, 0]],
            members: vec![vec![0], vec![1]],
            octants: vec![vec![0b01, 0b10]; 8],
            cost: vec![1.0; 8],
        }
    }

    /// A grouping file with fewer than 8 octants panicked at `cells_for`
    /// (issue #28); it and masks past the coarse bricks are refused at
    /// load, naming the file.
    #[test]
    fn a_grouping_of_fewer_octants_or_stray_masks_is_refused_at_load() {
        let good = grouping();
        let text = serde_json::to_string(&good).expect("json");
        let back = GroupedPartition::from_json(&text, "g.json").expect("a valid grouping loads");
        assert_eq!(back.cells_for([1.0, -1.0, 1.0]), &[0b01, 0b10]);
        let mut few = grouping();
        few.octants.truncate(3);
        let mut stray = grouping();
        stray.octants[5][1] = 0b100;
        let mut unmatched = grouping();
        unmatched.members.pop();
        for (g, expected) in [
            (few, "not 8"),
            (stray, "octant 5, cell 1"),
            (unmatched, "member lists"),
        ] {
            let text = serde_json::to_string(&g).expect("json");
            let e = GroupedPartition::from_json(&text, "g.json")
                .expect_err("refused")
                .to_string();
            assert!(e.contains("g.json") && e.contains(expected), "{e}");
        }
    }
}
