//! Headers that lie, files that end early, blocks that explode: every
//! reader refuses them before allocating what they claim, with an error
//! naming the file — never a panic, an abort or gigabytes of memory.

use super::*;
use std::io::Write;
use std::time::Instant;

fn write(dir: &std::path::Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).expect("write");
    p
}

fn gz(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).expect("gzip");
    e.finish().expect("gzip")
}

/// Opens `p` and reads every slice; returns the first error (the open's,
/// or a slice's), failing if it took a second or there was none.
fn first_error(p: &std::path::Path) -> String {
    let t = Instant::now();
    let e = match open_source(p, None) {
        Err(e) => e.to_string(),
        Ok(mut s) => {
            let n = s.dims()[2];
            match (0..n).map(|z| s.read_slice(z)).find_map(|r| r.err()) {
                Some(e) => e.to_string(),
                None => panic!("{}: read without an error", p.display()),
            }
        }
    };
    assert!(
        t.elapsed().as_secs_f64() < 1.0,
        "{}: took {:?}",
        p.display(),
        t.elapsed()
    );
    let name = p.file_name().and_then(|n| n.to_str()).expect("name");
    assert!(e.contains(name), "the error names the file: {e}");
    e
}

#[test]
fn nrrd_headers_claiming_more_than_the_file_are_refused_at_open() {
    let dir = tempfile::tempdir().expect("dir");
    for (name, encoding, sizes) in [
        ("huge.nrrd", "raw", "100000 100000 100000"),
        ("huge-gz.nrrd", "gzip", "100000 100000 100000"),
        ("overflow.nrrd", "raw", "4294967295 4294967295 4294967295"),
        ("short.nrrd", "raw", "16 16 16"),
    ] {
        let mut f = format!(
            "NRRD0004\ntype: uint8\ndimension: 3\nsizes: {sizes}\nencoding: {encoding}\n\n"
        )
        .into_bytes();
        let data = vec![7u8; 1000];
        f.extend(if encoding == "gzip" { gz(&data) } else { data });
        let p = write(dir.path(), name, &f);
        let e = first_error(&p);
        assert!(
            e.contains("claims") || e.contains("overflows"),
            "{name}: {e}"
        );
    }
}

#[test]
fn nrrd_line_skip_is_honoured_for_raw_data_and_refused_for_gzip() {
    let dir = tempfile::tempdir().expect("dir");
    let values: Vec<u8> = (0..2 * 2 * 2).collect();
    let mut f =
        b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nline skip: 2\n\n"
            .to_vec();
    f.extend(b"junk line one\nline two\n");
    f.extend(&values);
    let p = write(dir.path(), "skip.nrrd", &f);
    let mut s = open_source(&p, None).expect("open");
    assert_eq!(
        s.read_slice(0).expect("z0"),
        crate::VoxelData::U8(values[..4].to_vec())
    );
    assert_eq!(
        s.read_slice(1).expect("z1"),
        crate::VoxelData::U8(values[4..].to_vec())
    );
    let mut g =
        b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\nline skip: 1\n\n"
            .to_vec();
    g.extend(gz(&values));
    let p = write(dir.path(), "skip-gz.nrrd", &g);
    let e = open_source(&p, None)
        .expect_err("gzip line skip")
        .to_string();
    assert!(e.contains("skip-gz.nrrd") && e.contains("line skip"), "{e}");
    let mut h =
        b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nline skip: 9\n\n"
            .to_vec();
    h.extend(b"only one line\n");
    let p = write(dir.path(), "skip-short.nrrd", &h);
    let e = first_error(&p);
    assert!(e.contains("line skip"), "{e}");
}

/// A minimal NIfTI-1 header for `dims` u8 voxels, data at 352.
fn nifti(dims: [i16; 3]) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    let dim = [3i16, dims[0], dims[1], dims[2], 1, 1, 1, 1];
    for (i, d) in dim.iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&2i16.to_le_bytes());
    h[72..74].copy_from_slice(&8i16.to_le_bytes());
    for a in 0..3 {
        h[80 + 4 * a..84 + 4 * a].copy_from_slice(&1f32.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[344..348].copy_from_slice(b"n+1\0");
    h
}

#[test]
fn nifti_headers_claiming_more_than_the_file_are_refused_at_open() {
    let dir = tempfile::tempdir().expect("dir");
    let mut raw = nifti([32767, 32767, 32767]);
    raw.extend(vec![1u8; 1000]);
    let p = write(dir.path(), "huge.nii", &raw);
    let e = first_error(&p);
    assert!(e.contains("claims"), "{e}");
    let p = write(dir.path(), "huge.nii.gz", &gz(&raw));
    let e = first_error(&p);
    assert!(e.contains("claims"), "{e}");
    // A header that is fine but data that ends early: an error on read.
    let mut short = nifti([8, 8, 8]);
    short.extend(vec![1u8; 500]);
    let p = write(dir.path(), "short.nii.gz", &gz(&short));
    let e = first_error(&p);
    assert!(e.contains("truncated"), "{e}");
}

/// A VTI of `dims` u8 with one zlib block header `[n, block, last, sizes..]`
/// and `payload` as the compressed bytes.
fn vti(dims: [u32; 3], header: &[u32], payload: &[u8]) -> String {
    let hb: Vec<u8> = header.iter().flat_map(|v| v.to_le_bytes()).collect();
    vti_blocks(dims, "UInt32", &hb, payload)
}

/// Like [`vti`], with a UInt64 block header.
fn vti64(dims: [u32; 3], header: &[u64], payload: &[u8]) -> String {
    let hb: Vec<u8> = header.iter().flat_map(|v| v.to_le_bytes()).collect();
    vti_blocks(dims, "UInt64", &hb, payload)
}

/// A zlib VTI of `dims` u8 whose block header bytes are `hb`.
fn vti_blocks(dims: [u32; 3], header_type: &str, hb: &[u8], payload: &[u8]) -> String {
    use base64::Engine;
    let enc = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
    let e = [dims[0] - 1, dims[1] - 1, dims[2] - 1];
    vti_text(
        &format!("0 {} 0 {} 0 {}", e[0], e[1], e[2]),
        header_type,
        &(enc(hb) + &enc(payload)),
    )
}

/// A zlib VTI of u8 voxels over `extent` whose data array body is `body`.
fn vti_text(extent: &str, header_type: &str, body: &str) -> String {
    format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"ImageData\" version=\"0.1\" byte_order=\"LittleEndian\" header_type=\"{header_type}\" compressor=\"vtkZLibDataCompressor\">\n<ImageData WholeExtent=\"{extent}\" Origin=\"0 0 0\" Spacing=\"1 1 1\">\n<Piece Extent=\"{extent}\"><PointData Scalars=\"v\">\n<DataArray type=\"UInt8\" Name=\"v\" format=\"binary\">\n  {body}\n</DataArray></PointData></Piece></ImageData></VTKFile>\n"
    )
}

