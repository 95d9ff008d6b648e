//! The length pre-check of a DICOM Part 10 file: every element is walked
//! as dicom-rs will parse it, and every length it claims is checked
//! against what holds it (the file, or the sequence or item it lies in),
//! before dicom-rs allocates what a length claims. The meta group is
//! explicit VR little endian and must end where its group length says;
//! the data set is read as its transfer syntax says (implicit VR takes
//! each element's VR from the standard dictionary, as dicom-rs does).
//! Sequences and items, of defined or undefined length, are walked into,
//! to a depth of [`MAX_DEPTH`] (dicom-rs builds them by recursion);
//! encapsulated Pixel Data's fragments are counted and stepped over; a
//! binary value must be whole values. A deflated data set is walked as it
//! inflates, against its inflated size (learnt by inflating it once
//! first, at most [`MAX_INFLATION`] times the file), never held whole.

use crate::{Error, Result};
use std::path::Path;

/// Deepest nesting of sequences and items read.
pub(super) const MAX_DEPTH: usize = 32;
/// Most a deflated data set may inflate, as a multiple of the file.
pub(super) const MAX_INFLATION: u64 = 64;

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

fn bad(path: &Path, what: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {what}", path.display()))
}

/// The VR dicom-rs gives an element in implicit VR: the dictionary's.
fn implicit_vr(group: u16, element: u16) -> [u8; 2] {
    use dicom_core::dictionary::{DataDictionary, DataDictionaryEntry, VirtualVr};
    let entry =
        dicom_dictionary_std::StandardDataDictionary.by_tag(dicom_core::Tag(group, element));
    match entry.map(|e| e.vr()) {
        Some(VirtualVr::Exact(vr)) => vr.to_bytes(),
        Some(VirtualVr::Xs) => *b"US",
        Some(_) => *b"OW",
        None => *b"UN",
    }
}

/// How the data set after the meta group is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    ExplicitLittle,
    ImplicitLittle,
    ExplicitBig,
    /// Deflated explicit VR little endian: walked as it inflates.
    Deflated,
}

/// What the walk is inside.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Open {
    Sequence,
    Item,
    /// Encapsulated Pixel Data's items (fragments, not elements).
    Fragments,
}

/// What a step of the walk does with the element's value.
enum Step {
    /// Walk into it (its header only is passed).
    Enter,
    /// Step over its `u32` bytes.
    Skip(u32),
}

/// The walk's state: open containers (and where those of defined length
/// end), the Pixel Data's length and fragments.
struct Walk<'a> {
    path: &'a Path,
    /// Where the offsets are, and what holds the walk (the file, or the
    /// inflated data set).
    place: &'static str,
    whole: &'static str,
    open: Vec<(Open, Option<u64>)>,
    pixel_data: Option<u64>,
    fragments: u64,
}

