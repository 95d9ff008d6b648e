//! VTK XML ImageData (`.vti`) with the first point-data array inline in
//! base64 (`format="binary"`), zlib-compressed (`vtkZLibDataCompressor`,
//! as ParaView writes label volumes) or not. The compressed text is held in
//! memory (it is the file); blocks are inflated one at a time as slices are
//! read. Appended data is not read yet (a clear error).

use crate::source::decode;
use crate::{Endian, Error, Result, SliceSource, VoxelData, VoxelType};
use base64::Engine;
use std::io::Read;
use std::path::{Path, PathBuf};

/// A VTI volume.
#[derive(Debug)]
pub struct VtiSource {
    path: PathBuf,
    dims: [u32; 3],
    spacing: [f32; 3],
    voxel: VoxelType,
    endian: Endian,
    data: Blocks,
}

#[derive(Debug)]
enum Blocks {
    Plain(Vec<u8>),
    Zlib {
        block: usize,
        /// (offset, length) of each compressed block in `bytes`.
        spans: Vec<(usize, usize)>,
        bytes: Vec<u8>,
        cached: Option<(usize, Vec<u8>)>,
    },
}

fn attr<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let key = format!("{name}=\"");
    let start = tag.find(&key)? + key.len();
    let end = tag[start..].find('"')? + start;
    Some(&tag[start..end])
}

fn tag<'a>(text: &'a str, name: &str) -> Option<&'a str> {
    let start = text.find(&format!("<{name}"))?;
    let end = text[start..].find('>')? + start;
    Some(&text[start..=end])
}