/// The crashes a new user met with a few hundred hand-made bytes (issue
/// #28): a padded base64 block header as the whole body (an index past
/// its 10 bytes), a UInt64 block length near 2^64 after a block of 1 (an
/// overflowing bound), extents that overflow or truncate, and a block size
/// no data could hold. Each is a clear error naming the file.
#[test]
fn vti_padded_headers_huge_lengths_and_extents_are_errors_not_panics() {
    let dir = tempfile::tempdir().expect("dir");
    let data = zlib(&[5u8; 64]);
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "padded.vti",
            vti_text("0 3 0 3 0 3", "UInt32", "AAAAAAAAAAAAAA=="),
            "block header",
        ),
        (
            "near64.vti",
            vti64([4, 4, 4], &[2, 32, 32, 1, u64::MAX - 1], &data),
            "block 1 runs past",
        ),
        (
            "extent-overflow.vti",
            vti_text(
                &format!("{} {} 0 3 0 3", i64::MIN + 1, i64::MAX),
                "UInt32",
                "AAAA",
            ),
            "axis 0",
        ),
        (
            "extent-2-32.vti",
            vti_text("0 4294967295 0 0 0 0", "UInt32", "AAAA"),
            "axis 0",
        ),
        (
            "extent-words.vti",
            vti_text("0 3 0 x 0 3", "UInt32", "AAAA"),
            "not an integer",
        ),
        (
            "huge-block.vti",
            vti64([4, 4, 4], &[1, 1 << 60, 64, data.len() as u64], &data),
            "more than the 64 bytes",
        ),
        (
            "huge-extent.vti",
            vti64(
                [1 << 20, 1 << 20, 2],
                &[1, 1 << 41, 0, data.len() as u64],
                &data,
            ),
            "cannot hold",
        ),
    ];
    for (name, text, expected) in cases {
        let p = write(dir.path(), name, text.as_bytes());
        let e = first_error(&p);
        assert!(e.contains(expected), "{name}: {e}");
    }
}

fn zlib(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::best());
    e.write_all(bytes).expect("zlib");
    e.finish().expect("zlib")
}

#[test]
fn vti_zero_blocks_bad_sizes_and_bombs_are_errors_not_panics() {
    let dir = tempfile::tempdir().expect("dir");
    let data = zlib(&[5u8; 64]);
    let n = data.len() as u32;
    // Blocks of size 0 (it divided by zero), a last block larger than a
    // block.
    for (name, header, expected) in [
        ("zero.vti", vec![1, 0, 0, n], "block sizes must be positive"),
        ("last.vti", vec![1, 32, 64, n], "the last no larger"),
    ] {
        let p = write(dir.path(), name, vti([4, 4, 4], &header, &data).as_bytes());
        let e = first_error(&p);
        assert!(e.contains(expected), "{name}: {e}");
    }
    // Sizes whose product overflows 64 bits (a UInt64 header: with UInt32
    // sizes the product fits and it is a size mismatch instead).
    let header = [3, u64::MAX / 2, u64::MAX / 2, data.len() as u64, 0, 0];
    let p = write(
        dir.path(),
        "overflow.vti",
        vti64([4, 4, 4], &header, &data).as_bytes(),
    );
    let e = first_error(&p);
    assert!(e.contains("block sizes overflow"), "{e}");
    // A block that inflates to 64 MiB where its header says 64 bytes.
    let bomb = zlib(&vec![0u8; 64 << 20]);
    let header = vec![1, 64, 0, bomb.len() as u32];
    let p = write(
        dir.path(),
        "bomb.vti",
        vti([4, 4, 4], &header, &bomb).as_bytes(),
    );
    let e = first_error(&p);
    assert!(e.contains("inflates to more"), "{e}");
}

/// Found by the coverage-guided fuzzer (`fuzz/fuzz_targets/vti.rs`): a
/// zlib VTI whose base64 body holds a multi-byte character panicked
/// slicing the text at a byte count inside it.
#[test]
fn vti_binary_data_that_is_not_ascii_is_an_error() {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/fuzz/vti-non-ascii.vti");
    let e = first_error(&p);
    assert!(
        e.contains("vti-non-ascii.vti") && e.contains("not base64"),
        "{e}"
    );
}