impl Walk<'_> {
    /// Closes the containers of defined length that end at `at`; an
    /// element that ran past one's end is an error.
    fn close(&mut self, at: u64) -> Result<()> {
        while let Some(&(kind, Some(end))) = self.open.last() {
            if at < end {
                break;
            }
            if at > end {
                return Err(bad(
                    self.path,
                    format!(
                        "an element runs past the end of its {kind:?} at {} {end}: a damaged file",
                        self.place
                    ),
                ));
            }
            self.open.pop();
        }
        Ok(())
    }

    /// One element at `at` (its tag, VR, length `v` and header size),
    /// `total` the bytes that hold the walk.
    fn step(
        &mut self,
        at: u64,
        (group, element): (u16, u16),
        vr: [u8; 2],
        v: u32,
        header: u64,
        total: u64,
    ) -> Result<Step> {
        let what = format!("element ({group:04X},{element:04X}) at {} {at}", self.place);
        let top = self.open.last().map(|o| o.0);
        let undefined = v == u32::MAX;
        let end = at + header + if undefined { 0 } else { u64::from(v) };
        // A defined length must fit in the bytes and in what holds it.
        let limit = self
            .open
            .iter()
            .filter_map(|o| o.1)
            .min()
            .unwrap_or(total)
            .min(total);
        if !undefined && end > limit {
            return Err(bad(
                self.path,
                format!(
                    "{what} claims {v} bytes, past the end of {} ({limit} bytes): a damaged file",
                    if limit == total {
                        self.whole
                    } else {
                        "the sequence or item holding it"
                    }
                ),
            ));
        }
        if group == 0xFFFE {
            return match (element, top) {
                // A fragment: its bytes are data.
                (0xE000, Some(Open::Fragments)) if !undefined => {
                    self.fragments += 1;
                    Ok(Step::Skip(v))
                }
                (0xE000, Some(Open::Sequence)) => {
                    self.enter(Open::Item, (!undefined).then_some(end))
                }
                // Delimiters: their lengths are ignored, as dicom-rs does.
                (0xE00D, Some(Open::Item)) | (0xE0DD, Some(Open::Sequence | Open::Fragments))
                    if self.open.last().is_some_and(|o| o.1.is_none()) =>
                {
                    self.open.pop();
                    Ok(Step::Enter)
                }
                _ => Err(bad(
                    self.path,
                    format!("{what}: an item or delimiter out of place: a damaged file"),
                )),
            };
        }
        if top == Some(Open::Fragments) {
            return Err(bad(
                self.path,
                format!("{what}: an element among Pixel Data fragments: a damaged file"),
            ));
        }
        if !undefined && u64::from(v) % u64::from(unit(&vr)) != 0 {
            return Err(bad(
                self.path,
                format!(
                    "{what}: {} of {v} bytes is not a whole number of {}-byte values: a damaged file",
                    String::from_utf8_lossy(&vr),
                    unit(&vr)
                ),
            ));
        }
        let pixels = (group, element) == (0x7FE0, 0x0010);
        if vr == *b"SQ" || (undefined && vr == *b"UN") {
            return self.enter(Open::Sequence, (!undefined).then_some(end));
        }
        if undefined {
            if pixels {
                return self.enter(Open::Fragments, None);
            }
            return Err(bad(
                self.path,
                format!(
                    "{what}: an undefined length on a {} value: a damaged file",
                    String::from_utf8_lossy(&vr)
                ),
            ));
        }
        if pixels {
            self.pixel_data = Some(u64::from(v));
        }
        Ok(Step::Skip(v))
    }

    fn enter(&mut self, kind: Open, end: Option<u64>) -> Result<Step> {
        if self.open.len() >= MAX_DEPTH {
            return Err(bad(
                self.path,
                format!("sequences and items nested more than {MAX_DEPTH} deep"),
            ));
        }
        self.open.push((kind, end));
        Ok(Step::Enter)
    }
}

/// Walks every element of a Part 10 file (see the module note). Returns
/// the Pixel Data's defined length (if it has one), the number of its
/// fragments (encapsulated), and the transfer syntax UID the meta group
/// names (empty if none).
pub(super) fn check_lengths(path: &Path) -> Result<(Option<u64>, u64, String)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let len = bytes.len();
    let mut at = 132usize;
    let mut encoding = Encoding::ExplicitLittle;
    let mut after_meta = Encoding::ExplicitLittle;
    let mut syntax = String::new();
    let (mut meta_length, mut meta_end) = (None, None);
    let mut walk = Walk {
        path,
        place: "offset",
        whole: "the file",
        open: Vec::new(),
        pixel_data: None,
        fragments: 0,
    };
    while at + 8 <= len {
        walk.close(at as u64)?;
        let le16 = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]);
        if meta_end.is_none() && le16(at) != 0x0002 {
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
            let (pixels, fragments) = check_deflated(path, &bytes[at..])?;
            return Ok((pixels, fragments, syntax));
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
        let explicit_vr = [bytes[at + 4], bytes[at + 5]];
        let (vr, value_len, header) = if group == 0xFFFE {
            // Item and delimiters: a tag and a 4-byte length, no VR.
            ([0, 0], u32_at(at + 4), 8)
        } else if encoding == Encoding::ImplicitLittle && meta_end.is_some() {
            (implicit_vr(group, element), u32_at(at + 4), 8)
        } else if LONG.iter().any(|l| **l == explicit_vr) {
            (explicit_vr, u32_at(at + 8), 12)
        } else if SHORT.iter().any(|l| **l == explicit_vr) {
            (explicit_vr, u16_at(at + 6).map(u32::from), 8)
        } else {
            return Err(bad(
                path,
                format!("element ({group:04X},{element:04X}) at offset {at} has no valid value representation: a damaged file"),
            ));
        };
        let Some(v) = value_len else { break };
        if (group, element) == (0x0002, 0x0000) && meta_end.is_none() {
            meta_length = u32_at(at + header).map(|g| at + header + 4 + g as usize);
        }
        match walk.step(
            at as u64,
            (group, element),
            vr,
            v,
            header as u64,
            len as u64,
        )? {
            Step::Enter => at += header,
            Step::Skip(v) => {
                if group == 0x0002 && element == 0x0010 {
                    let uid = bytes
                        .get(at + header..at + header + v as usize)
                        .unwrap_or(&[]);
                    // dicom-rs trims padding (spaces, NULs) before it
                    // looks the syntax up; so does the walk.
                    syntax = String::from_utf8_lossy(uid)
                        .trim_matches(|c: char| c == '\0' || c.is_whitespace())
                        .to_string();
                    after_meta = match syntax.as_str() {
                        "1.2.840.10008.1.2" => Encoding::ImplicitLittle,
                        "1.2.840.10008.1.2.2" => Encoding::ExplicitBig,
                        "1.2.840.10008.1.2.1.99" => Encoding::Deflated,
                        _ => Encoding::ExplicitLittle,
                    };
                }
                at += header + v as usize;
            }
        }
    }
    Ok((walk.pixel_data, walk.fragments, syntax))
}

