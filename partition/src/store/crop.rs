//! The cropping rule (docs/algorithms.md §4): which rectangles of a slice are
//! stored.
//!
//! 1. Take the bounding rectangle of every 2D connected region of the
//!    slice's mask (8-connectivity).
//! 2. Repeatedly merge two rectangles when they overlap (so rectangles end
//!    up disjoint and every masked voxel lies in exactly one), or when they
//!    are *close*: the bounding rectangle of both has at most 1.25× the sum
//!    of their areas (storing a little empty space beats many tiny pieces).
//! 3. A slice with more than [`MAX_REGIONS`] regions (thresholded noise) is
//!    stored as one rectangle, its mask's bounding rectangle.
//!
//! The result is sorted by `(y0, x0)`.

use serde::{Deserialize, Serialize};

/// Regions per slice beyond which the slice is one rectangle.
pub const MAX_REGIONS: usize = 256;

/// A half-open rectangle `[x0, x1) × [y0, y1)` in a slice.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Rect {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl Rect {
    pub fn area(&self) -> u64 {
        u64::from(self.x1 - self.x0) * u64::from(self.y1 - self.y0)
    }
    fn union(&self, o: &Rect) -> Rect {
        Rect {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }
    fn overlaps(&self, o: &Rect) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.y0 < o.y1 && o.y0 < self.y1
    }
    /// The bounding rectangle of the set cells of a row-major `nx`-wide
    /// slice (`None` when none is set).
    pub fn bounding(set: impl Iterator<Item = bool>, nx: usize) -> Option<Rect> {
        let mut r: Option<Rect> = None;
        for (i, on) in set.enumerate() {
            if !on {
                continue;
            }
            let (x, y) = ((i % nx) as u32, (i / nx) as u32);
            r = Some(match r {
                None => Rect {
                    x0: x,
                    y0: y,
                    x1: x + 1,
                    y1: y + 1,
                },
                Some(r) => Rect {
                    x0: r.x0.min(x),
                    y0: r.y0.min(y),
                    x1: r.x1.max(x + 1),
                    y1: r.y1.max(y + 1),
                },
            });
        }
        r
    }

    /// True when `(x, y)` is inside.
    pub fn contains(&self, x: u32, y: u32) -> bool {
        self.x0 <= x && x < self.x1 && self.y0 <= y && y < self.y1
    }
}

/// The rectangles to store for a slice of `nx × ny` with `mask`.
pub fn crop_rects(mask: &[bool], nx: usize, ny: usize) -> Vec<Rect> {
    let mut regions = crate::grow::Labels::default();
    crate::grow::label_slice(mask, nx, ny, &mut regions);
    crop_rects_of(&regions, nx)
}

/// [`crop_rects`] from the slice's 8-connected regions (`label_slice`),
/// when the caller has labelled it already.
pub(crate) fn crop_rects_of(regions: &crate::grow::Labels, nx: usize) -> Vec<Rect> {
    let mut rects = region_rects(regions, nx);
    if rects.len() > MAX_REGIONS {
        let all = rects.iter().skip(1).fold(rects[0], |a, r| a.union(r));
        return vec![all];
    }
    loop {
        let mut merged = false;
        'outer: for i in 0..rects.len() {
            for j in i + 1..rects.len() {
                let (a, b) = (rects[i], rects[j]);
                let u = a.union(&b);
                if a.overlaps(&b) || u.area() * 4 <= (a.area() + b.area()) * 5 {
                    rects[i] = u;
                    rects.swap_remove(j);
                    merged = true;
                    break 'outer;
                }
            }
        }
        if !merged {
            break;
        }
    }
    rects.sort_by_key(|r| (r.y0, r.x0));
    rects
}

