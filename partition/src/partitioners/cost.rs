//! The cost model of the DP partitioners (docs/algorithms.md §7): render time per
//! brick `R`, local composite time `L`, network time per inter-node image
//! `X` (one tier), and a per-node capacity in bricks.

use serde::{Deserialize, Serialize};

/// How the local composite term combines over cells.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Composite {
    /// The original: `Σ_k L·(n_k − 1)` (nodes composite one after another).
    #[default]
    Sum,
    /// `max_k L·(n_k − 1)`: nodes composite in parallel.
    Max,
}

/// What a DP's load counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum LoadUnit {
    /// Base bricks (the original): `R` is time per brick, and a cell of `b`
    /// bricks composites `b − 1` of them locally.
    #[default]
    Bricks,
    /// Calibrated work ([`crate::partitioners::CostProfile`]): `R` is time
    /// per unit of work; the composite terms count images, so a cell (one
    /// image) adds no local term.
    Work,
}

/// Cost parameters. The original's values are the [`Default`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CostModel {
    /// Render time per brick `R`, seconds.
    pub render: f64,
    /// Local composite time per extra brick `L`, seconds.
    pub composite: f64,
    /// Network time per inter-node image `X`, seconds.
    pub network: f64,
    pub combine: Composite,
    /// Most bricks a node can hold (in the load unit).
    pub capacity: usize,
    #[serde(default)]
    pub unit: LoadUnit,
}

impl Default for CostModel {
    fn default() -> Self {
        Self {
            render: 0.001,
            composite: 0.0002,
            network: 0.0005,
            combine: Composite::Sum,
            capacity: usize::MAX,
            unit: LoadUnit::Bricks,
        }
    }
}

impl CostModel {
    /// Cost of a partition of `bricks` bricks into `cells` cells whose
    /// largest holds `largest`: `X·(p − 1) + R·max n_k + L-term`. With
    /// [`Composite::Sum`], `Σ (n_k − 1) = B − p`, so only `p` and the
    /// largest cell matter — the fact the DP rests on.
    pub fn cost(&self, bricks: usize, cells: usize, largest: usize) -> f64 {
        if self.unit == LoadUnit::Work {
            return self.network * (cells as f64 - 1.0) + self.render * largest as f64;
        }
        let p = cells as f64;
        let local = match self.combine {
            Composite::Sum => self.composite * (bricks as f64 - p),
            Composite::Max => self.composite * (largest as f64 - 1.0),
        };
        self.network * (p - 1.0) + self.render * largest as f64 + local
    }
}
