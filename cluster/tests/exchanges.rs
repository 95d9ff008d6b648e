//! Every exchange over the thread transport equals a serial front-to-back
//! chain of the same images (`testing::chain`: dense frames, not the
//! crate's pieces), for 1–8 ranks, ranks holding several images, images
//! in any rank order, and image counts that are not powers of two.

use flexblock_cluster::testing::{chain, image, rmse};
use flexblock_cluster::{composite, Composition, Exchange, Piece, ThreadTransport};
use proptest::prelude::*;

fn check(ranks: usize, owners: Vec<usize>, seed: u64, (w, h): (u32, u32), method: Exchange) {
    let images: Vec<Piece> = (0..owners.len())
        .map(|v| image(seed + v as u64, w, h, false))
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
