//! The length pre-check of a DICOM Part 10 file: every element walked
//! (the meta group in explicit VR little endian, the data set as its
//! transfer syntax says, into sequences, items and encapsulated
//! fragments of undefined length, and into sequences and items of a
//! defined one, whose elements dicom-rs reads one by one) and every
//! defined length checked
//! against the file's size, before dicom-rs allocates what a length
//! claims. A deflated data set is walked as it inflates, against its
//! inflated size (learnt by inflating it once first), never held whole.

use crate::{Error, Result};
use std::path::Path;

/// Explicit VRs with a 2-byte length, and with a 4-byte one.
const SHORT: [&[u8; 2]; 21] = [
    b"AE", b"AS", b"AT", b"CS", b"DA", b"DS", b"DT", b"FL", b"FD", b"IS", b"LO", b"LT", b"PN",
    b"SH", b"SL", b"SS", b"ST", b"TM", b"UI", b"UL", b"US",
];
const LONG: [&[u8; 2]; 13] = [
    b"OB", b"OD", b"OF", b"OL", b"OV", b"OW", b"SQ", b"UC", b"UN", b"UR", b"UT", b"SV", b"UV",
];

/// Bytes of one value of a binary VR (1 for the rest): a length that is
/// not a multiple of it leaves dicom-rs's reader out of step with the
/// file (it reads whole values only), and every length after it wrong.
fn unit(vr: &[u8]) -> u32 {
    match vr {
        b"SS" | b"US" | b"OW" => 2,
        b"SL" | b"UL" | b"FL" | b"AT" | b"OL" | b"OF" => 4,
        b"FD" | b"SV" | b"UV" | b"OD" | b"OV" => 8,
        _ => 1,
    }
}

/// The error of a length that is not a whole number of values.
fn not_whole(path: &Path, (group, element): (u16, u16), vr: &[u8], v: u32, at: u64) -> Error {
    bad(
        path,
        format!(
            "element ({group:04X},{element:04X}) {} of {v} bytes at offset {at} is not a whole number of {}-byte values: a damaged file",
            String::from_utf8_lossy(vr),
            unit(vr)
        ),
    )
}

fn bad(path: &Path, what: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {what}", path.display()))
}

/// How the data set after the meta group is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    ExplicitLittle,
    ImplicitLittle,
    ExplicitBig,
    /// Deflated explicit VR little endian: not walked.
    Deflated,
}

