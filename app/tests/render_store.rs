//! `flexblock render` from bricks end to end: a store renders in several
//! passes under a small `--device-memory`; a version-1 copy of the store
//! renders the same image; lying headers and budgets below one slot are
//! clear errors naming the file, the size and the flag, never an abort.

use std::path::Path;
mod common;

use common::{demo_store, flexblock, s, stderr};
use std::process::Output;

fn frame_lines(o: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .filter(|v: &serde_json::Value| v.get("frame").is_some())
        .collect()
}

#[test]
fn store_renders_in_several_passes_and_a_v1_store_renders_the_same() {
    let dir = tempfile::tempdir().expect("dir");
    let store = demo_store(dir.path());
    let render = |out: &Path| {
        flexblock(&[
            "render",
            "--store",
            s(&store),
            "--device-memory",
            "64K",
            "--size",
            "40x32",
            "--shading",
            "--frames",
            "2",
            "--orbit-deg",
            "20",
            "--json",
            "-o",
            s(out),
        ])
    };
    let a = dir.path().join("v2.exr");
    let o = render(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    let frames = frame_lines(&o);
    assert_eq!(frames.len(), 2);
    for f in &frames {
        let st = &f["stats"];
        assert!(
            st["passes"].as_u64().is_some_and(|p| p > 2),
            "several passes: {st}"
        );
        assert_eq!(st["earlier_pass_hits"], 0);
        assert_eq!(f["validation_messages"], 0);
        assert!(st["pool_bytes"].as_u64().is_some_and(|b| b <= 64 << 10));
    }

    // The same store as version 1: no brick records, bricks cut from rows.
    let mpath = store.join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&mpath).expect("read")).expect("json");
    m["version"] = 1.into();
    let obj = m.as_object_mut().expect("object");
    obj.remove("records");
    obj.remove("ranges");
    std::fs::write(&mpath, serde_json::to_vec(&m).expect("json")).expect("write");
    std::fs::remove_file(store.join("bricks.bin")).expect("rm");
    std::fs::remove_file(store.join("ranges.bin")).expect("rm");
    let b = dir.path().join("v1.exr");
    let o = render(&b);
    assert!(o.status.success(), "{}", stderr(&o));
    let ia = flexblock_raytrace::Image::read_exr(&a).expect("v2 EXR");
    let ib = flexblock_raytrace::Image::read_exr(&b).expect("v1 EXR");
    assert!(ia.pixels.iter().any(|p| p[3] > 0.0));
    assert_eq!(
        ia.pixels, ib.pixels,
        "v1 and v2 stores render the same image"
    );
}

#[test]
fn header_claiming_more_than_memory_is_a_clear_error() {
    let dir = tempfile::tempdir().expect("dir");
    let nrrd = dir.path().join("liar.nrrd");
    let mut bytes =
        b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4096 4096 4096\nencoding: raw\n\n".to_vec();
    bytes.extend_from_slice(&[1u8; 1000]);
    std::fs::write(&nrrd, bytes).expect("write");
    let o = flexblock(&["render", s(&nrrd), "-o", s(&dir.path().join("x.exr"))]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "an error, not an abort: {e}");
    assert!(
        e.contains("liar.nrrd") && (e.contains("--memory") || e.contains("bytes")),
        "{e}"
    );
}

#[test]
fn volume_larger_than_memory_names_prep_and_device_memory_below_a_slot_names_the_flag() {
    let dir = tempfile::tempdir().expect("dir");
    let raw = dir.path().join("v.raw");
    std::fs::write(&raw, vec![9u8; 64 * 64 * 64]).expect("write");
    let base = ["render", s(&raw), "--dims", "64x64x64", "--voxel", "u8"];
    let out = dir.path().join("x.exr");
    let o = flexblock(&[&base[..], &["--memory", "100K", "-o", s(&out)]].concat());
    let e = stderr(&o);
    assert!(!o.status.success());
    assert!(
        e.contains("v.raw") && e.contains("--memory") && e.contains("prep"),
        "{e}"
    );
    let o = flexblock(&[&base[..], &["--device-memory", "1K", "-o", s(&out)]].concat());
    let e = stderr(&o);
    assert!(!o.status.success());
    assert!(e.contains("--device-memory") && e.contains("slot"), "{e}");
    assert!(!out.exists());
}

