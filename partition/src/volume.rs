//! An in-memory volume: for tests, the CPU reference and single-GPU
//! rendering of volumes that fit. Out-of-core stages stream slices instead.

use crate::{Box3, Error, Result, SliceSource, VoxelType};

/// Voxel values of a whole volume (or one slice), x fastest, then y, then z,
/// in host byte order. Multichannel types are interleaved.
#[derive(Clone, Debug, PartialEq)]
pub enum VoxelData {
    U8(Vec<u8>),
    U16(Vec<u16>),
    I16(Vec<i16>),
    F32(Vec<f32>),
    Rgb8(Vec<u8>),
    Rgba8(Vec<u8>),
}

impl VoxelData {
    /// The voxel type of the values.
    pub fn voxel_type(&self) -> VoxelType {
        match self {
            VoxelData::U8(_) => VoxelType::U8,
            VoxelData::U16(_) => VoxelType::U16,
            VoxelData::I16(_) => VoxelType::I16,
            VoxelData::F32(_) => VoxelType::F32,
            VoxelData::Rgb8(_) => VoxelType::Rgb8,
            VoxelData::Rgba8(_) => VoxelType::Rgba8,
        }
    }

    /// An empty buffer of type `t` with room for `voxels` voxels.
    pub fn with_capacity(t: VoxelType, voxels: usize) -> Self {
        match t {
            VoxelType::U8 => VoxelData::U8(Vec::with_capacity(voxels)),
            VoxelType::U16 => VoxelData::U16(Vec::with_capacity(voxels)),
            VoxelType::I16 => VoxelData::I16(Vec::with_capacity(voxels)),
            VoxelType::F32 => VoxelData::F32(Vec::with_capacity(voxels)),
            VoxelType::Rgb8 => VoxelData::Rgb8(Vec::with_capacity(voxels * 3)),
            VoxelType::Rgba8 => VoxelData::Rgba8(Vec::with_capacity(voxels * 4)),
        }
    }

    /// Number of voxels (not channels).
    pub fn voxel_count(&self) -> usize {
        match self {
            VoxelData::U8(v) => v.len(),
            VoxelData::U16(v) => v.len(),
            VoxelData::I16(v) => v.len(),
            VoxelData::F32(v) => v.len(),
            VoxelData::Rgb8(v) => v.len() / 3,
            VoxelData::Rgba8(v) => v.len() / 4,
        }
    }

    /// Appends `other` (same type) to `self`.
    pub fn extend(&mut self, other: &VoxelData) -> Result<()> {
        match (self, other) {
            (VoxelData::U8(a), VoxelData::U8(b)) => a.extend_from_slice(b),
            (VoxelData::U16(a), VoxelData::U16(b)) => a.extend_from_slice(b),
            (VoxelData::I16(a), VoxelData::I16(b)) => a.extend_from_slice(b),
            (VoxelData::F32(a), VoxelData::F32(b)) => a.extend_from_slice(b),
            (VoxelData::Rgb8(a), VoxelData::Rgb8(b)) => a.extend_from_slice(b),
            (VoxelData::Rgba8(a), VoxelData::Rgba8(b)) => a.extend_from_slice(b),
            (a, b) => {
                return Err(Error::Invalid(format!(
                    "cannot append {} voxels to {} voxels",
                    b.voxel_type(),
                    a.voxel_type()
                )))
            }
        }
        Ok(())
    }

    /// Makes this `n` voxels of type `t` (contents unspecified, the
    /// allocation kept when the type is the same) and returns their bytes
    /// to be written in place.
    pub fn reuse_as(&mut self, t: VoxelType, n: usize) -> &mut [u8] {
        fn sized<T: Copy + Default>(v: &mut Vec<T>, n: usize) -> &mut Vec<T> {
            v.resize(n, T::default());
            v
        }
        let same = self.voxel_type() == t;
        if !same {
            *self = match t {
                VoxelType::U8 => VoxelData::U8(Vec::new()),
                VoxelType::U16 => VoxelData::U16(Vec::new()),
                VoxelType::I16 => VoxelData::I16(Vec::new()),
                VoxelType::F32 => VoxelData::F32(Vec::new()),
                VoxelType::Rgb8 => VoxelData::Rgb8(Vec::new()),
                VoxelType::Rgba8 => VoxelData::Rgba8(Vec::new()),
            };
        }
        match self {
            VoxelData::U8(v) => sized(v, n),
            VoxelData::Rgb8(v) => sized(v, n * 3),
            VoxelData::Rgba8(v) => sized(v, n * 4),
            VoxelData::U16(v) => bytemuck::cast_slice_mut(sized(v, n).as_mut_slice()),
            VoxelData::I16(v) => bytemuck::cast_slice_mut(sized(v, n).as_mut_slice()),
            VoxelData::F32(v) => bytemuck::cast_slice_mut(sized(v, n).as_mut_slice()),
        }
    }

