//! Moving walls DP (docs/algorithms.md §7), exact within its cut family.
//!
//! Cut family, written for the default orientation (stages along z, walls
//! along the longer of x and y, "x"; [`MovingWalls::axes`] permutes them):
//! the slabs of the slab projections (with block work, or stages along
//! another axis: the volume's 8-voxel or tile layers) are grouped into `G`
//! stages of consecutive slabs (as equal in slab count as possible); z-cuts
//! lie only at stage boundaries, making z-slabs; inside each z-slab, cuts
//! along x lie at candidates every `w` voxels,
//! rounded to whole *units* — base-brick tiles, or with
//! [`WallGrain::Block`] and block work ([`super::FineWork`]) 8³ blocks, so
//! a wall can cut inside a tile; each resulting cell is one node's.
//!
//! A cell's load `b` is the work of the units it overlaps (a unit cut by a
//! z-cut is loaded on both sides): O(1) from a 2D prefix table over
//! (x-unit, z-unit) of the units' work summed over y.
//! Every cell has `1 ≤ b ≤ C`, at most `n` cells, and the cost is
//! `N_net·(r − 1) + R·max b + Σ L·(b − 1)`. The max does not add across
//! z-slabs, so the bottleneck `β` loops over the distinct loads: for each,
//! the additive part is minimised with every `b ≤ β` by
//! `c*_i(m) = min_{j ≥ i, 1 ≤ k ≤ m} cost_β(i, j, k) + c*_{j+1}(m − k)`
//! over stages, with `cost_β(i, j, k)` from an inner DP over x-candidates;
//! the loop stops once `R·β` alone exceeds the best total. Complexity per
//! `β`: `O(G² · K² · n)` for `K` candidates (inner tables shared over `k`).

use super::{CostModel, FlexBlockTree, PartitionInput, TreeBuilder, WallGrain};
use crate::{Box3, Error, Result};

/// The knobs of moving walls: stages `G` and candidate spacing `w`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MovingWalls {
    pub stages: usize,
    /// Candidate spacing in voxels (rounded up to whole tiles).
    pub spacing: u32,
    pub cost: CostModel,
    /// Exactly one cell per node (otherwise at most one: the model may
    /// prefer fewer cells than nodes).
    pub one_cell_per_node: bool,
    /// Cut at tiles or at 8³ blocks (blocks need the input's block work;
    /// without it walls stay on tiles, and the tree's `made_by` says so).
    pub grain: WallGrain,
    /// `[stage axis, wall axis]`: the axis stages (and the cuts between
    /// them) are along, and the axis the walls inside a stage range cut;
    /// the third spans each cell whole. `None`: stages along z, walls
    /// along the longer of x and y. Which renders faster depends on the
    /// views (a cell spanning the orbit's up axis covers more screen):
    /// `--method auto` and `--wall-axes auto` solve all six and keep the
    /// one the view predictor prefers.
    pub axes: Option<[usize; 2]>,
}

impl MovingWalls {
    /// Every `[stage axis, wall axis]` pair (what `--wall-axes auto` tries).
    pub const ORIENTATIONS: [[usize; 2]; 6] = [[2, 0], [2, 1], [0, 1], [0, 2], [1, 0], [1, 2]];
}

/// The loads of a cut family: tiles per (x-candidate interval, stage range).
#[derive(Debug)]
pub(crate) struct Loads {
    /// Voxel z of stage boundaries: stage `s` spans `zs[s]..zs[s + 1]`.
    pub zs: Vec<u32>,
    /// Voxel positions of x-candidates along `axis`, including both ends.
    pub xs: Vec<u32>,
    pub axis: usize,
    /// The axis the stages are along (`zs` are positions on it).
    pub stage_axis: usize,
    /// prefix[z-unit][x-unit] of work (summed over the other axis).
    prefix: Vec<Vec<u64>>,
    /// Side of a unit in voxels: the tile, or the 8³ block.
    pub unit: u32,
    /// Loads are this many times the bricks' work (block work's scale).
    pub scale: u64,
    /// The grain the units are: blocks only with the input's block work.
    pub grain: WallGrain,
}

