//! Image stacks: a directory or glob of PNG or TIFF slices (one file per
//! slice, in natural name order: `s9` before `s10`), and multipage TIFF
//! (one page per slice). 8- and 16-bit grey, 8-bit RGB and RGBA.

use crate::{Error, Result, SliceSource, VoxelData, VoxelType};
use std::path::{Path, PathBuf};

/// Files of a stack: every `.png`, `.tif`, `.tiff` in a directory, or the
/// files matching a glob (`*`, `?` in the file name), in natural order.
pub fn stack_files(spec: &Path) -> Result<Vec<PathBuf>> {
    let (dir, pattern) = if spec.is_dir() {
        (spec.to_path_buf(), None)
    } else {
        let name = spec
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let dir = spec
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        (dir, Some(name))
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| Error::io(&dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .filter(|p| {
            let n = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            match &pattern {
                Some(g) => glob_match(g.as_bytes(), n.as_bytes()),
                None => {
                    let l = n.to_ascii_lowercase();
                    l.ends_with(".png") || l.ends_with(".tif") || l.ends_with(".tiff")
                }
            }
        })
        .collect();
    files.sort_by_key(|p| natural_key(p));
    if files.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no PNG or TIFF slices found",
            spec.display()
        )));
    }
    Ok(files)
}

/// Every regular file whose name matches the glob in `spec`'s file name,
/// in natural order.
pub(crate) fn matching_files(spec: &Path) -> Result<Vec<PathBuf>> {
    let pattern = spec
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let dir = spec
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| Error::io(&dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .filter(|p| {
            glob_match(
                pattern.as_bytes(),
                p.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
                    .as_bytes(),
            )
        })
        .collect();
    files.sort_by_key(|p| natural_key(p));
    if files.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no files match",
            spec.display()
        )));
    }
    Ok(files)
}

fn glob_match(p: &[u8], s: &[u8]) -> bool {
    match (p.first(), s.first()) {
        (None, None) => true,
        (Some(b'*'), _) => glob_match(&p[1..], s) || (!s.is_empty() && glob_match(p, &s[1..])),
        (Some(b'?'), Some(_)) => glob_match(&p[1..], &s[1..]),
        (Some(a), Some(b)) if a == b => glob_match(&p[1..], &s[1..]),
        _ => false,
    }
}

/// Name split into text and number runs, numbers compared by value.
fn natural_key(p: &Path) -> Vec<(String, u64)> {
    let name = p
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut key = Vec::new();
    let mut text = String::new();
    let mut num: Option<u64> = None;
    for c in name.chars() {
        if let Some(d) = c.to_digit(10) {
            num = Some(
                num.unwrap_or(0)
                    .saturating_mul(10)
                    .saturating_add(u64::from(d)),
            );
        } else {
            if let Some(n) = num.take() {
                key.push((std::mem::take(&mut text), n));
            }
            text.push(c);
        }
    }
    key.push((text, num.unwrap_or(0)));
    key
}

fn from_image(img: image::DynamicImage, file: &Path) -> Result<VoxelData> {
    use image::DynamicImage as D;
    Ok(match img {
        D::ImageLuma8(i) => VoxelData::U8(i.into_raw()),
        D::ImageLuma16(i) => VoxelData::U16(i.into_raw()),
        D::ImageRgb8(i) => VoxelData::Rgb8(i.into_raw()),
        D::ImageRgba8(i) => VoxelData::Rgba8(i.into_raw()),
        D::ImageLumaA8(i) => VoxelData::U8(i.pixels().map(|p| p.0[0]).collect()),
        other => {
            return Err(Error::Invalid(format!(
                "{}: {:?} slices are not supported (8/16-bit grey, 8-bit RGB or RGBA)",
                file.display(),
                other.color()
            )))
        }
    })
}

/// A stack of 2D image files, one per slice.
#[derive(Debug)]
pub struct ImageStack {
    files: Vec<PathBuf>,
    dims: [u32; 3],
    voxel: VoxelType,
    spacing: [f32; 3],
    name: String,
}

impl ImageStack {
    /// Opens the stack described by `spec` (directory or glob); the first
    /// slice fixes the size and type every slice must have.
    pub fn open(spec: &Path, spacing: [f32; 3]) -> Result<Self> {
        let files = stack_files(spec)?;
        let first = open_image(&files[0])?;
        let (w, h) = (first.width(), first.height());
        let voxel = from_image(first, &files[0])?.voxel_type();
        Ok(Self {
            dims: [w, h, files.len() as u32],
            voxel,
            spacing,
            name: format!("{} ({} slices)", spec.display(), files.len()),
            files,
        })
    }
}

