//! The brick-grouping DP against brute force: every set partition of the
//! bricks (restricted growth strings), checked for feasibility by rules
//! written here independently of the DP.

use super::*;

/// Calls `f` with every set partition of `b` items (restricted growth
/// strings: `label[i]` is item `i`'s cell) and its number of cells.
fn for_each_partition(b: usize, mut f: impl FnMut(&[usize], usize)) {
    let mut label = vec![0usize; b];
    loop {
        let cells = label.iter().max().map_or(0, |&m| m + 1);
        f(&label, cells);
        let mut i = b;
        loop {
            if i <= 1 {
                return;
            }
            i -= 1;
            let max_before = label[..i].iter().copied().max().unwrap_or(0);
            if label[i] <= max_before {
                label[i] += 1;
                for l in &mut label[i + 1..] {
                    *l = 0;
                }
                break;
            }
        }
    }
}

/// Cell masks of a labelling, and whether the partition is feasible
/// (connected cells of at most `m` bricks, acyclic contraction).
fn feasible(g: &BrickGraph, label: &[usize], cells: usize, m: usize) -> Option<Vec<u64>> {
    let mut masks = vec![0u64; cells];
    for (i, &l) in label.iter().enumerate() {
        masks[l] |= 1 << i;
    }
    let ok = masks
        .iter()
        .all(|&c| c.count_ones() as usize <= m && connected(g, c))
        && acyclic(g, label, cells);
    ok.then_some(masks)
}

/// Feasibility by the §7 definition, and the partition's cost.
fn brute_force(g: &BrickGraph, p: &GroupingParams) -> Option<f64> {
    let mut best: Option<f64> = None;
    for_each_partition(g.len(), |label, cells| {
        if cells > p.nodes {
            return;
        }
        if let Some(masks) = feasible(g, label, cells, p.max_per_cell.min(p.cost.capacity)) {
            let largest = masks
                .iter()
                .map(|m| m.count_ones() as usize)
                .max()
                .unwrap_or(0);
            // The §7 cost from the cells themselves (not the DP's helper):
            // X per extra cell, R for the largest, L per locally
            // composited brick (summed, or the largest cell's).
            let m = &p.cost;
            let local = match m.combine {
                Composite::Sum => masks
                    .iter()
                    .map(|c| c.count_ones() as f64 - 1.0)
                    .sum::<f64>(),
                Composite::Max => largest as f64 - 1.0,
            };
            let c =
                m.network * (cells as f64 - 1.0) + m.render * largest as f64 + m.composite * local;
            best = Some(best.map_or(c, |x: f64| x.min(c)));
        }
    });
    best
}

/// Two tiers: every feasible partition and every assignment of its cells
/// to nodes (node loads within capacity).
fn brute_force_two_tier(g: &BrickGraph, p: &TwoTierParams) -> Option<f64> {
    let mut best: Option<f64> = None;
    for_each_partition(g.len(), |label, cells| {
        let Some(masks) = feasible(g, label, cells, p.max_per_cell) else {
            return;
        };
        let mut sizes: Vec<u8> = masks.iter().map(|m| m.count_ones() as u8).collect();
        let mut assign = vec![0usize; cells];
        loop {
            let mut loads = vec![0usize; p.nodes];
            for (c, &n) in assign.iter().enumerate() {
                loads[n] += sizes[c] as usize;
            }
            let load = loads.iter().copied().max().unwrap_or(0);
            if load <= p.capacity {
                // Two network tiers: the first N − 1 extra images at X1,
                // the rest at X2; not the DP's cost helper.
                let net = p.x1 * (cells.min(p.nodes) as f64 - 1.0).max(0.0)
                    + p.x2 * cells.saturating_sub(p.nodes) as f64;
                let local = match p.combine {
                    Composite::Sum => sizes.iter().map(|&z| f64::from(z) - 1.0).sum::<f64>(),
                    Composite::Max => f64::from(*sizes.iter().max().unwrap_or(&1)) - 1.0,
                };
                let c = net + p.render * load as f64 + p.composite * local;
                best = Some(best.map_or(c, |x: f64| x.min(c)));
            }
            let mut d = 0;
            while d < cells {
                assign[d] += 1;
                if assign[d] < p.nodes {
                    break;
                }
                assign[d] = 0;
                d += 1;
            }
            if d == cells {
                break;
            }
        }
        sizes.clear();
    });
    best
}

