//! One DICOM file's header as the series reader needs it: the transfer
//! syntaxes it reads (and a clear refusal naming the others), the pixel
//! format, and each frame's position along the slice normal — from Image
//! Position (Patient) for a single-frame file, from the per-frame
//! functional groups of an enhanced multi-frame file (Plane Position,
//! with orientation, pixel measures and rescale shared or per frame), or
//! from one position and the slice spacing for a legacy multi-frame file.

use super::dicom_lengths::check_lengths;
use crate::{Error, Result};
use dicom_dictionary_std::tags;
use dicom_object::{InMemDicomObject, OpenFileOptions};
use std::path::Path;

/// The transfer syntaxes read, with their names: native pixel data as it
/// is (big endian swapped by dicom-rs, deflated data sets inflated), the
/// encapsulated ones decoded by dicom-pixeldata's pure-Rust codecs.
pub(super) const READ: [(&str, &str); 11] = [
    ("1.2.840.10008.1.2", "Implicit VR Little Endian"),
    ("1.2.840.10008.1.2.1", "Explicit VR Little Endian"),
    (
        "1.2.840.10008.1.2.1.99",
        "Deflated Explicit VR Little Endian",
    ),
    ("1.2.840.10008.1.2.2", "Explicit VR Big Endian"),
    ("1.2.840.10008.1.2.5", "RLE Lossless"),
    ("1.2.840.10008.1.2.4.50", "JPEG Baseline (Process 1)"),
    ("1.2.840.10008.1.2.4.51", "JPEG Extended (Process 2 & 4)"),
    ("1.2.840.10008.1.2.4.57", "JPEG Lossless (Process 14)"),
    (
        "1.2.840.10008.1.2.4.70",
        "JPEG Lossless SV1 (Process 14, first-order prediction)",
    ),
    ("1.2.840.10008.1.2.4.90", "JPEG 2000 Lossless"),
    ("1.2.840.10008.1.2.4.91", "JPEG 2000"),
];

/// Syntaxes met in archives that are not read, named in the refusal.
const NOT_READ: [(&str, &str); 12] = [
    ("1.2.840.10008.1.2.4.80", "JPEG-LS Lossless"),
    ("1.2.840.10008.1.2.4.81", "JPEG-LS Near-Lossless"),
    ("1.2.840.10008.1.2.4.92", "JPEG 2000 Part 2 Lossless"),
    ("1.2.840.10008.1.2.4.93", "JPEG 2000 Part 2"),
    ("1.2.840.10008.1.2.4.94", "JPIP Referenced"),
    ("1.2.840.10008.1.2.4.95", "JPIP Referenced Deflate"),
    ("1.2.840.10008.1.2.4.100", "MPEG2 video"),
    ("1.2.840.10008.1.2.4.102", "MPEG-4 AVC/H.264 video"),
    ("1.2.840.10008.1.2.4.107", "HEVC/H.265 video"),
    ("1.2.840.10008.1.2.4.110", "JPEG XL Lossless"),
    (
        "1.2.840.10008.1.2.4.201",
        "High-Throughput JPEG 2000 Lossless",
    ),
    (
        "1.2.840.10008.1.2.4.202",
        "High-Throughput JPEG 2000 (RPCL) Lossless",
    ),
];

/// True for syntaxes whose Pixel Data is encapsulated (compressed frames).
pub(super) fn encapsulated(ts: &str) -> bool {
    ts.starts_with("1.2.840.10008.1.2.4.") || ts == "1.2.840.10008.1.2.5"
}

/// One file's header.
#[derive(Clone, Debug)]
pub(super) struct Header {
    pub rows: u32,
    pub cols: u32,
    pub bits: u16,
    /// Bits Stored (the rest of each sample is masked off).
    pub stored_bits: u16,
    pub signed: bool,
    /// Each frame's position along the slice normal.
    pub positions: Vec<f64>,
    pub spacing: [f64; 2],
    pub rescale: (f64, f64),
    /// Pixel Data is encapsulated (compressed frames), and RLE Lossless.
    pub encapsulated: bool,
    pub rle: bool,
}

fn bad(path: &Path, what: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {what}", path.display()))
}

