//! Deterministic connected-component labelling of one slab held in memory.
//!
//! Both passes of out-of-core region growing label each slab from the same
//! qualify bits, so the labelling must be a pure function of them: labels
//! are numbered 1..=n in order of each component's first voxel in scan
//! order (x fastest, then y, then z); 0 is background.

use super::bits::{for_bit_runs, SliceBits};
use super::Connectivity;

/// Labels of a slab of `dims = [X, Y, T]` voxels, as runs: the voxels of
/// a label are exactly its runs (no per-voxel array is kept, so labelling
/// costs in proportion to the runs, not the voxels).
#[derive(Debug, Default)]
pub(crate) struct SlabLabels {
    pub count: u32,
    /// The runs of qualifying voxels of each row, in scan order, with
    /// their final labels (consumers that need boxes or counts per label
    /// read these instead of every voxel).
    pub runs: Vec<LabelRun>,
}

impl SlabLabels {
    /// The label of voxel `i` (linear index in the slab; 0: background).
    pub fn label_at(&self, i: usize) -> u32 {
        let k = self.runs.partition_point(|r| r.start + r.len as usize <= i);
        match self.runs.get(k) {
            Some(r) if r.start <= i => r.label,
            _ => 0,
        }
    }

    /// The runs that start in `a..b` (with `a` and `b` at row starts, the
    /// runs inside those rows: runs never cross a row).
    pub fn runs_in(&self, a: usize, b: usize) -> &[LabelRun] {
        let lo = self.runs.partition_point(|r| r.start < a);
        let hi = self.runs.partition_point(|r| r.start < b);
        &self.runs[lo..hi]
    }

    /// The labels of voxels `a..b` (row starts), one per voxel, written
    /// into `out` (resized), each mapped through `f` (0 stays 0).
    #[cfg(test)]
    pub fn dense_into(&self, a: usize, b: usize, out: &mut Vec<u32>, f: impl Fn(u32) -> u32) {
        out.clear();
        out.resize(b - a, 0);
        for r in self.runs_in(a, b) {
            let s = r.start - a;
            out[s..s + r.len as usize].fill(f(r.label));
        }
    }

    /// The runs as `start..end` index ranges, in scan order.
    pub fn spans(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.runs
            .iter()
            .map(|r| (r.start, r.start + r.len as usize))
    }

    /// The labels of the first `n` voxels, one per voxel.
    #[cfg(test)]
    pub fn dense(&self, n: usize) -> Vec<u32> {
        let mut out = Vec::new();
        self.dense_into(0, n, &mut out, |l| l);
        out
    }
}

/// A run of voxels `start..start + len` (linear indices, within one row)
/// of one label.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct LabelRun {
    pub start: usize,
    pub len: u32,
    pub label: u32,
}

/// A run of qualifying voxels in one row: `x0..x1`, provisional label.
#[derive(Clone, Copy, Debug)]
struct Run {
    x0: u32,
    x1: u32,
    label: u32,
}

/// Runs of one slice, by row: row `y` holds `runs[rows[y]..rows[y + 1]]`,
/// sorted by `x0` (and so by `x1`, runs being disjoint).
#[derive(Debug, Default)]
struct SliceRuns {
    runs: Vec<Run>,
    rows: Vec<usize>,
}

impl SliceRuns {
    fn row(&self, y: usize) -> &[Run] {
        &self.runs[self.rows[y]..self.rows[y + 1]]
    }
}

/// Labels the qualifying voxels (`bits[i]`) of a slab.
///
/// Run-based: each row's runs of qualifying voxels get one provisional
/// label, joined (union-find over labels) with the runs they touch in the
/// row before and in the slice before — overlapping x ranges for
/// 6-connectivity; ranges widened by one voxel and the three nearest rows
/// of the slice before for 26 — so the work goes with the runs, not the
/// voxels and their 3 or 13 neighbours. Only two slices of runs are held.
/// The result is the same function of the bits as a voxel-by-voxel scan
/// (tested against one).
pub(crate) fn label_slab(
    bits: &[bool],
    dims: [usize; 3],
    conn: Connectivity,
    out: &mut SlabLabels,
) {
    let [nx, ny, _] = dims;
    label_rows(dims, conn, out, |z, y, f| {
        let base = (z * ny + y) * nx;
        for_runs(&bits[base..base + nx], f);
    });
}

/// [`label_slab`] of packed bits: slice `z` is `words[z * ny * wpr..]` in
/// the row layout of [`SliceBits`].
pub(crate) fn label_slab_bits(
    words: &[u64],
    dims: [usize; 3],
    conn: Connectivity,
    out: &mut SlabLabels,
) {
    let [nx, ny, _] = dims;
    let wpr = SliceBits::wpr(nx);
    label_rows(dims, conn, out, |z, y, f| {
        let base = (z * ny + y) * wpr;
        for_bit_runs(&words[base..base + wpr], nx, f);
    });
}

