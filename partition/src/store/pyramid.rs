//! The store's multi-resolution pyramid: levels 1..L beside level 0, each
//! half the resolution of the one below. Level-ℓ voxel `i` is centred at
//! `(i + ½)·2^ℓ − ½` in level-0 voxel units and holds the mean of its 2×2×2
//! level-(ℓ−1) voxels that exist (a last odd slice, row or column averages
//! what there is) and are finite, rounded half to even to the voxel type;
//! a voxel whose children are all non-finite is NaN. Colour voxels average
//! each channel. L is the first level whose every side fits in one tile.
//!
//! [`Downsampler`] builds every level in the one pass over level-0 slices
//! that `prep` makes to cut level 0's bricks: slices arrive in z order,
//! each level keeps one slice of sums (so memory is a few slices of the
//! finest level), and each finished level slice is appended to a dense
//! scratch file that the level's bricks are then cut from, one tile layer
//! at a time, as level 0's are.

use crate::{Error, Result, VoxelType};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Dimensions of level `level` of a volume of `dims` voxels.
pub fn level_dims(dims: [u32; 3], level: u32) -> [u32; 3] {
    dims.map(|d| {
        let mut d = d;
        for _ in 0..level {
            d = d.div_ceil(2);
        }
        d
    })
}

/// The default number of levels above level 0: the first level whose
/// every side fits in one tile of side `tile` (0 when level 0 does).
pub fn auto_levels(dims: [u32; 3], tile: u32) -> u32 {
    let mut l = 0;
    // Bounded for any tile (0 included): a side of 2^32 halves to 1 in 32.
    while l < super::MAX_LEVELS && level_dims(dims, l).iter().any(|&d| d > tile) {
        l += 1;
    }
    l
}

/// Voxel spacing of level `level` (each level doubles it).
pub fn level_spacing(spacing: [f32; 3], level: u32) -> [f32; 3] {
    spacing.map(|s| s * (1u64 << level) as f32)
}

/// Memory a [`Downsampler`] holds for `levels` levels above a volume of
/// `dims` voxels of type `voxel` (sums, counts and one output slice per
/// level, plus write buffers).
pub fn downsampler_memory(dims: [u32; 3], voxel: VoxelType, levels: u32) -> u64 {
    (1..=levels)
        .map(|l| {
            let d = level_dims(dims, l);
            let area = u64::from(d[0]) * u64::from(d[1]);
            area * (voxel.channels() as u64 * 9 + voxel.bytes() as u64) + (1 << 20)
        })
        .sum()
}

/// The mean of `n` finite channel values summing to `sum`, as the channel
/// type of `voxel` (little-endian bytes into `out`); NaN (f32) when `n` is
/// 0. Integers round half to even.
fn encode_mean(voxel: VoxelType, sum: f64, n: u8, out: &mut [u8]) {
    let mean = if n == 0 { f64::NAN } else { sum / f64::from(n) };
    match voxel {
        VoxelType::U8 | VoxelType::Rgb8 | VoxelType::Rgba8 => {
            out[0] = mean.round_ties_even().clamp(0.0, 255.0) as u8;
        }
        VoxelType::U16 => {
            let v = mean.round_ties_even().clamp(0.0, 65535.0) as u16;
            out.copy_from_slice(&v.to_le_bytes());
        }
        VoxelType::I16 => {
            let v = mean.round_ties_even().clamp(-32768.0, 32767.0) as i16;
            out.copy_from_slice(&v.to_le_bytes());
        }
        VoxelType::F32 => out.copy_from_slice(&(mean as f32).to_le_bytes()),
    }
}

/// Adds the channel values of one row of voxel bytes into the sums and
/// counts of the half-resolution row (`x` → `x / 2`); non-finite values
/// (f32 only) are left out.
fn add_row(voxel: VoxelType, row: &[u8], sum: &mut [f64], count: &mut [u8]) {
    let ch = voxel.channels();
    match voxel {
        VoxelType::U8 | VoxelType::Rgb8 | VoxelType::Rgba8 => {
            for (x, v) in row.chunks_exact(ch).enumerate() {
                for (c, &b) in v.iter().enumerate() {
                    sum[(x / 2) * ch + c] += f64::from(b);
                    count[(x / 2) * ch + c] += 1;
                }
            }
        }
        VoxelType::U16 => {
            for (x, b) in row.chunks_exact(2).enumerate() {
                sum[x / 2] += f64::from(u16::from_le_bytes([b[0], b[1]]));
                count[x / 2] += 1;
            }
        }
        VoxelType::I16 => {
            for (x, b) in row.chunks_exact(2).enumerate() {
                sum[x / 2] += f64::from(i16::from_le_bytes([b[0], b[1]]));
                count[x / 2] += 1;
            }
        }
        VoxelType::F32 => {
            for (x, b) in row.chunks_exact(4).enumerate() {
                let v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                if v.is_finite() {
                    sum[x / 2] += f64::from(v);
                    count[x / 2] += 1;
                }
            }
        }
    }
}