impl Loads {
    pub fn new(
        input: &PartitionInput<'_>,
        stages: usize,
        spacing: u32,
        grain: WallGrain,
        axes: Option<[usize; 2]>,
    ) -> Result<Self> {
        let fine = input.fine.as_ref().filter(|_| grain == WallGrain::Block);
        let scale = fine.map_or(1, |f| f.scale);
        let tile = match fine {
            Some(_) => crate::bricksrc::BLOCK,
            None => input.store.manifest.brick_size.max(1),
        };
        let d = input.dims;
        let [sa, axis] = match axes {
            Some([s, a]) if s < 3 && a < 3 && s != a => [s, a],
            Some(a) => {
                return Err(Error::Invalid(format!(
                    "moving walls: stage and wall axes must be two different axes of x, y, z, not {a:?}"
                )))
            }
            None if d[0] >= d[1] => [2, 0],
            None => [2, 1],
        };
        // Stages group slabs along z, or with block work 8-voxel layers
        // (the loads then come from the blocks, not the slab projections),
        // or along x or y tile layers.
        let mut bounds: Vec<u32> = match fine {
            Some(_) => (0..d[sa])
                .step_by(crate::bricksrc::BLOCK as usize)
                .collect(),
            None if sa == 2 => input.slabs.iter().map(|s| s.z0).collect(),
            None => (0..d[sa]).step_by(tile as usize).collect(),
        };
        bounds.push(d[sa]);
        bounds.dedup();
        let slabs = bounds.len() - 1;
        let g = stages.clamp(1, slabs.max(1));
        let zs: Vec<u32> = (0..=g).map(|i| bounds[i * slabs / g]).collect();
        let step = spacing.max(1).div_ceil(tile) * tile;
        let mut xs: Vec<u32> = (0..)
            .map(|i| i * step)
            .take_while(|&x| x < d[axis])
            .collect();
        xs.push(d[axis]);
        let (tx, tz) = (
            d[axis].div_ceil(tile) as usize,
            d[sa].div_ceil(tile) as usize,
        );
        let mut grid = vec![vec![0u64; tx]; tz];
        match fine {
            Some(f) => {
                for z in 0..f.grid[2] {
                    for y in 0..f.grid[1] {
                        for x in 0..f.grid[0] {
                            let b = [x, y, z];
                            grid[b[sa] as usize][b[axis] as usize] += f.at(b);
                        }
                    }
                }
            }
            None => {
                for (b, &w) in input.bricks.iter().zip(&input.work) {
                    grid[b.tile[sa] as usize][b.tile[axis] as usize] += w;
                }
            }
        }
        let mut prefix = vec![vec![0u64; tx + 1]; tz + 1];
        for z in 0..tz {
            for x in 0..tx {
                prefix[z + 1][x + 1] =
                    grid[z][x] + prefix[z][x + 1] + prefix[z + 1][x] - prefix[z][x];
            }
        }
        Ok(Self {
            zs,
            xs,
            axis,
            stage_axis: sa,
            prefix,
            unit: tile,
            scale,
            grain: if fine.is_some() {
                WallGrain::Block
            } else {
                WallGrain::Tile
            },
        })
    }

    /// Load of the cell over x-candidates `a..b` and stages `i..=j`: the
    /// work of the base bricks whose tiles it overlaps.
    pub fn load(&self, a: usize, b: usize, i: usize, j: usize) -> u64 {
        let t = self.unit;
        let (x0, x1) = ((self.xs[a] / t) as usize, self.xs[b].div_ceil(t) as usize);
        let (z0, z1) = (
            (self.zs[i] / t) as usize,
            self.zs[j + 1].div_ceil(t) as usize,
        );
        let p = &self.prefix;
        p[z1][x1] + p[z0][x0] - p[z0][x1] - p[z1][x0]
    }

    pub fn stages(&self) -> usize {
        self.zs.len() - 1
    }
    pub fn candidates(&self) -> usize {
        self.xs.len() - 1
    }
}

/// One solution: per z-slab (stage range) its x-cut positions (indices).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Walls {
    pub slabs: Vec<(usize, usize, Vec<usize>)>,
    pub cost: f64,
}

/// Cost of a solution by the definition (for the brute force and checks).
pub(crate) fn cost_of(l: &Loads, w: &Walls, c: &CostModel) -> Option<f64> {
    let mut loads = Vec::new();
    for (i, j, cuts) in &w.slabs {
        let mut pts = vec![0];
        pts.extend(cuts);
        pts.push(l.candidates());
        for p in pts.windows(2) {
            loads.push(l.load(p[0], p[1], *i, *j));
        }
    }
    if loads.iter().any(|&b| b == 0 || b as usize > c.capacity) {
        return None;
    }
    let r = loads.len() as f64;
    let max = *loads.iter().max()? as f64;
    let local = match (c.unit, c.combine) {
        (super::LoadUnit::Work, _) => 0.0,
        (_, super::Composite::Sum) => loads.iter().map(|&b| (b - 1) as f64).sum::<f64>(),
        (_, super::Composite::Max) => max - 1.0,
    };
    Some(c.network * (r - 1.0) + c.render * max + c.composite * local)
}

