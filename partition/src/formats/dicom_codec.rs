//! Checks of encapsulated Pixel Data before a codec sees it: the codecs
//! (third-party, pure Rust) size their buffers from the stream's own
//! header and some index past short data, so a damaged file could make
//! them allocate gigabytes or panic. An RLE fragment's segments must
//! decode to a byte per pixel; a JPEG or JPEG 2000 stream must declare the
//! image the DICOM header does (Columns × Rows, one component).

use dicom_dictionary_std::tags;
use dicom_object::DefaultDicomObject;

/// The Pixel Data's fragments.
fn fragments(o: &DefaultDicomObject) -> Result<&[Vec<u8>], String> {
    o.element(tags::PIXEL_DATA)
        .ok()
        .and_then(|e| e.value().fragments())
        .ok_or_else(|| "encapsulated Pixel Data without fragments".to_string())
}

/// Checks every JPEG (SOI) and JPEG 2000 (SOC) stream that starts a
/// fragment: the image it declares must be `dims`' columns × rows of one
/// component, of a precision that fits `bits` (8 bits in 8, more in 16),
/// and the declaration must lie in that fragment; a lossy JPEG must be of
/// 8 bits (jpeg-decoder reads 12-bit JPEG only lossless). A JP2 file in
/// place of a codestream is refused.
pub(super) fn check_codestreams(
    o: &DefaultDicomObject,
    dims: [u32; 3],
    bits: u16,
) -> Result<(), String> {
    const JP2: [u8; 8] = [0, 0, 0, 0x0C, 0x6A, 0x50, 0x20, 0x20];
    for (k, frag) in fragments(o)?.iter().enumerate() {
        let declared = if frag.starts_with(&[0xFF, 0xD8]) {
            jpeg_size(frag)
        } else if frag.starts_with(&[0xFF, 0x4F, 0xFF, 0x51]) {
            j2k_size(frag).map(|(w, h, c, p)| (w, h, c, p, true))
        } else if frag.starts_with(&JP2) {
            return Err(format!(
                "fragment {k} is a JP2 file, not a JPEG 2000 codestream: not read"
            ));
        } else {
            // A basic offset table, or the rest of a stream.
            continue;
        };
        let Some((w, h, c, precision, lossless)) = declared else {
            return Err(format!(
                "fragment {k}: its stream's image size is not in its first fragment (a damaged file)"
            ));
        };
        if (w, h, c) != (dims[0], dims[1], 1) {
            return Err(format!(
                "fragment {k}: the compressed stream holds a {w}x{h} image of {c} components, the header says {}x{} grey",
                dims[0], dims[1]
            ));
        }
        if (precision <= 8) != (bits == 8) || precision == 0 || precision > 16 {
            return Err(format!(
                "fragment {k}: a {precision}-bit stream in {bits}-bit pixels"
            ));
        }
        if !lossless && precision != 8 {
            return Err(format!(
                "fragment {k}: {precision}-bit lossy JPEG is not read (8-bit, or lossless)"
            ));
        }
    }
    Ok(())
}

/// A JPEG stream's frame header (SOFn): width, height, components,
/// precision, and whether the process is lossless.
fn jpeg_size(b: &[u8]) -> Option<(u32, u32, u32, u32, bool)> {
    let mut i = 2;
    while i + 4 <= b.len() {
        if b[i] != 0xFF {
            return None;
        }
        let m = b[i + 1];
        if m == 0xFF {
            i += 1;
            continue;
        }
        let len = usize::from(u16::from_be_bytes([b[i + 2], b[i + 3]]));
        let sof = (0xC0..=0xCF).contains(&m) && !matches!(m, 0xC4 | 0xC8 | 0xCC);
        if sof {
            let f = b.get(i + 4..i + 10)?;
            let h = u32::from(u16::from_be_bytes([f[1], f[2]]));
            let w = u32::from(u16::from_be_bytes([f[3], f[4]]));
            let lossless = matches!(m, 0xC3 | 0xC7 | 0xCB | 0xCF);
            return Some((w, h, u32::from(f[5]), u32::from(f[0]), lossless));
        }
        if m == 0xDA || len < 2 {
            return None; // scan data before any frame header
        }
        i += 2 + len;
    }
    None
}

/// A JPEG 2000 codestream's SIZ: width, height, components, and the
/// first component's precision.
fn j2k_size(b: &[u8]) -> Option<(u32, u32, u32, u32)> {
    let f = b.get(4..43)?;
    let be32 = |i: usize| u32::from_be_bytes([f[i], f[i + 1], f[i + 2], f[i + 3]]);
    // Lsiz, Rsiz, then Xsiz, Ysiz, XOsiz, YOsiz, XTsiz, YTsiz, XTOsiz,
    // YTOsiz, Csiz, then per component Ssiz, XRsiz, YRsiz.
    let (x, y, x0, y0) = (be32(4), be32(8), be32(12), be32(16));
    let c = u32::from(u16::from_be_bytes([f[36], f[37]]));
    let precision = u32::from(f[38] & 0x7F) + 1;
    Some((x.checked_sub(x0)?, y.checked_sub(y0)?, c, precision))
}

/// Checks frame `frame`'s RLE Lossless fragment before it is decoded
/// (dicom-rs's decoder indexes past short segments): a 64-byte header of
/// one segment per byte of a sample, offsets in order within the
/// fragment, each segment decoding (PackBits) to a byte per pixel at
/// least.
pub(super) fn check_rle(
    o: &DefaultDicomObject,
    frame: u32,
    dims: [u32; 3],
    bits: u16,
) -> Result<(), String> {
    let fragments = fragments(o)?;
    let frag = fragments.get(frame as usize).ok_or_else(|| {
        format!(
            "frame {frame}: no RLE fragment ({} fragments)",
            fragments.len()
        )
    })?;
    let word = |i: usize| -> u32 {
        frag.get(4 * i..4 * i + 4)
            .map_or(0, |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    };
    let want = usize::from(bits / 8);
    if frag.len() < 64 || word(0) as usize != want {
        return Err(format!(
            "frame {frame}: RLE header of {} segments in {} bytes ({want} segments of a 64-byte header expected)",
            word(0),
            frag.len()
        ));
    }
    let pixels = u64::from(dims[0]) * u64::from(dims[1]);
    for k in 0..want {
        let start = word(1 + k) as usize;
        let end = if k + 1 < want {
            word(2 + k) as usize
        } else {
            frag.len()
        };
        if start < 64 || start > end || end > frag.len() {
            return Err(format!(
                "frame {frame}: RLE segment {k} at {start}..{end} of a {}-byte fragment",
                frag.len()
            ));
        }
        let n = packbits_len(&frag[start..end]);
        if n < pixels {
            return Err(format!(
                "frame {frame}: RLE segment {k} decodes to {n} bytes, {pixels} pixels need as many"
            ));
        }
    }
    Ok(())
}

/// Bytes a PackBits run decodes to (a literal cut short counts what is
/// there).
fn packbits_len(seg: &[u8]) -> u64 {
    let (mut i, mut n) = (0usize, 0u64);
    while i < seg.len() {
        let h = seg[i] as i8;
        i += 1;
        if h >= 0 {
            let take = (h as usize + 1).min(seg.len() - i);
            n += take as u64;
            i += take;
        } else if h != -128 {
            if i < seg.len() {
                n += (1 - i64::from(h)) as u64;
            }
            i += 1;
        }
    }
    n
}
