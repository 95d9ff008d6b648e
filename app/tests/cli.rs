//! The `flexblock` binary end to end: bad input fails clearly (exit code ≠ 0,
//! a message naming the file and the problem) and leaves no output behind;
//! a good raw volume renders to an EXR that reads back and a PNG.

use std::path::Path;
mod common;

use common::{flexblock, stderr};
use std::process::Command;

fn raw_file(dir: &Path, name: &str, bytes: usize) -> String {
    let p = dir.join(name);
    std::fs::write(&p, vec![7u8; bytes]).expect("write raw");
    p.display().to_string()
}

fn assert_nothing_written(dir: &Path) {
    let left: Vec<_> = std::fs::read_dir(dir)
        .expect("ls")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !n.ends_with(".raw"))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn raw_file_shorter_or_longer_than_dims_is_an_error() {
    let dir = tempfile::tempdir().expect("dir");
    let out = dir.path().join("x.exr");
    for (name, bytes) in [("short.raw", 8 * 8 * 8 - 1), ("long.raw", 8 * 8 * 8 + 1)] {
        let f = raw_file(dir.path(), name, bytes);
        let o = flexblock(&[
            "render",
            &f,
            "--dims",
            "8x8x8",
            "--voxel",
            "u8",
            "-o",
            out.to_str().expect("utf8"),
        ]);
        let e = stderr(&o);
        assert!(!o.status.success());
        assert!(
            e.contains(name) && e.contains(&format!("{bytes} bytes")) && e.contains("512 bytes"),
            "{e}"
        );
    }
    assert_nothing_written(dir.path());
}

#[test]
fn header_offset_counts_toward_the_size() {
    let dir = tempfile::tempdir().expect("dir");
    let f = raw_file(dir.path(), "hdr.raw", 100);
    let o = flexblock(&[
        "render",
        &f,
        "--dims",
        "4x4x4",
        "--voxel",
        "u8",
        "--offset",
        "62",
        "-o",
        "/tmp/never-written.exr",
    ]);
    let e = stderr(&o);
    assert!(!o.status.success());
    assert!(
        e.contains("62-byte header") && e.contains("126 bytes"),
        "{e}"
    );
    assert!(!Path::new("/tmp/never-written.exr").exists());
}