/// Checks a deflated data set (`deflated`: the bytes after the meta
/// group) as [`check_lengths`] checks the rest: inflated as a stream once
/// to learn its size (at most [`MAX_INFLATION`] times the compressed
/// bytes), then again to walk it (explicit VR little endian), skipping
/// values, so neither a claimed length nor the data set is held in
/// memory. Returns the Pixel Data's defined length and fragments.
fn check_deflated(path: &Path, deflated: &[u8]) -> Result<(Option<u64>, u64)> {
    use std::io::Read;
    let broken = |e: std::io::Error| bad(path, format!("deflated data set: {e}"));
    let cap = (deflated.len() as u64)
        .saturating_mul(MAX_INFLATION)
        .max(1 << 20);
    let total = std::io::copy(
        &mut flate2::read::DeflateDecoder::new(deflated).take(cap + 1),
        &mut std::io::sink(),
    )
    .map_err(broken)?;
    if total > cap {
        return Err(bad(
            path,
            format!("deflated data set: it inflates past {MAX_INFLATION} times its {} bytes (a deflate bomb, or not a data set)", deflated.len()),
        ));
    }
    let mut r = std::io::BufReader::new(flate2::read::DeflateDecoder::new(deflated));
    let mut walk = Walk {
        path,
        place: "inflated offset",
        whole: "the inflated data set",
        open: Vec::new(),
        pixel_data: None,
        fragments: 0,
    };
    let mut at = 0u64;
    let mut head = [0u8; 12];
    while at + 8 <= total {
        walk.close(at)?;
        r.read_exact(&mut head[..8]).map_err(broken)?;
        let le16 = |h: &[u8; 12], i: usize| u16::from_le_bytes([h[i], h[i + 1]]);
        let le32 =
            |h: &[u8; 12], i: usize| u32::from_le_bytes([h[i], h[i + 1], h[i + 2], h[i + 3]]);
        let (group, element) = (le16(&head, 0), le16(&head, 2));
        let vr = [head[4], head[5]];
        let (vr, v, header) = if group == 0xFFFE {
            ([0, 0], le32(&head, 4), 8)
        } else if LONG.iter().any(|l| **l == vr) {
            r.read_exact(&mut head[8..12]).map_err(broken)?;
            (vr, le32(&head, 8), 12)
        } else if SHORT.iter().any(|l| **l == vr) {
            (vr, u32::from(le16(&head, 6)), 8)
        } else {
            return Err(bad(
                path,
                format!("deflated data set: element ({group:04X},{element:04X}) at inflated offset {at} has no valid value representation: a damaged file"),
            ));
        };
        match walk.step(at, (group, element), vr, v, header, total)? {
            Step::Enter => at += header,
            Step::Skip(v) => {
                std::io::copy(&mut (&mut r).take(u64::from(v)), &mut std::io::sink())
                    .map_err(broken)?;
                at += header + u64::from(v);
            }
        }
    }
    Ok((walk.pixel_data, walk.fragments))
}