/// `render --lod N` from the levels `prep` wrote: the JSON of every frame
/// and the EXR name the level; a coarser level samples less and uploads
/// less; `--nodes 3` at a level equals one node; a level the store lacks
/// is an error naming the levels there are and `flexblock pyramid`.
#[test]
fn render_lod_renders_a_level_and_names_it() {
    let dir = tempfile::tempdir().expect("dir");
    let store = common::demo_store(dir.path());
    let run = |lod: &str, extra: &[&str], out: &Path| {
        let mut a = common::view_args(&store, out);
        a.extend_from_slice(&["--lod", lod, "--exact", "--device-memory", "64K", "--json"]);
        a.extend_from_slice(extra);
        flexblock(&a)
    };
    let mut samples = Vec::new();
    for lod in ["0", "1", "2"] {
        let out = dir.path().join(format!("lod{lod}.exr"));
        let o = run(lod, &[], &out);
        assert!(o.status.success(), "{}", stderr(&o));
        let frames = frame_lines(&o);
        assert_eq!(frames[0]["level"].as_u64(), lod.parse().ok());
        assert_eq!(frames[0]["validation_messages"], 0);
        let st = &frames[0]["stats"];
        samples.push((
            st["samples"].as_u64().expect("samples"),
            st["bytes_uploaded"].as_u64().expect("bytes"),
        ));
        let img = flexblock_raytrace::Image::read_exr(&out).expect("EXR");
        assert_eq!(img.metadata.get("level"), Some(lod), "{:?}", img.metadata);
        assert!(img.pixels.iter().any(|p| p[3] > 0.05), "level {lod} draws");
    }
    for w in samples.windows(2) {
        assert!(
            w[1].0 < w[0].0 && w[1].1 < w[0].1,
            "coarser is cheaper: {samples:?}"
        );
    }
    let nodes = dir.path().join("nodes.exr");
    let o = run("1", &["--nodes", "3"], &nodes);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = common::rmse(&nodes, &dir.path().join("lod1.exr"));
    assert!(r <= 1e-6, "three nodes at level 1 vs one: RMSE {r}");
    let o = run("9", &[], &dir.path().join("x.exr"));
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("no level 9") && stderr(&o).contains("flexblock pyramid"),
        "{}",
        stderr(&o)
    );
}

