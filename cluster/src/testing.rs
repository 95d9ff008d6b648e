//! Test and benchmark inputs for the exchanges, and their oracle: seeded
//! images and a dense serial front-to-back chain written independently of
//! [`crate::Piece`]'s blending. Used by this crate's tests and by
//! `flexblock exchange --check` across real MPI ranks.

use crate::piece::{Piece, Rect};

/// A small deterministic generator (64-bit LCG, high bits).
fn lcg(seed: u64) -> impl FnMut() -> u32 {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 33) as u32
    }
}

/// Image `seed` of a `w × h` frame: premultiplied RGBA with random alpha
/// over a random rectangle, or over the whole frame when `full`.
pub fn image(seed: u64, w: u32, h: u32, full: bool) -> Piece {
    let mut next = lcg(seed);
    let rect: Rect = if full {
        [0, 0, w, h]
    } else {
        let (a, b) = (next() % (w + 1), next() % (w + 1));
        let (c, d) = (next() % (h + 1), next() % (h + 1));
        [a.min(b), c.min(d), a.max(b), c.max(d)]
    };
    let n = ((rect[2] - rect[0]) * (rect[3] - rect[1])) as usize;
    let pixels = (0..n)
        .map(|_| {
            let alpha = (next() % 1001) as f32 / 1000.0;
            let mut c = || alpha * (next() % 1001) as f32 / 1000.0;
            [c(), c(), c(), alpha]
        })
        .collect();
    Piece { rect, pixels }
}

/// The oracle: a dense `w × h` accumulator, `acc += (1 − acc.a) · image`
/// for each image front to back.
pub fn chain(images: &[Piece], w: u32, h: u32) -> Vec<[f32; 4]> {
    let mut acc = vec![[0.0f32; 4]; (w * h) as usize];
    for p in images {
        let pw = p.rect[2] - p.rect[0];
        for y in p.rect[1]..p.rect[3] {
            for x in p.rect[0]..p.rect[2] {
                let s = p.pixels[((y - p.rect[1]) * pw + (x - p.rect[0])) as usize];
                let a = &mut acc[(y * w + x) as usize];
                let t = 1.0 - a[3];
                for c in 0..4 {
                    a[c] += t * s[c];
                }
            }
        }
    }
    acc
}

/// Root-mean-square difference over every channel.
pub fn rmse(a: &[[f32; 4]], b: &[[f32; 4]]) -> f64 {
    let s: f64 = a
        .iter()
        .zip(b)
        .flat_map(|(p, q)| (0..4).map(move |c| f64::from(p[c] - q[c]).powi(2)))
        .sum();
    (s / (a.len() * 4).max(1) as f64).sqrt()
}