/// The refusal of a syntax not read, naming it and what is.
fn refuse(path: &Path, ts: &str) -> Error {
    let name = NOT_READ
        .iter()
        .find(|(u, _)| *u == ts)
        .map_or("an unknown transfer syntax", |(_, n)| n);
    let read: Vec<&str> = READ.iter().map(|(_, n)| *n).collect();
    bad(
        path,
        format!(
            "transfer syntax {ts} ({name}) is not read; flexblock reads {}: convert the file (for example `gdcmconv --raw`)",
            read.join(", ")
        ),
    )
}

/// The first item of sequence `seq` in `o`, if any.
fn item(o: &InMemDicomObject, seq: dicom_core::Tag) -> Option<&InMemDicomObject> {
    o.element(seq).ok()?.items()?.first()
}

/// Floats of `tag` in `o` (multi-valued).
fn floats(o: &InMemDicomObject, tag: dicom_core::Tag) -> Option<Vec<f64>> {
    o.element(tag).ok()?.to_multi_float64().ok()
}

/// A float of `tag` in `o`, finite.
fn float(o: &InMemDicomObject, tag: dicom_core::Tag) -> Option<f64> {
    o.element(tag)
        .ok()?
        .to_float64()
        .ok()
        .filter(|v| v.is_finite())
}

/// The value of `tag` looked up in the frame's functional groups, then
/// the shared ones, then the top level (`within`: the functional group
/// sequence holding it).
fn grouped<T>(
    o: &InMemDicomObject,
    frame: Option<&InMemDicomObject>,
    within: dicom_core::Tag,
    get: impl Fn(&InMemDicomObject) -> Option<T>,
) -> Option<T> {
    let shared = item(o, tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE);
    frame
        .and_then(|f| item(f, within))
        .and_then(&get)
        .or_else(|| shared.and_then(|s| item(s, within)).and_then(&get))
        .or_else(|| get(o))
}

