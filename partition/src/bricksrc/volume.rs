//! An in-memory volume served as bricks, cut on the fly: `render VOLUME`
//! for volumes that fit `--memory`, and the oracle side of bricking tests.

use super::{cut_layers, BlockRanges, BrickLayout, BrickSource};
use crate::{Result, Volume};

/// A [`Volume`] held as little-endian bytes, with the ranges of every tile.
#[derive(Debug)]
pub struct VolumeBricks {
    layout: BrickLayout,
    bytes: Vec<u8>,
    ranges: BlockRanges,
    name: String,
}

impl VolumeBricks {
    /// Bricks of side `tile` over `volume` (every tile counts as data).
    pub fn new(volume: &Volume, tile: u32, name: String) -> Result<Self> {
        Self::from_bytes(volume, volume.data.to_le_bytes(), tile, name)
    }

    /// Like [`VolumeBricks::new`], taking the volume: 8-bit data (u8, rgb8,
    /// rgba8) is kept without a copy, so a volume is held once.
    pub fn from_volume(volume: Volume, tile: u32, name: String) -> Result<Self> {
        let shape = Volume {
            dims: volume.dims,
            spacing: volume.spacing,
            data: crate::VoxelData::with_capacity(volume.data.voxel_type(), 0),
        };
        let bytes = match volume.data {
            crate::VoxelData::U8(v) | crate::VoxelData::Rgb8(v) | crate::VoxelData::Rgba8(v) => v,
            other => other.to_le_bytes(),
        };
        Self::from_bytes(&shape, bytes, tile, name)
    }

    fn from_bytes(volume: &Volume, bytes: Vec<u8>, tile: u32, name: String) -> Result<Self> {
        let layout = BrickLayout::new(volume.dims, volume.data.voxel_type(), volume.spacing, tile)?;
        let need =
            layout.dims.iter().map(|&d| d as usize).product::<usize>() * layout.voxel.bytes();
        if bytes.len() != need {
            return Err(crate::Error::Invalid(format!(
                "volume data of {} bytes, {}x{}x{} {} needs {need}",
                bytes.len(),
                layout.dims[0],
                layout.dims[1],
                layout.dims[2],
                layout.voxel
            )));
        }
        let slice = volume.dims[0] as usize * volume.dims[1] as usize * layout.voxel.bytes();
        let mut ranges = BlockRanges::new(layout);
        cut_layers(
            &layout,
            &vec![true; layout.tile_count()],
            |z, _| {
                Ok(std::borrow::Cow::Borrowed(
                    &bytes[z as usize * slice..(z as usize + 1) * slice],
                ))
            },
            |b| ranges.insert(b.tile, b.ranges),
        )?;
        Ok(Self {
            layout,
            bytes,
            ranges,
            name,
        })
    }
}

impl BrickSource for VolumeBricks {
    fn layout(&self) -> &BrickLayout {
        &self.layout
    }
    fn ranges(&self) -> &BlockRanges {
        &self.ranges
    }
    fn read_brick(&self, t: [u32; 3], out: &mut [u8]) -> Result<()> {
        let [nx, ny, _] = self.layout.dims.map(|d| d as usize);
        let bpv = self.layout.voxel.bytes();
        super::fill_record(&self.layout, t, out, |x0, x1, y, z, line| {
            let at = ((z as usize * ny + y as usize) * nx + x0 as usize) * bpv;
            line.copy_from_slice(&self.bytes[at..at + (x1 - x0) as usize * bpv]);
            Ok(())
        })
    }
    fn describe(&self) -> String {
        self.name.clone()
    }
}
