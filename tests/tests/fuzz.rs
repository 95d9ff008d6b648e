//! A property-based fuzz harness for every parser (issue #14): valid files
//! of each format, written here, are mutated — bits flipped, truncated,
//! numbers in a header set to extremes, binary words set to extremes — and
//! parsed and read to the end. Properties: no panic, no allocation beyond
//! `ALLOC_BOUND` while parsing (a counting global allocator watches), and
//! every error names the file. `FLEXBLOCK_FUZZ_CASES` sets the cases per
//! format (default 48 here; `scripts/fuzz.sh` runs thousands).

use flexblock_partition::formats::{open_source, open_source_with};
use flexblock_partition::partitioners::{CostProfile, FlexBlockTree, GroupedPartition};
use flexblock_partition::store::{Store, StoreBricks};
use flexblock_raytrace::scene::SceneFile;
use proptest::prelude::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Most bytes a parse may allocate above what was live before it: the
/// seeds are kilobytes, so anything near this came from a lying field.
const ALLOC_BOUND: usize = 64 << 20;

struct Counting;
static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// How a seed is mutated.
#[derive(Clone, Debug)]
enum Mutation {
    /// Flip bits at (position fraction, bit).
    Flip(Vec<(f64, u8)>),
    /// Keep this fraction of the file.
    Truncate(f64),
    /// Replace the k-th decimal number in the file by an extreme.
    Number(usize, &'static str),
    /// Overwrite 4 bytes at a position fraction with an extreme word.
    Word(f64, u32),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        prop::collection::vec((0.0..1.0f64, 0u8..8), 1..8).prop_map(Mutation::Flip),
        (0.0..1.0f64).prop_map(Mutation::Truncate),
        (
            0usize..64,
            prop::sample::select(vec![
                "0",
                "-1",
                "4294967295",
                "2147483648",
                "18446744073709551615",
                "99999999999999999999999",
                "1e308",
                "nan",
            ])
        )
            .prop_map(|(k, v)| Mutation::Number(k, v)),
        (
            0.0..1.0f64,
            prop::sample::select(vec![0u32, 1, 0x7fff_ffff, 0xffff_ffff, 0x8000_0000])
        )
            .prop_map(|(at, w)| Mutation::Word(at, w)),
    ]
}

fn apply(seed: &[u8], m: &Mutation) -> Vec<u8> {
    let mut b = seed.to_vec();
    let at = |f: f64, len: usize| ((f * len as f64) as usize).min(len.saturating_sub(1));
    match m {
        Mutation::Flip(flips) => {
            for &(f, bit) in flips {
                if !b.is_empty() {
                    let i = at(f, b.len());
                    b[i] ^= 1 << bit;
                }
            }
        }
        Mutation::Truncate(f) => b.truncate((f * b.len() as f64) as usize),
        Mutation::Number(k, v) => {
            let mut runs = Vec::new();
            let mut i = 0;
            while i < b.len() {
                if b[i].is_ascii_digit() {
                    let s = i;
                    while i < b.len() && b[i].is_ascii_digit() {
                        i += 1;
                    }
                    runs.push((s, i));
                } else {
                    i += 1;
                }
            }
            if !runs.is_empty() {
                let (s, e) = runs[k % runs.len()];
                b.splice(s..e, v.bytes());
            }
        }
        Mutation::Word(f, w) => {
            if b.len() >= 4 {
                let i = at(*f, b.len() - 3);
                b[i..i + 4].copy_from_slice(&w.to_le_bytes());
            }
        }
    }
    b
}

fn gz(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).expect("gzip");
    e.finish().expect("gzip")
}

fn zlib(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).expect("zlib");
    e.finish().expect("zlib")
}

fn volume_bytes() -> Vec<u8> {
    (0..6 * 5 * 4).map(|i| (i * 37 % 251) as u8).collect()
}

fn nrrd(encoding: &str) -> Vec<u8> {
    let mut f = format!(
        "NRRD0004\n# fuzz seed\ntype: uint8\ndimension: 3\nsizes: 6 5 4\nspacings: 1 1 1.5\nencoding: {encoding}\nendian: little\n\n"
    )
    .into_bytes();
    let v = volume_bytes();
    f.extend(if encoding == "gzip" { gz(&v) } else { v });
    f
}

