//! The brick-grouping DP against brute force: every set partition of the
//! bricks (restricted growth strings), checked for feasibility by rules
//! written here independently of the DP.

use super::*;

/// Feasibility by the §7 definition, and the partition's cost.
fn brute_force(g: &BrickGraph, p: &GroupingParams) -> Option<f64> {
    let b = g.len();
    let mut label = vec![0usize; b];
    let mut best: Option<f64> = None;
    loop {
        let cells = label.iter().max().map_or(0, |&m| m + 1);
        let mut masks = vec![0u64; cells];
        for (i, &l) in label.iter().enumerate() {
            masks[l] |= 1 << i;
        }
        let sizes: Vec<usize> = masks.iter().map(|m| m.count_ones() as usize).collect();
        let largest = sizes.iter().copied().max().unwrap_or(0);
        let ok = cells <= p.nodes
            && largest <= p.max_per_cell.min(p.cost.capacity)
            && masks.iter().all(|&m| connected(g, m))
            && acyclic(g, &label, cells);
        if ok {
            let c = p.cost.cost(b, cells, largest);
            best = Some(best.map_or(c, |x: f64| x.min(c)));
        }
        // Next restricted growth string.
        let mut i = b;
        loop {
            if i == 1 {
                return best;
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

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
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
            let want = brute_force(&g, &p);
            match group_bricks(&g, &p) {
                Ok(r) => {
                    let w = want.expect("brute force found none, the DP found one");
                    assert!(
                        (r.cost - w).abs() < 1e-12,
                        "B={b}: DP {} vs brute force {w} ({p:?})",
                        r.cost
                    );
                    check_valid(&g, &p, &r);
                }
                Err(e) => assert!(
                    want.is_none(),
                    "B={b}: DP failed ({e}) but brute force found {want:?}"
                ),
            }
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
