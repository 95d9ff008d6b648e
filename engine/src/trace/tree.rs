//! Cell-trees compared canonically (docs/algorithms.md §14): node ids differ
//! between the CPU tree (creation order) and the GPU's hash (slot index),
//! so a tree is compared as the map from each node's path of cells from
//! the root to its ray count and generation.

use flexblock_raytrace::celltree::{CellTree, NodeId, ROOT as CPU_ROOT};
use flexblock_shaders::trace::consts::ROOT;
use std::collections::BTreeMap;

/// A cell-tree as `path of cells → (rays, generation)`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CanonicalTree(pub BTreeMap<Vec<u32>, (u64, u32)>);

impl CanonicalTree {
    /// The CPU tracer's tree.
    pub fn of_cpu(tree: &CellTree) -> Self {
        let mut out = BTreeMap::new();
        let mut stack: Vec<(NodeId, Vec<u32>)> = vec![(CPU_ROOT, Vec::new())];
        while let Some((n, path)) = stack.pop() {
            for &c in tree.children(n) {
                let (cell, _, rays, gen) = tree.node(c);
                let mut p = path.clone();
                p.push(cell);
                out.insert(p.clone(), (rays, gen));
                stack.push((c, p));
            }
        }
        CanonicalTree(out)
    }

    /// The GPU hash table's nodes: `(cell, parent, generation, rays)` per
    /// slot, with `used[i]` saying slot `i` holds a node.
    pub fn of_gpu(nodes: &[[u32; 4]], used: &[bool]) -> Result<Self, String> {
        let mut out = BTreeMap::new();
        let mut paths: BTreeMap<u32, Vec<u32>> = BTreeMap::new();
        for start in 0..nodes.len() as u32 {
            if !used[start as usize] || paths.contains_key(&start) {
                continue;
            }
            // Up to the root or a node already known, then back down.
            let mut chain = vec![start];
            let mut at = nodes[start as usize][1];
            while at != ROOT && !paths.contains_key(&at) {
                if at as usize >= nodes.len() || !used[at as usize] || chain.len() > nodes.len() {
                    return Err(format!("node {start}: broken parent chain at {at}"));
                }
                chain.push(at);
                at = nodes[at as usize][1];
            }
            let mut path = if at == ROOT {
                Vec::new()
            } else {
                paths[&at].clone()
            };
            for &n in chain.iter().rev() {
                path.push(nodes[n as usize][0]);
                paths.insert(n, path.clone());
                let x = nodes[n as usize];
                if out.insert(path.clone(), (u64::from(x[3]), x[2])).is_some() {
                    return Err(format!("two nodes for the path {path:?}"));
                }
            }
        }
        Ok(CanonicalTree(out))
    }

    /// The tree as the CPU tracer's [`CellTree`], so that the host can
    /// peel the GPU's tree into the next frame's schedule: each node is
    /// entered once per ray from its parent (paths come in prefix order, a
    /// parent before its children). Generations follow from the paths;
    /// peeling depends only on cells, generations, leaves and rays, not on
    /// node ids, so it gives the schedule the CPU's tree gives.
    pub fn to_cell_tree(&self) -> CellTree {
        let mut tree = CellTree::new();
        let mut ids: BTreeMap<&[u32], NodeId> = BTreeMap::new();
        for (path, &(rays, _)) in &self.0 {
            let Some((&cell, up)) = path.split_last() else {
                continue;
            };
            let parent = if up.is_empty() {
                CPU_ROOT
            } else {
                ids.get(up).copied().unwrap_or(CPU_ROOT)
            };
            let mut id = parent;
            for _ in 0..rays.max(1) {
                id = tree.enter(parent, cell);
            }
            ids.insert(path, id);
        }
        tree
    }

    /// Nodes other than the root.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// True when only the root is there.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The first few differences from `other`, for messages.
    pub fn differences(&self, other: &Self, most: usize) -> Vec<String> {
        let mut d = Vec::new();
        for (k, v) in &self.0 {
            match other.0.get(k) {
                Some(w) if w == v => {}
                w => d.push(format!("{k:?}: {v:?} vs {w:?}")),
            }
        }
        for (k, w) in &other.0 {
            if !self.0.contains_key(k) {
                d.push(format!("{k:?}: missing vs {w:?}"));
            }
        }
        d.truncate(most);
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_gpu_table_in_any_slot_order_equals_the_cpu_tree() {
        let mut t = CellTree::new();
        for p in [vec![0, 1], vec![0, 2], vec![0, 1, 0]] {
            t.record_path(&p);
        }
        // The same tree in hash slots 5, 2, 7, 0 (cell, parent, gen, rays).
        let mut nodes = vec![[0u32; 4]; 8];
        let mut used = vec![false; 8];
        nodes[5] = [0, ROOT, 1, 3];
        nodes[2] = [1, 5, 1, 2];
        nodes[7] = [2, 5, 1, 1];
        nodes[0] = [0, 2, 2, 1];
        for i in [5, 2, 7, 0] {
            used[i] = true;
        }
        let gpu = CanonicalTree::of_gpu(&nodes, &used).expect("tree");
        let cpu = CanonicalTree::of_cpu(&t);
        assert_eq!(gpu, cpu, "{:?}", gpu.differences(&cpu, 5));
        nodes[0][3] = 2;
        let gpu = CanonicalTree::of_gpu(&nodes, &used).expect("tree");
        assert_eq!(gpu.differences(&cpu, 5).len(), 1);
    }

    /// A ray's cells: a walk over 4 cells, never one twice in a row.
    fn ray_path() -> impl Strategy<Value = Vec<u32>> {
        (0..4u32, proptest::collection::vec(1..4u32, 0..6)).prop_map(|(first, steps)| {
            let mut path = vec![first];
            for s in steps {
                let last = path[path.len() - 1];
                path.push((last + s) % 4);
            }
            path
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        #[test]
        fn a_canonical_tree_rebuilt_peels_as_the_tree_it_came_from(
            paths in proptest::collection::vec(ray_path(), 1..31)
        ) {
            let mut t = CellTree::new();
            for p in &paths {
                t.record_path(p);
            }
            let canon = CanonicalTree::of_cpu(&t);
            let rebuilt = canon.to_cell_tree();
            prop_assert_eq!(CanonicalTree::of_cpu(&rebuilt), canon, "rays and generations");
            prop_assert_eq!(rebuilt.peel(), t.peel(), "the same schedule");
            prop_assert_eq!(rebuilt.fetch_bound(), t.fetch_bound());
        }
    }
}
