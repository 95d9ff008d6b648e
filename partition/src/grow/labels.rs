//! Deterministic connected-component labelling of one slab held in memory.
//!
//! Both passes of out-of-core region growing label each slab from the same
//! qualify bits, so the labelling must be a pure function of them: labels
//! are numbered 1..=n in order of each component's first voxel in scan
//! order (x fastest, then y, then z); 0 is background.

use super::Connectivity;

/// Labels of a slab of `dims = [X, Y, T]` voxels.
#[derive(Debug, Default)]
pub(crate) struct SlabLabels {
    pub labels: Vec<u32>,
    pub count: u32,
}

/// Labels the qualifying voxels (`bits[i]`) of a slab.
pub(crate) fn label_slab(
    bits: &[bool],
    dims: [usize; 3],
    conn: Connectivity,
    out: &mut SlabLabels,
) {
    let [nx, ny, nz] = dims;
    let n = nx * ny * nz;
    out.labels.clear();
    out.labels.resize(n, 0);
    // Provisional labels with a union-find over labels (not voxels).
    let mut parent: Vec<u32> = vec![0];
    let offsets = backward_offsets(conn);
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let i = (z * ny + y) * nx + x;
                if !bits[i] {
                    continue;
                }
                let mut best = 0u32;
                for &(dx, dy, dz) in offsets {
                    let (xx, yy, zz) = (x as isize + dx, y as isize + dy, z as isize + dz);
                    if xx < 0 || yy < 0 || zz < 0 || xx >= nx as isize || yy >= ny as isize {
                        continue;
                    }
                    let j = (zz as usize * ny + yy as usize) * nx + xx as usize;
                    let l = out.labels[j];
                    if l == 0 {
                        continue;
                    }
                    let r = find(&mut parent, l);
                    if best == 0 {
                        best = r;
                    } else if r != best {
                        let (a, b) = (best.min(r), best.max(r));
                        parent[b as usize] = a;
                        best = a;
                    }
                }
                if best == 0 {
                    best = parent.len() as u32;
                    parent.push(best);
                }
                out.labels[i] = best;
            }
        }
    }
    // Final labels in order of first appearance of each root.
    let mut remap = vec![0u32; parent.len()];
    let mut next = 0u32;
    for l in out.labels.iter_mut() {
        if *l == 0 {
            continue;
        }
        let r = find(&mut parent, *l) as usize;
        if remap[r] == 0 {
            next += 1;
            remap[r] = next;
        }
        *l = remap[r];
    }
    out.count = next;
}

fn find(parent: &mut [u32], mut l: u32) -> u32 {
    while parent[l as usize] != l {
        let p = parent[l as usize];
        parent[l as usize] = parent[p as usize];
        l = p;
    }
    l
}

/// Neighbours already visited in scan order.
fn backward_offsets(conn: Connectivity) -> &'static [(isize, isize, isize)] {
    const SIX: [(isize, isize, isize); 3] = [(-1, 0, 0), (0, -1, 0), (0, 0, -1)];
    const TWENTY_SIX: [(isize, isize, isize); 13] = [
        (-1, 0, 0),
        (-1, -1, 0),
        (0, -1, 0),
        (1, -1, 0),
        (-1, -1, -1),
        (0, -1, -1),
        (1, -1, -1),
        (-1, 0, -1),
        (0, 0, -1),
        (1, 0, -1),
        (-1, 1, -1),
        (0, 1, -1),
        (1, 1, -1),
    ];
    match conn {
        Connectivity::Six => &SIX,
        Connectivity::TwentySix => &TWENTY_SIX,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_in_first_appearance_order() {
        // Two components in a 4x1x1 row and a diagonal pair in 2x2x1.
        let mut out = SlabLabels::default();
        label_slab(
            &[true, false, true, true],
            [4, 1, 1],
            Connectivity::Six,
            &mut out,
        );
        assert_eq!(out.labels, vec![1, 0, 2, 2]);
        assert_eq!(out.count, 2);
        let diag = [true, false, false, true];
        label_slab(&diag, [2, 2, 1], Connectivity::Six, &mut out);
        assert_eq!(out.count, 2);
        label_slab(&diag, [2, 2, 1], Connectivity::TwentySix, &mut out);
        assert_eq!(out.count, 1);
    }

    #[test]
    fn u_shape_joins_late() {
        // A U in x-y: two arms joined only at y = 2.
        let (nx, ny) = (3, 3);
        let mut bits = vec![false; nx * ny];
        for y in 0..3 {
            bits[y * nx] = true;
            bits[y * nx + 2] = true;
        }
        bits[2 * nx + 1] = true;
        let mut out = SlabLabels::default();
        label_slab(&bits, [nx, ny, 1], Connectivity::Six, &mut out);
        assert_eq!(out.count, 1);
        assert!(out.labels.iter().zip(&bits).all(|(&l, &b)| (l == 1) == b));
    }
}