fn nifti() -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (i, d) in [3i16, 6, 5, 4, 1, 1, 1, 1].iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&2i16.to_le_bytes());
    h[72..74].copy_from_slice(&8i16.to_le_bytes());
    for a in 0..4 {
        h[76 + 4 * a..80 + 4 * a].copy_from_slice(&1f32.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[112..116].copy_from_slice(&1f32.to_le_bytes());
    h[344..348].copy_from_slice(b"n+1\0");
    h.extend(volume_bytes());
    h
}

fn vti() -> Vec<u8> {
    vti_with(false, true)
}

/// A VTI of the volume: block headers of UInt64 words (`header64`) or
/// UInt32, the data zlib-compressed in blocks or raw.
fn vti_with(header64: bool, compressed: bool) -> Vec<u8> {
    use base64::Engine;
    let enc = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
    let v = volume_bytes();
    let block = 32usize;
    let (header, body): (Vec<u64>, Vec<u8>) = if compressed {
        let chunks: Vec<Vec<u8>> = v.chunks(block).map(zlib).collect();
        let mut header = vec![chunks.len() as u64, block as u64, (v.len() % block) as u64];
        header.extend(chunks.iter().map(|c| c.len() as u64));
        (header, chunks.concat())
    } else {
        (vec![v.len() as u64], v.clone())
    };
    let hb: Vec<u8> = if header64 {
        header.iter().flat_map(|w| w.to_le_bytes()).collect()
    } else {
        header
            .iter()
            .flat_map(|&w| (w as u32).to_le_bytes())
            .collect()
    };
    let (ht, comp) = (
        if header64 { "UInt64" } else { "UInt32" },
        if compressed {
            " compressor=\"vtkZLibDataCompressor\""
        } else {
            ""
        },
    );
    // Compressed: the header and the blocks are encoded apart; raw: the
    // byte count and the data in one run.
    let b64 = if compressed {
        format!("{}{}", enc(&hb), enc(&body))
    } else {
        enc(&[hb, body].concat())
    };
    format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"ImageData\" version=\"0.1\" byte_order=\"LittleEndian\" header_type=\"{ht}\"{comp}>\n<ImageData WholeExtent=\"0 5 0 4 0 3\" Origin=\"0 0 0\" Spacing=\"1 1 1.5\">\n<Piece Extent=\"0 5 0 4 0 3\"><PointData Scalars=\"v\">\n<DataArray type=\"UInt8\" Name=\"v\" format=\"binary\">\n  {b64}\n</DataArray></PointData></Piece></ImageData></VTKFile>\n"
    )
    .into_bytes()
}

/// A detached NRRD header naming `v.raw`.
fn nrrd_detached() -> Vec<u8> {
    b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 6 5 4\nspacings: 1 1 1.5\nencoding: raw\nendian: little\ndata file: v.raw\n".to_vec()
}

