//! Every exchange over the thread transport equals a serial front-to-back
//! chain of the same images (computed here on dense frames, not with the
//! crate's pieces), for 1–8 ranks, ranks holding several images, images
//! in any rank order, and image counts that are not powers of two.

use flexblock_cluster::{composite, Composition, Exchange, Piece, ThreadTransport};
use proptest::prelude::*;

/// A deterministic image over a random rectangle of a `w × h` frame.
fn image(seed: u64, w: u32, h: u32) -> Piece {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 33) as u32
    };
    let (a, b) = (next() % (w + 1), next() % (w + 1));
    let (c, d) = (next() % (h + 1), next() % (h + 1));
    let rect = [a.min(b), c.min(d), a.max(b), c.max(d)];
    let n = ((rect[2] - rect[0]) * (rect[3] - rect[1])) as usize;
    let pixels = (0..n)
        .map(|_| {
            let alpha = (next() % 1001) as f32 / 1000.0;
            let mut c = |_: u32| alpha * (next() % 1001) as f32 / 1000.0;
            [c(0), c(1), c(2), alpha]
        })
        .collect();
    Piece::new(rect, pixels).expect("valid piece")
}

/// The oracle: a dense accumulator, `acc += (1 − acc.a) · image`.
fn chain(images: &[Piece], w: u32, h: u32) -> Vec<[f32; 4]> {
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

fn rmse(a: &[[f32; 4]], b: &[[f32; 4]]) -> f64 {
    let s: f64 = a
        .iter()
        .zip(b)
        .flat_map(|(p, q)| (0..4).map(move |c| f64::from(p[c] - q[c]).powi(2)))
        .sum();
    (s / (a.len() * 4).max(1) as f64).sqrt()
}

fn check(ranks: usize, owners: Vec<usize>, seed: u64, (w, h): (u32, u32), method: Exchange) {
    let images: Vec<Piece> = (0..owners.len())
        .map(|v| image(seed + v as u64, w, h))
        .collect();
    let expected = chain(&images, w, h);
    let job = Composition {
        width: w,
        height: h,
        owners: owners.clone(),
    };
    let out = ThreadTransport::run(ranks, |t| {
        let own = owners
            .iter()
            .enumerate()
            .filter(|&(_, &o)| o == flexblock_cluster::Transport::rank(t))
            .map(|(v, _)| (v, images[v].clone()))
            .collect();
        composite(t, &job, own, method)
    });
    let mut frames = Vec::new();
    for (r, res) in out.into_iter().enumerate() {
        let (img, _) = res.expect("no panic").expect("exchange ran");
        assert_eq!(img.is_some(), r == 0, "only rank 0 has the frame");
        frames.extend(img);
    }
    let got = &frames[0];
    assert_eq!(got.rect, [0, 0, w, h]);
    let e = rmse(&got.pixels, &expected);
    assert!(
        e < 1e-6,
        "{method:?} over {ranks} ranks, owners {owners:?}: RMSE {e}"
    );
}

#[test]
fn one_image_per_rank_for_1_to_8_ranks() {
    for n in 1..=8 {
        for method in Exchange::ALL {
            check(n, (0..n).collect(), n as u64 * 31, (37, 23), method);
        }
    }
}

#[test]
fn no_images_gives_a_transparent_frame() {
    for method in Exchange::ALL {
        check(3, vec![], 5, (8, 8), method);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    /// Virtual ranks: several images per rank, in any rank order, and
    /// ranks with no image at all.
    #[test]
    fn any_owners_any_method(
        ranks in 1usize..=8,
        owners in proptest::collection::vec(0usize..8, 0..13),
        seed in 0u64..1000,
        w in 1u32..40,
        h in 1u32..40,
        m in 0usize..3,
    ) {
        let owners: Vec<usize> = owners.into_iter().map(|o| o % ranks).collect();
        check(ranks, owners, seed, (w, h), Exchange::ALL[m]);
    }
}