/// Connected by breadth-first search over face neighbours of the tiles.
fn connected(g: &BrickGraph, set: u64) -> bool {
    let members: Vec<usize> = (0..g.len()).filter(|&i| set >> i & 1 == 1).collect();
    let mut seen = vec![members[0]];
    let mut k = 0;
    while k < seen.len() {
        let a = g.tiles[seen[k]];
        for &m in &members {
            let t = g.tiles[m];
            let d: u32 = (0..3).map(|x| a[x].abs_diff(t[x])).sum();
            if d == 1 && !seen.contains(&m) {
                seen.push(m);
            }
        }
        k += 1;
    }
    seen.len() == members.len()
}

/// The contracted precedence graph has a topological order (Kahn).
fn acyclic(g: &BrickGraph, label: &[usize], cells: usize) -> bool {
    let mut edges = vec![vec![false; cells]; cells];
    for b in 0..g.len() {
        for a in 0..g.len() {
            if g.pred[b] >> a & 1 == 1 && label[a] != label[b] {
                edges[label[a]][label[b]] = true;
            }
        }
    }
    let mut indeg: Vec<usize> = (0..cells)
        .map(|j| (0..cells).filter(|&i| edges[i][j]).count())
        .collect();
    let mut done = 0;
    let mut ready: Vec<usize> = (0..cells).filter(|&j| indeg[j] == 0).collect();
    while let Some(i) = ready.pop() {
        done += 1;
        for j in 0..cells {
            if edges[i][j] {
                indeg[j] -= 1;
                if indeg[j] == 0 {
                    ready.push(j);
                }
            }
        }
    }
    done == cells
}

fn check_valid(g: &BrickGraph, p: &GroupingParams, r: &Grouping) {
    assert_eq!(
        r.cells.iter().fold(0u64, |a, &c| a | c),
        g.all(),
        "every brick in a cell"
    );
    assert_eq!(
        r.cells.iter().map(|c| c.count_ones()).sum::<u32>() as usize,
        g.len(),
        "each exactly once"
    );
    assert!(r.cells.len() <= p.nodes);
    let mut before = 0u64;
    for &c in &r.cells {
        assert!(connected(g, c) && c.count_ones() as usize <= p.max_per_cell);
        // Front-to-back: every predecessor of the cell is in it or before it.
        for i in 0..g.len() {
            if c >> i & 1 == 1 {
                assert_eq!(
                    g.pred[i] & !(before | c),
                    0,
                    "cell order violates precedence"
                );
            }
        }
        before |= c;
    }
}

use crate::test_data::XorShift as Rng;

/// The DP on `g` finds the brute force's optimum `want` (or both find
/// none), and its grouping is valid.
fn assert_dp_equals(g: &BrickGraph, p: &GroupingParams, want: Option<f64>, b: usize) {
    match group_bricks(g, p) {
        Ok(r) => {
            let w = want.expect("brute force found none, the DP found one");
            assert!(
                (r.cost - w).abs() < 1e-12,
                "B={b}: DP {} vs brute force {w} ({p:?})",
                r.cost
            );
            check_valid(g, p, &r);
        }
        Err(e) => assert!(
            want.is_none(),
            "B={b}: DP failed ({e}) but brute force found {want:?}"
        ),
    }
}

