//! Base bricks (ALGORITHMS.md §6): the volume tiled by a regular grid of the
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
    ny: u32,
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
            ny,
            tiles,
            layer: 0,
            acc: vec![(Box3::EMPTY, 0); (tiles[0] * tiles[1]) as usize],
            done: Vec::new(),
        }
    }

    /// Adds mask slice `z`.
    pub fn push(&mut self, z: u32, mask: &[bool]) {
        if z / self.size != self.layer {
            self.flush();
            self.layer = z / self.size;
        }
        for y in 0..self.ny {
            let row = &mask[(y * self.nx) as usize..((y + 1) * self.nx) as usize];
            for (x, _) in row.iter().enumerate().filter(|(_, &m)| m) {
                let x = x as u32;
                let t = ((y / self.size) * self.tiles[0] + x / self.size) as usize;
                self.acc[t].0.include([x, y, z]);
                self.acc[t].1 += 1;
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
}
