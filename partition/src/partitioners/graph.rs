//! Bricks as a graph for the DP partitioners: face adjacency and, for one
//! orthographic view octant, precedence (`a` must be composited before `b`).
//! Sets of bricks are `u64` bit masks, so an instance holds at most 64
//! bricks (the DP coarsens base bricks to stay far below that).

use crate::{Error, Result};

/// Bricks on a tile grid, with adjacency and precedence as bit masks.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BrickGraph {
    /// Tile index of each brick.
    pub tiles: Vec<[u32; 3]>,
    /// `adj[i]`: bricks sharing a face with brick `i`.
    pub adj: Vec<u64>,
    /// `pred[i]`: bricks that must be composited before brick `i`.
    pub pred: Vec<u64>,
    /// Work of each brick (1 each unless given: see [`BrickGraph::with_work`]).
    pub work: Vec<u64>,
}

impl BrickGraph {
    /// The graph of bricks at `tiles` (distinct) for the octant whose view
    /// direction has the signs `positive`. Brick `a` precedes `b` when `b`
    /// lies weakly ahead of `a` along every axis in the direction of travel:
    /// then a ray of the octant passes from `a` into `b` (with empty tiles
    /// between, too — precedence is not reduced to face neighbours).
    pub fn new(tiles: &[[u32; 3]], positive: [bool; 3]) -> Result<Self> {
        if tiles.len() > 64 {
            return Err(Error::Invalid(format!(
                "brick grouping takes at most 64 bricks, got {}: coarsen the bricks",
                tiles.len()
            )));
        }
        let n = tiles.len();
        let mut adj = vec![0u64; n];
        let mut pred = vec![0u64; n];
        for a in 0..n {
            for b in 0..n {
                if a == b {
                    continue;
                }
                let d: [i64; 3] =
                    std::array::from_fn(|k| i64::from(tiles[b][k]) - i64::from(tiles[a][k]));
                if d.iter().map(|v| v.abs()).sum::<i64>() == 1 {
                    adj[a] |= 1 << b;
                }
                let ahead = (0..3).all(|k| if positive[k] { d[k] >= 0 } else { d[k] <= 0 });
                if ahead {
                    pred[b] |= 1 << a;
                }
            }
        }
        Ok(Self {
            tiles: tiles.to_vec(),
            adj,
            pred,
            work: vec![1; n],
        })
    }

    /// The same graph with `work` per brick (for loads in calibrated work).
    pub fn with_work(mut self, work: Vec<u64>) -> Result<Self> {
        if work.len() != self.tiles.len() {
            return Err(Error::Invalid(format!(
                "{} work values for {} bricks",
                work.len(),
                self.tiles.len()
            )));
        }
        self.work = work;
        Ok(self)
    }

    /// Number of bricks.
    pub fn len(&self) -> usize {
        self.tiles.len()
    }

    /// True when there are no bricks.
    pub fn is_empty(&self) -> bool {
        self.tiles.is_empty()
    }

    /// All bricks as a mask.
    pub fn all(&self) -> u64 {
        if self.len() == 64 {
            u64::MAX
        } else {
            (1u64 << self.len()) - 1
        }
    }

    /// True when `set` is connected under face adjacency.
    pub fn connected(&self, set: u64) -> bool {
        if set == 0 {
            return false;
        }
        let mut seen = set & set.wrapping_neg();
        loop {
            let mut grow = seen;
            let mut s = seen;
            while s != 0 {
                let i = s.trailing_zeros() as usize;
                s &= s - 1;
                grow |= self.adj[i] & set;
            }
            if grow == seen {
                return seen == set;
            }
            seen = grow;
        }
    }

    /// True when `set` holds every predecessor of its members (a down-set).
    pub fn is_ideal(&self, set: u64) -> bool {
        let mut s = set;
        while s != 0 {
            let i = s.trailing_zeros() as usize;
            s &= s - 1;
            if self.pred[i] & !set != 0 {
                return false;
            }
        }
        true
    }
}