    /// Reverses the bytes of every multi-byte value (a byte-order change).
    pub fn swap_bytes(&mut self) {
        match self {
            VoxelData::U16(v) => v.iter_mut().for_each(|x| *x = x.swap_bytes()),
            VoxelData::I16(v) => v.iter_mut().for_each(|x| *x = x.swap_bytes()),
            VoxelData::F32(v) => v
                .iter_mut()
                .for_each(|x| *x = f32::from_bits(x.to_bits().swap_bytes())),
            _ => {}
        }
    }

    /// The values as little-endian bytes (the byte order of stores),
    /// borrowed where the host is little-endian or the type is bytes.
    pub fn le_bytes(&self) -> std::borrow::Cow<'_, [u8]> {
        use std::borrow::Cow;
        match self {
            VoxelData::U8(x) | VoxelData::Rgb8(x) | VoxelData::Rgba8(x) => Cow::Borrowed(x),
            #[cfg(target_endian = "little")]
            VoxelData::U16(x) => Cow::Borrowed(bytemuck::cast_slice(x)),
            #[cfg(target_endian = "little")]
            VoxelData::I16(x) => Cow::Borrowed(bytemuck::cast_slice(x)),
            #[cfg(target_endian = "little")]
            VoxelData::F32(x) => Cow::Borrowed(bytemuck::cast_slice(x)),
            #[cfg(target_endian = "big")]
            _ => Cow::Owned(self.to_le_bytes()),
        }
    }

    /// The values as little-endian bytes (the byte order of stores).
    pub fn to_le_bytes(&self) -> Vec<u8> {
        match self {
            VoxelData::U8(x) | VoxelData::Rgb8(x) | VoxelData::Rgba8(x) => x.clone(),
            VoxelData::U16(x) => x.iter().flat_map(|v| v.to_le_bytes()).collect(),
            VoxelData::I16(x) => x.iter().flat_map(|v| v.to_le_bytes()).collect(),
            VoxelData::F32(x) => x.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    /// Scalar value of voxel `i` in data units, or `None` for multichannel
    /// data. `f32` values are returned as stored (NaN and ±Inf included).
    pub fn scalar(&self, i: usize) -> Option<f32> {
        match self {
            VoxelData::U8(v) => Some(f32::from(v[i])),
            VoxelData::U16(v) => Some(f32::from(v[i])),
            VoxelData::I16(v) => Some(f32::from(v[i])),
            VoxelData::F32(v) => Some(v[i]),
            _ => None,
        }
    }
}

/// A whole volume in memory: `dims` voxels of `data`, with world-space
/// `spacing` between voxel centres.
#[derive(Clone, Debug, PartialEq)]
pub struct Volume {
    pub dims: [u32; 3],
    pub spacing: [f32; 3],
    pub data: VoxelData,
}

impl Volume {
    /// A volume from its parts; fails when the data length does not match.
    pub fn new(dims: [u32; 3], spacing: [f32; 3], data: VoxelData) -> Result<Self> {
        let n = Box3::from_dims(dims).volume();
        if dims.contains(&0) {
            return Err(Error::Dims {
                dims: dims.map(u64::from),
                reason: "every dimension must be at least 1".into(),
            });
        }
        if n != data.voxel_count() as u64 {
            return Err(Error::Invalid(format!(
                "volume of {}x{}x{} needs {n} voxels, data holds {}",
                dims[0],
                dims[1],
                dims[2],
                data.voxel_count()
            )));
        }
        if spacing.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(Error::Parse {
                field: "spacing",
                value: format!("{spacing:?}"),
                reason: "every spacing must be finite and > 0".into(),
            });
        }
        Ok(Self {
            dims,
            spacing,
            data,
        })
    }

    /// Reads every slice of `source` into memory, in order, each once.
    pub fn load(source: &mut dyn SliceSource) -> Result<Self> {
        let dims = source.dims();
        let per_slice = dims[0] as usize * dims[1] as usize;
        let mut data = VoxelData::with_capacity(source.voxel_type(), per_slice * dims[2] as usize);
        for z in 0..dims[2] {
            data.extend(&source.read_slice(z)?)?;
        }
        Volume::new(dims, source.spacing(), data)
    }

    /// Linear index of voxel `(x, y, z)`.
    pub fn index(&self, x: u32, y: u32, z: u32) -> usize {
        (z as usize * self.dims[1] as usize + y as usize) * self.dims[0] as usize + x as usize
    }

    /// Scalar values in data units as f32, for samplers. Non-finite `f32`
    /// voxels follow the documented rule of [`sanitize_f32`]. Fails for
    /// multichannel volumes.
    pub fn scalar_values(&self) -> Result<Vec<f32>> {
        Ok(match &self.data {
            VoxelData::U8(v) => v.iter().map(|&x| f32::from(x)).collect(),
            VoxelData::U16(v) => v.iter().map(|&x| f32::from(x)).collect(),
            VoxelData::I16(v) => v.iter().map(|&x| f32::from(x)).collect(),
            VoxelData::F32(v) => v.iter().map(|&x| sanitize_f32(x)).collect(),
            other => {
                return Err(Error::Invalid(format!(
                    "{} volumes are not scalar: pick a channel first",
                    other.voxel_type()
                )))
            }
        })
    }

    /// Smallest and largest finite scalar value (`None` if there is none).
    pub fn value_range(&self) -> Option<(f32, f32)> {
        let n = self.data.voxel_count();
        let mut range: Option<(f32, f32)> = None;
        for i in 0..n {
            let v = self.data.scalar(i)?;
            if v.is_finite() {
                range = Some(match range {
                    None => (v, v),
                    Some((lo, hi)) => (lo.min(v), hi.max(v)),
                });
            }
        }
        range
    }
}

