//! Tree partitioners on stores made by `prep`.

use super::*;
use crate::prep::{prep, PrepParams, Segmentation};
use crate::store::Store;
use crate::{procedural, OwnedSlices};

/// An uneven volume: a thin skeleton (three rods) and two dense blobs.
fn uneven_store(dir: &std::path::Path, slab: (u32, u32)) -> Store {
    let n = 40u32;
    let v = procedural::from_fn_u8([n, n, n], [1.0; 3], |x, y, z| {
        let rod = ((x - 5.0).abs() < 1.0 && (y - 5.0).abs() < 1.0)
            || ((y - 30.0).abs() < 1.0 && (z - 8.0).abs() < 1.0)
            || ((x - 20.0).abs() < 1.0 && (z - 33.0).abs() < 1.0);
        let blob = ((x - 30.0).powi(2) + (y - 10.0).powi(2) + (z - 30.0).powi(2)) < 49.0
            || ((x - 12.0).powi(2) + (y - 28.0).powi(2) + (z - 12.0).powi(2)) < 25.0;
        if rod || blob {
            200.0
        } else {
            0.0
        }
    });
    let out = dir.join(format!("store-{}-{}", slab.0, slab.1));
    let params = PrepParams {
        brick_size: 8,
        slab_min: slab.0,
        slab_max: slab.1,
        ..PrepParams::new(
            out.clone(),
            Segmentation::nonzero(v.clone()),
            dir.to_path_buf(),
        )
    };
    prep(&mut OwnedSlices(v), params, None, &mut |_| {}).expect("prep");
    Store::open(&out).expect("store")
}

fn check_valid(tree: &FlexBlockTree, input: &PartitionInput<'_>, nodes: usize) -> PartitionStats {
    tree.validate().expect("valid tree");
    assert!(tree.cells.len() <= nodes);
    let s = stats(tree, input, nodes).expect("stats");
    assert_eq!(
        s.voxels.iter().sum::<u64>(),
        input.store.manifest.stats.nonempty_voxels,
        "every voxel in exactly one cell"
    );
    // Every non-empty voxel lies in a flex-block of its cell.
    for z in 0..input.dims[2] {
        let (_, mask) = input.store.read_slice(z).expect("slice");
        for (i, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
            let p = [i as u32 % input.dims[0], i as u32 / input.dims[0], z];
            let cell = tree
                .cells
                .iter()
                .find(|c| c.bounds.contains(p))
                .expect("some cell holds it");
            assert!(
                cell.blocks.iter().any(|f| f.bbox.contains(p)),
                "voxel {p:?} outside its cell's flex-blocks"
            );
        }
    }
    s
}

#[test]
fn every_tree_partitioner_is_valid_for_many_node_counts() {
    let dir = tempfile::tempdir().expect("dir");
    let store = uneven_store(dir.path(), (4, 8));
    let input = PartitionInput::from_store(&store).expect("input");
    let parts: Vec<Box<dyn Partitioner>> = vec![
        Box::new(Grid::default()),
        Box::new(Grid { three_d: true }),
        Box::new(SlabKd),
        Box::new(KdTree),
    ];
    for p in &parts {
        for nodes in [1usize, 2, 3, 4, 8, 16, 64, 200] {
            if p.name() == "kd" && !nodes.is_power_of_two() {
                assert!(p.partition(&input, nodes).is_err(), "kd refuses {nodes}");
                continue;
            }
            let tree = p
                .partition(&input, nodes)
                .unwrap_or_else(|e| panic!("{} {nodes}: {e}", p.name()));
            let s = check_valid(&tree, &input, nodes);
            if nodes == 1 {
                assert_eq!(s.cells, 1);
            }
        }
    }
}

#[test]
fn slab_kd_equals_the_baseline_where_slab_boundaries_allow() {
    // One slice per slab: projections resolve every z, so the cuts agree.
    let dir = tempfile::tempdir().expect("dir");
    let store = uneven_store(dir.path(), (1, 1));
    let input = PartitionInput::from_store(&store).expect("input");
    for nodes in [2usize, 4, 8, 16] {
        let a = SlabKd.partition(&input, nodes).expect("slab-kd");
        let b = KdTree.partition(&input, nodes).expect("kd");
        assert_eq!(a.nodes, b.nodes, "{nodes} nodes: different cuts");
    }
}

