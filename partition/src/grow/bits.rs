//! Qualify bits packed 64 to a word, row by row: what region growing's
//! pass 1 makes of each slice, stores between the passes and labels.
//!
//! Packed bits are one eighth of the bytes of a `bool` per voxel, so the
//! slab buffer, the temporary file and both labellings move and scan an
//! eighth as much memory; runs are found a word at a time from trailing
//! zeros, so empty space costs one compare per 64 voxels.

/// One slice's bits: row `y` is `words[y * wpr..(y + 1) * wpr]`, voxel `x`
/// its bit `x % 64` of word `x / 64`; bits past `nx` are zero.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SliceBits {
    pub nx: usize,
    pub ny: usize,
    pub words: Vec<u64>,
}

impl SliceBits {
    /// Words per row.
    pub fn wpr(nx: usize) -> usize {
        nx.div_ceil(64)
    }

    /// Packs `nx × ny` voxels, `on(i)` for linear index `i`.
    pub fn from_fn(nx: usize, ny: usize, mut on: impl FnMut(usize) -> bool) -> Self {
        let wpr = Self::wpr(nx);
        let mut words = vec![0u64; wpr * ny];
        for y in 0..ny {
            let row = &mut words[y * wpr..(y + 1) * wpr];
            for x in 0..nx {
                row[x / 64] |= u64::from(on(y * nx + x)) << (x % 64);
            }
        }
        Self { nx, ny, words }
    }

    /// Packs bytes of one slice: voxel `i` is on when `test(bytes[i])`.
    /// Per 64 voxels, the tests go to 64 bytes of 0/1 (a loop the compiler
    /// vectorizes), then eight bytes at a time to eight bits by one
    /// multiply: byte `k`'s bit moves to bit `56 + k`, with no carries, as
    /// every partial product has its own bit.
    pub fn from_bytes(nx: usize, ny: usize, bytes: &[u8], test: impl Fn(u8) -> bool) -> Self {
        const GATHER: u64 = 0x0102_0408_1020_4080;
        let wpr = Self::wpr(nx);
        let mut words = vec![0u64; wpr * ny];
        for (y, src) in bytes.chunks_exact(nx.max(1)).take(ny).enumerate() {
            let row = &mut words[y * wpr..(y + 1) * wpr];
            for (w, chunk) in row.iter_mut().zip(src.chunks(64)) {
                let mut flags = [0u8; 64];
                for (f, &b) in flags.iter_mut().zip(chunk) {
                    *f = u8::from(test(b));
                }
                let mut m = 0u64;
                for (k, eight) in flags.chunks_exact(8).enumerate() {
                    let mut e = [0u8; 8];
                    e.copy_from_slice(eight);
                    m |= (u64::from_le_bytes(e).wrapping_mul(GATHER) >> 56) << (8 * k);
                }
                *w = m;
            }
        }
        Self { nx, ny, words }
    }

    /// All off.
    pub fn empty(nx: usize, ny: usize) -> Self {
        Self {
            nx,
            ny,
            words: vec![0; Self::wpr(nx) * ny],
        }
    }

    /// Turns voxels `x0..x1` of row `y` on.
    pub fn set_range(&mut self, y: usize, x0: usize, x1: usize) {
        let row = &mut self.words[y * Self::wpr(self.nx)..];
        let mut x = x0;
        while x < x1 {
            let (w, b) = (x / 64, x % 64);
            let n = (64 - b).min(x1 - x);
            let ones = if n == 64 { !0 } else { ((1u64 << n) - 1) << b };
            row[w] |= ones;
            x += n;
        }
    }

    /// One `bool` per voxel.
    pub fn to_bools(&self) -> Vec<bool> {
        let mut out = vec![false; self.nx * self.ny];
        for y in 0..self.ny {
            self.row_runs(y, |x0, x1| {
                out[y * self.nx + x0..y * self.nx + x1].fill(true)
            });
        }
        out
    }

    /// Calls `f(x0, x1)` for every run of row `y`, in rising x.
    pub fn row_runs(&self, y: usize, f: impl FnMut(usize, usize)) {
        let wpr = Self::wpr(self.nx);
        for_bit_runs(&self.words[y * wpr..(y + 1) * wpr], self.nx, f);
    }