/// `render --lod auto` from the levels `prep` wrote: a still view renders
/// until it converges and says so in every frame's JSON and the EXR; at a
/// bias that wants level 0 everywhere it equals `--lod 0` bit for bit; a
/// store without levels warns and renders level 0; bad values are errors
/// naming the flag.
#[test]
fn render_lod_auto_converges_and_names_its_figures() {
    let dir = tempfile::tempdir().expect("dir");
    let store = common::demo_store(dir.path());
    let run = |extra: &[&str], out: &Path| {
        let mut a = common::view_args(&store, out);
        a.extend_from_slice(&["--exact", "--json"]);
        a.extend_from_slice(extra);
        flexblock(&a)
    };
    let auto = dir.path().join("auto.exr");
    let o = run(
        &[
            "--lod",
            "auto",
            "--device-memory",
            "2M",
            "--stream-bytes",
            "64K",
        ],
        &auto,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let frames = frame_lines(&o);
    assert!(
        frames.len() >= 2,
        "the pinned level first, then what it asked for"
    );
    for f in &frames {
        assert_eq!(f["level"], "auto");
        assert_eq!(f["validation_messages"], 0);
        for key in [
            "levels_sampled",
            "lod_requests",
            "lod_requests_dropped",
            "lod_bytes_uploaded",
            "lod_bias",
            "converged",
            "lod_budget_limited",
            "submit_ms",
        ] {
            assert!(f["stats"].get(key).is_some(), "{key} in {}", f["stats"]);
        }
    }
    let last = &frames[frames.len() - 1]["stats"];
    assert_eq!(last["converged"], true);
    assert_eq!(last["lod_budget_limited"], false);
    assert!(frames[..frames.len() - 1]
        .iter()
        .all(|f| f["stats"]["converged"] == false));
    let summary: serde_json::Value = serde_json::from_str(
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .last()
            .expect("summary"),
    )
    .expect("JSON");
    assert_eq!(summary["converged"], true);
    assert_eq!(
        summary["frames_rendered"].as_u64(),
        Some(frames.len() as u64)
    );
    let img = flexblock_raytrace::Image::read_exr(&auto).expect("EXR");
    assert_eq!(img.metadata.get("lod"), Some("auto"), "{:?}", img.metadata);
    assert_eq!(img.metadata.get("converged"), Some("true"));
    assert!(img.metadata.get("levels_sampled").is_some());
    // Level 0 wanted everywhere: the exact multipass render's bits.
    let fine = dir.path().join("fine.exr");
    let o = run(&["--lod", "auto", "--lod-bias", "-30"], &fine);
    assert!(o.status.success(), "{}", stderr(&o));
    let zero = dir.path().join("zero.exr");
    let o = run(&["--lod", "0", "--device-memory", "64K"], &zero);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(common::rmse(&fine, &zero), 0.0);
    // Bad values name the flag.
    for (args, flag) in [
        (&["--lod", "fast"][..], "--lod"),
        (&["--lod", "auto", "--lod-bias", "nan"][..], "--lod-bias"),
        (&["--lod", "auto", "--lod-bias", "40"][..], "--lod-bias"),
        (&["--lod", "auto", "--max-frames", "0"][..], "--max-frames"),
    ] {
        let o = run(args, &dir.path().join("bad.exr"));
        assert!(!o.status.success(), "{args:?}");
        assert!(stderr(&o).contains(flag), "{args:?}: {}", stderr(&o));
    }
    // Three render nodes converge on the one-node image.
    let nodes = dir.path().join("nodes.exr");
    let o = run(
        &["--lod", "auto", "--device-memory", "2M", "--nodes", "3"],
        &nodes,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_str(
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .last()
            .expect("summary"),
    )
    .expect("JSON");
    assert_eq!(summary["converged"], true, "{summary}");
    let r = common::rmse(&nodes, &auto);
    assert!(r <= 1e-6, "three nodes vs one at --lod auto: RMSE {r}");
    // A store without levels: a warning, then level 0.
    let flat = common::demo_store_as(&dir.path().join("flat.store"), &["--levels", "0"]);
    let mut a = common::view_args(&flat, &fine);
    a.extend_from_slice(&["--exact", "--lod", "auto"]);
    let o = flexblock(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("no pyramid levels"), "{}", stderr(&o));
    assert_eq!(common::rmse(&fine, &zero), 0.0);
}

/// `--clip-box` and `--clip-plane` (voxel coordinates of full resolution):
/// the clipped render in several passes, over two render nodes and at
/// `--lod auto` (level 0 wanted everywhere) equals the one-pass clipped
/// render; the EXR names the clip; bad values name the flag.
#[test]
fn clipping_agrees_across_passes_nodes_and_levels_of_detail() {
    let dir = tempfile::tempdir().expect("dir");
    let store = common::demo_store(dir.path());
    let clip = [
        "--clip-box",
        "6.5:40,0:47,9.25:44",
        "--clip-plane",
        "1,1,0,60",
    ];
    let run = |extra: &[&str], out: &Path| {
        let mut a = common::view_args(&store, out);
        a.extend_from_slice(&["--exact"]);
        a.extend_from_slice(&clip);
        a.extend_from_slice(extra);
        flexblock(&a)
    };
    let one = dir.path().join("one.exr");
    let o = run(&[], &one);
    assert!(o.status.success(), "{}", stderr(&o));
    let img = flexblock_raytrace::Image::read_exr(&one).expect("EXR");
    assert!(img
        .metadata
        .get("clip")
        .is_some_and(|c| c.contains("box") && c.contains("plane")));
    let whole = dir.path().join("whole.exr");
    let mut a = common::view_args(&store, &whole);
    a.push("--exact");
    assert!(flexblock(&a).status.success());
    assert!(
        common::rmse(&one, &whole) > 1e-3,
        "the clip changes the image"
    );
    for (name, extra, bound) in [
        ("passes", &["--device-memory", "64K"][..], 0.0),
        ("nodes", &["--nodes", "2"][..], 1e-6),
        ("auto", &["--lod", "auto", "--lod-bias", "-30"][..], 0.0),
    ] {
        let out = dir.path().join(format!("{name}.exr"));
        let o = run(extra, &out);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let r = common::rmse(&out, &one);
        assert!(
            r <= bound,
            "{name}: RMSE {r} against the one-pass clipped render"
        );
    }
    for (args, flag) in [
        (&["--clip-box", "5:2,0:1,0:1"][..], "--clip-box"),
        (&["--clip-box", "0:1,0:1"][..], "--clip-box"),
        (&["--clip-plane", "0,0,0,4"][..], "--clip-plane"),
        (&["--clip-plane", "1,2,nan,4"][..], "--clip-plane"),
    ] {
        let bad = dir.path().join("bad.exr");
        let mut a = common::view_args(&store, &bad);
        a.extend_from_slice(args);
        let o = flexblock(&a);
        assert!(!o.status.success(), "{args:?}");
        assert!(stderr(&o).contains(flag), "{args:?}: {}", stderr(&o));
    }
}

/// `--node-colours`: each node's cells in its own colour, opacity kept —
/// the alpha channel equals the plain render's, colours differ, and two
/// nodes' colours both appear; without `--nodes` it is refused by name.
#[test]
fn node_colours_tint_each_nodes_cells_and_keep_opacity() {
    let dir = tempfile::tempdir().expect("dir");
    let store = common::demo_store(dir.path());
    let run = |extra: &[&str], out: &Path| {
        let mut a = common::view_args(&store, out);
        a.extend_from_slice(&["--exact", "--nodes", "2", "--method", "grid"]);
        a.extend_from_slice(extra);
        flexblock(&a)
    };
    let (plain, tinted) = (dir.path().join("plain.exr"), dir.path().join("tinted.exr"));
    let o = run(&[], &plain);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run(&["--node-colours"], &tinted);
    assert!(o.status.success(), "{}", stderr(&o));
    let a = flexblock_raytrace::Image::read_exr(&plain).expect("EXR");
    let b = flexblock_raytrace::Image::read_exr(&tinted).expect("EXR");
    let mut hues = std::collections::HashSet::new();
    for (p, q) in a.pixels.iter().zip(&b.pixels) {
        assert!((p[3] - q[3]).abs() < 1e-6, "opacity kept: {p:?} {q:?}");
        if q[3] > 0.2 {
            // The dominant channel names the node's hue.
            let c = (0..3).max_by(|&i, &j| q[i].total_cmp(&q[j])).expect("rgb");
            hues.insert(c);
        }
    }
    assert!(hues.len() >= 2, "two nodes' colours: {hues:?}");
    assert!(common::rmse(&plain, &tinted) > 1e-3, "colours differ");
    let mut args = common::view_args(&store, &plain);
    args.push("--node-colours");
    let o = flexblock(&args);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--nodes"), "{}", stderr(&o));
}
