//! Flex-block tree: structure, visibility order against depth along sampled
//! rays, the octant table, neighbour links, and the file format.

use super::tree::*;
use crate::Box3;

use crate::test_data::XorShift as Rng;

fn random_tree(rng: &mut Rng, leaves: usize) -> FlexBlockTree {
    fn split(rng: &mut Rng, b: &mut TreeBuilder, bx: Box3, leaves: usize, node: &mut u32) -> u32 {
        let axes: Vec<usize> = (0..3).filter(|&a| bx.hi[a] - bx.lo[a] >= 2).collect();
        if leaves <= 1 || axes.is_empty() {
            *node += 1;
            return b.leaf(
                bx,
                *node - 1,
                vec![FlexBlock {
                    bbox: bx,
                    voxels: bx.volume(),
                }],
            );
        }
        let a = axes[rng.below(axes.len() as u64) as usize];
        let cut = bx.lo[a] + 1 + rng.below(u64::from(bx.hi[a] - bx.lo[a] - 1)) as u32;
        let (mut l, mut h) = (bx, bx);
        l.hi[a] = cut;
        h.lo[a] = cut;
        let nl = 1 + rng.below(leaves as u64 - 1) as usize;
        let lo = split(rng, b, l, nl, node);
        let hi = split(rng, b, h, leaves - nl, node);
        b.inner(a as u8, cut, lo, hi)
    }
    let bounds = Box3::new([0; 3], [16, 12, 20]);
    let mut b = TreeBuilder::new();
    let mut node = 0;
    let root = split(rng, &mut b, bounds, leaves, &mut node);
    b.finish(bounds, root, "test".into()).expect("valid")
}