/// Walks every element of a Part 10 file (the meta group in explicit VR
/// little endian; the data set as its transfer syntax says), into
/// sequences and items of undefined length, and checks that every defined
/// length fits in the file, before dicom-rs allocates what a length
/// claims. Returns the Pixel Data's defined length, if it has one, and the
/// transfer syntax UID the meta group names (empty if none).
pub(super) fn check_lengths(path: &Path) -> Result<(Option<u64>, String)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let len = bytes.len();
    let mut at = 132usize;
    let mut encoding = Encoding::ExplicitLittle;
    let mut after_meta = Encoding::ExplicitLittle;
    let mut pixel_data = None;
    let mut syntax = String::new();
    let mut fragments = false;
    let (mut meta_length, mut meta_end) = (None, None);
    while at + 8 <= len {
        let le16 = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]);
        if le16(at) != 0x0002 && le16(at) != 0xFFFE && meta_end.is_none() {
            // The meta group ends here; dicom-rs takes its end from the
            // group length, so the two must agree.
            if let Some(want) = meta_length {
                if at != want {
                    return Err(bad(
                        path,
                        format!("the File Meta Information Group Length says the meta group ends at offset {want}, its elements end at {at}: a damaged file"),
                    ));
                }
            }
            meta_end = Some(at);
            encoding = after_meta;
        }
        if encoding == Encoding::Deflated {
            return Ok((check_deflated(path, &bytes[at..])?, syntax));
        }
        let big = encoding == Encoding::ExplicitBig;
        let u16_at = |i: usize| {
            bytes.get(i..i + 2).map(|b| match big {
                true => u16::from_be_bytes([b[0], b[1]]),
                false => u16::from_le_bytes([b[0], b[1]]),
            })
        };
        let u32_at = |i: usize| {
            bytes.get(i..i + 4).map(|b| match big {
                true => u32::from_be_bytes([b[0], b[1], b[2], b[3]]),
                false => u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            })
        };
        let (group, element) = (u16_at(at).unwrap_or(0), u16_at(at + 2).unwrap_or(0));
        let (value_len, header) = if group == 0xFFFE {
            // Item and delimiters: a tag and a 4-byte length, no VR.
            (u32_at(at + 4), 8)
        } else if encoding == Encoding::ImplicitLittle {
            (u32_at(at + 4), 8)
        } else {
            value_header(&bytes, at, u16_at, u32_at).ok_or_else(|| {
                bad(
                    path,
                    format!("element ({group:04X},{element:04X}) at offset {at} has no valid value representation: a damaged file"),
                )
            })?
        };
        let Some(v) = value_len else { break };
        if group != 0xFFFE && encoding != Encoding::ImplicitLittle && v != u32::MAX {
            let vr = bytes.get(at + 4..at + 6).unwrap_or(&[]);
            if v % unit(vr) != 0 {
                return Err(not_whole(path, (group, element), vr, v, at as u64));
            }
        }
        if (group, element) == (0x7FE0, 0x0010) && v == u32::MAX {
            // Encapsulated Pixel Data: its items are fragments, not
            // elements, until the sequence delimiter.
            fragments = true;
        } else if (group, element) == (0xFFFE, 0xE0DD) {
            fragments = false;
        }
        // Undefined length (items or fragments follow), or a sequence or
        // an item of defined length (dicom-rs reads the elements inside,
        // each may claim a length of its own): walk into it.
        let sequence = group != 0xFFFE
            && encoding != Encoding::ImplicitLittle
            && bytes.get(at + 4..at + 6) == Some(b"SQ".as_slice());
        let item = (group, element) == (0xFFFE, 0xE000) && !fragments;
        if v == u32::MAX || sequence || item {
            if at + header + v as usize > len && v != u32::MAX {
                return Err(bad(
                    path,
                    format!(
                        "element ({group:04X},{element:04X}) claims {v} bytes at offset {at}, past the end of the file ({len} bytes)"
                    ),
                ));
            }
            at += header;
            continue;
        }
        if (group, element) == (0x0002, 0x0000) && meta_end.is_none() {
            meta_length = u32_at(at + header).map(|g| at + header + 4 + g as usize);
        }
        if group == 0x0002 && element == 0x0010 {
            let uid = bytes
                .get(at + header..at + header + v as usize)
                .unwrap_or(&[]);
            let uid = uid.strip_suffix(b"\0").unwrap_or(uid);
            syntax = String::from_utf8_lossy(uid).trim().to_string();
            after_meta = match uid {
                b"1.2.840.10008.1.2" => Encoding::ImplicitLittle,
                b"1.2.840.10008.1.2.2" => Encoding::ExplicitBig,
                b"1.2.840.10008.1.2.1.99" => Encoding::Deflated,
                _ => Encoding::ExplicitLittle,
            };
        }
        let end = at.saturating_add(header).saturating_add(v as usize);
        if end > len {
            return Err(bad(
                path,
                format!(
                    "element ({group:04X},{element:04X}) claims {v} bytes at offset {at}, past the end of the file ({len} bytes)"
                ),
            ));
        }
        if (group, element) == (0x7FE0, 0x0010) {
            pixel_data = Some(u64::from(v));
        }
        at = end;
    }
    Ok((pixel_data, syntax))
}

