//! Readers against files written here byte by byte, and against the real
//! volumes of `scripts/fetch-data.sh`.

use super::*;
use crate::test_data::real_data;
use crate::{Endian, Volume, VoxelData, VoxelType};
use std::io::Write;

fn nifti_header(
    dims: [i16; 3],
    datatype: i16,
    bitpix: i16,
    spacing: [f32; 3],
    big: bool,
) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    let put_i32 = |h: &mut Vec<u8>, o: usize, v: i32| {
        h[o..o + 4].copy_from_slice(&if big {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        })
    };
    let put_i16 = |h: &mut Vec<u8>, o: usize, v: i16| {
        h[o..o + 2].copy_from_slice(&if big {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        })
    };
    let put_f32 = |h: &mut Vec<u8>, o: usize, v: f32| {
        h[o..o + 4].copy_from_slice(&if big {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        })
    };
    put_i32(&mut h, 0, 348);
    put_i16(&mut h, 40, 3);
    for a in 0..3 {
        put_i16(&mut h, 42 + 2 * a, dims[a]);
        put_f32(&mut h, 80 + 4 * a, spacing[a]);
    }
    put_i16(&mut h, 70, datatype);
    put_i16(&mut h, 72, bitpix);
    put_f32(&mut h, 108, 352.0);
    put_f32(&mut h, 112, 1.0);
    h[344..348].copy_from_slice(b"n+1\0");
    h
}

fn gz(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).expect("gzip");
    e.finish().expect("gzip")
}

fn read_all(path: &std::path::Path) -> Volume {
    let mut src = open_source(path, None).expect("open");
    Volume::load(src.as_mut()).expect("load")
}

#[test]
fn nifti_little_big_plain_and_gzip() {
    let dir = tempfile::tempdir().expect("dir");
    let values: Vec<i16> = (0..4 * 3 * 2).map(|i| i * 100 - 1000).collect();
    for big in [false, true] {
        let mut bytes = nifti_header([4, 3, 2], 4, 16, [0.5, 0.75, 2.0], big);
        for v in &values {
            bytes.extend_from_slice(&if big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            });
        }
        for zipped in [false, true] {
            let name = format!("v{big}{zipped}.nii{}", if zipped { ".gz" } else { "" });
            let p = dir.path().join(&name);
            std::fs::write(&p, if zipped { gz(&bytes) } else { bytes.clone() }).expect("write");
            let v = read_all(&p);
            assert_eq!(v.dims, [4, 3, 2]);
            assert_eq!(v.spacing, [0.5, 0.75, 2.0]);
            assert_eq!(v.data, VoxelData::I16(values.clone()), "{name}");
            // Backward reads reopen the stream.
            let mut s = open_source(&p, None).expect("open");
            let z1 = s.read_slice(1).expect("z1");
            assert_eq!(
                s.read_slice(0).expect("z0"),
                VoxelData::I16(values[..12].to_vec())
            );
            assert_eq!(z1, VoxelData::I16(values[12..].to_vec()));
        }
    }
}

#[test]
fn nifti_truncated_and_lying_headers_are_errors() {
    let dir = tempfile::tempdir().expect("dir");
    let mut bytes = nifti_header([8, 8, 8], 2, 8, [1.0; 3], false);
    bytes.extend(vec![1u8; 8 * 8 * 8 - 10]);
    for (name, data) in [("t.nii", bytes.clone()), ("t.nii.gz", gz(&bytes))] {
        let p = dir.path().join(name);
        std::fs::write(&p, data).expect("write");
        // Raw: refused at open (the file is shorter than the header
        // claims); gzip: the claim fits the inflation bound, reading fails.
        let e = match open_source(&p, None) {
            Err(e) => e.to_string(),
            Ok(mut s) => (0..8)
                .map(|z| s.read_slice(z))
                .find_map(|r| r.err())
                .expect("truncated")
                .to_string(),
        };
        assert!(e.contains(name) && e.contains("truncated"), "{e}");
    }
    let mut lie = nifti_header([8, 8, 8], 99, 8, [1.0; 3], false);
    lie.extend(vec![0u8; 512]);
    let p = dir.path().join("lie.nii");
    std::fs::write(&p, &lie).expect("write");
    let e = open_source(&p, None).expect_err("datatype").to_string();
    assert!(e.contains("lie.nii") && e.contains("datatype 99"), "{e}");
    std::fs::write(&p, b"not a nifti file at all, far too short").expect("write");
    assert!(open_source(&p, None).is_err());
}