impl SliceSource for ImageStack {
    fn dims(&self) -> [u32; 3] {
        self.dims
    }
    fn voxel_type(&self) -> VoxelType {
        self.voxel
    }
    fn spacing(&self) -> [f32; 3] {
        self.spacing
    }
    fn describe(&self) -> String {
        self.name.clone()
    }
    fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
        let f = self.files.get(z as usize).ok_or(Error::SliceOutOfRange {
            index: z,
            count: self.dims[2],
        })?;
        let img = open_image(f)?;
        if (img.width(), img.height()) != (self.dims[0], self.dims[1]) {
            return Err(Error::Invalid(format!(
                "{}: slice is {}x{}, the stack's first slice {}x{}",
                f.display(),
                img.width(),
                img.height(),
                self.dims[0],
                self.dims[1]
            )));
        }
        let d = from_image(img, f)?;
        if d.voxel_type() != self.voxel {
            return Err(Error::Invalid(format!(
                "{}: slice is {}, the stack's first slice {}",
                f.display(),
                d.voxel_type(),
                self.voxel
            )));
        }
        Ok(d)
    }
}

/// A multipage TIFF, one page per slice, decoded in order (reopened on a
/// backward read).
pub struct TiffPages {
    path: PathBuf,
    decoder: tiff::decoder::Decoder<std::io::BufReader<std::fs::File>>,
    page: u32,
    dims: [u32; 3],
    voxel: VoxelType,
    spacing: [f32; 3],
}

impl std::fmt::Debug for TiffPages {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TiffPages")
            .field("path", &self.path)
            .field("dims", &self.dims)
            .finish()
    }
}

fn tiff_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {e}", path.display()))
}

/// Most bytes a file of `len` bytes may decode to: stored as is, or
/// compressed at most [`MAX_INFLATE`](super::stream::MAX_INFLATE) times
/// (deflate's bound; also taken for LZW and PackBits), plus 1 MiB.
fn decode_bound(path: &Path) -> Result<u64> {
    let len = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    Ok(len
        .saturating_mul(super::stream::MAX_INFLATE)
        .saturating_add(1 << 20))
}

/// Checks the first directory of a TIFF before the decoder reads it with
/// its default limits (it allocates what a tag's count claims, up to 256
/// MiB): every tag's values must lie inside the file.
fn check_first_ifd(path: &Path) -> Result<()> {
    // Only the header and the first directory are read (a multipage TIFF
    // may be gigabytes), at their offsets.
    use std::io::{Read, Seek, SeekFrom};
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let bad = |what: &str| Err(tiff_err(path, format!("{what}: not a valid TIFF")));
    let read = |at: u64, n: usize| -> Option<Vec<u8>> {
        let mut f = &file;
        let mut b = vec![0u8; n];
        f.seek(SeekFrom::Start(at)).ok()?;
        f.read_exact(&mut b).ok()?;
        Some(b)
    };
    let Some(order) = read(0, 2) else {
        return bad("shorter than a header");
    };
    let le = match order.as_slice() {
        b"II" => true,
        b"MM" => false,
        _ => return bad("no byte-order mark"),
    };
    let int = |at: u64, n: usize| -> Option<u64> {
        let s = read(at, n)?;
        let mut v = 0u64;
        for i in 0..n {
            let b = u64::from(if le { s[n - 1 - i] } else { s[i] });
            v = v << 8 | b;
        }
        Some(v)
    };
    let (big, first, entry, count_bytes) = match int(2, 2) {
        Some(42) => (false, int(4, 4), 12u64, 2usize),
        Some(43) => (true, int(8, 8), 20u64, 8usize),
        _ => return bad("no TIFF version"),
    };
    let Some(ifd) = first else {
        return bad("no first directory");
    };
    let Some(n) = int(ifd, count_bytes) else {
        return bad("the first directory lies past the end");
    };
    if n > 65535 || n.saturating_mul(entry) > len {
        return bad(&format!("the first directory claims {n} entries"));
    }
    for k in 0..n {
        let at = ifd + count_bytes as u64 + k * entry;
        let (Some(ty), Some(count)) = (int(at + 2, 2), int(at + 4, if big { 8 } else { 4 })) else {
            return bad("the first directory runs past the end");
        };
        let size = match ty {
            1 | 2 | 6 | 7 => 1u64,
            3 | 8 => 2,
            4 | 9 | 11 | 13 => 4,
            5 | 10 | 12 | 16 | 17 | 18 => 8,
            _ => 1,
        };
        if count.saturating_mul(size) > len {
            return bad(&format!(
                "tag {} claims {count} values, more than the file's {len} bytes",
                int(at, 2).unwrap_or(0)
            ));
        }
    }
    Ok(())
}