/// An explicit-VR element's value length and header size, `None` for a
/// VR that is not one.
fn value_header(
    bytes: &[u8],
    at: usize,
    u16_at: impl Fn(usize) -> Option<u16>,
    u32_at: impl Fn(usize) -> Option<u32>,
) -> Option<(Option<u32>, usize)> {
    let vr = bytes.get(at + 4..at + 6)?;
    if LONG.iter().any(|l| l.as_slice() == vr) {
        Some((u32_at(at + 8), 12))
    } else if SHORT.iter().any(|l| l.as_slice() == vr) {
        Some((u16_at(at + 6).map(u32::from), 8))
    } else {
        None
    }
}

/// Checks a deflated data set (`deflated`: the bytes after the meta
/// group) as [`check_lengths`] checks the rest: inflated as a stream once
/// to learn its size, then again to walk it (explicit VR little endian),
/// skipping values, so neither a claimed length nor the data set is held
/// in memory. Returns the Pixel Data's defined length, if it has one.
fn check_deflated(path: &Path, deflated: &[u8]) -> Result<Option<u64>> {
    use std::io::Read;
    let broken = |e: std::io::Error| bad(path, format!("deflated data set: {e}"));
    let total = std::io::copy(
        &mut flate2::read::DeflateDecoder::new(deflated),
        &mut std::io::sink(),
    )
    .map_err(broken)?;
    let mut r = std::io::BufReader::new(flate2::read::DeflateDecoder::new(deflated));
    let (mut at, mut pixel_data, mut fragments) = (0u64, None, false);
    let mut head = [0u8; 12];
    while at + 8 <= total {
        r.read_exact(&mut head[..8]).map_err(broken)?;
        let le16 = |h: &[u8; 12], i: usize| u16::from_le_bytes([h[i], h[i + 1]]);
        let le32 =
            |h: &[u8; 12], i: usize| u32::from_le_bytes([h[i], h[i + 1], h[i + 2], h[i + 3]]);
        let (group, element) = (le16(&head, 0), le16(&head, 2));
        let vr = [head[4], head[5]];
        let (v, header) = if group == 0xFFFE {
            (le32(&head, 4), 8)
        } else if LONG.iter().any(|l| **l == vr) {
            r.read_exact(&mut head[8..12]).map_err(broken)?;
            (le32(&head, 8), 12)
        } else if SHORT.iter().any(|l| **l == vr) {
            (u32::from(le16(&head, 6)), 8)
        } else {
            return Err(bad(
                path,
                format!("deflated data set: element ({group:04X},{element:04X}) at inflated offset {at} has no valid value representation: a damaged file"),
            ));
        };
        if group != 0xFFFE && v != u32::MAX && v % unit(&vr) != 0 {
            return Err(not_whole(path, (group, element), &vr, v, at));
        }
        at += header;
        if (group, element) == (0x7FE0, 0x0010) && v == u32::MAX {
            fragments = true;
        } else if (group, element) == (0xFFFE, 0xE0DD) {
            fragments = false;
        }
        let item = (group, element) == (0xFFFE, 0xE000) && !fragments;
        let walk_in = v == u32::MAX || item || (group != 0xFFFE && vr == *b"SQ");
        if walk_in && v != u32::MAX && at + u64::from(v) > total {
            return Err(bad(
                path,
                format!("deflated data set: element ({group:04X},{element:04X}) claims {v} bytes at inflated offset {}, past its end ({total} bytes)", at - header),
            ));
        }
        if walk_in {
            continue;
        }
        if at + u64::from(v) > total {
            return Err(bad(
                path,
                format!("deflated data set: element ({group:04X},{element:04X}) claims {v} bytes at inflated offset {}, past its end ({total} bytes)", at - header),
            ));
        }
        if (group, element) == (0x7FE0, 0x0010) {
            pixel_data = Some(u64::from(v));
        }
        std::io::copy(&mut (&mut r).take(u64::from(v)), &mut std::io::sink()).map_err(broken)?;
        at += u64::from(v);
    }
    Ok(pixel_data)
}
