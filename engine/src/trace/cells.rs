//! Cells made resident on the device before their queues run (docs/algorithms.md
//! §14, "cells through the pool"): the GPU tracer's volumes are not whole
//! device buffers but a pool of `K` cell slots per volume. The march in a
//! cell reads only that cell's voxels — its samples lie in the cell,
//! trilinear samples and central differences reach at most two voxels
//! beyond, and an iso-surface crossing lies at most one step before the
//! sample that finds it — so each cell's *region* is the voxel box of the
//! cell grown by an apron of two voxels and one step, clamped to the
//! volume. Picking a cell that is not
//! resident is a fetch, as the CPU tracer counts it: its regions are read
//! from the volume's bricks ([`CellBricks`]: a store's records from disk,
//! through the ray caster's reader threads, ahead of need when the
//! scheduler knows its next cell) and copied through a staging buffer into
//! the slot of the least recently used cell. The march reads voxels
//! through the resident cell's table and counts any read outside its
//! region (tests hold it at zero).
//!
//! The pool holds cells' regions as plain `f32` voxels, not the ray
//! caster's brick atlas: the march is the CPU kernel's, reading voxels by
//! integer index so that its samples agree with the CPU tracer's to
//! rounding, and a cell is one contiguous box, so a sample needs one
//! address computation and no page-table lookup.

use crate::bricks::stream::Readers;
use crate::error::Result;
use flexblock_partition::bricksrc::{voxel_values, APRON as BRICK_APRON};
use flexblock_partition::BrickSource;
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::world::World;
use std::sync::Arc;
use std::time::Instant;

/// Voxels of apron around a cell's voxel box for the samples' reach
/// (trilinear, central differences); one step more is added per world.
pub const APRON: i64 = 2;

/// A voxel box: first voxel and size per axis.
pub type Region = ([u32; 3], [u32; 3]);

/// Every cell's region of every volume, and the pool slot sizes.
#[derive(Clone, Debug)]
pub struct CellRegions {
    /// `[cell][volume]`.
    pub regions: Vec<Vec<Region>>,
    /// Per volume: voxels of its largest region (one pool slot).
    pub slot_voxels: Vec<u64>,
}

impl CellRegions {
    /// The regions of `world`'s volumes over `grid`.
    pub fn of(world: &World, grid: &CellGrid) -> Self {
        let mut regions = Vec::with_capacity(grid.len());
        let mut slot_voxels = vec![0u64; world.volumes.len()];
        for c in 0..grid.len() as u32 {
            let b = grid.cell_box(c);
            let mut per = Vec::with_capacity(world.volumes.len());
            for (v, vol) in world.volumes.iter().enumerate() {
                let g = vol.data.geometry();
                let apron = APRON + (world.step / g.min_spacing()).ceil() as i64;
                let (ulo, uhi) = (g.to_voxel(b.lo), g.to_voxel(b.hi));
                let mut origin = [0u32; 3];
                let mut size = [0u32; 3];
                for a in 0..3 {
                    let dim = i64::from(g.dims[a]);
                    let lo = (ulo[a].min(uhi[a]).floor() as i64 - apron).clamp(0, dim);
                    let hi = (uhi[a].max(ulo[a]).floor() as i64 + apron + 1).clamp(0, dim);
                    origin[a] = lo as u32;
                    size[a] = (hi - lo).max(0) as u32;
                }
                let voxels = size.iter().map(|&s| u64::from(s)).product::<u64>();
                slot_voxels[v] = slot_voxels[v].max(voxels);
                per.push((origin, size));
            }
            regions.push(per);
        }
        Self {
            regions,
            slot_voxels,
        }
    }
}

/// Cells' regions read from each volume's [`BrickSource`] by reader
/// threads: a region is every brick it overlaps (payload only; bricks
/// without data are 0 and not read), converted to the values the CPU
/// tracer samples.
#[derive(Debug)]
pub struct CellBricks {
    readers: Vec<Readers>,
    /// Records read, and seconds the frame waited for them.
    pub bricks_read: u64,
    pub wait_s: f64,
}

