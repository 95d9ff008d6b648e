//! Base bricks (docs/algorithms.md §6): the volume tiled by a regular grid of the
//! device brick size; every tile holding a non-empty voxel records its tile
//! index, its tight box and its exact count. Built while mask slices stream
//! in, one tile layer at a time.

use crate::Box3;
use serde::{Deserialize, Serialize};

/// One non-empty tile.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BaseBrick {
    pub tile: [u32; 3],
    /// Bounding box of the tile's non-empty voxels.
    pub bbox: Box3,
    pub count: u64,
}

/// Accumulates base bricks from mask slices in z order.
#[derive(Debug)]
pub struct BrickBuilder {
    size: u32,
    nx: u32,
    tiles: [u32; 2],
    layer: u32,
    acc: Vec<(Box3, u64)>,
    done: Vec<BaseBrick>,
}

impl BrickBuilder {
    /// Bricks of `size³` voxels over slices of `nx × ny`.
    pub fn new(nx: u32, ny: u32, size: u32) -> Self {
        let size = size.max(1);
        let tiles = [nx.div_ceil(size), ny.div_ceil(size)];
        Self {
            size,
            nx,
            tiles,
            layer: 0,
            acc: vec![(Box3::EMPTY, 0); (tiles[0] * tiles[1]) as usize],
            done: Vec::new(),
        }
    }

    /// Adds mask slice `z`.
    pub fn push(&mut self, z: u32, mask: &[bool]) {
        self.push_runs(z, &crate::grow::mask_spans(mask, self.nx as usize));
    }

    /// [`BrickBuilder::push`] of a slice given as its runs `start..end`
    /// (linear indices, each within one row). Each run is cut at tile
    /// boundaries: a piece adds its two ends to its tile's box and its
    /// length to the count.
    pub(crate) fn push_runs(&mut self, z: u32, runs: &[(usize, usize)]) {
        if z / self.size != self.layer {
            self.flush();
            self.layer = z / self.size;
        }
        let (size, nx) = (self.size, self.nx as usize);
        for &(start, end) in runs {
            let y = (start / nx) as u32;
            let tile_row = ((y / size) * self.tiles[0]) as usize;
            let (mut a, x1) = ((start % nx) as u32, (end - start + start % nx) as u32);
            while a < x1 {
                let b = ((a / size + 1) * size).min(x1);
                let t = &mut self.acc[tile_row + (a / size) as usize];
                t.0.include([a, y, z]);
                t.0.include([b - 1, y, z]);
                t.1 += u64::from(b - a);
                a = b;
            }
        }
    }

    fn flush(&mut self) {
        for (i, a) in self.acc.iter_mut().enumerate() {
            if a.1 > 0 {
                let i = i as u32;
                self.done.push(BaseBrick {
                    tile: [i % self.tiles[0], i / self.tiles[0], self.layer],
                    bbox: a.0,
                    count: a.1,
                });
            }
            *a = (Box3::EMPTY, 0);
        }
    }

    /// All base bricks, in tile order (z layer, then y, then x).
    pub fn finish(mut self) -> Vec<BaseBrick> {
        self.flush();
        self.done.sort_by_key(|b| (b.tile[2], b.tile[1], b.tile[0]));
        self.done
    }
}

