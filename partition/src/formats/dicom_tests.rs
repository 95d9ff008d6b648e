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