impl CellBricks {
    /// Readers over `sources` (one per volume), each with enough record
    /// buffers for its largest region in `regions` (within
    /// `host_memory` bytes per volume) so that a whole region can be read
    /// ahead.
    pub fn new(sources: &[Arc<dyn BrickSource>], regions: &CellRegions, host_memory: u64) -> Self {
        let readers = sources
            .iter()
            .enumerate()
            .map(|(v, src)| {
                let most = regions
                    .regions
                    .iter()
                    .map(|r| tiles_of(src.as_ref(), r[v]).len())
                    .max()
                    .unwrap_or(1);
                let fit = (host_memory / src.layout().record_bytes() as u64).max(2) as usize;
                Readers::new(Arc::clone(src), 2, most.clamp(2, fit))
            })
            .collect();
        Self {
            readers,
            bricks_read: 0,
            wait_s: 0.0,
        }
    }

    /// Starts reading the bricks of `regions` (one per volume), to be
    /// taken by the next [`CellBricks::region`] calls; records an earlier
    /// read ahead left untaken are given back unless these need them.
    pub fn read_ahead(&mut self, sources: &[Arc<dyn BrickSource>], regions: &[Region]) {
        for ((r, src), &region) in self.readers.iter_mut().zip(sources).zip(regions) {
            let layout = src.layout();
            let tiles: Vec<usize> = tiles_of(src.as_ref(), region)
                .into_iter()
                .map(|t| layout.tile_index(t))
                .collect();
            r.discard_except(&tiles);
            r.want(tiles);
        }
    }

    /// Volume `v`'s voxels in `region`, packed x fastest.
    pub fn region(
        &mut self,
        sources: &[Arc<dyn BrickSource>],
        v: usize,
        (o, s): Region,
    ) -> Result<Vec<f32>> {
        let src = sources[v].as_ref();
        let layout = *src.layout();
        let tiles = tiles_of(src, (o, s));
        let readers = &mut self.readers[v];
        readers.want(tiles.iter().map(|&t| layout.tile_index(t)));
        let mut out = vec![0.0f32; s.iter().map(|&x| x as usize).product()];
        let side = layout.record_side() as usize;
        let bytes = layout.voxel.bytes();
        for t in tiles {
            let clock = Instant::now();
            let record = readers.take(layout.tile_index(t))?;
            self.wait_s += clock.elapsed().as_secs_f64();
            self.bricks_read += 1;
            let b = layout.tile_box(t);
            let lo: [u32; 3] = std::array::from_fn(|a| b.lo[a].max(o[a]));
            let hi: [u32; 3] = std::array::from_fn(|a| b.hi[a].min(o[a] + s[a]));
            // Record voxel (i, j, k) is volume voxel tile_lo − APRON + (i, j, k).
            let at = |a: usize, x: u32| (x - b.lo[a] + BRICK_APRON) as usize;
            for z in lo[2]..hi[2] {
                for y in lo[1]..hi[1] {
                    let from = ((at(2, z) * side + at(1, y)) * side + at(0, lo[0])) * bytes;
                    let row = &record[from..from + (hi[0] - lo[0]) as usize * bytes];
                    let to = (((z - o[2]) * s[1] + (y - o[1])) * s[0] + (lo[0] - o[0])) as usize;
                    voxel_values(layout.voxel, row, &mut out[to..]);
                }
            }
            readers.recycle(record);
        }
        Ok(out)
    }
}

/// The tiles holding data that `region` overlaps.
fn tiles_of(src: &dyn BrickSource, (o, s): Region) -> Vec<[u32; 3]> {
    let layout = src.layout();
    if s.contains(&0) {
        return Vec::new();
    }
    let (lo, hi): ([u32; 3], [u32; 3]) = (
        std::array::from_fn(|a| o[a] / layout.tile),
        std::array::from_fn(|a| (o[a] + s[a] - 1) / layout.tile),
    );
    let mut tiles = Vec::new();
    for z in lo[2]..=hi[2] {
        for y in lo[1]..=hi[1] {
            for x in lo[0]..=hi[0] {
                if src.ranges().has_data([x, y, z]) {
                    tiles.push([x, y, z]);
                }
            }
        }
    }
    tiles
}

/// Which cell each of `K` pool slots holds, kept with the same
/// least-recently-used order as the fetch count.
#[derive(Clone, Debug)]
pub struct Slots {
    held: Vec<Option<u32>>,
}