/// Front-to-back order of bricks for an orthographic view whose direction
/// has the given signs (`true`: component ≥ 0): tiles walked along each
/// axis in the direction of travel, z outermost. A ray moves monotonically
/// through the tile grid, so every brick comes after all bricks that
/// occlude it. Returns indices into `bricks`.
pub fn octant_order(bricks: &[BaseBrick], positive: [bool; 3]) -> Vec<usize> {
    let key = |b: &BaseBrick| {
        let k = |a: usize| {
            if positive[a] {
                i64::from(b.tile[a])
            } else {
                -i64::from(b.tile[a])
            }
        };
        (k(2), k(1), k(0))
    };
    let mut idx: Vec<usize> = (0..bricks.len()).collect();
    idx.sort_by_key(|&i| key(&bricks[i]));
    idx
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tight_boxes_and_exact_counts() {
        let (nx, ny, nz, size) = (10u32, 7u32, 9u32, 4u32);
        let on = |x: u32, y: u32, z: u32| (x * 7 + y * 3 + z * 5).is_multiple_of(11) && x != 9;
        let mut b = BrickBuilder::new(nx, ny, size);
        for z in 0..nz {
            let m: Vec<bool> = (0..ny)
                .flat_map(|y| (0..nx).map(move |x| on(x, y, z)))
                .collect();
            b.push(z, &m);
        }
        let bricks = b.finish();
        let mut total = 0;
        for br in &bricks {
            let tile = Box3::new(
                br.tile.map(|t| t * size),
                [0, 1, 2].map(|a| ((br.tile[a] + 1) * size).min([nx, ny, nz][a])),
            );
            let mut tight = Box3::EMPTY;
            let mut n = 0;
            for z in tile.lo[2]..tile.hi[2] {
                for y in tile.lo[1]..tile.hi[1] {
                    for x in tile.lo[0]..tile.hi[0] {
                        if on(x, y, z) {
                            tight.include([x, y, z]);
                            n += 1;
                        }
                    }
                }
            }
            assert_eq!((br.bbox, br.count), (tight, n), "tile {:?}", br.tile);
            total += n;
        }
        let all = (0..nz)
            .flat_map(|z| (0..ny).flat_map(move |y| (0..nx).map(move |x| on(x, y, z))))
            .filter(|&b| b)
            .count();
        assert_eq!(
            total, all as u64,
            "every non-empty voxel in exactly one brick"
        );
    }

    #[test]
    fn octant_order_respects_occlusion() {
        // Every pair where a ray in the octant can pass from a into b must
        // have a before b: a ray moves monotonically, so that is when b's
        // tile is reached from a's by steps in the direction of travel.
        let bricks: Vec<BaseBrick> = (0..27)
            .map(|i| BaseBrick {
                tile: [i % 3, i / 3 % 3, i / 9],
                bbox: Box3::EMPTY,
                count: 1,
            })
            .collect();
        for oct in 0..8 {
            let pos = [oct & 1 != 0, oct & 2 != 0, oct & 4 != 0];
            let order = octant_order(&bricks, pos);
            let rank: Vec<usize> = {
                let mut r = vec![0; bricks.len()];
                for (k, &i) in order.iter().enumerate() {
                    r[i] = k;
                }
                r
            };
            for a in 0..27 {
                for b in 0..27 {
                    let ahead = (0..3).all(|ax| {
                        let (ta, tb) = (bricks[a].tile[ax] as i64, bricks[b].tile[ax] as i64);
                        if pos[ax] {
                            tb >= ta
                        } else {
                            tb <= ta
                        }
                    });
                    if a != b && ahead {
                        assert!(rank[a] < rank[b], "octant {oct}: {a} must precede {b}");
                    }
                }
            }
        }
    }

    #[test]
    fn octant_order_matches_depth_along_sampled_rays() {
        // A 4x3x5 tile grid of 8³ bricks; random directions in every octant
        // (components exactly 0 included); along each ray, the bricks whose
        // boxes it crosses, sorted by entry depth, must appear in order.
        let size = 8.0f64;
        let bricks: Vec<BaseBrick> = (0..60)
            .map(|i| BaseBrick {
                tile: [i % 4, i / 4 % 3, i / 12],
                bbox: Box3::EMPTY,
                count: 1,
            })
            .collect();
        let mut rng = crate::test_data::XorShift(0x9e37_79b9_7f4a_7c15);
        let mut rnd = || rng.unit();
        for oct in 0..8 {
            let pos = [oct & 1 != 0, oct & 2 != 0, oct & 4 != 0];
            let order = octant_order(&bricks, pos);
            let mut rank = vec![0; bricks.len()];
            for (k, &i) in order.iter().enumerate() {
                rank[i] = k;
            }
            for ray in 0..200 {
                let d: [f64; 3] = std::array::from_fn(|a| {
                    let m = if ray % 5 == a { 0.0 } else { rnd() + 0.01 };
                    if pos[a] {
                        m
                    } else {
                        -m
                    }
                });
                let o: [f64; 3] = std::array::from_fn(|a| rnd() * [32.0, 24.0, 40.0][a]);
                // Entry depth of the ray (a full line through o) into each box.
                let mut hits: Vec<(f64, usize)> = Vec::new();
                for (i, b) in bricks.iter().enumerate() {
                    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
                    let mut inside = true;
                    for a in 0..3 {
                        let (lo, hi) = (b.tile[a] as f64 * size, (b.tile[a] + 1) as f64 * size);
                        if d[a] == 0.0 {
                            inside &= lo < o[a] && o[a] < hi;
                        } else {
                            let (ta, tb) = ((lo - o[a]) / d[a], (hi - o[a]) / d[a]);
                            t0 = t0.max(ta.min(tb));
                            t1 = t1.min(ta.max(tb));
                        }
                    }
                    if inside && t0 < t1 - 1e-9 {
                        hits.push((t0, i));
                    }
                }
                hits.sort_by(|a, b| a.0.total_cmp(&b.0));
                for w in hits.windows(2) {
                    assert!(
                        rank[w[0].1] < rank[w[1].1],
                        "octant {oct}: brick {} is in front of {} but after it",
                        w[0].1,
                        w[1].1
                    );
                }
            }
        }
    }
}