#[test]
fn slab_kd_balances_better_than_the_grid_on_uneven_data() {
    let dir = tempfile::tempdir().expect("dir");
    let store = uneven_store(dir.path(), (4, 8));
    let input = PartitionInput::from_store(&store).expect("input");
    let g = stats(
        &Grid::default().partition(&input, 8).expect("grid"),
        &input,
        8,
    )
    .expect("stats");
    let k = stats(&SlabKd.partition(&input, 8).expect("slab-kd"), &input, 8).expect("stats");
    let vmax = |s: &PartitionStats| {
        *s.voxels.iter().max().unwrap_or(&0) as f64 / (s.voxels.iter().sum::<u64>() as f64 / 8.0)
    };
    println!(
        "8 nodes, max/mean voxels: grid {:.2} (idle nodes {}), slab-kd {:.2}",
        vmax(&g),
        g.voxels.iter().filter(|&&v| v == 0).count(),
        vmax(&k)
    );
    assert!(vmax(&k) < vmax(&g));
}

#[test]
fn an_empty_volume_is_a_clear_error() {
    let dir = tempfile::tempdir().expect("dir");
    let v = procedural::from_fn_u8([8, 8, 8], [1.0; 3], |_, _, _| 0.0);
    let params = PrepParams {
        brick_size: 8,
        slab_min: 2,
        slab_max: 4,
        ..PrepParams::new(
            dir.path().join("empty"),
            Segmentation::nonzero(v.clone()),
            dir.path().to_path_buf(),
        )
    };
    prep(&mut OwnedSlices(v), params, None, &mut |_| {}).expect("prep");
    let store = Store::open(&dir.path().join("empty")).expect("store");
    let e = PartitionInput::from_store(&store)
        .expect_err("empty")
        .to_string();
    assert!(e.contains("no non-empty voxel"), "{e}");
}

fn store_with(dir: &std::path::Path, name: &str, f: impl Fn(f32, f32, f32) -> f32) -> Store {
    let v = procedural::from_fn_u8([24, 24, 24], [1.0; 3], f);
    let out = dir.join(name);
    let params = PrepParams {
        brick_size: 8,
        slab_min: 4,
        slab_max: 24,
        ..PrepParams::new(
            out.clone(),
            Segmentation::nonzero(v.clone()),
            dir.to_path_buf(),
        )
    };
    prep(&mut OwnedSlices(v), params, None, &mut |_| {}).expect("prep");
    Store::open(&out).expect("store")
}

#[test]
fn hard_cases_one_brick_one_slab_many_nodes_one_node() {
    let dir = tempfile::tempdir().expect("dir");
    let one_voxel = store_with(dir.path(), "one", |x, y, z| {
        if (x, y, z) == (5.0, 6.0, 7.0) {
            9.0
        } else {
            0.0
        }
    });
    let thin = store_with(dir.path(), "thin", |x, y, z| {
        if (10.0..12.0).contains(&z) && (x + y) % 3.0 == 0.0 {
            9.0
        } else {
            0.0
        }
    });
    for (name, store) in [("one brick", &one_voxel), ("all in one slab", &thin)] {
        let input = PartitionInput::from_store(store).expect("input");
        if name == "all in one slab" {
            let slabs_with_data = input.slabs.iter().filter(|s| s.total() > 0).count();
            assert_eq!(slabs_with_data, 1, "the thin band lies in one slab");
        }
        let parts: Vec<Box<dyn Partitioner>> = vec![
            Box::new(Grid::default()),
            Box::new(SlabKd),
            Box::new(KdTree),
            Box::new(MovingWalls {
                stages: 4,
                spacing: 8,
                cost: CostModel::default(),
                one_cell_per_node: false,
                grain: super::WallGrain::Tile,
                axes: None,
            }),
        ];
        for nodes in [1usize, 4, 64] {
            for p in &parts {
                let tree = p
                    .partition(&input, nodes)
                    .unwrap_or_else(|e| panic!("{name}, {} N={nodes}: {e}", p.name()));
                check_valid(&tree, &input, nodes);
            }
            let g = GroupedPartition::build(
                &input,
                &GroupingParams {
                    nodes,
                    max_per_cell: usize::MAX,
                    cost: CostModel::default(),
                },
                20,
            )
            .unwrap_or_else(|e| panic!("{name}, grouping N={nodes}: {e}"));
            for cells in &g.octants {
                assert!(cells.len() <= nodes && !cells.is_empty());
                assert_eq!(
                    cells.iter().fold(0u64, |a, &c| a | c).count_ones() as usize,
                    g.tiles.len()
                );
            }
            assert_eq!(
                g.stats(&input, nodes).voxels.iter().sum::<u64>(),
                store.manifest.stats.nonempty_voxels
            );
        }
    }
}