/// Cells a ray crosses for a positive length, by entry parameter; boxes are
/// half-open, so a ray lying in a shared face belongs to the upper cell.
fn crossed(t: &FlexBlockTree, o: [f64; 3], d: [f64; 3], from: f64) -> Vec<u32> {
    let mut hits = Vec::new();
    for (i, c) in t.cells.iter().enumerate() {
        let (mut t0, mut t1) = (from, f64::INFINITY);
        let mut inside = true;
        for a in 0..3 {
            let (lo, hi) = (f64::from(c.bounds.lo[a]), f64::from(c.bounds.hi[a]));
            if d[a] == 0.0 {
                inside &= lo <= o[a] && o[a] < hi;
            } else {
                let (ta, tb) = ((lo - o[a]) / d[a], (hi - o[a]) / d[a]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
        }
        if inside && t1 - t0 > 1e-9 {
            hits.push((t0, i as u32));
        }
    }
    hits.sort_by(|a, b| a.0.total_cmp(&b.0));
    hits.into_iter().map(|h| h.1).collect()
}

fn assert_in_order(order: &[u32], seq: &[u32], what: &str) {
    let mut rank = vec![usize::MAX; order.len()];
    for (k, &c) in order.iter().enumerate() {
        rank[c as usize] = k;
    }
    for w in seq.windows(2) {
        assert!(
            rank[w[0] as usize] < rank[w[1] as usize],
            "{what}: cell {} is crossed before {} but ordered after",
            w[0],
            w[1]
        );
    }
}

#[test]
fn leaves_tile_the_box_and_orders_are_permutations() {
    let mut rng = Rng(77);
    for leaves in [1, 2, 7, 30] {
        let t = random_tree(&mut rng, leaves);
        assert_eq!(
            t.cells.iter().map(|c| c.bounds.volume()).sum::<u64>(),
            t.bounds.volume()
        );
        let mut o = t.order_perspective([3.0, 4.0, 5.0]);
        o.sort_unstable();
        assert_eq!(o, (0..t.cells.len() as u32).collect::<Vec<_>>());
    }
}

#[test]
fn orthographic_order_follows_depth_along_rays() {
    let mut rng = Rng(0xdead_beef);
    for _ in 0..30 {
        let n = 2 + rng.below(40) as usize;
        let t = random_tree(&mut rng, n);
        for k in 0..40 {
            let mut d = [0.0; 3].map(|_: f64| rng.unit() * 2.0 - 1.0);
            if k % 4 == 0 {
                d[(k / 4) % 3] = 0.0; // zero components
            }
            if k % 7 == 0 {
                d = [0.0, 0.0, if k % 2 == 0 { 1.0 } else { -1.0 }];
            }
            // Origins on a grid of integer (cut-plane) positions half the time.
            let o: [f64; 3] = std::array::from_fn(|a| {
                let v = rng.unit() * f64::from(t.bounds.hi[a]);
                if k % 2 == 0 {
                    v.floor()
                } else {
                    v
                }
            });
            let back: [f64; 3] = std::array::from_fn(|a| o[a] - 100.0 * d[a]);
            let order = t.order_orthographic(d);
            assert_in_order(
                &order,
                &crossed(&t, back, d, 0.0),
                &format!("ortho d={d:?}"),
            );
        }
        // The octant table equals traversal.
        let table = t.octant_table();
        for (oct, row) in table.iter().enumerate() {
            let d = [0, 1, 2].map(|a| if oct >> a & 1 == 1 { 0.5 } else { -0.25 });
            assert_eq!(*row, t.order_orthographic(d));
        }
    }
}

#[test]
fn perspective_order_follows_depth_including_eyes_on_cut_planes() {
    let mut rng = Rng(12345);
    for _ in 0..30 {
        let n = 2 + rng.below(40) as usize;
        let t = random_tree(&mut rng, n);
        let cuts: Vec<(usize, u32)> = t
            .nodes
            .iter()
            .filter_map(|n| match n {
                TreeNode::Inner { axis, cut, .. } => Some((*axis as usize, *cut)),
                _ => None,
            })
            .collect();
        for k in 0..30 {
            let mut eye: [f64; 3] =
                std::array::from_fn(|a| rng.unit() * f64::from(t.bounds.hi[a] + 10) - 5.0);
            if k % 2 == 0 && !cuts.is_empty() {
                let (a, c) = cuts[rng.below(cuts.len() as u64) as usize];
                eye[a] = f64::from(c); // on a cut plane
            }
            let order = t.order_perspective(eye);
            for _ in 0..20 {
                let mut d = [0.0; 3].map(|_: f64| rng.unit() * 2.0 - 1.0);
                if rng.below(3) == 0 {
                    d[rng.below(3) as usize] = 0.0;
                }
                assert_in_order(
                    &order,
                    &crossed(&t, eye, d, 0.0),
                    &format!("eye {eye:?} d {d:?}"),
                );
            }
        }
    }
}

#[test]
fn neighbours_are_symmetric_and_cover_faces() {
    let mut rng = Rng(999);
    let t = random_tree(&mut rng, 25);
    let nb = t.neighbours();
    for (i, faces) in nb.iter().enumerate() {
        for (f, list) in faces.iter().enumerate() {
            for &j in list {
                assert!(
                    nb[j as usize][f ^ 1].contains(&(i as u32)),
                    "{i} -> {j} through face {f} not mirrored"
                );
            }
        }
    }
    // A ray leaving a cell through the middle of a face enters a listed neighbour.
    for (i, c) in t.cells.iter().enumerate() {
        for axis in 0..3 {
            if c.bounds.hi[axis] == t.bounds.hi[axis] {
                continue;
            }
            let mut p: [f64; 3] =
                std::array::from_fn(|a| 0.5 * f64::from(c.bounds.lo[a] + c.bounds.hi[a]));
            p[axis] = f64::from(c.bounds.hi[axis]) + 0.25;
            let entered = t.cells.iter().position(|o| {
                (0..3)
                    .all(|a| f64::from(o.bounds.lo[a]) <= p[a] && p[a] < f64::from(o.bounds.hi[a]))
            });
            let j = entered.expect("inside the volume") as u32;
            assert!(
                nb[i][2 * axis + 1].contains(&j),
                "cell {i} +axis {axis}: {j} not a neighbour"
            );
        }
    }
}

#[test]
fn tree_files_round_trip_and_bad_files_are_rejected() {
    let mut rng = Rng(4242);
    let t = random_tree(&mut rng, 12);
    let text = t.to_json().expect("json");
    assert_eq!(FlexBlockTree::from_json(&text, "t.json").expect("load"), t);
    let old = text.replace(&format!("\"version\": {TREE_VERSION}"), "\"version\": 99");
    assert!(FlexBlockTree::from_json(&old, "t.json")
        .expect_err("version")
        .to_string()
        .contains("version 99"));
    let mut broken = t.clone();
    broken.cells[0].bounds.hi[0] += 1;
    let e = FlexBlockTree::from_json(&broken.to_json().expect("json"), "b.json")
        .expect_err("bad box")
        .to_string();
    assert!(e.contains("b.json") && e.contains("cell 0"), "{e}");
}
