//! Cells made resident on the device before their queues run (ALGORITHMS.md
//! §14, "cells through the pool"): the GPU tracer's volumes are not whole
//! device buffers but a pool of `K` cell slots per volume. The march in a
//! cell reads only that cell's voxels — its samples lie in the cell,
//! trilinear samples and central differences reach at most two voxels
//! beyond, and an iso-surface crossing lies at most one step before the
//! sample that finds it — so each cell's *region* is the voxel box of the
//! cell grown by an apron of two voxels and one step, clamped to the
//! volume. Picking a cell that is not
//! resident is a fetch, as the CPU tracer counts it: its regions are copied
//! (through a staging buffer) into the slot of the least recently used
//! cell. The march reads voxels through the resident cell's table and
//! counts any read outside its region (tests hold it at zero).

use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::world::World;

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

/// The voxels of `region` of a volume of `dims` whose values are `values`
/// (x fastest), packed x fastest.
pub fn gather(values: &[f32], dims: [u32; 3], (o, s): Region) -> Vec<f32> {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_region_is_the_cells_voxels_and_their_apron() {
        let values: Vec<f32> = (0..4 * 3 * 2).map(|i| i as f32).collect();
        let r = gather(&values, [4, 3, 2], ([1, 1, 0], [2, 2, 2]));
        assert_eq!(r, vec![5.0, 6.0, 9.0, 10.0, 17.0, 18.0, 21.0, 22.0]);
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