fn open_decoder(path: &Path) -> Result<tiff::decoder::Decoder<std::io::BufReader<std::fs::File>>> {
    check_first_ifd(path)?;
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let bound = usize::try_from(decode_bound(path)?).unwrap_or(usize::MAX);
    let mut limits = tiff::decoder::Limits::default();
    limits.decoding_buffer_size = limits.decoding_buffer_size.min(bound);
    limits.intermediate_buffer_size = limits.intermediate_buffer_size.min(bound);
    Ok(tiff::decoder::Decoder::new(std::io::BufReader::new(f))
        .map_err(|e| tiff_err(path, e))?
        .with_limits(limits))
}

/// Decodes the image file `f`, refusing (before decoding) one whose header
/// claims more pixels than the file can hold.
fn open_image(f: &Path) -> Result<image::DynamicImage> {
    let err = |e: image::ImageError| Error::Invalid(format!("{}: {e}", f.display()));
    let mut r = image::ImageReader::open(f)
        .map_err(|e| Error::io(f, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(f, e))?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(decode_bound(f)?);
    r.limits(limits);
    r.decode().map_err(err)
}

impl TiffPages {
    /// Opens `path`, counting its pages and fixing size and type from page 0.
    pub fn open(path: &Path, spacing: [f32; 3]) -> Result<Self> {
        let mut d = open_decoder(path)?;
        let (w, h) = d.dimensions().map_err(|e| tiff_err(path, e))?;
        let voxel = match d.colortype().map_err(|e| tiff_err(path, e))? {
            tiff::ColorType::Gray(8) => VoxelType::U8,
            tiff::ColorType::Gray(16) => VoxelType::U16,
            tiff::ColorType::RGB(8) => VoxelType::Rgb8,
            tiff::ColorType::RGBA(8) => VoxelType::Rgba8,
            other => return Err(tiff_err(path, format!("{other:?} pages are not supported"))),
        };
        let mut pages = 1;
        while d.more_images() {
            d.next_image().map_err(|e| tiff_err(path, e))?;
            pages += 1;
        }
        Ok(Self {
            path: path.to_path_buf(),
            decoder: open_decoder(path)?,
            page: 0,
            dims: [w, h, pages],
            voxel,
            spacing,
        })
    }
}

impl SliceSource for TiffPages {
    fn dims(&self) -> [u32; 3] {
        self.dims
    }
    fn voxel_type(&self) -> VoxelType {
        self.voxel
    }
    fn spacing(&self) -> [f32; 3] {
        self.spacing
    }
    fn describe(&self) -> String {
        format!("{} ({} pages)", self.path.display(), self.dims[2])
    }
    fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
        crate::source::check_slice(z, self.dims[2])?;
        if z < self.page {
            self.decoder = open_decoder(&self.path)?;
            self.page = 0;
        }
        while self.page < z {
            self.decoder
                .next_image()
                .map_err(|e| tiff_err(&self.path, e))?;
            self.page += 1;
        }
        let dims = self
            .decoder
            .dimensions()
            .map_err(|e| tiff_err(&self.path, e))?;
        if dims != (self.dims[0], self.dims[1]) {
            return Err(tiff_err(
                &self.path,
                format!(
                    "page {z} is {}x{}, page 0 {}x{}",
                    dims.0, dims.1, self.dims[0], self.dims[1]
                ),
            ));
        }
        let img = self
            .decoder
            .read_image()
            .map_err(|e| tiff_err(&self.path, e))?;
        use tiff::decoder::DecodingResult as R;
        Ok(match (img, self.voxel) {
            (R::U8(v), VoxelType::U8) => VoxelData::U8(v),
            (R::U16(v), VoxelType::U16) => VoxelData::U16(v),
            (R::U8(v), VoxelType::Rgb8) => VoxelData::Rgb8(v),
            (R::U8(v), VoxelType::Rgba8) => VoxelData::Rgba8(v),
            _ => {
                return Err(tiff_err(
                    &self.path,
                    format!("page {z} differs in type from page 0"),
                ))
            }
        })
    }
}