#[test]
fn nrrd_attached_detached_raw_gzip() {
    let dir = tempfile::tempdir().expect("dir");
    let values: Vec<u16> = (0..5 * 4 * 3).map(|i| i * 1000).collect();
    let be: Vec<u8> = values.iter().flat_map(|v| v.to_be_bytes()).collect();
    let header = |enc: &str, extra: &str| {
        format!("NRRD0004\n# test\ntype: ushort\ndimension: 3\nsizes: 5 4 3\nendian: big\nencoding: {enc}\n{extra}")
    };
    let mut attached = header("raw", "spacings: 1 2 3\n\n").into_bytes();
    attached.extend_from_slice(&be);
    let mut zipped =
        header("gzip", "space directions: (0.5,0,0) (0,0.5,0) (0,0,4)\n\n").into_bytes();
    zipped.extend_from_slice(&gz(&be));
    std::fs::write(dir.path().join("d.raw"), &be).expect("write");
    let detached = header("raw", "data file: d.raw\n\n").into_bytes();
    for (name, bytes, spacing) in [
        ("a.nrrd", attached, [1.0, 2.0, 3.0]),
        ("g.nrrd", zipped, [0.5, 0.5, 4.0]),
        ("h.nhdr", detached, [1.0; 3]),
    ] {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).expect("write");
        let v = read_all(&p);
        assert_eq!((v.dims, v.spacing), ([5, 4, 3], spacing), "{name}");
        assert_eq!(v.data, VoxelData::U16(values.clone()), "{name}");
    }
    let p = dir.path().join("bad.nrrd");
    std::fs::write(
        &p,
        "NRRD0004\ntype: double\nsizes: 2 2 2\nencoding: raw\n\n",
    )
    .expect("write");
    let e = open_source(&p, None).expect_err("double").to_string();
    assert!(e.contains("bad.nrrd") && e.contains("`type`"), "{e}");
    std::fs::write(
        &p,
        "NRRD0004\ntype: uchar\nsizes: 2 2 2\nencoding: bzip2\n\n",
    )
    .expect("write");
    assert!(open_source(&p, None)
        .expect_err("bzip2")
        .to_string()
        .contains("`encoding`"));
}

#[test]
fn vti_compressed_round_trip() {
    use base64::Engine;
    let enc = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
    let values: Vec<u8> = (0..6 * 5 * 4).map(|i| (i % 7) as u8).collect();
    let block = 32usize;
    let chunks: Vec<Vec<u8>> = values
        .chunks(block)
        .map(|c| {
            let mut e = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
            e.write_all(c).expect("zlib");
            e.finish().expect("zlib")
        })
        .collect();
    let last = values.len() % block;
    let mut header: Vec<u32> = vec![chunks.len() as u32, block as u32, last as u32];
    header.extend(chunks.iter().map(|c| c.len() as u32));
    let hb: Vec<u8> = header.iter().flat_map(|v| v.to_le_bytes()).collect();
    let body = format!("{}{}", enc(&hb), enc(&chunks.concat()));
    let xml = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"ImageData\" version=\"0.1\" byte_order=\"LittleEndian\" header_type=\"UInt32\" compressor=\"vtkZLibDataCompressor\">\n<ImageData WholeExtent=\"0 5 0 4 0 3\" Origin=\"0 0 0\" Spacing=\"1 1 1.5\">\n<Piece Extent=\"0 5 0 4 0 3\"><PointData Scalars=\"labels\">\n<DataArray type=\"UInt8\" Name=\"labels\" format=\"binary\">\n  {body}\n</DataArray></PointData></Piece></ImageData></VTKFile>\n"
    );
    let dir = tempfile::tempdir().expect("dir");
    let p = dir.path().join("l.vti");
    std::fs::write(&p, xml).expect("write");
    let v = read_all(&p);
    assert_eq!((v.dims, v.spacing), ([6, 5, 4], [1.0, 1.0, 1.5]));
    assert_eq!(v.data, VoxelData::U8(values));
}

#[test]
fn real_volumes_open_with_documented_shapes() {
    let frog = read_all(&real_data("frog_tissues.vti"));
    assert_eq!(frog.dims, [500, 470, 136]);
    let VoxelData::U8(labels) = &frog.data else {
        panic!("u8 labels")
    };
    let nonzero = labels.iter().filter(|&&l| l != 0).count() as f64 / labels.len() as f64;
    assert!(
        (0.03..0.045).contains(&nonzero),
        "non-zero fraction {nonzero}"
    );
    assert_eq!(labels.iter().max(), Some(&29));
    for name in ["ch2.nii.gz", "ch2bet.nii.gz"] {
        let p = real_data(name);
        let v = read_all(&p);
        assert_eq!(
            (v.dims, v.data.voxel_type()),
            ([181, 217, 181], VoxelType::U8),
            "{name}"
        );
        // Independently: inflate the file and compare the voxel bytes at 352.
        let mut raw = Vec::new();
        std::io::Read::read_to_end(
            &mut flate2::read::GzDecoder::new(std::fs::File::open(&p).expect("open")),
            &mut raw,
        )
        .expect("inflate");
        assert_eq!(
            v.data,
            VoxelData::U8(raw[352..352 + 181 * 217 * 181].to_vec()),
            "{name}"
        );
    }
    let brain = RawLayout {
        dims: [128, 128, 84],
        voxel: VoxelType::U8,
        endian: Endian::Little,
        offset: 62,
        spacing: [1.0; 3],
    };
    let v = Volume::load(
        open_source(&real_data("brainsmall.den"), Some(brain))
            .expect("raw")
            .as_mut(),
    )
    .expect("load");
    assert!(v.value_range().is_some_and(|(lo, hi)| lo < hi));
}