#[test]
fn zero_and_overflowing_dims_are_errors() {
    let dir = tempfile::tempdir().expect("dir");
    let f = raw_file(dir.path(), "v.raw", 64);
    let o = flexblock(&["render", &f, "--dims", "0x4x4", "--voxel", "u8"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--dims") && stderr(&o).contains("at least 1"),
        "{}",
        stderr(&o)
    );
    let o = flexblock(&[
        "render",
        &f,
        "--dims",
        "100000x100000x100000",
        "--voxel",
        "f32",
    ]);
    let e = stderr(&o);
    assert!(!o.status.success());
    assert!(
        e.contains("v.raw") && e.contains("4000000000000000 bytes"),
        "{e}"
    );
    let o = flexblock(&[
        "render",
        &f,
        "--dims",
        "4294967295x4294967295x4294967295",
        "--voxel",
        "f32",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("overflows"), "{}", stderr(&o));
    assert_nothing_written(dir.path());
}

#[test]
fn unknown_voxel_type_lists_the_known_ones() {
    let o = flexblock(&[
        "render",
        "whatever.raw",
        "--dims",
        "4x4x4",
        "--voxel",
        "u32",
    ]);
    let e = stderr(&o);
    assert!(!o.status.success());
    assert!(e.contains("u32") && e.contains("u8, u16, i16, f32"), "{e}");
}

#[test]
fn missing_file_names_it() {
    let o = flexblock(&[
        "render",
        "/nonexistent/vol.raw",
        "--dims",
        "4x4x4",
        "--voxel",
        "u8",
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("/nonexistent/vol.raw"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn unwritable_or_wrong_output_path_is_an_error() {
    let o = flexblock(&["render", "--demo-size", "8", "-o", "/proc/flexblock.exr"]);
    let e = stderr(&o);
    assert!(!o.status.success());
    assert!(
        e.contains("/proc/flexblock.exr") && e.contains("not writable"),
        "{e}"
    );
    let o = flexblock(&["render", "--demo-size", "8", "-o", "image.png"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains(".exr"), "{}", stderr(&o));
    assert!(!Path::new("image.png").exists());
}

#[test]
fn raw_volume_renders_to_exr_and_png_with_json_summary() {
    let dir = tempfile::tempdir().expect("dir");
    // A 16³ u16 big-endian ramp after a 10-byte header.
    let mut bytes = vec![0u8; 10];
    for z in 0..16u16 {
        for y in 0..16u16 {
            for x in 0..16u16 {
                bytes.extend_from_slice(&((x + y + z) * 100).to_be_bytes());
            }
        }
    }
    let raw = dir.path().join("ramp.raw");
    std::fs::write(&raw, &bytes).expect("write");
    let exr = dir.path().join("sub/ramp.exr");
    let o = flexblock(&[
        "render",
        raw.to_str().expect("utf8"),
        "--dims",
        "16x16x16",
        "--voxel",
        "u16",
        "--endian",
        "big",
        "--offset",
        "10",
        "--spacing",
        "1,1,2",
        "--size",
        "24x16",
        "--shading",
        "--json",
        "-o",
        exr.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // One JSON object per line: each frame's figures, then the summary.
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("each stdout line is JSON"))
        .collect();
    assert_eq!(lines.len(), 2, "one frame line and the summary");
    assert_eq!(lines[0]["frame"], 0);
    assert!(lines[0]["stats"]["passes"].as_u64().is_some_and(|p| p >= 1));
    let json = &lines[1];
    assert_eq!(json["width"], 24);
    assert_eq!(json["height"], 16);
    assert_eq!(json["validation_messages"], 0);
    assert!(json["samples"].as_u64().is_some_and(|s| s > 0));
    assert!(json["device"].as_str().is_some_and(|d| !d.is_empty()));
    let img = flexblock_raytrace::Image::read_exr(&exr).expect("EXR reads back");
    assert_eq!((img.width, img.height), (24, 16));
    assert!(!img.has_nan());
    assert!(img.pixels.iter().any(|p| p[3] > 0.0));
    assert_eq!(
        img.metadata.get("effects"),
        Some("emission-absorption,phong-shading,early-ray-termination")
    );
    assert!(img.metadata.get("gpu_ms").is_some() && img.metadata.get("camera").is_some());
    let png = image::open(exr.with_extension("png")).expect("PNG opens");
    assert_eq!((png.width(), png.height()), (24, 16));
}

#[test]
fn help_explains_every_option_and_later_subcommands_say_so() {
    let o = flexblock(&["--help"]);
    let top = String::from_utf8_lossy(&o.stdout);
    for word in ["render", "prep", "info", "partition", "trace", "--dims"] {
        assert!(top.contains(word), "--help lacks {word}");
    }
    let o = flexblock(&["render", "--help"]);
    let help = String::from_utf8_lossy(&o.stdout);
    for opt in [
        "--dims",
        "--voxel",
        "--endian",
        "--offset",
        "--spacing",
        "--output",
        "--size",
        "--projection",
        "--azimuth",
        "--elevation",
        "--step",
        "--tf",
        "--tf-range",
        "--shading",
        "--filter",
        "--ert",
        "--json",
        "--device",
    ] {
        assert!(help.contains(opt), "render --help lacks {opt}");
    }
    let o = flexblock(&["trace", "--help"]);
    let help = String::from_utf8_lossy(&o.stdout);
    for opt in [
        "SCENE",
        "--frames",
        "--orbit-deg",
        "--cells",
        "--capacity",
        "--json",
        "--report",
    ] {
        assert!(help.contains(opt), "trace --help lacks {opt}");
    }
}

#[test]
fn trace_runs_an_asset_scene_and_prints_one_json_object_per_frame() {
    let dir = tempfile::tempdir().expect("tmp");
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/scenes/lake.toml");
    let out = dir.path().join("frames");
    let report = dir.path().join("report");
    let o = flexblock(&[
        "trace",
        scene,
        "--frames",
        "3",
        "--size",
        "24x20",
        "--cells",
        "3",
        "--json",
        "--verify",
        "--output",
        &out.display().to_string(),
        "--report",
        &report.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let rows: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON object per line"))
        .collect();
    assert_eq!(rows.len(), 3);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r["frame"], i);
        for k in [
            "cell_tree_nodes",
            "fetches_max_work",
            "fetches_cell_tree",
            "fetch_bound",
        ] {
            assert!(r[k].as_u64().is_some(), "{k} missing in {r}");
        }
        assert!(r["rays"]["eye"].as_u64() == Some(24 * 20), "{r}");
        assert!(r["rays"]["shadow"].as_u64() > Some(0) && r["rays"]["refraction"] == 0);
        assert!(r["fetches_cell_tree"].as_u64() >= r["fetch_bound"].as_u64());
        assert!(r["recursive_max_diff"].as_f64().expect("verify") < 1e-5);
        let exr = out.join(format!("lake/frame_{i:03}.exr"));
        let img = flexblock_raytrace::Image::read_exr(&exr).expect("EXR reads back");
        assert_eq!(img.metadata.get("frame"), Some(i.to_string().as_str()));
    }
    for f in [
        "lake-fetches.png",
        "lake-tree-vs-rays.png",
        "lake-report.json",
    ] {
        assert!(report.join(f).is_file(), "{f} not written");
    }
    // A bad scene names the file and the field.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[image]\nwidth = 8\nheight = 8\nmax_dept = 3\n[camera]\neye = [0, 0, 5]\ntarget = [0, 0, 0]\n").expect("write");
    let o = flexblock(&["trace", &bad.display().to_string()]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("bad.toml") && stderr(&o).contains("max_dept"),
        "{}",
        stderr(&o)
    );
}

fn demo_raw(dir: &Path) -> String {
    // A 32³ u8 volume: a solid ball of 200 in a background of 10.
    let mut bytes = Vec::new();
    for z in 0..32i32 {
        for y in 0..32i32 {
            for x in 0..32i32 {
                let d2 = (x - 16).pow(2) + (y - 16).pow(2) + (z - 16).pow(2);
                bytes.push(if d2 < 100 { 200u8 } else { 10 });
            }
        }
    }
    let p = dir.join("ball.raw");
    std::fs::write(&p, bytes).expect("write");
    p.display().to_string()
}

#[test]
fn prep_writes_a_verified_store_and_info_reads_it() {
    let dir = tempfile::tempdir().expect("dir");
    let raw = demo_raw(dir.path());
    let store = dir.path().join("s");
    let tmp = dir.path().join("tmp");
    std::fs::create_dir(&tmp).expect("tmp");
    let o = flexblock(&[
        "prep",
        &raw,
        "--dims",
        "32x32x32",
        "--voxel",
        "u8",
        "--out",
        store.to_str().expect("utf8"),
        "--threshold",
        "100:255",
        "--seed",
        "16,16,16",
        "--slab",
        "3",
        "--brick",
        "16",
        "--memory",
        "64M",
        "--temp-dir",
        tmp.to_str().expect("utf8"),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let ball = j["nonempty_voxels"].as_u64().expect("count");
    assert!((3000..4300).contains(&ball), "ball of radius 10: {ball}");
    assert!(j["peak_rss_bytes"].as_u64().is_some_and(|b| b < 64 << 20));
    assert_eq!(
        std::fs::read_dir(&tmp).expect("ls").count(),
        0,
        "temporary files removed"
    );
    assert!(store.join("mosaic.png").is_file());
    let o = flexblock(&["info", store.to_str().expect("utf8"), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(j["verified"], true);
    assert_eq!(j["nonempty_voxels"].as_u64(), Some(ball));
    let o = flexblock(&[
        "info", &raw, "--dims", "32x32x32", "--voxel", "u8", "--json",
    ]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(
        (j["min"].as_f64(), j["max"].as_f64()),
        (Some(10.0), Some(200.0))
    );
    // The store and the raw file as scene volumes, with opacity rising with
    // the value: both show the ball in the centre; beside it only the raw
    // file has its background of 10 (the store holds 0 outside the region).
    for source in [
        "source = \"s\"",
        "source = \"ball.raw\"\ndims = [32, 32, 32]\nvoxel = \"u8\"",
    ] {
        let scene = dir.path().join("scene.toml");
        std::fs::write(
            &scene,
            format!("[image]\nwidth = 9\nheight = 9\n[camera]\neye = [0, 0, 80]\ntarget = [0, 0, 0]\n[[volumes]]\n{source}\ntransfer_function = \"ramp\"\ntf_range = [0, 255]\n"),
        )
        .expect("scene");
        let out = dir.path().join("frames");
        let o = flexblock(&[
            "trace",
            scene.to_str().expect("utf8"),
            "--json",
            "--output",
            out.to_str().expect("utf8"),
        ]);
        assert!(o.status.success(), "{source}: {}", stderr(&o));
        let img =
            flexblock_raytrace::Image::read_exr(&out.join("scene/frame_000.exr")).expect("exr");
        assert!(
            img.pixel(4, 4)[3] > 0.99,
            "{source}: centre {:?}",
            img.pixel(4, 4)
        );
    }
}

#[test]
fn prep_failing_midway_keeps_the_old_store_or_leaves_an_incomplete_one() {
    let dir = tempfile::tempdir().expect("dir");
    let raw = demo_raw(dir.path());
    let store = dir.path().join("s");
    let s = store.to_str().expect("utf8");
    let args = [
        "prep",
        raw.as_str(),
        "--dims",
        "32x32x32",
        "--voxel",
        "u8",
        "--out",
        s,
        "--threshold",
        "100:255",
        "--seed",
        "16,16,16",
    ];
    let failing = || {
        let o = Command::new(env!("CARGO_BIN_EXE_flexblock"))
            .args(args)
            .env("FLEXBLOCK_INJECT_STORE_FAILURE_AFTER", "4")
            .output()
            .expect("run");
        assert!(!o.status.success());
        assert!(stderr(&o).contains("injected failure"), "{}", stderr(&o));
    };
    // A first run that fails leaves a store that is rejected as incomplete.
    failing();
    let o = flexblock(&["info", s]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("incomplete store"), "{}", stderr(&o));
    assert!(flexblock(&args).status.success());
    assert!(flexblock(&["info", s]).status.success());
    // A re-run that fails keeps the complete store it was replacing.
    failing();
    let o = flexblock(&["info", s]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(flexblock(&args).status.success());
    assert!(flexblock(&["info", s]).status.success());
}

#[test]
fn prep_bad_input_names_the_flag() {
    let dir = tempfile::tempdir().expect("dir");
    let raw = demo_raw(dir.path());
    let out = dir.path().join("s");
    let base = [
        "prep",
        raw.as_str(),
        "--dims",
        "32x32x32",
        "--voxel",
        "u8",
        "--out",
        out.to_str().expect("utf8"),
    ];
    let run = |extra: &[&str]| {
        let mut a: Vec<&str> = base.to_vec();
        a.extend_from_slice(extra);
        flexblock(&a)
    };
    let o = run(&["--threshold", "100:255", "--seed", "40,1,1"]);
    assert!(
        !o.status.success() && stderr(&o).contains("seed") && stderr(&o).contains("outside"),
        "{}",
        stderr(&o)
    );
    let o = run(&["--threshold", "100:255", "--seed", "1,1,1"]);
    assert!(
        stderr(&o).contains("value 10 is outside the threshold range"),
        "{}",
        stderr(&o)
    );
    let o = run(&[
        "--threshold",
        "100:255",
        "--seed",
        "16,16,16",
        "--memory",
        "4K",
    ]);
    assert!(
        stderr(&o).contains("memory") && stderr(&o).contains("too small"),
        "{}",
        stderr(&o)
    );
    let o = run(&[]);
    assert!(
        stderr(&o).contains("choose a segmentation"),
        "{}",
        stderr(&o)
    );
    let o = run(&["--threshold", "100:255"]);
    assert!(stderr(&o).contains("--seed"), "{}", stderr(&o));
    assert!(
        !out.join("manifest.json").exists(),
        "no store claims to be complete"
    );
}

#[test]
fn partition_compares_methods_and_writes_files_that_load_back() {
    let dir = tempfile::tempdir().expect("dir");
    let raw = demo_raw(dir.path());
    let store = dir.path().join("s");
    let s = store.to_str().expect("utf8");
    let o = flexblock(&[
        "prep",
        &raw,
        "--dims",
        "32x32x32",
        "--voxel",
        "u8",
        "--out",
        s,
        "--threshold",
        "100:255",
        "--seed",
        "16,16,16",
        "--brick",
        "8",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report = dir.path().join("report");
    let r = report.to_str().expect("utf8");
    let o = flexblock(&[
        "partition",
        "--store",
        s,
        "--nodes",
        "4",
        "--method",
        "all",
        "--json",
        "--report",
        r,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).expect("json array");
    let names: Vec<&str> = rows.iter().filter_map(|r| r["method"].as_str()).collect();
    assert_eq!(
        names,
        [
            "grid",
            "grid-3d",
            "kd",
            "slab-kd",
            "grouping",
            "moving-walls"
        ]
    );
    for r in &rows {
        for k in [
            "method",
            "nodes",
            "max_bytes",
            "mean_bytes",
            "max_over_mean",
            "cells",
            "seconds",
        ] {
            assert!(!r[k].is_null(), "{k} missing in {r}");
        }
        assert!(Path::new(r["file"].as_str().expect("file")).is_file());
    }
    assert!(
        report.join("max-data-per-node.png").is_file() && report.join("cuts-slab-kd.png").is_file()
    );
    let o = flexblock(&[
        "partition",
        "--store",
        s,
        "--nodes",
        "2",
        "--method",
        "grouping",
        "--network2",
        "0.0001",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(rows[0]["two_tier"], true);
    let o = flexblock(&["partition", "--store", s, "--method", "voronoi"]);
    assert!(
        !o.status.success() && stderr(&o).contains("unknown --method"),
        "{}",
        stderr(&o)
    );
    // Walls in a chosen orientation: y-slabs cut along x, z whole.
    let out = dir.path().join("yx");
    let o = flexblock(&[
        "partition",
        "--store",
        s,
        "--nodes",
        "4",
        "--method",
        "moving-walls",
        "--wall-axes",
        "yx",
        "--json",
        "--out",
        out.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let tree: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("moving-walls-4.json")).expect("tree"),
    )
    .expect("json");
    assert!(
        tree["made_by"]
            .as_str()
            .is_some_and(|m| m.contains("axes=yx")),
        "{tree}"
    );
    let o = flexblock(&["partition", "--store", s, "--wall-axes", "xx"]);
    assert!(
        !o.status.success() && stderr(&o).contains("two different letters"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn render_reads_paraview_colormap_presets() {
    // A preset file of two ParaView presets; one picked by name, mapped
    // onto --tf-range; the file alone is ambiguous and the error lists them.
    let dir = tempfile::tempdir().expect("dir");
    let presets = dir.path().join("maps.json");
    std::fs::write(
        &presets,
        r#"[{"Name": "Cool to Warm", "ColorSpace": "Diverging",
             "RGBPoints": [0, 0.23, 0.299, 0.754, 0.5, 0.865, 0.865, 0.865, 1, 0.706, 0.016, 0.15],
             "Points": [0, 0, 0.5, 0, 0.3, 0, 0.5, 0, 1, 0.9, 0.5, 0]},
            {"Name": "Grey", "RGBPoints": [-1, 0, 0, 0, 1, 1, 1, 1]}]"#,
    )
    .expect("write");
    let exr = dir.path().join("cw.exr");
    let pick = format!("{}#Cool to Warm", presets.display());
    let o = flexblock(&[
        "render",
        "--tf",
        &pick,
        "--tf-range",
        "0:255",
        "--size",
        "32x32",
        "-o",
        exr.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let img = flexblock_raytrace::Image::read_exr(&exr).expect("EXR");
    assert!(
        img.pixels.iter().any(|p| p[3] > 0.0),
        "the preset's opacity shows"
    );
    let o = flexblock(&[
        "render",
        "--tf",
        presets.to_str().expect("utf8"),
        "--size",
        "8x8",
        "-o",
        dir.path().join("x.exr").to_str().expect("utf8"),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("maps.json") && e.contains("Cool to Warm, Grey"),
        "{e}"
    );
}

#[test]
fn compare_reports_the_difference_and_fails_over_its_bound() {
    let dir = tempfile::tempdir().expect("dir");
    let p = |n: &str| dir.path().join(n).to_str().expect("utf8").to_string();
    for (name, az) in [("a.exr", "0"), ("b.exr", "0"), ("c.exr", "40")] {
        let o = flexblock(&["render", "--size", "24x20", "--azimuth", az, "-o", &p(name)]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let same = flexblock(&["compare", &p("a.exr"), &p("b.exr"), "--max-rmse", "1e-9"]);
    assert!(same.status.success(), "{}", stderr(&same));
    assert!(String::from_utf8_lossy(&same.stdout).contains("RMSE 0.000e0"));
    let differ = flexblock(&[
        "compare",
        &p("a.exr"),
        &p("c.exr"),
        "--max-rmse",
        "1e-6",
        "--difference",
        &p("d.exr"),
    ]);
    assert!(!differ.status.success());
    assert!(stderr(&differ).contains("c.exr") && stderr(&differ).contains("bound"));
    assert!(dir.path().join("d.exr").is_file());
    let missing = flexblock(&["compare", &p("a.exr"), &p("none.exr")]);
    assert!(!missing.status.success());
    assert!(
        stderr(&missing).contains("none.exr"),
        "{}",
        stderr(&missing)
    );
}

#[test]
fn exchange_over_threads_checks_every_method_against_the_chain() {
    let o = flexblock(&[
        "exchange",
        "--threads",
        "3",
        "--sizes",
        "32,45",
        "--images-per-rank",
        "2",
        "--sparse",
        "--repeats",
        "1",
        "--check",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("json"))
        .collect();
    assert_eq!(lines.len(), 6, "two sizes x three exchanges: {text}");
    for l in &lines {
        assert_eq!(l["ranks"], 3);
        assert_eq!(l["images"], 6);
        assert!(l["rmse_vs_chain"].as_f64().expect("checked") < 1e-6, "{l}");
    }
    let bad = flexblock(&["exchange", "--threads", "0"]);
    assert!(!bad.status.success() && stderr(&bad).contains("--threads"));
}

#[test]
fn trace_gpu_traces_the_scenes_as_the_cpu_tracer_and_refuses_too_many_cells() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("frames");
    // A volume-only scene over two frames (the second scheduled by the
    // first's GPU-built cell-tree), and the lake: two volumes, a plane and
    // a sphere, a shadow-casting sun and mirrors.
    for (name, frames, stages) in [
        ("demo-volume", 2, vec!["march", "shading"]),
        (
            "lake",
            1,
            vec![
                "march",
                "shading",
                "surfaces",
                "shadow-rays",
                "reflection-rays",
            ],
        ),
    ] {
        let scene = format!(
            "{}/../assets/scenes/{name}.toml",
            env!("CARGO_MANIFEST_DIR")
        );
        let o = flexblock(&[
            "trace",
            &scene,
            "--gpu",
            "--compare-cpu",
            "--frames",
            &frames.to_string(),
            "--size",
            "40x32",
            "--json",
            "--output",
            &out.display().to_string(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let stdout = String::from_utf8_lossy(&o.stdout);
        for (i, line) in stdout.lines().enumerate() {
            let r: serde_json::Value = serde_json::from_str(line).expect("a JSON object per line");
            assert_eq!(r["frame"], i);
            assert_eq!(r["rays"]["eye"].as_u64(), Some(40 * 32), "{r}");
            assert_eq!(
                r["rays"], r["cpu"]["rays"],
                "{name}: the CPU's rays per kind"
            );
            assert_eq!(r["rays"], r["finished"], "{name}: every ray finished");
            // The bound the README states.
            assert!(r["cpu"]["rmse"].as_f64().expect("rmse") <= 1.5e-7, "{r}");
            assert_eq!(r["cpu"]["picks_and_fetches_equal"], true, "{r}");
            assert_eq!(r["cpu"]["cell_tree_equal"], true, "{r}");
            assert_eq!(r["gpu_stages"], serde_json::json!(stages), "{r}");
            // From the second frame, the previous GPU tree's schedule,
            // never below the bound.
            match r["fetches_cell_tree"].as_u64() {
                Some(ct) => assert!(i > 0 && ct >= r["fetch_bound"].as_u64().expect("bound")),
                None => assert_eq!(i, 0, "{r}"),
            }
            let exr = out.join(format!("{name}/frame_{i:03}.exr"));
            let img = flexblock_raytrace::Image::read_exr(&exr).expect("EXR reads back");
            assert_eq!(img.metadata.get("tracer"), Some("gpu"));
        }
        assert_eq!(stdout.lines().count(), frames);
    }
    // Without comparisons each frame is traced once: max-work first, then
    // the planned cell-tree schedule; --compare-schedulers traces both.
    let lake = format!("{}/../assets/scenes/lake.toml", env!("CARGO_MANIFEST_DIR"));
    for (compare, both) in [(None, false), (Some("--compare-schedulers"), true)] {
        let mut a = vec![
            "trace", &lake, "--gpu", "--frames", "3", "--size", "24x16", "--json",
        ];
        a.extend(compare);
        let o_dir = out.join(format!("once-{both}"));
        let o_dir = o_dir.display().to_string();
        a.extend(["--output", &o_dir]);
        let o = flexblock(&a);
        assert!(o.status.success(), "{}", stderr(&o));
        let rows: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).expect("JSON"))
            .collect();
        assert_eq!(rows.len(), 3);
        for (i, r) in rows.iter().enumerate() {
            let sched = if i == 0 { "max-work" } else { "cell-tree" };
            assert_eq!(r["scheduler"], sched, "{r}");
            assert_eq!(r["fetches_max_work"].is_u64(), i == 0 || both, "{r}");
            assert_eq!(r["fetches_cell_tree"].is_u64(), i > 0, "{r}");
            assert!(r["submissions"].as_u64().expect("submissions") > 0, "{r}");
        }
    }
    // More cells than the GPU holds is refused, naming the limit.
    let demo = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/scenes/demo-volume.toml"
    );
    let o = flexblock(&[
        "trace",
        demo,
        "--gpu",
        "--cells",
        "8",
        "--size",
        "8x8",
        "--output",
        &out.display().to_string(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("at most 511"), "{}", stderr(&o));
}

/// A deep volume (128×128×2048 u8, 32 MiB) preps with every pyramid level
/// within a `--memory` smaller than the volume: the child's own peak RSS
/// (VmHWM) stays under it, and `info` verifies and lists the levels.
#[test]
fn prep_with_levels_stays_within_memory_on_a_deep_volume() {
    let dir = tempfile::tempdir().expect("dir");
    let (nx, ny, nz) = (128usize, 128usize, 2048usize);
    let mut bytes = vec![0u8; nx * ny * nz];
    for (i, b) in bytes.iter_mut().enumerate() {
        let (x, y, z) = (i % nx, i / nx % ny, i / (nx * ny));
        // A shell of varying thickness, empty elsewhere.
        let r = ((x as f32 - 64.0).powi(2) + (y as f32 - 64.0).powi(2)).sqrt();
        let edge = 40.0 + 10.0 * (z as f32 / 97.0).sin();
        if (r - edge).abs() < 6.0 {
            *b = 60 + (z % 150) as u8;
        }
    }
    let raw = dir.path().join("deep.raw");
    std::fs::write(&raw, &bytes).expect("write raw");
    let store = dir.path().join("deep.store");
    let o = flexblock(&[
        "prep",
        raw.to_str().expect("utf8"),
        "--dims",
        "128x128x2048",
        "--voxel",
        "u8",
        "--out",
        store.to_str().expect("utf8"),
        "--threshold",
        "1:255",
        "--seed",
        "104,64,0",
        "--memory",
        "24M",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    // 2048 → 32 slices at level 6, the first level within one 32³ brick.
    assert_eq!(j["levels"], 6, "{j}");
    let peak = j["peak_rss_bytes"].as_u64().expect("peak RSS");
    assert!(peak < 24 << 20, "peak RSS {peak} over --memory 24M");
    let o = flexblock(&["info", store.to_str().expect("utf8"), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(j["verified"], true);
    let levels = j["levels"].as_array().expect("levels");
    assert_eq!(levels.len(), 7, "levels 0..6: {j}");
    assert_eq!(levels[6]["dims"], serde_json::json!([2, 2, 32]));
    let h = &j["value_histogram"];
    assert_eq!(h["bins"].as_array().map(Vec::len), Some(4096));
    let counted: u64 = h["bins"]
        .as_array()
        .expect("bins")
        .iter()
        .map(|b| b.as_u64().expect("count"))
        .sum();
    assert_eq!(Some(counted), j["nonempty_voxels"].as_u64());
}

/// A short orbit of the built-in demo volume.
const ORBIT: [&str; 7] = [
    "render",
    "--demo-size",
    "32",
    "--size",
    "32x24",
    "--frames",
    "3",
];

/// GPU faults end the command with a clear error, never a hang
/// (`FLEXBLOCK_FAULT` injects them, engine/src/fault.rs): a device lost at
/// the second frame of an orbit names the lost device, and writes no EXR;
/// a pool that cannot be allocated names the budget and `--device-memory`.
#[test]
fn a_lost_device_and_a_pool_out_of_memory_are_clear_errors() {
    let dir = tempfile::tempdir().expect("dir");
    for (fault, expected) in [
        ("device-lost@1", "the GPU device was lost"),
        ("oom@pool", "--device-memory"),
    ] {
        let out = dir.path().join(format!("{fault}.exr"));
        let t = std::time::Instant::now();
        let o = std::process::Command::new("timeout")
            .arg("120")
            .arg(env!("CARGO_BIN_EXE_flexblock"))
            .args(ORBIT)
            .args(["--output", out.to_str().expect("utf8")])
            .env("FLEXBLOCK_FAULT", fault)
            .env("FLEXBLOCK_VALIDATION", "0")
            .output()
            .expect("run flexblock");
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{fault}: {err}");
        assert!(t.elapsed().as_secs() < 60, "{fault}: {:?}", t.elapsed());
        assert!(err.contains(expected), "{fault}: {err}");
        assert!(!out.exists(), "{fault}: no EXR");
        // Everything allocated was freed on the way out.
        assert!(!err.contains("leak detected"), "{fault}: {err}");
    }
    // And on a clean run (gpu-allocator reports leaks when the device goes).
    let out = dir.path().join("clean.exr");
    let mut args = ORBIT.to_vec();
    args.extend(["--output", out.to_str().expect("utf8")]);
    let o = flexblock(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("leak detected"), "{}", stderr(&o));
}

/// `prep --brick N` with N not a multiple of 8 writes a store that
/// partitions but cannot render: prep says so, naming the flag and what
/// to give instead, and render refuses it naming the brick size.
#[test]
fn a_brick_size_that_cannot_render_is_named_at_prep() {
    let dir = tempfile::tempdir().expect("dir");
    let store = dir.path().join("b12.store");
    let o = flexblock(&[
        "prep",
        "--demo-size",
        "40",
        "--brick",
        "12",
        "--levels",
        "2",
        "--nonzero",
        "--out",
        store.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("--brick 12 is not a multiple of 8") && e.contains("--levels"),
        "{e}"
    );
    let out = dir.path().join("x.exr");
    let o = flexblock(&[
        "render",
        "--store",
        store.to_str().expect("utf8"),
        "-o",
        out.to_str().expect("utf8"),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("multiple of 8"), "{}", stderr(&o));
}