fn png(z: u32) -> Vec<u8> {
    let img = image::GrayImage::from_fn(6, 5, |x, y| image::Luma([(x * 40 + y * 7 + z * 3) as u8]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .expect("png");
    out.into_inner()
}

fn tiff() -> Vec<u8> {
    let img = image::GrayImage::from_fn(6, 5, |x, y| image::Luma([(x * 30 + y) as u8]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Tiff)
        .expect("tiff");
    out.into_inner()
}

/// A 6x5 u16 CT slice at z (explicit VR little endian), as file bytes.
fn dicom_slice(z: u16) -> Vec<u8> {
    use dicom_core::{DataElement, PrimitiveValue, VR};
    use dicom_dictionary_std::{tags, uids};
    let obj = dicom_object::InMemDicomObject::from_element_iter([
        DataElement::new(tags::SOP_CLASS_UID, VR::UI, uids::CT_IMAGE_STORAGE),
        DataElement::new(tags::SOP_INSTANCE_UID, VR::UI, format!("2.25.{}", 7 + z)),
        DataElement::new(tags::ROWS, VR::US, PrimitiveValue::from(5u16)),
        DataElement::new(tags::COLUMNS, VR::US, PrimitiveValue::from(6u16)),
        DataElement::new(tags::BITS_ALLOCATED, VR::US, PrimitiveValue::from(16u16)),
        DataElement::new(
            tags::PIXEL_REPRESENTATION,
            VR::US,
            PrimitiveValue::from(0u16),
        ),
        DataElement::new(tags::IMAGE_POSITION_PATIENT, VR::DS, format!("0\\0\\{z}")),
        DataElement::new(tags::PIXEL_SPACING, VR::DS, "1\\1"),
        DataElement::new(tags::RESCALE_SLOPE, VR::DS, "1"),
        DataElement::new(tags::RESCALE_INTERCEPT, VR::DS, "-1024"),
        DataElement::new(
            tags::PIXEL_DATA,
            VR::OW,
            PrimitiveValue::U16((0..30).map(|i| i * 9 + z).collect()),
        ),
    ]);
    let mut out = Vec::new();
    obj.with_meta(
        dicom_object::meta::FileMetaTableBuilder::new()
            .media_storage_sop_class_uid(uids::CT_IMAGE_STORAGE)
            .media_storage_sop_instance_uid(format!("2.25.{}", 7 + z))
            .transfer_syntax(uids::EXPLICIT_VR_LITTLE_ENDIAN),
    )
    .expect("meta")
    .write_all(&mut out)
    .expect("dicom");
    out
}

/// Opens a volume and reads every slice.
fn read_volume(path: &Path, stack_spacing: bool) -> Result<(), String> {
    let mut s = if stack_spacing {
        open_source_with(path, None, [1.0; 3])
    } else {
        open_source(path, None)
    }
    .map_err(|e| e.to_string())?;
    for z in 0..s.dims()[2] {
        s.read_slice(z).map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// One format: its seed, the file the mutation goes into, and the parse.
struct Target {
    name: &'static str,
    /// Relative path of the mutated file in the case directory.
    file: &'static str,
    seed: Vec<u8>,
    /// Other files the case needs, written unmutated.
    extra: Vec<(&'static str, Vec<u8>)>,
    parse: fn(&Path) -> Result<(), String>,
    /// What the error must name (the mutated file's name by default).
    names: Option<&'static str>,
}

fn store_seed(dir: &Path) -> (Vec<(&'static str, Vec<u8>)>, Vec<u8>) {
    use flexblock_partition::prep::{prep, PrepParams, Segmentation};
    let v = flexblock_partition::procedural::demo(24);
    let out = dir.join("seed.store");
    let params = PrepParams {
        brick_size: 8,
        ..PrepParams::new(
            out.clone(),
            Segmentation::nonzero(v.clone()),
            dir.to_path_buf(),
        )
    };
    prep(
        &mut flexblock_partition::OwnedSlices(v),
        params,
        None,
        &mut |_| {},
    )
    .expect("prep");
    // Every data file (level 0's and the pyramid's), so that mutated
    // manifests reach the level entries too.
    let mut extra = Vec::new();
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .expect("store")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|f| f.ends_with(".bin"))
        .collect();
    names.sort();
    for f in names {
        let b = std::fs::read(out.join(&f)).expect("data file");
        extra.push((leak(format!("store/{f}")), b));
    }
    let manifest = std::fs::read(out.join("manifest.json")).expect("manifest");
    (extra, manifest)
}

fn leak(s: String) -> &'static str {
    Box::leak(s.into_boxed_str())
}

fn targets(dir: &Path) -> Vec<Target> {
    let (store_files, manifest) = store_seed(dir);
    let tree = {
        let mut tb = flexblock_partition::partitioners::TreeBuilder::new();
        let b = flexblock_partition::Box3::from_dims([8, 8, 8]);
        let lo = tb.leaf(
            flexblock_partition::Box3::new([0, 0, 0], [4, 8, 8]),
            0,
            Vec::new(),
        );
        let hi = tb.leaf(
            flexblock_partition::Box3::new([4, 0, 0], [8, 8, 8]),
            1,
            Vec::new(),
        );
        let root = tb.inner(0, 4, lo, hi);
        tb.finish(b, root, "seed".into())
            .expect("tree")
            .to_json()
            .expect("json")
    };
    let grouping = serde_json::to_string(&GroupedPartition {
        format: flexblock_partition::partitioners::GROUPING_FORMAT.into(),
        version: 1,
        factor: 1,
        tiles: vec![[0, 0, 0], [1, 0, 0]],
        members: vec![vec![0], vec![1]],
        octants: vec![vec![1, 2]; 8],
        cost: vec![0.0; 8],
    })
    .expect("json");
    let profile = {
        let p = dir.join("seed-profile.json");
        let fit = flexblock_partition::partitioners::Fit {
            predictor: flexblock_partition::partitioners::Predictor::Tiles,
            per_image_ms: 1.0,
            per_unit_ms: 0.5,
            fit_error: 0.1,
            held_out_error: 0.1,
        };
        CostProfile {
            format: flexblock_partition::partitioners::PROFILE_FORMAT.into(),
            version: flexblock_partition::partitioners::PROFILE_VERSION,
            device: "seed".into(),
            store: "seed".into(),
            transfer_function: "default".into(),
            best: fit.clone(),
            fits: vec![fit],
            composite_ms_per_pixel: 1e-5,
            mean_image_pixels: 100.0,
            transfer_ms_per_image: 0.0,
            fit_views: 1,
            held_out_views: 1,
            view: None,
        }
        .save(&p)
        .expect("profile");
        std::fs::read(&p).expect("profile")
    };
    let scene =
        std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/scenes/lake.toml"))
            .expect("scene");
    let sidecar = br#"{"dims": [6, 5, 4], "voxel": "u8", "spacing": [1, 1, 1.5]}"#.to_vec();
    vec![
        Target {
            name: "nrrd raw",
            file: "v.nrrd",
            seed: nrrd("raw"),
            extra: vec![],
            parse: |p| read_volume(p, false),
            names: None,
        },
        Target {
            name: "nrrd gzip",
            file: "v.nrrd",
            seed: nrrd("gzip"),
            extra: vec![],
            parse: |p| read_volume(p, false),
            names: None,
        },
        Target {
            name: "nrrd detached",
            file: "v.nrrd",
            seed: nrrd_detached(),
            extra: vec![("v.raw", volume_bytes())],
            parse: |p| read_volume(p, false),
            names: None,
        },
        Target {
            name: "nifti",
            file: "v.nii",
            seed: nifti(),
            extra: vec![],
            parse: |p| read_volume(p, false),
            names: None,
        },
        Target {
            name: "nifti gzip",
            file: "v.nii.gz",
            seed: gz(&nifti()),
            extra: vec![],
            parse: |p| read_volume(p, false),
            names: None,
        },
        Target {
            name: "vti",
            file: "v.vti",
            seed: vti(),
            extra: vec![],
            parse: |p| read_volume(p, false),
            names: None,
        },
        Target {
            name: "vti raw",
            file: "v.vti",
            seed: vti_with(false, false),
            extra: vec![],
            parse: |p| read_volume(p, false),
            names: None,
        },
        Target {
            name: "vti zlib UInt64",
            file: "v.vti",
            seed: vti_with(true, true),
            extra: vec![],
            parse: |p| read_volume(p, false),
            names: None,
        },
        Target {
            name: "raw sidecar",
            file: "v.raw.json",
            seed: sidecar,
            extra: vec![("v.raw", volume_bytes())],
            parse: |p| read_volume(&p.with_extension(""), true),
            names: Some("v.raw"),
        },
        Target {
            name: "png stack",
            file: "stack/b.png",
            seed: png(1),
            extra: vec![("stack/a.png", png(0)), ("stack/c.png", png(2))],
            parse: |p| read_volume(p.parent().expect("dir"), true),
            names: Some("stack"),
        },
        Target {
            name: "tiff",
            file: "v.tif",
            seed: tiff(),
            extra: vec![],
            parse: |p| read_volume(p, true),
            names: None,
        },
        Target {
            name: "dicom series",
            file: "dcm/b.dcm",
            seed: dicom_slice(1),
            extra: vec![("dcm/a.dcm", dicom_slice(0))],
            parse: |p| read_volume(p.parent().expect("dir"), true),
            names: Some("dcm"),
        },
        Target {
            name: "scene toml",
            file: "scene.toml",
            seed: scene,
            extra: vec![],
            parse: |p| SceneFile::load(p).map(|_| ()).map_err(|e| e.to_string()),
            names: None,
        },
        Target {
            name: "partition tree",
            file: "tree.json",
            seed: tree.into_bytes(),
            extra: vec![],
            parse: |p| {
                let text =
                    std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
                FlexBlockTree::from_json(&text, &p.display().to_string())
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            },
            names: None,
        },
        Target {
            name: "partition grouping",
            file: "grouping.json",
            seed: grouping.into_bytes(),
            extra: vec![],
            parse: |p| {
                let text =
                    std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
                GroupedPartition::from_json(&text, &p.display().to_string())
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            },
            names: None,
        },
        Target {
            name: "cost profile",
            file: "profile.json",
            seed: profile,
            extra: vec![],
            parse: |p| CostProfile::load(p).map(|_| ()).map_err(|e| e.to_string()),
            names: None,
        },
        Target {
            name: "store manifest",
            file: "store/manifest.json",
            seed: manifest,
            extra: store_files,
            parse: |p| {
                let dir = p.parent().expect("store");
                Store::open(dir).map_err(|e| e.to_string())?;
                let b = StoreBricks::open(dir).map_err(|e| e.to_string())?;
                use flexblock_partition::BrickSource;
                let mut out = vec![0u8; b.layout().record_bytes()];
                for &t in b.ranges().data_tiles() {
                    b.read_brick(t, &mut out).map_err(|e| e.to_string())?;
                }
                Ok(())
            },
            names: Some("store"),
        },
    ]
}

fn cases() -> u32 {
    std::env::var("FLEXBLOCK_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(48)
}

#[test]
fn every_parser_survives_mutated_files() {
    let root = tempfile::tempdir().expect("dir");
    let targets = targets(root.path());
    let mut errors = 0usize;
    let mut total = 0usize;
    for t in &targets {
        // The unmutated seed parses.
        let case = root.path().join("valid");
        let _ = std::fs::remove_dir_all(&case);
        write_case(&case, t, &t.seed);
        if let Err(e) = (t.parse)(&case.join(t.file)) {
            panic!("{}: the valid seed fails: {e}", t.name);
        }
        let mut runner = proptest::test_runner::TestRunner::new_with_rng(
            ProptestConfig {
                cases: cases(),
                failure_persistence: None,
                ..ProptestConfig::default()
            },
            proptest::test_runner::TestRng::deterministic_rng(
                proptest::test_runner::RngAlgorithm::ChaCha,
            ),
        );
        let result = runner.run(&mutation(), |m| {
            let bytes = apply(&t.seed, &m);
            let case = root.path().join("case");
            let _ = std::fs::remove_dir_all(&case);
            write_case(&case, t, &bytes);
            let path = case.join(t.file);
            if std::env::var_os("FLEXBLOCK_FUZZ_LOG").is_some() {
                eprintln!("case {}: {m:?}", t.name);
            }
            let before = LIVE.load(Ordering::Relaxed);
            PEAK.store(before, Ordering::Relaxed);
            let out = std::panic::catch_unwind(|| (t.parse)(&path));
            let grew = PEAK.load(Ordering::Relaxed).saturating_sub(before);
            let out =
                out.map_err(|_| TestCaseError::fail(format!("{}: panicked on {m:?}", t.name)))?;
            prop_assert!(
                grew <= ALLOC_BOUND,
                "{}: allocated {grew} bytes on {m:?}",
                t.name
            );
            if let Err(e) = out {
                let name = t.names.unwrap_or_else(|| {
                    Path::new(t.file)
                        .file_name()
                        .and_then(|n| n.to_str())
                        .unwrap_or("")
                });
                prop_assert!(
                    e.contains(name),
                    "{}: the error does not name `{name}` on {m:?}: {e}",
                    t.name
                );
            }
            Ok(())
        });
        if let Err(e) = result {
            panic!("{}: {e}", t.name);
        }
        errors += 1;
        total += cases() as usize;
    }
    println!("{total} mutated files over {errors} formats: no panic, bounded memory, every error names its file");
}

fn write_case(dir: &Path, t: &Target, bytes: &[u8]) {
    for (f, b) in &t.extra {
        let p = dir.join(f);
        std::fs::create_dir_all(p.parent().expect("parent")).expect("dir");
        std::fs::write(p, b).expect("write");
    }
    let p = dir.join(t.file);
    std::fs::create_dir_all(p.parent().expect("parent")).expect("dir");
    std::fs::write(p, bytes).expect("write");
}

#[path = "../../fuzz/src/archive.rs"]
mod archive;

/// The coverage-guided fuzz target (`fuzz/fuzz_targets/`) each harness
/// target seeds, and whether its input is an archive of several files.
fn fuzz_target(name: &str) -> (&'static str, bool) {
    let first = name.split(' ').next().unwrap_or(name);
    match first {
        "nrrd" => ("nrrd", true),
        "nifti" => ("nifti", false),
        "vti" => ("vti", false),
        "raw" => ("raw", true),
        "png" => ("stack", true),
        "tiff" => ("tiff", false),
        "dicom" => ("dicom", true),
        "scene" => ("scene", false),
        "partition" if name.ends_with("tree") => ("tree", false),
        "partition" => ("grouping", false),
        "cost" => ("profile", false),
        "store" => ("store", true),
        other => panic!("no fuzz target for {other}"),
    }
}

/// The fuzz targets' seeds: each harness target's valid files as that
/// target's input (the files packed into an archive where it takes
/// several, named as the target writes them). Written into
/// `FLEXBLOCK_FUZZ_SEEDS/TARGET/` when that is set (scripts/fuzz-cov.sh);
/// always checked: every fuzz target has a seed, and every archive
/// unpacks to the files it was packed from.
#[test]
fn the_fuzz_targets_are_seeded_with_the_harness_s_valid_files() {
    let root = tempfile::tempdir().expect("dir");
    let out = std::env::var_os("FLEXBLOCK_FUZZ_SEEDS").map(PathBuf::from);
    let mut seeded = std::collections::BTreeSet::new();
    for t in targets(root.path()) {
        let (target, packed) = fuzz_target(t.name);
        let bytes = if packed {
            let base = |f: &'static str| f.rsplit('/').next().unwrap_or(f);
            let mut files: Vec<(&str, &[u8])> = t
                .extra
                .iter()
                .map(|(f, b)| (base(f), b.as_slice()))
                .collect();
            // The mutated file first: the NRRD target names it the header.
            files.insert(0, (base(t.file), t.seed.as_slice()));
            let bytes = archive::pack(&files);
            let back = archive::unpack(&bytes);
            assert_eq!(back.len(), files.len(), "{}", t.name);
            for ((n, b), (m, c)) in files.iter().zip(&back) {
                assert_eq!((*n, *b), (m.as_str(), c.as_slice()), "{}", t.name);
            }
            bytes
        } else {
            t.seed.clone()
        };
        seeded.insert(target);
        if let Some(dir) = &out {
            let d = dir.join(target);
            std::fs::create_dir_all(&d).expect("seed dir");
            let name = format!("seed-{}", t.name.replace(' ', "-"));
            std::fs::write(d.join(name), &bytes).expect("seed");
        }
    }
    let all = [
        "nrrd", "nifti", "vti", "tiff", "stack", "raw", "dicom", "scene", "tree", "grouping",
        "profile", "store",
    ];
    assert_eq!(
        seeded,
        all.into_iter().collect(),
        "every fuzz target has a seed"
    );
}