#[test]
fn png_stacks_in_natural_order_dir_and_glob() {
    let dir = tempfile::tempdir().expect("dir");
    // Slices named s2, s10, s1: natural order is s1, s2, s10.
    for (name, z) in [("s2.png", 1u16), ("s10.png", 2), ("s1.png", 0)] {
        let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(4, 3, |x, y| {
            image::Luma([z * 1000 + (y * 4 + x) as u16])
        });
        img.save(dir.path().join(name)).expect("png");
    }
    for spec in [dir.path().to_path_buf(), dir.path().join("s*.png")] {
        let v = Volume::load(
            open_source_with(&spec, None, [0.5, 0.5, 2.0])
                .expect("stack")
                .as_mut(),
        )
        .expect("load");
        assert_eq!((v.dims, v.spacing), ([4, 3, 3], [0.5, 0.5, 2.0]));
        let want: Vec<u16> = (0..3)
            .flat_map(|z| (0..12).map(move |i| z * 1000 + i))
            .collect();
        assert_eq!(v.data, VoxelData::U16(want));
    }
    image::GrayImage::new(5, 3)
        .save(dir.path().join("s3.png"))
        .expect("png");
    let mut s = open_source_with(dir.path(), None, [1.0; 3]).expect("stack");
    let e = (0..4)
        .map(|z| s.read_slice(z))
        .find_map(|r| r.err())
        .expect("mismatch")
        .to_string();
    assert!(e.contains("s3.png") && e.contains("5x3"), "{e}");
}

#[test]
fn multipage_tiff_pages_are_slices() {
    use tiff::encoder::{colortype, TiffEncoder};
    let dir = tempfile::tempdir().expect("dir");
    let p = dir.path().join("pages.tif");
    {
        let mut enc =
            TiffEncoder::new(std::fs::File::create(&p).expect("create")).expect("encoder");
        for z in 0..3u8 {
            let data: Vec<u8> = (0..6).map(|i| z * 10 + i).collect();
            enc.write_image::<colortype::Gray8>(3, 2, &data)
                .expect("page");
        }
    }
    let mut s = open_source_with(&p, None, [1.0; 3]).expect("tiff");
    assert_eq!((s.dims(), s.voxel_type()), ([3, 2, 3], VoxelType::U8));
    assert_eq!(
        s.read_slice(2).expect("z2"),
        VoxelData::U8((20..26).collect())
    );
    assert_eq!(
        s.read_slice(0).expect("z0 after z2"),
        VoxelData::U8((0..6).collect())
    );
}

#[test]
fn raw_slice_files_and_sidecars() {
    let dir = tempfile::tempdir().expect("dir");
    let slices = dir.path().join("slices");
    std::fs::create_dir(&slices).expect("mkdir");
    for z in 0..4u8 {
        let mut b = vec![0xEEu8; 2]; // 2-byte header per file
        b.extend((0..6).map(|i| z * 6 + i));
        std::fs::write(slices.join(format!("slice{z}.raw")), b).expect("write");
    }
    let layout = RawLayout {
        dims: [3, 2, 4],
        voxel: VoxelType::U8,
        endian: Endian::Little,
        offset: 2,
        spacing: [1.0; 3],
    };
    let v = Volume::load(
        open_source_with(&slices, Some(layout), [1.0; 3])
            .expect("slices")
            .as_mut(),
    )
    .expect("load");
    assert_eq!(v.data, VoxelData::U8((0..24).collect()));
    let wrong = RawLayout {
        dims: [3, 2, 5],
        ..layout
    };
    let e = open_source_with(&slices, Some(wrong), [1.0; 3])
        .expect_err("count")
        .to_string();
    assert!(e.contains("4 slice files") && e.contains("5 slices"), "{e}");
    std::fs::write(slices.join("slice9.raw"), [0u8; 3]).expect("write");
    let five = RawLayout {
        dims: [3, 2, 5],
        ..layout
    };
    let e = open_source_with(&slices, Some(five), [1.0; 3])
        .expect_err("size")
        .to_string();
    assert!(e.contains("slice9.raw") && e.contains("3 bytes"), "{e}");
    // A sidecar describes a raw file without flags.
    let raw = dir.path().join("v.raw");
    std::fs::write(&raw, (0..24u8).collect::<Vec<_>>()).expect("write");
    std::fs::write(
        dir.path().join("v.raw.json"),
        r#"{"dims": [4, 3, 2], "voxel": "u8", "spacing": [1, 1, 3]}"#,
    )
    .expect("write");
    let v = Volume::load(
        open_source_with(&raw, None, [1.0; 3])
            .expect("sidecar")
            .as_mut(),
    )
    .expect("load");
    assert_eq!((v.dims, v.spacing), ([4, 3, 2], [1.0, 1.0, 3.0]));
    std::fs::write(
        dir.path().join("v.raw.json"),
        r#"{"dims": [4, 3], "voxel": "u8"}"#,
    )
    .expect("write");
    let e = open_source_with(&raw, None, [1.0; 3])
        .expect_err("bad sidecar")
        .to_string();
    assert!(e.contains("v.raw.json"), "{e}");
}
