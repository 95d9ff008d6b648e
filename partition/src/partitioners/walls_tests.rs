//! Moving walls against brute force over the same cut family.

use super::walls::{cost_of, solve, Loads};
use super::Partitioner;
use super::*;
use crate::prep::{prep, PrepParams, Segmentation};
use crate::store::Store;
use crate::{procedural, OwnedSlices};

fn store_of(dir: &std::path::Path, seed: u64, n: u32) -> Store {
    store_with(dir, seed, n, 4)
}

fn store_with(dir: &std::path::Path, seed: u64, n: u32, brick_size: u32) -> Store {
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
    let out = dir.join(format!("s{seed}-{n}-{brick_size}"));
    let params = PrepParams {
        brick_size,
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

/// The cut family from its definition (docs/algorithms.md §7), written here
/// again: stage boundaries `zs` (slabs grouped as evenly as possible),
/// x-candidates `xs` every `spacing` voxels rounded up to whole tiles (or
/// 8³ blocks when the input has block work, `fine`).
fn family(
    input: &PartitionInput<'_>,
    stages: usize,
    spacing: u32,
    fine: bool,
    axes: Option<[usize; 2]>,
) -> (Vec<u32>, Vec<u32>, [usize; 2]) {
    let t = if fine {
        8
    } else {
        input.store.manifest.brick_size
    };
    let d = input.dims;
    let [sa, axis] = axes.unwrap_or(if d[0] >= d[1] { [2, 0] } else { [2, 1] });
    let mut bounds: Vec<u32> = if fine {
        (0..d[sa]).step_by(8).collect()
    } else if sa == 2 {
        input.slabs.iter().map(|s| s.z0).collect()
    } else {
        (0..d[sa]).step_by(t as usize).collect()
    };
    bounds.push(d[sa]);
    bounds.dedup();
    let slabs = bounds.len() - 1;
    let g = stages.clamp(1, slabs);
    let zs = (0..=g).map(|i| bounds[i * slabs / g]).collect();
    let step = spacing.div_ceil(t) * t;
    let mut xs: Vec<u32> = (0..d[axis]).step_by(step as usize).collect();
    xs.push(d[axis]);
    (zs, xs, [sa, axis])
}

/// Every z-slab decomposition and every x-cut subset per z-slab; each
/// cell's load is summed over the store's base bricks (their tiles'
/// overlap with the cell's voxel box), and the cost is the model's formula
/// — none of it from the DP's code.
fn brute_force(
    input: &PartitionInput<'_>,
    (stages, spacing, axes): (usize, u32, Option<[usize; 2]>),
    n: usize,
    c: &CostModel,
    exact: bool,
) -> Option<f64> {
    let (zs, xs, [sa, axis]) = family(input, stages, spacing, input.fine.is_some(), axes);
    let t = input.store.manifest.brick_size;
    let load = |x0: u32, x1: u32, z0: u32, z1: u32| -> u64 {
        if let Some(f) = &input.fine {
            // Every block the cell's x and z ranges overlap, all y.
            let mut sum = 0;
            for bz in 0..f.grid[2] {
                for by in 0..f.grid[1] {
                    for bx in 0..f.grid[0] {
                        let b = [bx, by, bz];
                        let (x, z) = (b[axis] * 8, b[sa] * 8);
                        if x < x1 && x0 < x + 8 && z < z1 && z0 < z + 8 {
                            sum += f.work[((bz * f.grid[1] + by) * f.grid[0] + bx) as usize];
                        }
                    }
                }
            }
            return sum;
        }
        input
            .bricks
            .iter()
            .zip(&input.work)
            .filter(|(b, _)| {
                let (bx, bz) = (b.tile[axis] * t, b.tile[sa] * t);
                bx < x1 && x0 < bx + t && bz < z1 && z0 < bz + t
            })
            .map(|(_, &w)| w)
            .sum()
    };
    let (g, k) = (zs.len() - 1, xs.len() - 1);
    let mut best: Option<f64> = None;
    for zmask in 0u32..(1 << (g - 1)) {
        let mut slabs = Vec::new();
        let mut start = 0;
        for s in 0..g {
            if s == g - 1 || zmask >> s & 1 == 1 {
                slabs.push((zs[start], zs[s + 1]));
                start = s + 1;
            }
        }
        let per = 1u32 << (k - 1);
        let mut choice = vec![0u32; slabs.len()];
        loop {
            let mut loads = Vec::new();
            for (&(z0, z1), &m) in slabs.iter().zip(&choice) {
                let mut pts = vec![xs[0]];
                pts.extend((1..k).filter(|&c| m >> (c - 1) & 1 == 1).map(|c| xs[c]));
                pts.push(xs[k]);
                for p in pts.windows(2) {
                    loads.push(load(p[0], p[1], z0, z1));
                }
            }
            let ok_count = if exact {
                loads.len() == n
            } else {
                loads.len() <= n
            };
            if ok_count && loads.iter().all(|&b| b >= 1 && b as usize <= c.capacity) {
                let r = loads.len() as f64;
                let max = *loads.iter().max().expect("a cell") as f64;
                let local = match (c.unit, c.combine) {
                    (LoadUnit::Work, _) => 0.0,
                    (_, Composite::Sum) => loads.iter().map(|&b| b as f64 - 1.0).sum(),
                    (_, Composite::Max) => max - 1.0,
                };
                let v = c.network * (r - 1.0) + c.render * max + c.composite * local;
                best = Some(best.map_or(v, |b: f64| b.min(v)));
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
        // Uneven work per brick (as a transfer function makes it).
        let input = PartitionInput::from_store(&store).expect("input");
        let work: Vec<u64> = (0..input.bricks.len() as u64)
            .map(|i| 1 + (i * 7 + seed) % 5)
            .collect();
        let weighted = PartitionInput::from_store(&store)
            .expect("input")
            .with_work(work)
            .expect("work");
        for input in [&input, &weighted] {
            for (stages, spacing, axes) in [
                (3, 4, None),
                (4, 8, None),
                (2, 4, None),
                (3, 4, Some([0, 1])),
                (2, 4, Some([1, 2])),
            ] {
                let l = Loads::new(input, stages, spacing, super::WallGrain::Tile, axes)
                    .expect("loads");
                if l.candidates() > 5 || l.stages() > 4 {
                    continue;
                }
                for (combine, unit, exact) in [
                    (Composite::Sum, LoadUnit::Bricks, false),
                    (Composite::Max, LoadUnit::Bricks, false),
                    (Composite::Sum, LoadUnit::Work, false),
                    (Composite::Sum, LoadUnit::Work, true),
                    (Composite::Sum, LoadUnit::Bricks, true),
                ] {
                    for nodes in [1usize, 2, 4, 7] {
                        for (net, cap) in
                            [(0.0005, usize::MAX), (0.00005, usize::MAX), (0.0005, 12)]
                        {
                            let c = CostModel {
                                network: net,
                                combine,
                                capacity: cap,
                                unit,
                                ..Default::default()
                            };
                            let want =
                                brute_force(input, (stages, spacing, axes), nodes, &c, exact);
                            let got = solve(&l, nodes, &c, exact);
                            match (got, want) {
                                (Some(g), Some(w)) => {
                                    assert!((g.cost - w).abs() < 1e-12, "seed {seed} G={stages} w={spacing} n={nodes} {unit:?} exact {exact}: DP {} vs brute {w}", g.cost);
                                    assert_eq!(cost_of(&l, &g, &c), Some(g.cost));
                                    let cells: usize = g.slabs.iter().map(|s| s.2.len() + 1).sum();
                                    assert!(if exact {
                                        cells == nodes
                                    } else {
                                        cells <= nodes
                                    });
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
    }
    assert!(checked > 100, "only {checked} instances");
    println!("{checked} moving-walls instances equal brute force");
}

#[test]
fn moving_walls_tree_is_valid_and_balanced() {
    let dir = tempfile::tempdir().expect("dir");
    let store = store_of(dir.path(), 3, 32);
    let input = PartitionInput::from_store(&store).expect("input");
    let orientations = std::iter::once(None).chain(MovingWalls::ORIENTATIONS.map(Some));
    for (nodes, axes) in [1usize, 3, 8]
        .into_iter()
        .flat_map(|n| orientations.clone().map(move |a| (n, a)))
    {
        let mw = MovingWalls {
            stages: 6,
            spacing: 4,
            cost: CostModel::default(),
            one_cell_per_node: false,
            grain: super::WallGrain::Tile,
            axes,
        };
        let tree = mw.partition(&input, nodes).expect("walls");
        tree.validate().expect("valid");
        assert!(tree.cells.len() <= nodes);
        let s = stats(&tree, &input, nodes).expect("stats");
        assert_eq!(
            s.voxels.iter().sum::<u64>(),
            store.manifest.stats.nonempty_voxels
        );
        if let Some([a, b]) = axes {
            // The axis neither stages nor walls cut spans every cell.
            let whole = 3 - a - b;
            assert!(
                tree.cells
                    .iter()
                    .all(|c| c.bounds.lo[whole] == 0 && c.bounds.hi[whole] == input.dims[whole]),
                "{axes:?}: every cell spans axis {whole}"
            );
            let name = format!("axes={}{}", ["x", "y", "z"][a], ["x", "y", "z"][b]);
            assert!(tree.made_by.contains(&name), "{}", tree.made_by);
        }
    }
    let bad = MovingWalls {
        axes: Some([1, 1]),
        ..MovingWalls {
            stages: 2,
            spacing: 4,
            cost: CostModel::default(),
            one_cell_per_node: false,
            grain: super::WallGrain::Tile,
            axes: None,
        }
    };
    let e = bad.partition(&input, 2).expect_err("axes").to_string();
    assert!(e.contains("two different axes"), "{e}");
    let tight = MovingWalls {
        stages: 2,
        spacing: 32,
        cost: CostModel {
            capacity: 1,
            ..Default::default()
        },
        one_cell_per_node: false,
        grain: super::WallGrain::Tile,
        axes: None,
    };
    let e = tight
        .partition(&input, 2)
        .expect_err("capacity")
        .to_string();
    assert!(e.contains("capacity of 1"), "{e}");
}

/// Walls that cut inside tiles (`WallGrain::Block`): the DP equals the
/// brute force over the block-grain cut family, with each cell's load
/// summed here over the blocks it overlaps; the block work keeps every
/// tile's sum and follows the weights.
#[test]
fn moving_walls_inside_tiles_equal_brute_force() {
    let dir = tempfile::tempdir().expect("dir");
    let (mut checked, mut inside_tiles) = (0, 0);
    let l_axis = |i: &PartitionInput<'_>| if i.dims[0] >= i.dims[1] { 0 } else { 1 };
    for seed in 1..=4u64 {
        let store = store_with(dir.path(), seed, 40, 16);
        let input = PartitionInput::from_store(&store).expect("input");
        let work: Vec<u64> = (0..input.bricks.len() as u64)
            .map(|i| 100 + (i * 37 + seed * 11) % 400)
            .collect();
        let grid = [5u32; 3];
        // Weights: a pseudo-random half of the blocks visible.
        let weights: Vec<u64> = (0..125u64).map(|i| (i * 13 + seed) % 2).collect();
        let fine_input = PartitionInput::from_store(&store)
            .expect("input")
            .with_work(work.clone())
            .expect("work")
            .with_block_weights(grid, &weights)
            .expect("block work");
        let f = fine_input.fine.as_ref().expect("fine");
        for (b, &w) in input.bricks.iter().zip(&work) {
            let mut sum = 0;
            for z in b.tile[2] * 2..(b.tile[2] * 2 + 2).min(5) {
                for y in b.tile[1] * 2..(b.tile[1] * 2 + 2).min(5) {
                    for x in b.tile[0] * 2..(b.tile[0] * 2 + 2).min(5) {
                        let v = f.at([x, y, z]);
                        let i = ((z * 5 + y) * 5 + x) as usize;
                        assert!(
                            weights[i] == 1 || v == 0 || {
                                // All-invisible tiles spread evenly.
                                let any = (b.tile[2] * 2..(b.tile[2] * 2 + 2).min(5)).any(|zz| {
                                    (b.tile[1] * 2..(b.tile[1] * 2 + 2).min(5)).any(|yy| {
                                        (b.tile[0] * 2..(b.tile[0] * 2 + 2).min(5)).any(|xx| {
                                            weights[((zz * 5 + yy) * 5 + xx) as usize] == 1
                                        })
                                    })
                                });
                                !any
                            }
                        );
                        sum += v;
                    }
                }
            }
            assert_eq!(sum, w * f.scale, "tile {:?} keeps its work", b.tile);
        }
        for (stages, spacing, axes) in [
            (3, 8, None),
            (2, 8, None),
            (3, 16, None),
            (3, 8, Some([0, 2])),
            (2, 8, Some([1, 0])),
        ] {
            let l = Loads::new(&fine_input, stages, spacing, super::WallGrain::Block, axes)
                .expect("loads");
            assert_eq!(l.unit, 8);
            for (exact, nodes) in [(false, 2usize), (true, 2), (true, 4), (false, 5)] {
                for net in [0.0005, 0.0] {
                    let c = CostModel {
                        network: net,
                        render: 1e-5,
                        unit: LoadUnit::Work,
                        ..Default::default()
                    };
                    let want = brute_force(&fine_input, (stages, spacing, axes), nodes, &c, exact);
                    let got = solve(&l, nodes, &c, exact);
                    match (got, want) {
                        (Some(g), Some(w)) => {
                            assert!((g.cost - w).abs() < 1e-12, "seed {seed} G={stages} w={spacing} n={nodes} exact {exact}: DP {} vs brute {w}", g.cost);
                        }
                        (None, None) => {}
                        (g, w) => panic!("seed {seed}: DP {g:?} vs brute force {w:?}"),
                    }
                    checked += 1;
                }
            }
        }
        // The tree's walls may cut tiles: some cell face off the 16-grid.
        let mw = MovingWalls {
            stages: 3,
            spacing: 8,
            cost: CostModel {
                render: 1e-5,
                unit: LoadUnit::Work,
                ..Default::default()
            },
            one_cell_per_node: true,
            grain: super::WallGrain::Block,
            axes: None,
        };
        let tree = mw.partition(&fine_input, 4).expect("walls");
        tree.validate().expect("valid");
        assert!(tree.made_by.contains("grain=block"), "{}", tree.made_by);
        let w = fine_input.node_work(&tree, 4);
        // Every block counted once (the cuts are on the 8-grid), to the
        // rounding back to brick units.
        let total = f.work.iter().sum::<u64>() / f.scale;
        assert!(
            w.iter().sum::<u64>().abs_diff(total) <= 4,
            "block work is counted once"
        );
        let axis = l_axis(&fine_input);
        inside_tiles += tree
            .cells
            .iter()
            .filter(|c| {
                c.bounds.lo[axis] % 16 != 0
                    || c.bounds.hi[axis] % 16 != 0 && c.bounds.hi[axis] != 40
            })
            .count();
    }
    assert!(checked >= 48, "only {checked} instances");
    assert!(inside_tiles > 0, "no wall cut inside a tile");
}