/// Reads the header of `path` (see the module note).
pub(super) fn header(path: &Path) -> Result<Header> {
    let (pixel_bytes, fragments, ts) = check_lengths(path)?;
    // Refused before dicom-rs parses a data set it may not know.
    if !READ.iter().any(|(u, _)| *u == ts) {
        return Err(refuse(path, &ts));
    }
    let file = OpenFileOptions::new()
        .read_until(tags::PIXEL_DATA)
        .open_file(path)
        .map_err(|e| bad(path, e))?;
    let o: &InMemDicomObject = &file;
    let int = |tag, name: &str| -> Result<u32> {
        o.element(tag)
            .map_err(|_| bad(path, format!("no {name}")))?
            .to_int::<u32>()
            .map_err(|e| bad(path, format!("{name}: {e}")))
    };
    let opt_int = |tag| o.element(tag).ok().and_then(|e| e.to_int::<u32>().ok());
    let (rows, cols) = (int(tags::ROWS, "Rows")?, int(tags::COLUMNS, "Columns")?);
    let bits = int(tags::BITS_ALLOCATED, "Bits Allocated")? as u16;
    let stored_bits = opt_int(tags::BITS_STORED).map_or(bits, |b| b as u16);
    let samples = opt_int(tags::SAMPLES_PER_PIXEL).unwrap_or(1);
    let frames = opt_int(tags::NUMBER_OF_FRAMES).unwrap_or(1);
    if bits == 8 && opt_int(tags::PIXEL_REPRESENTATION) == Some(1) {
        return Err(bad(path, "signed 8-bit pixels are not read"));
    }
    if rows == 0
        || cols == 0
        || !(bits == 8 || bits == 16)
        || !(1..=bits).contains(&stored_bits)
        || samples != 1
        || frames == 0
    {
        return Err(bad(
            path,
            format!("{cols}x{rows}, {bits} bits ({stored_bits} stored), {samples} samples, {frames} frames: only grey 8- or 16-bit images are read"),
        ));
    }
    // Native Pixel Data must hold every frame; encapsulated frames are
    // checked as they are decoded.
    let need = u64::from(rows)
        .checked_mul(u64::from(cols))
        .and_then(|n| n.checked_mul(u64::from(bits / 8)))
        .and_then(|n| n.checked_mul(u64::from(frames)))
        .ok_or_else(|| {
            bad(
                path,
                format!("{cols}x{rows} pixels in {frames} frames overflow a size"),
            )
        })?;
    // Each encapsulated frame takes a fragment at least (after the basic
    // offset table).
    if encapsulated(&ts) && u64::from(frames) > fragments.saturating_sub(1) {
        return Err(bad(
            path,
            format!(
                "{frames} frames in {} fragments of Pixel Data (after the offset table)",
                fragments.saturating_sub(1)
            ),
        ));
    }
    if !encapsulated(&ts) {
        match pixel_bytes {
            Some(have) if have < need => {
                return Err(bad(
                    path,
                    format!("{cols}x{rows} pixels of {bits} bits in {frames} frame(s) need {need} bytes of Pixel Data, it holds {have}"),
                ))
            }
            None => return Err(bad(path, "no Pixel Data of a defined length")),
            Some(_) => {}
        }
    }
    let signed = opt_int(tags::PIXEL_REPRESENTATION) == Some(1);
    let per_frame: Vec<&InMemDicomObject> = o
        .element(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE)
        .ok()
        .and_then(|e| e.items())
        .map(|items| items.iter().collect())
        .unwrap_or_default();
    if !per_frame.is_empty() && per_frame.len() != frames as usize {
        return Err(bad(
            path,
            format!(
                "{} items of Per-Frame Functional Groups for {frames} frames",
                per_frame.len()
            ),
        ));
    }
    let first = per_frame.first().copied();
    let orientation = grouped(o, first, tags::PLANE_ORIENTATION_SEQUENCE, |x| {
        floats(x, tags::IMAGE_ORIENTATION_PATIENT)
            .filter(|v| v.len() == 6 && v.iter().all(|p| p.is_finite()))
    })
    .unwrap_or(vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    let d = &orientation;
    let normal = [
        d[1] * d[5] - d[2] * d[4],
        d[2] * d[3] - d[0] * d[5],
        d[0] * d[4] - d[1] * d[3],
    ];
    let along = |p: &[f64]| (0..3).map(|a| p[a] * normal[a]).sum::<f64>();
    let position_of = |frame: Option<&InMemDicomObject>| {
        grouped(o, frame, tags::PLANE_POSITION_SEQUENCE, |x| {
            floats(x, tags::IMAGE_POSITION_PATIENT)
                .filter(|v| v.len() == 3 && v.iter().all(|p| p.is_finite()))
        })
        .map(|p| along(&p))
    };
    let positions: Vec<f64> = if per_frame.is_empty() {
        // One position; a legacy multi-frame file's frames are a slice
        // spacing apart.
        let p0 = position_of(None).unwrap_or(0.0);
        let dz = float(o, tags::SPACING_BETWEEN_SLICES)
            .or_else(|| float(o, tags::SLICE_THICKNESS))
            .filter(|v| *v > 0.0)
            .unwrap_or(1.0);
        (0..frames).map(|k| p0 + f64::from(k) * dz).collect()
    } else {
        per_frame
            .iter()
            .enumerate()
            .map(|(k, f)| {
                position_of(Some(f)).ok_or_else(|| {
                    bad(
                        path,
                        format!("frame {k} has no Plane Position (Image Position Patient)"),
                    )
                })
            })
            .collect::<Result<_>>()?
    };
    let ps = grouped(o, first, tags::PIXEL_MEASURES_SEQUENCE, |x| {
        floats(x, tags::PIXEL_SPACING)
            .filter(|v| v.len() == 2 && v.iter().all(|s| s.is_finite() && *s > 0.0))
    })
    .unwrap_or(vec![1.0, 1.0]);
    let rescale = |f: Option<&InMemDicomObject>| {
        (
            grouped(o, f, tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE, |x| {
                float(x, tags::RESCALE_SLOPE)
            })
            .unwrap_or(1.0),
            grouped(o, f, tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE, |x| {
                float(x, tags::RESCALE_INTERCEPT)
            })
            .unwrap_or(0.0),
        )
    };
    let r0 = rescale(first);
    if let Some(k) = per_frame.iter().position(|f| rescale(Some(f)) != r0) {
        return Err(bad(
            path,
            format!(
                "frame {k}'s rescale differs from frame 0's {r0:?}: one rescale per volume is read"
            ),
        ));
    }
    Ok(Header {
        rows,
        cols,
        bits,
        stored_bits,
        signed,
        positions,
        // Pixel Spacing is (between rows, between columns): y then x.
        spacing: [ps[1], ps[0]],
        rescale: r0,
        encapsulated: encapsulated(&ts),
        rle: ts == "1.2.840.10008.1.2.5",
    })
}
