//! Random ray paths over cells for the schedulers' and bounds' tests: a
//! seeded xorshift and paths that never stay in a cell.

/// A xorshift generator: `rnd(n)` is in `0..n`.
pub fn xorshift(seed: u64) -> impl FnMut(u64) -> u64 {
    let mut state = seed;
    move |n: u64| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state % n
    }
}

/// `1 + rnd(paths)` paths over `cells` cells, each one cell and then up to
/// `max_len − 1` more, no cell twice in a row.
pub fn random_paths(
    rnd: &mut impl FnMut(u64) -> u64,
    cells: u32,
    paths: u64,
    max_len: u64,
) -> Vec<Vec<u32>> {
    (0..1 + rnd(paths))
        .map(|_| {
            let mut p = vec![rnd(u64::from(cells)) as u32];
            for _ in 0..rnd(max_len) {
                let mut c = rnd(u64::from(cells)) as u32;
                if Some(&c) == p.last() {
                    c = (c + 1) % cells;
                }
                p.push(c);
            }
            p
        })
        .collect()
}

/// The cell-tree of `paths`, each recorded from the root.
pub fn tree_of(paths: &[Vec<u32>]) -> crate::celltree::CellTree {
    let mut t = crate::celltree::CellTree::new();
    for p in paths {
        t.record_path(p);
    }
    t
}