impl VtiSource {
    /// Opens and decodes the header and block table.
    pub fn open(path: &Path) -> Result<Self> {
        let bad = |what: String| Error::Invalid(format!("{}: {what}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let file = tag(&text, "VTKFile").ok_or_else(|| bad("no <VTKFile> element".into()))?;
        if attr(file, "type") != Some("ImageData") {
            return Err(bad("VTKFile type is not ImageData".into()));
        }
        let endian = match attr(file, "byte_order") {
            Some("BigEndian") => Endian::Big,
            _ => Endian::Little,
        };
        let header64 = match attr(file, "header_type") {
            None | Some("UInt32") => false,
            Some("UInt64") => true,
            Some(o) => return Err(bad(format!("header_type `{o}`"))),
        };
        let zlib = match attr(file, "compressor") {
            None => false,
            Some("vtkZLibDataCompressor") => true,
            Some(o) => {
                return Err(bad(format!(
                    "compressor `{o}` is not supported (zlib only)"
                )))
            }
        };
        let image = tag(&text, "ImageData").ok_or_else(|| bad("no <ImageData> element".into()))?;
        let whole =
            attr(image, "WholeExtent").ok_or_else(|| bad("ImageData has no WholeExtent".into()))?;
        let dims = extent_dims(whole).map_err(|e| bad(format!("WholeExtent \"{whole}\": {e}")))?;
        let mut spacing = [1.0f32; 3];
        if let Some(s) = attr(image, "Spacing") {
            for (o, v) in spacing.iter_mut().zip(s.split_whitespace()) {
                *o = v
                    .parse::<f32>()
                    .ok()
                    .filter(|x| x.is_finite() && *x > 0.0)
                    .map_or(1.0, f32::abs);
            }
        }
        let array_at = text
            .find("<DataArray")
            .ok_or_else(|| bad("no <DataArray>".into()))?;
        let array =
            tag(&text[array_at..], "DataArray").ok_or_else(|| bad("bad <DataArray>".into()))?;
        let comps = attr(array, "NumberOfComponents").unwrap_or("1");
        let voxel = match (attr(array, "type"), comps) {
            (Some("UInt8"), "1") => VoxelType::U8,
            (Some("Int16"), "1") => VoxelType::I16,
            (Some("UInt16"), "1") => VoxelType::U16,
            (Some("Float32"), "1") => VoxelType::F32,
            (Some("UInt8"), "3") => VoxelType::Rgb8,
            (Some("UInt8"), "4") => VoxelType::Rgba8,
            (t, c) => {
                return Err(bad(format!(
                    "DataArray type {t:?} with {c} components is not supported"
                )))
            }
        };
        match attr(array, "format") {
            Some("binary") => {}
            Some(f) => {
                return Err(bad(format!(
                    "DataArray format `{f}` is not read yet (inline binary only)"
                )))
            }
            None => return Err(bad("DataArray has no format".into())),
        }
        let body_start = array_at + array.len();
        let body_end = text[body_start..]
            .find("</DataArray>")
            .ok_or_else(|| bad("unterminated DataArray".into()))?
            + body_start;
        let b64: String = text[body_start..body_end].split_whitespace().collect();
        let total = u64::from(dims[0])
            .checked_mul(u64::from(dims[1]))
            .and_then(|n| n.checked_mul(u64::from(dims[2])))
            .and_then(|n| n.checked_mul(voxel.bytes() as u64))
            .filter(|&n| usize::try_from(n).is_ok())
            .ok_or_else(|| bad(format!("WholeExtent: {dims:?} voxels overflow a size")))?;
        let data = decode_body(&b64, header64, zlib, total).map_err(bad)?;
        Ok(Self {
            path: path.to_path_buf(),
            dims,
            spacing,
            voxel,
            endian,
            data,
        })
    }
}

fn b64(s: &str) -> std::result::Result<Vec<u8>, String> {
    base64::engine::general_purpose::STANDARD
        .decode(s)
        .map_err(|e| format!("bad base64 data: {e}"))
}

/// Voxel counts per axis of a `WholeExtent` ("x0 x1 y0 y1 z0 z1",
/// inclusive): each at least 1 and at most `u32::MAX`.
fn extent_dims(whole: &str) -> std::result::Result<[u32; 3], String> {
    let ext: Vec<i64> = whole
        .split_whitespace()
        .map(|v| v.parse().map_err(|_| format!("`{v}` is not an integer")))
        .collect::<std::result::Result<_, _>>()?;
    if ext.len() != 6 {
        return Err(format!("{} numbers, not 6", ext.len()));
    }
    let mut dims = [0u32; 3];
    for (a, d) in dims.iter_mut().enumerate() {
        let (lo, hi) = (ext[2 * a], ext[2 * a + 1]);
        *d = hi
            .checked_sub(lo)
            .and_then(|n| n.checked_add(1))
            .filter(|&n| n >= 1)
            .and_then(|n| u32::try_from(n).ok())
            .ok_or_else(|| {
                format!(
                    "axis {a} spans {lo}..={hi}: 1 to {} voxels allowed",
                    u32::MAX
                )
            })?;
    }
    Ok(dims)
}

/// Zlib inflates at most about 1032:1: more voxels than the compressed
/// bytes could hold means a header that lies.
const MAX_INFLATE: u64 = 1100;

fn decode_body(
    text: &str,
    header64: bool,
    zlib: bool,
    total: u64,
) -> std::result::Result<Blocks, String> {
    // Base64 is ASCII; a byte count into it must not split a character.
    if let Some(c) = text.chars().find(|c| !c.is_ascii()) {
        return Err(format!("the binary data holds {c:?}, which is not base64"));
    }
    let w = if header64 { 8 } else { 4 };
    let word = |b: &[u8], i: usize| -> std::result::Result<u64, String> {
        let bytes = i
            .checked_mul(w)
            .and_then(|at| b.get(at..at + w))
            .ok_or_else(|| format!("block header: word {i} is past its {} bytes", b.len()))?;
        let mut v = [0u8; 8];
        v[..w].copy_from_slice(bytes);
        Ok(u64::from_le_bytes(v))
    };
    let size = |v: u64| usize::try_from(v).map_err(|_| format!("block header: size {v} too large"));
    if !zlib {
        let all = b64(text)?;
        if all.len() < w || word(&all, 0)? != total || all.len() as u64 - (w as u64) < total {
            return Err(format!(
                "uncompressed data holds {} bytes, the extent needs {total}",
                all.len().saturating_sub(w)
            ));
        }
        return Ok(Blocks::Plain(all[w..w + total as usize].to_vec()));
    }
    // The block header is base64-encoded on its own, then the blocks.
    let first = b64(text
        .get(..4 * (3 * w).div_ceil(3))
        .ok_or("data too short")?)?;
    let nblocks = size(word(&first, 0)?)?;
    let header_chars = nblocks
        .checked_add(3)
        .and_then(|n| n.checked_mul(w))
        .map(|bytes| 4 * bytes.div_ceil(3))
        .filter(|&chars| chars <= text.len())
        .ok_or_else(|| format!("data too short for the block header of {nblocks} blocks"))?;
    let header = b64(&text[..header_chars])?;
    let (block, last) = (size(word(&header, 1)?)?, size(word(&header, 2)?)?);
    if nblocks > 0 && (block == 0 || last > block) {
        return Err(format!(
            "block header: blocks of {block} bytes, the last of {last}: block sizes must be positive and the last no larger"
        ));
    }
    let raw_total = if nblocks == 0 {
        Some(0)
    } else {
        (nblocks - 1)
            .checked_mul(block)
            .and_then(|b| b.checked_add(if last == 0 { block } else { last }))
    };
    let raw_total = raw_total.ok_or("block header: the block sizes overflow")?;
    if raw_total as u64 != total {
        return Err(format!(
            "compressed blocks hold {raw_total} bytes, the extent needs {total}"
        ));
    }
    if block as u64 > total {
        return Err(format!(
            "block header: blocks of {block} bytes, more than the {total} bytes the extent needs"
        ));
    }
    let bytes = b64(&text[header_chars..])?;
    if total > (bytes.len() as u64 + 64).saturating_mul(MAX_INFLATE) {
        return Err(format!(
            "{} compressed bytes cannot hold the {total} bytes the extent needs",
            bytes.len()
        ));
    }
    let mut spans = Vec::with_capacity(nblocks);
    let mut at = 0usize;
    for i in 0..nblocks {
        let len = size(word(&header, 3 + i)?)?;
        let end = at
            .checked_add(len)
            .filter(|&end| end <= bytes.len())
            .ok_or_else(|| format!("block {i} runs past the end of the data"))?;
        spans.push((at, len));
        at = end;
    }
    Ok(Blocks::Zlib {
        block,
        spans,
        bytes,
        cached: None,
    })
}

impl Blocks {
    fn read(&mut self, at: usize, out: &mut [u8]) -> std::result::Result<(), String> {
        match self {
            Blocks::Plain(v) => {
                out.copy_from_slice(v.get(at..at + out.len()).ok_or("read past the data")?);
                Ok(())
            }
            Blocks::Zlib {
                block,
                spans,
                bytes,
                cached,
            } => {
                let mut done = 0;
                while done < out.len() {
                    let pos = at + done;
                    let (i, off) = (pos / *block, pos % *block);
                    if cached.as_ref().map(|c| c.0) != Some(i) {
                        let (s, l) = *spans.get(i).ok_or("read past the last block")?;
                        let mut inflated = Vec::with_capacity(
                            (*block).min(l.saturating_mul(MAX_INFLATE as usize)),
                        );
                        // Inflate no more than the block holds (+1 to see
                        // a block that would be longer).
                        flate2::read::ZlibDecoder::new(&bytes[s..s + l])
                            .take(*block as u64 + 1)
                            .read_to_end(&mut inflated)
                            .map_err(|e| format!("block {i}: {e}"))?;
                        if inflated.len() > *block {
                            return Err(format!(
                                "block {i} inflates to more than the {block} bytes its header says"
                            ));
                        }
                        *cached = Some((i, inflated));
                    }
                    let data = cached.as_ref().map(|c| &c.1).ok_or("no block")?;
                    let n = (data.len().saturating_sub(off)).min(out.len() - done);
                    if n == 0 {
                        return Err(format!("block {i} is shorter than its header says"));
                    }
                    out[done..done + n].copy_from_slice(&data[off..off + n]);
                    done += n;
                }
                Ok(())
            }
        }
    }
}

impl SliceSource for VtiSource {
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
        self.path.display().to_string()
    }
    fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
        crate::source::check_slice(z, self.dims[2])?;
        let n = self.dims[0] as usize * self.dims[1] as usize * self.voxel.bytes();
        let mut buf = vec![0u8; n];
        self.data
            .read(z as usize * n, &mut buf)
            .map_err(|e| Error::Invalid(format!("{}: {e}", self.path.display())))?;
        Ok(decode(&buf, self.voxel, self.endian))
    }
}
