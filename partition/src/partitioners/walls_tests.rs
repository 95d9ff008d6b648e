//! Moving walls against brute force over the same cut family.

use super::walls::{cost_of, solve, Loads, Walls};
use super::Partitioner;
use super::*;
use crate::prep::{prep, PrepParams, Segmentation};
use crate::store::Store;
use crate::{procedural, OwnedSlices};

fn store_of(dir: &std::path::Path, seed: u64, n: u32) -> Store {
    let mut rng = crate::test_data::XorShift(seed | 1);
    let mut rnd = move || rng.unit();
    // A few random dense boxes in an n³ volume.
    let boxes: Vec<[f32; 6]> = (0..4)
        .map(|_| {
            let c: [f32; 3] = std::array::from_fn(|_| (rnd() * f64::from(n)) as f32);
            let r = (1.0 + rnd() * f64::from(n) / 5.0) as f32;
            [c[0] - r, c[1] - r, c[2] - r, c[0] + r, c[1] + r, c[2] + r]
        })
        .collect();
    let v = procedural::from_fn_u8([n; 3], [1.0; 3], move |x, y, z| {
        let inside = boxes
            .iter()
            .any(|b| b[0] <= x && x < b[3] && b[1] <= y && y < b[4] && b[2] <= z && z < b[5]);
        if inside {
            100.0
        } else {
            0.0
        }
    });
    let out = dir.join(format!("s{seed}"));
    let params = PrepParams {
        brick_size: 4,
        slab_min: 2,
        slab_max: 4,
        ..PrepParams::new(
            out.clone(),
            Segmentation::nonzero(v.clone()),
            dir.to_path_buf(),
        )
    };
    prep(&mut OwnedSlices(v), params, None, &mut |_| {}).expect("prep");
    Store::open(&out).expect("store")
}

/// Every z-slab decomposition and every x-cut subset per z-slab.
fn brute_force(l: &Loads, n: usize, c: &CostModel) -> Option<f64> {
    let (g, k) = (l.stages(), l.candidates());
    let mut best: Option<f64> = None;
    for zmask in 0u32..(1 << (g - 1)) {
        let mut slabs = Vec::new();
        let mut start = 0;
        for s in 0..g {
            if s == g - 1 || zmask >> s & 1 == 1 {
                slabs.push((start, s));
                start = s + 1;
            }
        }
        // All x-cut subsets, one per slab: an odometer over 2^(k-1) each.
        let per = 1u32 << (k - 1);
        let mut choice = vec![0u32; slabs.len()];
        loop {
            let walls = Walls {
                slabs: slabs
                    .iter()
                    .zip(&choice)
                    .map(|(&(i, j), &m)| {
                        (i, j, (1..k).filter(|&c| m >> (c - 1) & 1 == 1).collect())
                    })
                    .collect(),
                cost: 0.0,
            };
            let cells: usize = walls.slabs.iter().map(|s| s.2.len() + 1).sum();
            if cells <= n {
                if let Some(v) = cost_of(l, &walls, c) {
                    best = Some(best.map_or(v, |b: f64| b.min(v)));
                }
            }
            let mut d = 0;
            while d < choice.len() {
                choice[d] += 1;
                if choice[d] < per {
                    break;
                }
                choice[d] = 0;
                d += 1;
            }
            if d == choice.len() {
                break;
            }
        }
    }
    best
}

#[test]
fn moving_walls_equals_brute_force_over_its_cut_family() {
    let dir = tempfile::tempdir().expect("dir");
    let mut checked = 0;
    for seed in 1..=6u64 {
        let store = store_of(dir.path(), seed, 20);
        let input = PartitionInput::from_store(&store).expect("input");
        for (stages, spacing) in [(3, 4), (4, 8), (2, 4)] {
            let l = Loads::new(&input, stages, spacing).expect("loads");
            if l.candidates() > 5 || l.stages() > 4 {
                continue;
            }
            for combine in [Composite::Sum, Composite::Max] {
                for nodes in [1usize, 2, 4, 7] {
                    for (net, cap) in [(0.0005, usize::MAX), (0.00005, usize::MAX), (0.0005, 12)] {
                        let c = CostModel {
                            network: net,
                            combine,
                            capacity: cap,
                            ..Default::default()
                        };
                        let want = brute_force(&l, nodes, &c);
                        let got = solve(&l, nodes, &c);
                        match (got, want) {
                            (Some(g), Some(w)) => {
                                assert!((g.cost - w).abs() < 1e-12, "seed {seed} G={stages} w={spacing} n={nodes}: DP {} vs brute {w}", g.cost);
                                assert_eq!(cost_of(&l, &g, &c), Some(g.cost));
                            }
                            (None, None) => {}
                            (g, w) => panic!("seed {seed}: DP {g:?} vs brute force {w:?}"),
                        }
                        checked += 1;
                    }
                }
            }
        }
    }
    assert!(checked > 100, "only {checked} instances");
    println!("{checked} moving-walls instances equal brute force");
}

#[test]
fn moving_walls_tree_is_valid_and_balanced() {
    let dir = tempfile::tempdir().expect("dir");
    let store = store_of(dir.path(), 3, 32);
    let input = PartitionInput::from_store(&store).expect("input");
    for nodes in [1usize, 3, 8] {
        let mw = MovingWalls {
            stages: 6,
            spacing: 4,
            cost: CostModel::default(),
        };
        let tree = mw.partition(&input, nodes).expect("walls");
        tree.validate().expect("valid");
        assert!(tree.cells.len() <= nodes);
        let s = stats(&tree, &input, nodes).expect("stats");
        assert_eq!(
            s.voxels.iter().sum::<u64>(),
            store.manifest.stats.nonempty_voxels
        );
    }
    let tight = MovingWalls {
        stages: 2,
        spacing: 32,
        cost: CostModel {
            capacity: 1,
            ..Default::default()
        },
    };
    let e = tight
        .partition(&input, 2)
        .expect_err("capacity")
        .to_string();
    assert!(e.contains("capacity of 1"), "{e}");
}