/// Bounding rectangles of a slice's 8-connected regions, in order of each
/// region's first voxel in scan order, from the labelling's runs.
fn region_rects(regions: &crate::grow::Labels, nx: usize) -> Vec<Rect> {
    let empty = Rect {
        x0: u32::MAX,
        y0: u32::MAX,
        x1: 0,
        y1: 0,
    };
    let mut rects = vec![empty; regions.count as usize];
    let nx = nx.max(1);
    for run in &regions.runs {
        let (y, x0) = ((run.start / nx) as u32, (run.start % nx) as u32);
        let r = &mut rects[run.label as usize - 1];
        r.x0 = r.x0.min(x0);
        r.x1 = r.x1.max(x0 + run.len);
        r.y0 = r.y0.min(y);
        r.y1 = r.y1.max(y + 1);
    }
    rects
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The flood fill `region_rects` replaced, as an oracle: each flood
    /// label's bounding rectangle, in label order.
    fn rects_by_flood(mask: &[bool], nx: usize, ny: usize) -> Vec<Rect> {
        let labels = crate::test_data::regions_by_flood(mask, nx, ny);
        let n = labels.iter().copied().max().unwrap_or(0) as usize;
        let mut rects = vec![
            Rect {
                x0: u32::MAX,
                y0: u32::MAX,
                x1: 0,
                y1: 0,
            };
            n
        ];
        for (i, &l) in labels.iter().enumerate().filter(|(_, &l)| l != 0) {
            let (x, y) = ((i % nx) as u32, (i / nx) as u32);
            let r = &mut rects[l as usize - 1];
            r.x0 = r.x0.min(x);
            r.y0 = r.y0.min(y);
            r.x1 = r.x1.max(x + 1);
            r.y1 = r.y1.max(y + 1);
        }
        rects
    }

    #[test]
    fn region_rects_equal_the_flood_fill() {
        for (mask, nx, ny) in crate::test_data::random_masks(0x0dd_ba11, 500, 24) {
            let mut regions = crate::grow::Labels::default();
            crate::grow::label_slice(&mask, nx, ny, &mut regions);
            assert_eq!(region_rects(&regions, nx), rects_by_flood(&mask, nx, ny));
        }
    }

    fn grid(rows: &[&str]) -> (Vec<bool>, usize, usize) {
        let nx = rows[0].len();
        (
            rows.iter()
                .flat_map(|r| r.chars().map(|c| c == '#'))
                .collect(),
            nx,
            rows.len(),
        )
    }

    #[test]
    fn far_regions_get_their_own_rectangles() {
        let (m, nx, ny) = grid(&["##......", "##......", "........", "......##"]);
        let r = crop_rects(&m, nx, ny);
        assert_eq!(
            r,
            vec![
                Rect {
                    x0: 0,
                    y0: 0,
                    x1: 2,
                    y1: 2
                },
                Rect {
                    x0: 6,
                    y0: 3,
                    x1: 8,
                    y1: 4
                }
            ]
        );
    }

    #[test]
    fn close_regions_merge_and_overlaps_always_merge() {
        let (m, nx, ny) = grid(&["###.###", "###.###"]);
        assert_eq!(
            crop_rects(&m, nx, ny),
            vec![Rect {
                x0: 0,
                y0: 0,
                x1: 7,
                y1: 2
            }]
        );
        // A ring with a dot inside: the dot's rectangle lies in the ring's.
        let (m, nx, ny) = grid(&["#####", "#...#", "#.#.#", "#...#", "#####"]);
        assert_eq!(crop_rects(&m, nx, ny).len(), 1);
    }

    #[test]
    fn every_masked_voxel_in_exactly_one_rectangle() {
        let mut state = 12345u64;
        for _ in 0..50 {
            let (nx, ny) = (23, 17);
            let m: Vec<bool> = (0..nx * ny)
                .map(|_| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (state >> 33).is_multiple_of(9)
                })
                .collect();
            let rects = crop_rects(&m, nx, ny);
            for (i, &on) in m.iter().enumerate() {
                let n = rects
                    .iter()
                    .filter(|r| r.contains((i % nx) as u32, (i / nx) as u32))
                    .count();
                assert!(!on || n == 1, "voxel {i} in {n} rectangles");
            }
        }
    }

    #[test]
    fn noise_falls_back_to_one_rectangle() {
        let nx = 64;
        let m: Vec<bool> = (0..nx * nx)
            .map(|i| (i / nx) % 2 == 0 && i % 2 == 0)
            .collect();
        assert_eq!(crop_rects(&m, nx, nx).len(), 1);
    }
}