    /// Whether voxel `i` (linear index) is on.
    pub fn get(&self, i: usize) -> bool {
        let (x, y) = (i % self.nx, i / self.nx);
        self.words[y * Self::wpr(self.nx) + x / 64] >> (x % 64) & 1 == 1
    }

    /// Whether any voxel is on.
    pub fn any(&self) -> bool {
        self.words.iter().any(|&w| w != 0)
    }

    /// The bounding rectangle `[x0, y0, x1, y1)` of the voxels on.
    pub fn bounding(&self) -> Option<[u32; 4]> {
        let wpr = Self::wpr(self.nx);
        let mut r: Option<[u32; 4]> = None;
        for (y, row) in self.words.chunks_exact(wpr.max(1)).enumerate() {
            let Some(first) = row.iter().position(|&w| w != 0) else {
                continue;
            };
            let last = row.iter().rposition(|&w| w != 0).unwrap_or(first);
            let x0 = (first * 64) as u32 + row[first].trailing_zeros();
            let x1 = (last * 64) as u32 + 64 - row[last].leading_zeros();
            let y = y as u32;
            r = Some(match r {
                None => [x0, y, x1, y + 1],
                Some([a, b, c, _]) => [a.min(x0), b, c.max(x1), y + 1],
            });
        }
        r
    }
}

/// Calls `f(x0, x1)` for every maximal run `x0..x1` of set bits among the
/// first `n` bits of `row` (bits past `n` zero), in rising x.
pub fn for_bit_runs(row: &[u64], n: usize, mut f: impl FnMut(usize, usize)) {
    // The first bit ≥ `x` equal to `one`, or `n`.
    let next = |x: usize, one: bool| -> usize {
        let mut w = x / 64;
        if w >= row.len() {
            return n;
        }
        let flip = |v: u64| if one { v } else { !v };
        let mut cur = flip(row[w]) & (!0u64 << (x % 64));
        while cur == 0 {
            w += 1;
            if w >= row.len() {
                return n;
            }
            cur = flip(row[w]);
        }
        (w * 64 + cur.trailing_zeros() as usize).min(n)
    };
    let mut x = 0;
    while x < n {
        let x0 = next(x, true);
        if x0 >= n {
            return;
        }
        x = next(x0, false);
        f(x0, x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bit_runs_bounding_and_packing_equal_the_bool_view() {
        let mut r = crate::test_data::xorshift(0x2545_f491_4f6c_dd1d);
        for _ in 0..800 {
            let (nx, ny) = (1 + r(150) as usize, 1 + r(5) as usize);
            let p = 1 + r(99);
            let mut on = r(2) == 0;
            let bools: Vec<bool> = (0..nx * ny)
                .map(|_| {
                    if r(100) < p.min(100 - p).max(2) {
                        on = !on;
                    }
                    on
                })
                .collect();
            let bits = SliceBits::from_fn(nx, ny, |i| bools[i]);
            assert_eq!(bits.to_bools(), bools);
            let mut by_runs = SliceBits::empty(nx, ny);
            for y in 0..ny {
                bits.row_runs(y, |x0, x1| by_runs.set_range(y, x0, x1));
            }
            assert_eq!(by_runs, bits);
            let bytes: Vec<u8> = bools.iter().map(|&b| u8::from(b) * 7).collect();
            assert_eq!(SliceBits::from_bytes(nx, ny, &bytes, |b| b == 7), bits);
            assert_eq!(bits.any(), bools.contains(&true));
            for (i, &b) in bools.iter().enumerate() {
                assert_eq!(bits.get(i), b);
            }
            let want = crate::store::Rect::bounding(bools.iter().copied(), nx)
                .map(|r| [r.x0, r.y0, r.x1, r.y1]);
            assert_eq!(bits.bounding(), want);
            let wpr = SliceBits::wpr(nx);
            for y in 0..ny {
                let (mut a, mut b) = (Vec::new(), Vec::new());
                super::super::labels::for_runs(&bools[y * nx..(y + 1) * nx], |x0, x1| {
                    a.push((x0, x1))
                });
                for_bit_runs(&bits.words[y * wpr..(y + 1) * wpr], nx, |x0, x1| {
                    b.push((x0, x1))
                });
                assert_eq!(a, b, "row {y} of {nx}");
            }
        }
    }
}