/// The rendering rule for non-finite `f32` voxels, shared by every sampler
/// (CPU reference and GPU upload): NaN and ±Inf voxels are *missing data*
/// and become NaN. NaN propagates through any arithmetic, so a sample whose
/// interpolation touches a missing voxel is NaN on every device, and the
/// samplers make it transparent (and a gradient touching one shades the
/// sample ambient only). No NaN reaches an image. (Mapping ±Inf to ±MAX
/// instead was tried: whether `mix(−MAX, MAX, t)` overflows then depends
/// on the interpolation formula a driver uses, so CPU and GPU disagreed.)
pub fn sanitize_f32(v: f32) -> f32 {
    if v.is_finite() {
        v
    } else {
        f32::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_checks_length_dims_spacing() {
        assert!(Volume::new([2, 2, 2], [1.0; 3], VoxelData::U8(vec![0; 8])).is_ok());
        assert!(Volume::new([2, 2, 2], [1.0; 3], VoxelData::U8(vec![0; 7])).is_err());
        assert!(Volume::new([0, 2, 2], [1.0; 3], VoxelData::U8(vec![])).is_err());
        assert!(Volume::new([1, 1, 1], [0.0, 1.0, 1.0], VoxelData::U8(vec![0])).is_err());
    }

    #[test]
    fn sanitize_marks_non_finite_missing() {
        assert!(sanitize_f32(f32::INFINITY).is_nan());
        assert!(sanitize_f32(f32::NEG_INFINITY).is_nan());
        assert!(sanitize_f32(f32::NAN).is_nan());
        assert_eq!(sanitize_f32(f32::MAX), f32::MAX);
        assert_eq!(sanitize_f32(3.5), 3.5);
    }

    #[test]
    fn value_range_skips_non_finite() {
        let v = Volume::new(
            [4, 1, 1],
            [1.0; 3],
            VoxelData::F32(vec![f32::NAN, -2.0, f32::INFINITY, 7.0]),
        )
        .expect("volume");
        assert_eq!(v.value_range(), Some((-2.0, 7.0)));
    }
}

/// A [`SliceSource`] over an in-memory volume (tests, procedural inputs).
#[derive(Debug)]
pub struct VolumeSlices<'a> {
    volume: &'a Volume,
    name: String,
}

impl Volume {
    /// The volume as a slice source.
    pub fn slices(&self) -> VolumeSlices<'_> {
        VolumeSlices {
            volume: self,
            name: format!(
                "in-memory {}x{}x{} {}",
                self.dims[0],
                self.dims[1],
                self.dims[2],
                self.data.voxel_type()
            ),
        }
    }
}

impl SliceSource for VolumeSlices<'_> {
    fn dims(&self) -> [u32; 3] {
        self.volume.dims
    }
    fn voxel_type(&self) -> VoxelType {
        self.volume.data.voxel_type()
    }
    fn spacing(&self) -> [f32; 3] {
        self.volume.spacing
    }
    fn describe(&self) -> String {
        self.name.clone()
    }
    fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
        let d = self.volume.dims;
        crate::source::check_slice(z, d[2])?;
        let n = d[0] as usize * d[1] as usize;
        let (a, b) = (z as usize * n, (z as usize + 1) * n);
        Ok(match &self.volume.data {
            VoxelData::U8(v) => VoxelData::U8(v[a..b].to_vec()),
            VoxelData::U16(v) => VoxelData::U16(v[a..b].to_vec()),
            VoxelData::I16(v) => VoxelData::I16(v[a..b].to_vec()),
            VoxelData::F32(v) => VoxelData::F32(v[a..b].to_vec()),
            VoxelData::Rgb8(v) => VoxelData::Rgb8(v[a * 3..b * 3].to_vec()),
            VoxelData::Rgba8(v) => VoxelData::Rgba8(v[a * 4..b * 4].to_vec()),
        })
    }
}

/// A [`SliceSource`] that owns its in-memory volume.
#[derive(Debug)]
pub struct OwnedSlices(pub Volume);

impl SliceSource for OwnedSlices {
    fn dims(&self) -> [u32; 3] {
        self.0.dims
    }
    fn voxel_type(&self) -> VoxelType {
        self.0.data.voxel_type()
    }
    fn spacing(&self) -> [f32; 3] {
        self.0.spacing
    }
    fn describe(&self) -> String {
        self.0.slices().describe()
    }
    fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
        self.0.slices().read_slice(z)
    }
}
