//! Real volumes for tests, fetched (once, cached) by `scripts/fetch-data.sh`.
//! A test that needs one calls [`real_data`]; failure to fetch fails the
//! test with the script's message — never a silent skip.

use std::path::PathBuf;
use std::sync::OnceLock;

/// A seeded xorshift generator: `rnd(n)` is uniform-ish in `0..n`.
pub(crate) fn xorshift(seed: u64) -> impl FnMut(u64) -> u64 {
    let mut st = seed | 1;
    move |n: u64| {
        st ^= st << 13;
        st ^= st >> 7;
        st ^= st << 17;
        st % n
    }
}

/// Path of `name` in the data cache, fetching it first if needed.
pub fn real_data(name: &str) -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    let dir = DIR.get_or_init(|| {
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
        let out = std::process::Command::new("bash")
            .arg(root.join("scripts/fetch-data.sh"))
            .output()
            .expect("run scripts/fetch-data.sh");
        assert!(
            out.status.success(),
            "scripts/fetch-data.sh failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
    });
    let p = dir.join(name);
    assert!(
        p.is_file(),
        "{} missing after scripts/fetch-data.sh",
        p.display()
    );
    p
}

/// The tests' deterministic random numbers (xorshift64).
#[derive(Debug, Clone)]
pub struct XorShift(pub u64);

impl XorShift {
    /// The next raw value.
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    /// A value in `0..n` (`0` when `n` is 0).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
    /// A value in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// 8-connected region labels of one slice by flood fill, numbered in
/// order of first appearance: the oracle for the run-based labelling
/// (`sps::regions`, the crop rectangles).
pub(crate) fn regions_by_flood(mask: &[bool], nx: usize, ny: usize) -> Vec<u32> {
    let mut label = vec![0u32; mask.len()];
    let mut next = 0;
    let mut stack = Vec::new();
    for s in 0..mask.len() {
        if !mask[s] || label[s] != 0 {
            continue;
        }
        next += 1;
        label[s] = next;
        stack.push(s);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % nx, i / nx);
            for yy in y.saturating_sub(1)..(y + 2).min(ny) {
                for xx in x.saturating_sub(1)..(x + 2).min(nx) {
                    let j = yy * nx + xx;
                    if mask[j] && label[j] == 0 {
                        label[j] = next;
                        stack.push(j);
                    }
                }
            }
        }
    }
    label
}

/// `count` random slice masks of up to `side × side` voxels, of densities
/// from sparse specks to nearly full, from a fixed seed: `(mask, nx, ny)`.
pub(crate) fn random_masks(seed: u64, count: usize, side: u64) -> Vec<(Vec<bool>, usize, usize)> {
    let mut rnd = xorshift(seed);
    (0..count)
        .map(|_| {
            let (nx, ny) = (1 + rnd(side) as usize, 1 + rnd(side) as usize);
            let density = 1 + rnd(99);
            let mask = (0..nx * ny).map(|_| rnd(100) < density).collect();
            (mask, nx, ny)
        })
        .collect()
}