impl Slots {
    /// `k` empty slots.
    pub fn new(k: usize) -> Self {
        Self {
            held: vec![None; k.max(1)],
        }
    }

    /// The slot for cell `c` now that the resident set is `resident` (the
    /// LRU's, `c` included): its own if it holds one (`false`), else an
    /// empty slot or that of a cell no longer resident (`true`: load it).
    pub fn place(&mut self, c: u32, resident: &[u32]) -> (usize, bool) {
        if let Some(i) = self.held.iter().position(|&h| h == Some(c)) {
            return (i, false);
        }
        let i = self
            .held
            .iter()
            .position(|h| h.is_none_or(|x| !resident.contains(&x)))
            .expect("a slot for every resident cell");
        self.held[i] = Some(c);
        (i, true)
    }

    /// The cell each slot holds, if any.
    pub fn held(&self) -> &[Option<u32>] {
        &self.held
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The voxels of `region` of a volume of `dims` whose values are `values`
    /// (x fastest), packed x fastest.
    fn gather(values: &[f32], dims: [u32; 3], (o, s): Region) -> Vec<f32> {
        let mut out = Vec::with_capacity(s.iter().map(|&x| x as usize).product());
        for z in o[2]..o[2] + s[2] {
            for y in o[1]..o[1] + s[1] {
                let row = ((z * dims[1] + y) * dims[0]) as usize;
                let x0 = row + o[0] as usize;
                out.extend_from_slice(&values[x0..x0 + s[0] as usize]);
            }
        }
        out
    }

    #[test]
    fn a_region_is_the_cells_voxels_and_their_apron() {
        let values: Vec<f32> = (0..4 * 3 * 2).map(|i| i as f32).collect();
        let r = gather(&values, [4, 3, 2], ([1, 1, 0], [2, 2, 2]));
        assert_eq!(r, vec![5.0, 6.0, 9.0, 10.0, 17.0, 18.0, 21.0, 22.0]);
    }

    #[test]
    fn a_region_read_from_bricks_is_the_region_of_the_volume() {
        use flexblock_partition::{Volume, VolumeBricks, VoxelData};
        let dims = [21, 17, 12];
        let n = dims.iter().product::<u32>() as usize;
        let values: Vec<u16> = (0..n).map(|i| (i * 7919 % 65521) as u16).collect();
        let vol = Volume::new(dims, [1.0; 3], VoxelData::U16(values.clone())).expect("volume");
        let src: Arc<dyn BrickSource> =
            Arc::new(VolumeBricks::new(&vol, 8, "t".into()).expect("bricks"));
        let floats: Vec<f32> = values.iter().map(|&v| f32::from(v)).collect();
        let regions = CellRegions {
            regions: vec![
                vec![([3, 0, 5], [15, 17, 7])],
                vec![([0, 9, 0], [21, 8, 12])],
            ],
            slot_voxels: vec![21 * 8 * 12],
        };
        // Two readers' buffers only: records are read on demand as well.
        let mut bricks =
            CellBricks::new(std::slice::from_ref(&src), &regions, 2 * 12 * 12 * 12 * 2);
        for r in &regions.regions {
            let got = bricks
                .region(std::slice::from_ref(&src), 0, r[0])
                .expect("region");
            assert_eq!(got, gather(&floats, dims, r[0]));
        }
        // 3x3x2 tiles, then 3x2x2 (x, y, z spans of 8).
        assert_eq!(bricks.bricks_read, 18 + 12);
        bricks.read_ahead(std::slice::from_ref(&src), &regions.regions[0]);
        let again = bricks.region(std::slice::from_ref(&src), 0, regions.regions[0][0]);
        assert_eq!(
            again.expect("region"),
            gather(&floats, dims, regions.regions[0][0])
        );
    }

    #[test]
    fn slots_follow_the_least_recently_used_cells() {
        let mut s = Slots::new(2);
        assert_eq!(s.place(3, &[3]), (0, true));
        assert_eq!(s.place(5, &[3, 5]), (1, true));
        assert_eq!(s.place(3, &[5, 3]), (0, false));
        // 5 was least recently used: 7 takes its slot.
        assert_eq!(s.place(7, &[3, 7]), (1, true));
    }
}
