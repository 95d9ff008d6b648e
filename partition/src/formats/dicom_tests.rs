//! DICOM series written here from known values (with dicom-rs), read back:
//! order by slice position (not file name), spacing, rescale, signed data,
//! and clear errors for compressed syntaxes and mixed slices.

use super::*;
use dicom_core::{DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::{meta::FileMetaTableBuilder, InMemDicomObject};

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
    // Mark b as JPEG baseline: patch its transfer syntax UID in place.
    let p = dir.path().join("b.dcm");
    let mut bytes = std::fs::read(&p).expect("read");
    let old = b"1.2.840.10008.1.2.1\0";
    let at = bytes
        .windows(old.len())
        .position(|w| w == old)
        .expect("ts uid");
    bytes[at..at + old.len()].copy_from_slice(b"1.2.840.10008.1.2.5\0");
    std::fs::write(&p, bytes).expect("write");
    let e = open_source_with(dir.path(), None, [1.0; 3])
        .expect_err("rle")
        .to_string();
    assert!(
        e.contains("b.dcm") && e.contains("1.2.840.10008.1.2.5"),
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
    // Explicit VR big endian (retired, still met in old archives).
    write_slice(
        big.path(),
        "b.dcm",
        0,
        ("1", "0"),
        false,
        "1.2.840.10008.1.2.2",
    );
    let e = open_source_with(big.path(), None, [1.0; 3])
        .expect_err("big endian")
        .to_string();
    assert!(
        e.contains("b.dcm") && e.contains("1.2.840.10008.1.2.2") && !e.contains("damaged"),
        "{e}"
    );
}