/// One level being built: the sums of the slice in progress and the
/// scratch file of finished slices.
#[derive(Debug)]
struct Level {
    dims: [u32; 3],
    sum: Vec<f64>,
    count: Vec<u8>,
    slice: Vec<u8>,
    out: BufWriter<File>,
    path: PathBuf,
    written: u32,
}

/// Builds levels 1..=L from level-0 slices pushed in z order.
#[derive(Debug)]
pub(crate) struct Downsampler {
    voxel: VoxelType,
    dims: [u32; 3],
    levels: Vec<Level>,
}

/// A finished level: its dimensions and the scratch file holding its
/// slices, densely, in z order.
#[derive(Debug)]
pub(crate) struct LevelSlices {
    pub level: u32,
    pub dims: [u32; 3],
    pub path: PathBuf,
}

impl Downsampler {
    /// A downsampler for `levels` levels above a volume of `dims` voxels of
    /// `voxel`, writing level ℓ's slices to `scratch(ℓ)`.
    pub(crate) fn new(
        dims: [u32; 3],
        voxel: VoxelType,
        levels: u32,
        scratch: impl Fn(u32) -> PathBuf,
    ) -> Result<Self> {
        let levels = (1..=levels)
            .map(|l| {
                let d = level_dims(dims, l);
                let n = d[0] as usize * d[1] as usize;
                let path = scratch(l);
                let f = File::create(&path).map_err(|e| Error::io(&path, e))?;
                Ok(Level {
                    dims: d,
                    sum: vec![0.0; n * voxel.channels()],
                    count: vec![0; n * voxel.channels()],
                    slice: vec![0; n * voxel.bytes()],
                    out: BufWriter::with_capacity(1 << 20, f),
                    path,
                    written: 0,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            voxel,
            dims,
            levels,
        })
    }

    /// Adds level-0 slice `z` (little-endian voxel bytes, x fastest).
    pub(crate) fn push(&mut self, z: u32, slice: &[u8]) -> Result<()> {
        self.push_into(0, z, slice)
    }

    /// Adds slice `z` of the level below level index `i` (level `i + 1`).
    fn push_into(&mut self, i: usize, z: u32, slice: &[u8]) -> Result<()> {
        let voxel = self.voxel;
        let below = if i == 0 {
            self.dims
        } else {
            self.levels[i - 1].dims
        };
        let Some(level) = self.levels.get_mut(i) else {
            return Ok(());
        };
        let (row_bytes, half) = (
            below[0] as usize * voxel.bytes(),
            level.dims[0] as usize * voxel.channels(),
        );
        for (y, row) in slice.chunks_exact(row_bytes).enumerate() {
            let at = (y / 2) * half;
            let (sum, count) = (
                &mut level.sum[at..at + half],
                &mut level.count[at..at + half],
            );
            add_row(voxel, row, sum, count);
        }
        if z.is_multiple_of(2) && z + 1 < below[2] {
            return Ok(());
        }
        // The level's slice z / 2 is complete.
        let ch = voxel.channels();
        let cb = voxel.bytes() / ch;
        for (k, out) in level.slice.chunks_exact_mut(cb).enumerate() {
            encode_mean(voxel, level.sum[k], level.count[k], out);
        }
        level.sum.fill(0.0);
        level.count.fill(0);
        super::writer::store_write(&mut level.out, &level.path, &level.slice)?;
        level.written += 1;
        let done = std::mem::take(&mut level.slice);
        let r = self.push_into(i + 1, z / 2, &done);
        self.levels[i].slice = done;
        r
    }

    /// Flushes every level (each must have received all its slices).
    pub(crate) fn finish(self) -> Result<Vec<LevelSlices>> {
        self.levels
            .into_iter()
            .enumerate()
            .map(|(i, l)| {
                if l.written != l.dims[2] {
                    return Err(Error::Invalid(format!(
                        "{}: level {} has {} of its {} slices",
                        l.path.display(),
                        i + 1,
                        l.written,
                        l.dims[2]
                    )));
                }
                let f = l
                    .out
                    .into_inner()
                    .map_err(|e| Error::io(&l.path, e.into_error()))?;
                f.sync_all().map_err(|e| Error::io(&l.path, e))?;
                Ok(LevelSlices {
                    level: i as u32 + 1,
                    dims: l.dims,
                    path: l.path,
                })
            })
            .collect()
    }
}

/// Reads slice `z` of a dense scratch file of slices of `slice_bytes`.
pub(crate) fn read_scratch_slice(
    f: &File,
    path: &Path,
    z: u32,
    slice_bytes: usize,
    mut buf: Vec<u8>,
) -> Result<Vec<u8>> {
    use std::os::unix::fs::FileExt;
    buf.clear();
    buf.resize(slice_bytes, 0);
    f.read_exact_at(&mut buf, u64::from(z) * slice_bytes as u64)
        .map_err(|e| Error::io(path, e))?;
    Ok(buf)
}