/// The optimum within the cut family for at most `n` cells (exactly `n`
/// when `exact`). The bottleneck `β` runs over the distinct cell loads:
/// feasibility is monotone in `β`, so the smallest feasible one is found by
/// binary search; the total is not monotone, so from there the scan goes
/// upward while `R·β` alone is below the best total.
pub(crate) fn solve(l: &Loads, n: usize, c: &CostModel, exact: bool) -> Option<Walls> {
    let (g, k) = (l.stages(), l.candidates());
    let mut betas: Vec<u64> = Vec::new();
    for i in 0..g {
        for j in i..g {
            for a in 0..k {
                for b in a + 1..=k {
                    betas.push(l.load(a, b, i, j));
                }
            }
        }
    }
    betas.retain(|&b| b >= 1 && b as usize <= c.capacity);
    betas.sort_unstable();
    betas.dedup();
    // Binary search for the first feasible β (the largest is feasible
    // unless nothing is).
    let (mut lo, mut hi) = (0usize, betas.len());
    while lo < hi {
        let mid = (lo + hi) / 2;
        if solve_beta(l, n, c, betas[mid], exact).is_some() {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    let mut best: Option<Walls> = None;
    for &beta in &betas[lo..] {
        if best
            .as_ref()
            .is_some_and(|b| c.render * beta as f64 > b.cost)
        {
            break;
        }
        if let Some(w) = solve_beta(l, n, c, beta, exact) {
            if let Some(total) = cost_of(l, &w, c) {
                if best.as_ref().is_none_or(|b| total < b.cost - 1e-15) {
                    best = Some(Walls { cost: total, ..w });
                }
            }
        }
    }
    best
}

/// Best additive cost and x-cuts of one z-slab with a given cell count.
type SlabBest = Option<(f64, Vec<usize>)>;

/// With every load ≤ `beta`: minimise `N_net·r + L-term` (Sum) exactly;
/// for the Max combine the additive part is `N_net·r` alone.
#[allow(
    clippy::needless_range_loop,
    reason = "i, j index a triangular table of z-slabs"
)]
fn solve_beta(l: &Loads, n: usize, c: &CostModel, beta: u64, exact: bool) -> Option<Walls> {
    let (g, k) = (l.stages(), l.candidates());
    let add = |b: u64| {
        c.network
            + if c.combine == super::Composite::Sum && c.unit == super::LoadUnit::Bricks {
                c.composite * (b - 1) as f64
            } else {
                0.0
            }
    };
    // inner[i][j][m]: best additive cost and cuts for z-slab i..=j with m cells.
    let mut inner: Vec<Vec<Vec<SlabBest>>> = vec![vec![Vec::new(); g]; g];
    for i in 0..g {
        for j in i..g {
            // x[a][m]: best for candidates 0..a covered by m cells.
            let mut x: Vec<Vec<Option<(f64, usize)>>> = vec![vec![None; n + 1]; k + 1];
            x[0][0] = Some((0.0, 0));
            for b in 1..=k {
                for a in 0..b {
                    let load = l.load(a, b, i, j);
                    if load == 0 || load > beta {
                        continue;
                    }
                    for m in 1..=n {
                        if let Some((prev, _)) = x[a][m - 1] {
                            let v = prev + add(load);
                            if x[b][m].is_none_or(|(cur, _)| v < cur - 1e-15) {
                                x[b][m] = Some((v, a));
                            }
                        }
                    }
                }
            }
            inner[i][j] = (0..=n)
                .map(|m| {
                    let (v, _) = x[k][m]?;
                    let mut cuts = Vec::new();
                    let (mut b, mut mm) = (k, m);
                    while b > 0 {
                        let (_, a) = x[b][mm]?;
                        if a > 0 {
                            cuts.push(a);
                        }
                        b = a;
                        mm -= 1;
                    }
                    cuts.reverse();
                    Some((v, cuts))
                })
                .collect();
        }
    }
    // Outer DP over stages from the last: best[i][m] for stages i.. with m cells.
    let mut best: Vec<Vec<Option<(f64, usize, usize)>>> = vec![vec![None; n + 1]; g + 1];
    best[g][0] = Some((0.0, 0, 0));
    for i in (0..g).rev() {
        for j in i..g {
            for kk in 1..=n {
                let Some((v, _)) = inner[i][j][kk].as_ref() else {
                    continue;
                };
                for m in kk..=n {
                    if let Some((rest, _, _)) = best[j + 1][m - kk] {
                        let t = v + rest;
                        if best[i][m].is_none_or(|(cur, _, _)| t < cur - 1e-15) {
                            best[i][m] = Some((t, j, kk));
                        }
                    }
                }
            }
        }
    }
    let counts = if exact { n..=n } else { 1..=n };
    let m = counts.filter(|&m| best[0][m].is_some()).min_by(|&a, &b| {
        best[0][a]
            .map(|x| x.0)
            .unwrap_or(f64::MAX)
            .total_cmp(&best[0][b].map(|x| x.0).unwrap_or(f64::MAX))
    })?;
    let mut slabs = Vec::new();
    let (mut i, mut mm) = (0, m);
    while i < g {
        let (_, j, kk) = best[i][mm]?;
        slabs.push((i, j, inner[i][j][kk].as_ref()?.1.clone()));
        i = j + 1;
        mm -= kk;
    }
    Some(Walls { slabs, cost: 0.0 })
}

