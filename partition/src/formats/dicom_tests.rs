//! DICOM series written here from known values (with dicom-rs), read back:
//! order by slice position (not file name), spacing, rescale, signed data,
//! and clear errors for compressed syntaxes and mixed slices.

use super::*;
use crate::VoxelData;
use dicom_core::{DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::{meta::FileMetaTableBuilder, InMemDicomObject};
use std::path::PathBuf;

/// Writes slice `z` (positions descending with z) of a 4x3 series.
fn write_slice(dir: &Path, name: &str, z: u16, rescale: (&str, &str), signed: bool, ts: &str) {
    let pixels: Vec<u16> = (0..12).map(|i| i * 3 + z * 100).collect();
    let data = if signed {
        PrimitiveValue::I16(pixels.iter().map(|&v| v as i16 - 600).collect())
    } else {
        PrimitiveValue::U16(pixels.into())
    };
    let obj = InMemDicomObject::from_element_iter([
        DataElement::new(tags::SOP_CLASS_UID, VR::UI, uids::CT_IMAGE_STORAGE),
        DataElement::new(tags::SOP_INSTANCE_UID, VR::UI, format!("2.25.{}", 100 + z)),
        DataElement::new(tags::MODALITY, VR::CS, "CT"),
        DataElement::new(tags::ROWS, VR::US, PrimitiveValue::from(3u16)),
        DataElement::new(tags::COLUMNS, VR::US, PrimitiveValue::from(4u16)),
        DataElement::new(tags::BITS_ALLOCATED, VR::US, PrimitiveValue::from(16u16)),
        DataElement::new(
            tags::PIXEL_REPRESENTATION,
            VR::US,
            PrimitiveValue::from(u16::from(signed)),
        ),
        DataElement::new(tags::SAMPLES_PER_PIXEL, VR::US, PrimitiveValue::from(1u16)),
        DataElement::new(
            tags::IMAGE_POSITION_PATIENT,
            VR::DS,
            format!("-10\\-20\\{}", 40.0 - 2.5 * f64::from(z)),
        ),
        DataElement::new(tags::IMAGE_ORIENTATION_PATIENT, VR::DS, "1\\0\\0\\0\\1\\0"),
        DataElement::new(tags::PIXEL_SPACING, VR::DS, "0.7\\0.5"),
        DataElement::new(tags::RESCALE_SLOPE, VR::DS, rescale.0),
        DataElement::new(tags::RESCALE_INTERCEPT, VR::DS, rescale.1),
        DataElement::new(tags::PIXEL_DATA, VR::OW, data),
    ]);
    obj.with_meta(
        FileMetaTableBuilder::new()
            .media_storage_sop_class_uid(uids::CT_IMAGE_STORAGE)
            .media_storage_sop_instance_uid(format!("2.25.{}", 100 + z))
            .transfer_syntax(ts),
    )
    .expect("meta")
    .write_to_file(dir.join(name))
    .expect("write");
}

#[test]
fn a_series_is_ordered_by_position_and_rescaled() {
    let dir = tempfile::tempdir().expect("dir");
    // File names in the opposite order of the positions.
    for z in 0..3u16 {
        let name = format!("IM{:04}.dcm", 10 - z);
        write_slice(
            dir.path(),
            &name,
            z,
            ("2", "-1024"),
            false,
            uids::EXPLICIT_VR_LITTLE_ENDIAN,
        );
    }
    // A file that is not DICOM is ignored.
    std::fs::write(dir.path().join("README.txt"), "not dicom").expect("write");
    let mut s = open_source_with(dir.path(), None, [1.0; 3]).expect("series");
    assert_eq!(s.dims(), [4, 3, 3]);
    assert_eq!(s.voxel_type(), crate::VoxelType::F32);
    assert_eq!(s.spacing(), [0.5, 0.7, 2.5]);
    // Ascending position: the slice written last (z = 2, lowest) first.
    for (k, z) in [2u16, 1, 0].iter().enumerate() {
        let want: Vec<f32> = (0..12)
            .map(|i| f32::from(i * 3 + z * 100) * 2.0 - 1024.0)
            .collect();
        assert_eq!(
            s.read_slice(k as u32).expect("slice"),
            crate::VoxelData::F32(want)
        );
    }
    // Signed data with an identity rescale stays i16.
    let signed = tempfile::tempdir().expect("dir");
    for z in 0..2u16 {
        write_slice(
            signed.path(),
            &format!("s{z}.dcm"),
            z,
            ("1", "0"),
            true,
            uids::IMPLICIT_VR_LITTLE_ENDIAN,
        );
    }
    let mut s = open_source_with(signed.path(), None, [1.0; 3]).expect("series");
    assert_eq!(s.voxel_type(), crate::VoxelType::I16);
    let want: Vec<i16> = (0..12).map(|i| (i * 3 + 100) as i16 - 600).collect();
    assert_eq!(s.read_slice(0).expect("slice"), crate::VoxelData::I16(want));
}

#[test]
fn compressed_syntaxes_and_mixed_slices_are_clear_errors() {
    let dir = tempfile::tempdir().expect("dir");
    write_slice(
        dir.path(),
        "a.dcm",
        0,
        ("1", "0"),
        false,
        uids::EXPLICIT_VR_LITTLE_ENDIAN,
    );
    write_slice(
        dir.path(),
        "b.dcm",
        1,
        ("1", "0"),
        false,
        uids::EXPLICIT_VR_LITTLE_ENDIAN,
    );
    // Mark b with a syntax no reader knows (the JPEG family's root, of the
    // same length): patch its transfer syntax UID in place.
    let p = dir.path().join("b.dcm");
    let mut bytes = std::fs::read(&p).expect("read");
    let old = b"1.2.840.10008.1.2.1\0";
    let at = bytes
        .windows(old.len())
        .position(|w| w == old)
        .expect("ts uid");
    bytes[at..at + old.len()].copy_from_slice(b"1.2.840.10008.1.2.4\0");
    std::fs::write(&p, bytes).expect("write");
    let e = open_source_with(dir.path(), None, [1.0; 3])
        .expect_err("unknown syntax")
        .to_string();
    assert!(
        e.contains("b.dcm") && e.contains("1.2.840.10008.1.2.4 (an unknown transfer syntax)"),
        "{e}"
    );
    // A slice with another rescale.
    let mixed = tempfile::tempdir().expect("dir");
    write_slice(
        mixed.path(),
        "a.dcm",
        0,
        ("1", "0"),
        false,
        uids::EXPLICIT_VR_LITTLE_ENDIAN,
    );
    write_slice(
        mixed.path(),
        "b.dcm",
        1,
        ("2", "0"),
        false,
        uids::EXPLICIT_VR_LITTLE_ENDIAN,
    );
    let e = open_source_with(mixed.path(), None, [1.0; 3])
        .expect_err("mixed")
        .to_string();
    assert!(e.contains("differs"), "{e}");
}

/// Element bytes in explicit VR little endian: tag, VR, length, value.
fn explicit_le(group: u16, element: u16, vr: &[u8; 2], value: &[u8]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(group.to_le_bytes());
    b.extend(element.to_le_bytes());
    b.extend(vr);
    b.extend((value.len() as u16).to_le_bytes());
    b.extend(value);
    b
}

/// A typical CT file's shape: an undefined-length sequence (one item of
/// undefined length holding one element, then the delimiters) before the
/// Pixel Data, inserted into the file at `path` (returned, not written).
fn insert_sequence(path: &Path) -> Vec<u8> {
    let bytes = std::fs::read(path).expect("read");
    let pixel_tag = [0xE0, 0x7F, 0x10, 0x00];
    let at = bytes
        .windows(4)
        .rposition(|w| w == pixel_tag)
        .expect("pixel data");
    let mut seq = Vec::new();
    // (0008,1140) Referenced Image Sequence, SQ, undefined length.
    seq.extend([0x08, 0x00, 0x40, 0x11]);
    seq.extend(b"SQ\0\0");
    seq.extend(u32::MAX.to_le_bytes());
    // An item of undefined length.
    seq.extend([0xFE, 0xFF, 0x00, 0xE0]);
    seq.extend(u32::MAX.to_le_bytes());
    seq.extend(explicit_le(
        0x0008,
        0x1150,
        b"UI",
        b"1.2.840.10008.5.1.4.1.1.2\0",
    ));
    // Item delimiter, sequence delimiter.
    seq.extend([0xFE, 0xFF, 0x0D, 0xE0, 0, 0, 0, 0]);
    seq.extend([0xFE, 0xFF, 0xDD, 0xE0, 0, 0, 0, 0]);
    let mut out = bytes[..at].to_vec();
    out.extend(seq);
    out.extend(&bytes[at..]);
    out
}

/// The pre-check walks into undefined-length sequences (it stopped at the
/// first, which typical CT files have before Pixel Data), so a Pixel Data
/// length past the end after one is caught; Rows × Columns must fit the
/// Pixel Data; an explicit big-endian file is refused by its syntax, not
/// called damaged (issue #28).
#[test]
fn lengths_after_a_sequence_rows_and_big_endian_are_checked() {
    let dir = tempfile::tempdir().expect("dir");
    let ts = uids::EXPLICIT_VR_LITTLE_ENDIAN;
    write_slice(dir.path(), "a.dcm", 0, ("1", "0"), false, ts);
    let p = dir.path().join("a.dcm");
    // A valid file with the sequence still reads.
    std::fs::write(&p, insert_sequence(&p)).expect("write");
    let mut s = open_source_with(dir.path(), None, [1.0; 3]).expect("a sequence before pixels");
    assert!(s.read_slice(0).is_ok());
    // Its Pixel Data claiming 2^31 bytes.
    let mut bytes = std::fs::read(&p).expect("read");
    let at = bytes
        .windows(6)
        .rposition(|w| w == [0xE0, 0x7F, 0x10, 0x00, b'O', b'W'])
        .expect("pixel data");
    bytes[at + 8..at + 12].copy_from_slice(&(1u32 << 31).to_le_bytes());
    std::fs::write(&p, &bytes).expect("write");
    let e = open_source_with(dir.path(), None, [1.0; 3])
        .expect_err("lying length")
        .to_string();
    assert!(
        e.contains("a.dcm") && e.contains("past the end of the file"),
        "{e}"
    );

    // Rows patched from 3 to 3000: 4 x 3000 pixels do not fit 24 bytes.
    let rows = tempfile::tempdir().expect("dir");
    write_slice(rows.path(), "r.dcm", 0, ("1", "0"), false, ts);
    let p = rows.path().join("r.dcm");
    let mut bytes = std::fs::read(&p).expect("read");
    let tag = [0x28, 0x00, 0x10, 0x00, b'U', b'S', 2, 0];
    let at = bytes.windows(8).position(|w| w == tag).expect("rows");
    bytes[at + 8..at + 10].copy_from_slice(&3000u16.to_le_bytes());
    std::fs::write(&p, &bytes).expect("write");
    let e = open_source_with(rows.path(), None, [1.0; 3])
        .expect_err("rows")
        .to_string();
    assert!(e.contains("r.dcm") && e.contains("need 24000 bytes"), "{e}");

    let big = tempfile::tempdir().expect("dir");
    // Explicit VR big endian (retired, still met in old archives) reads
    // as the little-endian file of the same values does.
    write_slice(
        big.path(),
        "b.dcm",
        0,
        ("1", "0"),
        false,
        "1.2.840.10008.1.2.2",
    );
    let mut s = open_source_with(big.path(), None, [1.0; 3]).expect("big endian");
    let want: Vec<u16> = (0..12).map(|i| i * 3).collect();
    assert_eq!(s.read_slice(0).expect("slice"), VoxelData::U16(want));
}

/// The cases of `tests/data/dicom/` (written by its `make.py` with other
/// encoders than the decoders read here: libjpeg-turbo, OpenJPEG, CharLS,
/// pydicom) and their expected values: the generated pixels for lossless
/// syntaxes, another implementation's decode for lossy ones.
fn data_cases() -> Vec<(String, PathBuf, serde_json::Value)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/dicom");
    let mut out = Vec::new();
    for e in std::fs::read_dir(&root).expect("tests/data/dicom") {
        let d = e.expect("entry").path();
        if !d.is_dir() {
            continue;
        }
        let meta = std::fs::read_to_string(d.join("meta.json")).expect("meta.json");
        let meta: serde_json::Value = serde_json::from_str(&meta).expect("meta");
        let name = d.file_name().expect("name").to_string_lossy().into_owned();
        out.push((name, d, meta));
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// Every transfer syntax read decodes its case to the known values —
/// lossless ones bit for bit, lossy ones within the case's tolerance (2)
/// of the other decoder — with enhanced multi-frame files (one file, a
/// volume; uncompressed and RLE) ordered by their per-frame positions and
/// spaced by their shared pixel measures; JPEG-LS is refused naming its
/// syntax (issue #28 item 5).
#[test]
fn compressed_and_multi_frame_files_decode_to_known_values() {
    let cases = data_cases();
    assert!(cases.len() >= 12, "{} cases", cases.len());
    let mut read = Vec::new();
    for (name, dir, meta) in cases {
        let ts = meta["transfer_syntax"].as_str().expect("ts").to_string();
        let opened = open_source_with(&dir, None, [1.0; 3]);
        if ts == "1.2.840.10008.1.2.4.80" {
            let e = opened.expect_err("JPEG-LS").to_string();
            assert!(
                e.contains(&ts) && e.contains("JPEG-LS Lossless") && e.contains(".dcm"),
                "{e}"
            );
            continue;
        }
        let mut s = opened.unwrap_or_else(|e| panic!("{name}: {e}"));
        let dims: Vec<u32> = meta["dims"]
            .as_array()
            .expect("dims")
            .iter()
            .map(|v| v.as_u64().expect("dim") as u32)
            .collect();
        assert_eq!(s.dims().to_vec(), dims, "{name}");
        if let Some(sp) = meta.get("spacing").and_then(|v| v.as_array()) {
            let want: Vec<f32> = sp.iter().map(|v| v.as_f64().expect("s") as f32).collect();
            let got = s.spacing();
            for a in 0..3 {
                assert!((got[a] - want[a]).abs() < 1e-5, "{name}: spacing {got:?}");
            }
        }
        let bytes = std::fs::read(dir.join("expected.raw")).expect("expected.raw");
        let signed = meta["signed"].as_bool().expect("signed");
        let want: Vec<f64> = match meta["bits"].as_u64().expect("bits") {
            8 => bytes.iter().map(|&b| f64::from(b)).collect(),
            _ => bytes
                .chunks_exact(2)
                .map(|c| {
                    let v = u16::from_le_bytes([c[0], c[1]]);
                    if signed {
                        f64::from(v as i16)
                    } else {
                        f64::from(v)
                    }
                })
                .collect(),
        };
        let tolerance = meta["tolerance"].as_f64().expect("tolerance");
        let per = (dims[0] * dims[1]) as usize;
        let mut worst = 0.0f64;
        for z in 0..dims[2] {
            let slice = s.read_slice(z).unwrap_or_else(|e| panic!("{name}: {e}"));
            for i in 0..per {
                let got = f64::from(slice.scalar(i).expect("scalar"));
                let d = (got - want[z as usize * per + i]).abs();
                worst = worst.max(d);
            }
        }
        assert!(
            worst <= tolerance,
            "{name}: differs by {worst} (tolerance {tolerance})"
        );
        if tolerance == 0.0 {
            assert_eq!(worst, 0.0, "{name}: lossless, bit for bit");
        }
        read.push(format!("{name} ({ts}): max diff {worst}"));
    }
    println!("{}", read.join("\n"));
    assert_eq!(read.len(), 11, "{read:?}");
}

/// The first error reading the fuzzer's case `case` (a series under
/// `tests/data/fuzz/`) gives, and whether the series opened (the error
/// then came from a slice).
fn fuzz_case_error(case: &str) -> (bool, String) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/fuzz")
        .join(case);
    match open_source_with(&dir, None, [1.0; 3]) {
        Err(e) => (false, e.to_string()),
        Ok(mut s) => {
            let e = (0..s.dims()[2])
                .find_map(|z| s.read_slice(z).err())
                .unwrap_or_else(|| panic!("{case}: read without an error"));
            (true, e.to_string())
        }
    }
}

/// Found by the coverage-guided fuzzer (`fuzz/fuzz_targets/dicom.rs`):
/// a deflated data set whose element claims 183 MB made dicom-rs allocate
/// it; the inflated data set is now walked and its lengths checked first.
#[test]
fn a_deflated_data_set_s_lengths_are_checked_as_it_inflates() {
    let (opened, e) = fuzz_case_error("dicom-deflated-length");
    assert!(!opened, "a lying length is refused at open");
    assert!(
        e.contains("s0.dcm") && e.contains("deflated data set: element"),
        "{e}"
    );
}

/// Found by the coverage-guided fuzzer: an RLE fragment whose segment
/// decodes to fewer bytes than pixels panicked inside dicom-rs's decoder;
/// fragments are checked before decoding.
#[test]
fn an_rle_segment_shorter_than_its_frame_is_a_clear_error() {
    let (opened, e) = fuzz_case_error("dicom-rle-short-segment");
    assert!(opened, "the headers are valid");
    assert!(e.contains(".dcm") && e.contains("RLE"), "{e}");
}

/// Found by the coverage-guided fuzzer: an element inside a sequence of
/// defined length claimed 1.3 GB, which dicom-rs allocated (the pre-check
/// stepped over the sequence whole); sequences and items are walked into.
#[test]
fn lengths_inside_a_sequence_of_defined_length_are_checked() {
    let (opened, e) = fuzz_case_error("dicom-nested-length");
    assert!(!opened, "a lying length is refused at open");
    assert!(e.contains("volume.dcm") && e.contains("offset"), "{e}");
}

/// Found by the coverage-guided fuzzer: Columns as an SL of 2 bytes left
/// dicom-rs's reader 2 bytes out of step (it reads whole values), and an
/// element after it then claimed 774 MB; lengths of binary VRs must be
/// whole values.
#[test]
fn a_length_that_is_not_whole_values_is_a_damaged_file() {
    let (opened, e) = fuzz_case_error("dicom-partial-value");
    assert!(!opened, "a partial value is refused at open");
    assert!(
        e.contains("s0.dcm")
            && e.contains("(0028,0011)")
            && e.contains("SL of 2 bytes")
            && e.contains("whole number"),
        "{e}"
    );
}

/// Found by the coverage-guided fuzzer: a JPEG stream declaring a larger
/// image than Rows × Columns made jpeg-decoder allocate 115 MB; streams
/// must declare the header's image.
#[test]
fn a_compressed_stream_must_declare_the_header_s_image() {
    let (_, err) = fuzz_case_error("dicom-jpeg-size");
    assert!(
        err.contains(".dcm") && err.contains("the compressed stream holds"),
        "{err}"
    );
}

/// Found by the coverage-guided fuzzer: a File Meta Information Group
/// Length that disagrees with the meta group's elements made dicom-rs
/// start the (deflated) data set elsewhere than the pre-check did, and
/// read a 128 MB claim there; the two must agree.
#[test]
fn the_meta_group_length_must_match_its_elements() {
    let (opened, e) = fuzz_case_error("dicom-meta-length");
    assert!(!opened, "a lying group length is refused at open");
    assert!(e.contains("s0.dcm") && e.contains("Group Length"), "{e}");
}