fn random_instance(rng: &mut Rng, b: usize) -> (BrickGraph, GroupingParams) {
    let mut tiles = Vec::new();
    while tiles.len() < b {
        let t = [
            rng.below(4) as u32,
            rng.below(3) as u32,
            rng.below(2) as u32,
        ];
        if !tiles.contains(&t) {
            tiles.push(t);
        }
    }
    let oct = rng.below(8);
    let g = BrickGraph::new(&tiles, [oct & 1 != 0, oct & 2 != 0, oct & 4 != 0]).expect("graph");
    let cost = CostModel {
        render: 0.001 * (1 + rng.below(3)) as f64,
        composite: 0.0002 * (1 + rng.below(10)) as f64, // sometimes above X
        network: 0.0005 * (1 + rng.below(3)) as f64,
        combine: if rng.below(2) == 0 {
            Composite::Sum
        } else {
            Composite::Max
        },
        capacity: if rng.below(4) == 0 {
            2 + rng.below(4) as usize
        } else {
            usize::MAX
        },
        unit: LoadUnit::Bricks,
    };
    let p = GroupingParams {
        nodes: 1 + rng.below(5) as usize,
        max_per_cell: 1 + rng.below(b as u64) as usize,
        cost,
    };
    (g, p)
}

#[test]
fn dp_equals_brute_force_on_random_instances_up_to_10_bricks() {
    let mut rng = Rng(0x2545_f491_4f6c_dd1d);
    let mut checked = 0;
    for b in 1..=10usize {
        let cases = match b {
            ..=6 => 40,
            7..=8 => 12,
            _ => 3,
        };
        for _ in 0..cases {
            let (g, p) = random_instance(&mut rng, b);
            assert_dp_equals(&g, &p, brute_force(&g, &p), b);
            checked += 1;
        }
    }
    println!("{checked} random instances equal brute force");
}

#[test]
fn optimum_joining_bricks_reached_from_different_sides() {
    // A U of five bricks and a sixth below its gap, viewed along +y: the
    // optimum with two cells puts the U's two arms into one cell with the
    // bar (joined at the top), which a stage-by-stage build that only adds
    // a brick to a cell it touches at that stage misses.
    let tiles = [
        [0, 0, 0],
        [0, 1, 0],
        [0, 2, 0],
        [1, 2, 0],
        [2, 2, 0],
        [2, 1, 0],
        [2, 0, 0],
        [1, 0, 0],
    ];
    let g = BrickGraph::new(&tiles, [true, true, true]).expect("graph");
    for combine in [Composite::Sum, Composite::Max] {
        let p = GroupingParams {
            nodes: 2,
            max_per_cell: 7,
            cost: CostModel {
                combine,
                ..Default::default()
            },
        };
        let r = group_bricks(&g, &p).expect("group");
        let w = brute_force(&g, &p).expect("feasible");
        assert!((r.cost - w).abs() < 1e-12, "{combine:?}: {} vs {w}", r.cost);
        check_valid(&g, &p, &r);
    }
}

#[test]
fn hard_cases_are_clear() {
    let one = BrickGraph::new(&[[3, 3, 3]], [true; 3]).expect("graph");
    let p = GroupingParams {
        nodes: 4,
        max_per_cell: 4,
        cost: CostModel::default(),
    };
    assert_eq!(group_bricks(&one, &p).expect("one brick").cells, vec![1]);
    let none = BrickGraph::new(&[], [true; 3]).expect("graph");
    assert!(group_bricks(&none, &p)
        .expect_err("empty")
        .to_string()
        .contains("no non-empty brick"));
    let row: Vec<[u32; 3]> = (0..6).map(|x| [x, 0, 0]).collect();
    let g = BrickGraph::new(&row, [true; 3]).expect("graph");
    let tight = GroupingParams {
        nodes: 2,
        max_per_cell: 6,
        cost: CostModel {
            capacity: 2,
            ..Default::default()
        },
    };
    let e = group_bricks(&g, &tight).expect_err("capacity").to_string();
    assert!(e.contains("capacity 2"), "{e}");
    // N larger than the number of bricks, and N = 1.
    let many = GroupingParams {
        nodes: 64,
        max_per_cell: 6,
        cost: CostModel::default(),
    };
    check_valid(&g, &many, &group_bricks(&g, &many).expect("many nodes"));
    let single = GroupingParams {
        nodes: 1,
        max_per_cell: 6,
        cost: CostModel::default(),
    };
    assert_eq!(group_bricks(&g, &single).expect("one node").cells.len(), 1);
}