/// The labelling over rows whose runs `rows(z, y, f)` hands to `f` in
/// rising x.
fn label_rows(
    dims: [usize; 3],
    conn: Connectivity,
    out: &mut SlabLabels,
    mut rows: impl FnMut(usize, usize, &mut dyn FnMut(usize, usize)),
) {
    let [nx, ny, nz] = dims;
    out.runs.clear();
    let wide = u32::from(conn == Connectivity::TwentySix);
    let mut parent: Vec<u32> = vec![0];
    let mut prev = SliceRuns::default();
    let mut cur = SliceRuns::default();
    for z in 0..nz {
        cur.runs.clear();
        cur.rows.clear();
        cur.rows.push(0);
        for y in 0..ny {
            let base = (z * ny + y) * nx;
            let row_start = cur.runs.len();
            // Neighbour rows: the row before in this slice (its runs are
            // complete), and the same row or the three nearest of the slice
            // before. Each keeps a cursor: runs of this row come in rising
            // x, so the first neighbour run a run can touch only moves right.
            let above = if y > 0 { cur.rows[y - 1] } else { row_start };
            let (y0, y1) = match (z > 0, wide == 1) {
                (false, _) => (1, 0),
                (true, true) => (y.saturating_sub(1), (y + 1).min(ny - 1)),
                (true, false) => (y, y),
            };
            let mut cursors = [0usize; 4];
            rows(z, y, &mut |x0, x| {
                let (lo, hi) = ((x0 as u32).saturating_sub(wide), x as u32 + wide);
                let mut best = 0u32;
                let mut join = |runs: &[Run], at: &mut usize, parent: &mut Vec<u32>| {
                    while *at < runs.len() && runs[*at].x1 <= lo {
                        *at += 1;
                    }
                    for r in runs[*at..].iter().take_while(|r| r.x0 < hi) {
                        let root = find(parent, r.label);
                        if best == 0 {
                            best = root;
                        } else if root != best {
                            let (a, b) = (best.min(root), best.max(root));
                            parent[b as usize] = a;
                            best = a;
                        }
                    }
                };
                let [c0, rest @ ..] = &mut cursors;
                join(&cur.runs[above..row_start], c0, &mut parent);
                for (yy, at) in (y0..=y1).zip(rest.iter_mut()) {
                    join(prev.row(yy), at, &mut parent);
                }
                if best == 0 {
                    best = parent.len() as u32;
                    parent.push(best);
                }
                cur.runs.push(Run {
                    x0: x0 as u32,
                    x1: x as u32,
                    label: best,
                });
                out.runs.push(LabelRun {
                    start: base + x0,
                    len: (x - x0) as u32,
                    label: best,
                });
            });
            cur.rows.push(cur.runs.len());
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    // Final labels in order of first appearance of each root: runs are in
    // scan order, so a root's first run holds its first voxel.
    let mut remap = vec![0u32; parent.len()];
    let mut next = 0u32;
    for run in &mut out.runs {
        let r = find(&mut parent, run.label) as usize;
        if remap[r] == 0 {
            next += 1;
            remap[r] = next;
        }
        run.label = remap[r];
    }
    out.count = next;
}

/// The 8-connected regions of one `nx × ny` slice, labelled 1..=n in
/// order of first appearance (a one-slice slab at 26-connectivity).
pub(crate) fn label_slice(mask: &[bool], nx: usize, ny: usize, out: &mut SlabLabels) {
    label_slab(mask, [nx, ny, 1], Connectivity::TwentySix, out);
}

/// The maximal runs `start..end` (linear indices, each within one row) of
/// a row-major `nx`-wide mask, in scan order.
pub(crate) fn mask_spans(mask: &[bool], nx: usize) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    for (y, row) in mask.chunks(nx.max(1)).enumerate() {
        let base = y * nx;
        for_runs(row, |a, b| spans.push((base + a, base + b)));
    }
    spans
}

/// [`label_slice`] of a packed mask slice.
pub(crate) fn label_slice_bits(mask: &SliceBits, out: &mut SlabLabels) {
    label_slab_bits(
        &mask.words,
        [mask.nx, mask.ny, 1],
        Connectivity::TwentySix,
        out,
    );
}

/// Calls `f(x0, x1)` for every maximal run `x0..x1` of `true` in `row`,
/// in rising x. Eight voxels are looked at per step: a word of all-false
/// (or, inside a run, all-true) bytes is passed at once, and a mixed word's
/// first change is found from its trailing zeros, so sparse rows cost in
/// proportion to their words and runs.
pub(crate) fn for_runs(row: &[bool], mut f: impl FnMut(usize, usize)) {
    const ONES: u64 = 0x0101_0101_0101_0101;
    let bytes: &[u8] = bytemuck::cast_slice(row);
    let n = bytes.len();
    let word = |x: usize| {
        let mut w = [0u8; 8];
        w.copy_from_slice(&bytes[x..x + 8]);
        u64::from_le_bytes(w)
    };
    // The first x ≥ `x` whose byte differs from `fill` (0 or 1).
    let scan = |mut x: usize, fill: u64| -> usize {
        while x + 8 <= n {
            let d = word(x) ^ (fill * ONES);
            if d != 0 {
                return x + (d.trailing_zeros() / 8) as usize;
            }
            x += 8;
        }
        while x < n && u64::from(bytes[x]) == fill {
            x += 1;
        }
        x
    };
    let mut x = 0;
    loop {
        let x0 = scan(x, 0);
        if x0 >= n {
            return;
        }
        x = scan(x0, 1);
        f(x0, x);
    }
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
#[cfg(test)]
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

    /// The voxel-by-voxel scan the run-based labelling replaced: each
    /// qualifying voxel joins its 3 or 13 already-visited neighbours.
    fn label_by_voxels(bits: &[bool], dims: [usize; 3], conn: Connectivity) -> (Vec<u32>, u32) {
        let [nx, ny, nz] = dims;
        let mut labels = vec![0u32; nx * ny * nz];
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
                        let l = labels[(zz as usize * ny + yy as usize) * nx + xx as usize];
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
                    labels[i] = best;
                }
            }
        }
        let mut remap = vec![0u32; parent.len()];
        let mut next = 0u32;
        for l in labels.iter_mut().filter(|l| **l != 0) {
            let r = find(&mut parent, *l) as usize;
            if remap[r] == 0 {
                next += 1;
                remap[r] = next;
            }
            *l = remap[r];
        }
        (labels, next)
    }

    #[test]
    fn runs_label_exactly_as_the_voxel_scan() {
        let mut rnd = crate::test_data::xorshift(0x1234_5678_9abc_def0);
        let mut out = SlabLabels::default();
        for round in 0..600 {
            let dims = [
                1 + rnd(13) as usize,
                1 + rnd(9) as usize,
                1 + rnd(7) as usize,
            ];
            let n = dims.iter().product::<usize>();
            // Densities from sparse specks to nearly full.
            let density = 1 + rnd(99);
            let bits: Vec<bool> = (0..n).map(|_| rnd(100) < density).collect();
            for conn in [Connectivity::Six, Connectivity::TwentySix] {
                label_slab(&bits, dims, conn, &mut out);
                let (want, count) = label_by_voxels(&bits, dims, conn);
                assert_eq!(out.dense(n), want, "round {round} {dims:?} {conn:?}");
                for (i, &l) in want.iter().enumerate() {
                    assert_eq!(out.label_at(i), l, "label_at({i})");
                }
                assert_eq!(out.count, count, "round {round}");
                // The runs are the maximal runs of each row, in scan order,
                // with the voxels' labels.
                let mut from_runs = vec![0u32; n];
                let mut last_end = 0;
                for r in &out.runs {
                    assert!(r.len > 0 && r.start >= last_end);
                    let x = r.start % dims[0];
                    assert!(x + r.len as usize <= dims[0], "a run stays in its row");
                    let end = r.start + r.len as usize;
                    let before = (x > 0).then(|| bits[r.start - 1]);
                    let after = (!end.is_multiple_of(dims[0])).then(|| bits[end]);
                    assert!(before != Some(true) && after != Some(true), "maximal run");
                    from_runs[r.start..end].fill(r.label);
                    last_end = end;
                }
                assert_eq!(from_runs, want, "runs cover the labels");
            }
        }
    }

    #[test]
    fn runs_of_a_row_by_words_equal_a_voxel_scan() {
        let mut rnd = crate::test_data::xorshift(0x9e37_79b9_7f4a_7c15);
        for _ in 0..2000 {
            let n = rnd(70) as usize;
            // Long runs of either value (the word steps) and specks.
            let p = 1 + rnd(99);
            let mut on = rnd(2) == 0;
            let row: Vec<bool> = (0..n)
                .map(|_| {
                    if rnd(100) < p.min(100 - p).max(3) {
                        on = !on;
                    }
                    on
                })
                .collect();
            let mut want = Vec::new();
            let mut x = 0;
            while x < n {
                if row[x] {
                    let x0 = x;
                    while x < n && row[x] {
                        x += 1;
                    }
                    want.push((x0, x));
                } else {
                    x += 1;
                }
            }
            let mut got = Vec::new();
            for_runs(&row, |a, b| got.push((a, b)));
            assert_eq!(got, want, "{row:?}");
        }
    }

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
        assert_eq!(out.dense(4), vec![1, 0, 2, 2]);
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
        assert!(out
            .dense(nx * ny)
            .iter()
            .zip(&bits)
            .all(|(&l, &b)| (l == 1) == b));
    }
}