impl super::Partitioner for MovingWalls {
    fn name(&self) -> String {
        "moving-walls".into()
    }

    /// The flex-block tree of the optimum for `nodes` nodes: the middle
    /// z-cut at the root, each side recursively, then inside each z-slab
    /// its x-cuts the same way.
    fn partition(&self, input: &PartitionInput<'_>, nodes: usize) -> Result<FlexBlockTree> {
        if nodes == 0 {
            return Err(Error::Invalid("at least one render node is needed".into()));
        }
        // Block work needs work loads (brick counts are whole tiles).
        let grain = match self.cost.unit {
            super::LoadUnit::Work => self.grain,
            super::LoadUnit::Bricks => WallGrain::Tile,
        };
        let l = Loads::new(input, self.stages, self.spacing, grain, self.axes)?;
        // Loads in block units: the same model per brick-work unit.
        let cost = CostModel {
            render: self.cost.render / l.scale as f64,
            capacity: self.cost.capacity.saturating_mul(l.scale as usize),
            ..self.cost
        };
        let w = solve(&l, nodes, &cost, self.one_cell_per_node).ok_or_else(|| {
            Error::Invalid(format!(
                "moving walls: no partition into {} {nodes} cells fits a capacity of {} (with G = {}, w = {}; every cell needs data)",
                if self.one_cell_per_node { "exactly" } else { "at most" },
                self.cost.capacity, self.stages, self.spacing
            ))
        })?;
        let bounds = Box3::from_dims(input.dims);
        let mut tb = TreeBuilder::new();
        let mut node = 0u32;
        let z_cuts: Vec<u32> = w.slabs.iter().skip(1).map(|s| l.zs[s.0]).collect();
        let slab_cuts: Vec<Vec<u32>> = w
            .slabs
            .iter()
            .map(|s| s.2.iter().map(|&c| l.xs[c]).collect())
            .collect();
        let mut slab_index = 0usize;
        let mut by_x = |tb: &mut TreeBuilder, b: Box3| {
            let cuts = &slab_cuts[slab_index];
            slab_index += 1;
            let mut leaf = |tb: &mut TreeBuilder, c: Box3| {
                node += 1;
                tb.leaf(c, node - 1, input.flex_blocks(&c))
            };
            super::kd::split_list(tb, b, l.axis, cuts, &mut leaf)
        };
        let root = super::kd::split_list(&mut tb, bounds, l.stage_axis, &z_cuts, &mut by_x);
        tb.finish(
            bounds,
            root,
            format!(
                "moving-walls G={} w={} grain={} axes={}{}{} for {nodes} nodes, cost {:.6}",
                self.stages,
                self.spacing.max(1).div_ceil(l.unit) * l.unit,
                l.grain.name(),
                ["x", "y", "z"][l.stage_axis],
                ["x", "y", "z"][l.axis],
                if self.one_cell_per_node {
                    " one-cell-per-node"
                } else {
                    ""
                },
                w.cost
            ),
        )
    }
}