#[test]
fn two_tier_equals_brute_force_over_partitions_and_assignments() {
    let mut rng = Rng(0x1234_5678_9abc_def1);
    let mut checked = 0;
    for b in 1..=7usize {
        for _ in 0..if b <= 5 { 25 } else { 6 } {
            let (g, one) = random_instance(&mut rng, b);
            let p = TwoTierParams {
                nodes: 1 + rng.below(3) as usize,
                max_per_cell: one.max_per_cell,
                render: one.cost.render,
                composite: one.cost.composite,
                x1: 0.0005,
                x2: 0.0005 * (1 + rng.below(6)) as f64,
                combine: one.cost.combine,
                capacity: if rng.below(3) == 0 {
                    2 + rng.below(4) as usize
                } else {
                    usize::MAX
                },
            };
            let want = brute_force_two_tier(&g, &p);
            match group_bricks_two_tier(&g, &p) {
                Ok(r) => {
                    let w = want.expect("brute force found none");
                    assert!(
                        (r.cost - w).abs() < 1e-12,
                        "B={b}: DP {} vs brute force {w} ({p:?})",
                        r.cost
                    );
                    assert_eq!(r.cells.iter().fold(0u64, |a, &c| a | c), g.all());
                    assert!(r.node_of.iter().all(|&n| n < p.nodes));
                }
                Err(e) => assert!(
                    want.is_none(),
                    "B={b}: DP failed ({e}), brute force {want:?}"
                ),
            }
            checked += 1;
        }
    }
    println!("{checked} two-tier instances equal brute force");
}

#[test]
fn two_tier_uses_more_cells_than_nodes_when_images_are_cheap() {
    // Six bricks in a row, 2 nodes: with cheap extra images and costly local
    // composites, more cells than nodes is optimal.
    let row: Vec<[u32; 3]> = (0..6).map(|x| [x, 0, 0]).collect();
    let g = BrickGraph::new(&row, [true; 3]).expect("graph");
    let p = TwoTierParams {
        nodes: 2,
        max_per_cell: 6,
        render: 0.001,
        composite: 0.002,
        x1: 0.0005,
        x2: 0.0001,
        combine: Composite::Sum,
        capacity: usize::MAX,
    };
    let r = group_bricks_two_tier(&g, &p).expect("two tier");
    assert!(r.cells.len() > 2, "{r:?}");
    assert!((r.cost - brute_force_two_tier(&g, &p).expect("bf")).abs() < 1e-12);
}

/// Work loads: every feasible partition (by the §7 definition) of bricks
/// with random work, its cost `X·(k − 1) + R·max cell work` computed here.
fn brute_force_work(g: &BrickGraph, p: &GroupingParams) -> Option<f64> {
    let mut best: Option<f64> = None;
    for_each_partition(g.len(), |label, cells| {
        if cells > p.nodes {
            return;
        }
        if let Some(masks) = feasible(g, label, cells, p.max_per_cell) {
            let works: Vec<u64> = masks
                .iter()
                .map(|m| {
                    (0..g.len())
                        .filter(|&i| m >> i & 1 == 1)
                        .map(|i| g.work[i])
                        .sum()
                })
                .collect();
            let max = *works.iter().max().unwrap_or(&0);
            if max as usize > p.cost.capacity {
                return;
            }
            let c = p.cost.network * (cells as f64 - 1.0) + p.cost.render * max as f64;
            best = Some(best.map_or(c, |x: f64| x.min(c)));
        }
    });
    best
}

#[test]
fn dp_in_work_units_equals_brute_force_on_random_instances() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut checked = 0;
    for b in 1..=9usize {
        for _ in 0..if b <= 6 { 25 } else { 4 } {
            let (g, mut p) = random_instance(&mut rng, b);
            let work: Vec<u64> = (0..b).map(|_| 1 + rng.below(6)).collect();
            let g = g.with_work(work).expect("work");
            p.cost.unit = LoadUnit::Work;
            if p.cost.capacity != usize::MAX {
                p.cost.capacity = 4 + rng.below(12) as usize;
            }
            assert_dp_equals(&g, &p, brute_force_work(&g, &p), b);
            checked += 1;
        }
    }
    assert!(checked > 100, "{checked}");
}
