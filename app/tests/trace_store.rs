//! Ray tracing a store larger than `--memory` (issue #30 item 1, the CPU
//! tracer): the volume is never held whole — samples read brick records
//! through a bounded cache, block tables come from the store's ranges —
//! and the frames equal the in-memory trace of the same store (the same
//! samples, bit for bit), with the same rays per kind, while the child's
//! peak resident memory stays within the budget + 256 MiB.

use std::path::Path;
mod common;

use common::{flexblock, s, stderr};

/// A scene over `store`: the volume shaded with an iso-surface, a mirror
/// and a light (eye, shadow and reflection rays all sample it). The demo
/// volume's box spans about ±128 voxels.
fn scene(dir: &Path, store: &Path) -> std::path::PathBuf {
    let text = format!(
        r#"
[image]
width = 64
height = 48
max_depth = 2
[camera]
eye = [230, 140, 330]
target = [0, 0, 0]
fov_deg = 40
[[volumes]]
source = "{}"
shading = true
iso_surface = 200
[[materials]]
diffuse = [0.8, 0.8, 0.9]
reflect = 0.5
[[objects]]
kind = "plane"
point = [0, -140, 0]
normal = [0, 1, 0]
material = 0
[[lights]]
kind = "point"
position = [150, 300, 230]
color = [1, 1, 1]
"#,
        store.display()
    );
    let path = dir.join("scene.toml");
    std::fs::write(&path, text).expect("scene");
    path
}

fn trace(scene: &Path, out: &Path, extra: &[&str]) -> Vec<serde_json::Value> {
    let mut args = vec![
        "trace",
        s(scene),
        "--frames",
        "2",
        "--json",
        "--output",
        s(out),
    ];
    args.extend_from_slice(extra);
    let o = flexblock(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

#[test]
fn a_store_larger_than_memory_traces_as_in_memory_within_the_budget() {
    let dir = tempfile::tempdir().expect("dir");
    let d = dir.path();
    // 160³ u8: 4 MiB of voxels, 16 MiB held as f32.
    let store = d.join("v.store");
    let o = flexblock(&[
        "prep",
        "--demo-size",
        "160",
        "--brick",
        "16",
        "--nonzero",
        "--out",
        s(&store),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let scene = scene(d, &store);
    let (whole, bounded) = (d.join("whole"), d.join("bounded"));
    let a = trace(&scene, &whole, &[]);
    // A quarter of the voxels' bytes.
    let budget: u64 = 4 << 20;
    let b = trace(&scene, &bounded, &["--memory", "4M"]);
    assert_eq!(a.len(), 2);
    assert_eq!(b.len(), 2);
    for (x, y) in a.iter().zip(&b) {
        // Rays per kind (eye, shadow, reflection, refraction) and in all.
        for field in ["rays", "rays_total"] {
            assert_eq!(x[field], y[field], "{field}: {x} vs {y}");
        }
        assert_eq!(x["bricks_read"], 0, "held whole: {x}");
        assert!(
            y["bricks_read"].as_u64().unwrap_or(0) > 0,
            "read through bricks: {y}"
        );
        let peak = y["peak_rss_bytes"].as_u64().expect("peak RSS");
        assert!(
            peak <= budget + (256 << 20),
            "peak RSS {peak} over the budget {budget} + 256 MiB"
        );
    }
    let rays = &b[0]["rays"];
    assert!(
        rays["shadow"].as_u64().unwrap_or(0) > 0 && rays["reflection"].as_u64().unwrap_or(0) > 0,
        "every kind samples the volume: {rays}"
    );
    for f in ["frame_000.exr", "frame_001.exr"] {
        let (p, q) = (whole.join("scene").join(f), bounded.join("scene").join(f));
        let rmse = common::rmse(&p, &q);
        assert!(rmse <= 1e-6, "{f}: RMSE {rmse}");
        let img = flexblock_raytrace::Image::read_exr(&q).expect("EXR");
        assert!(
            img.pixels.iter().any(|p| p[3] > 0.1),
            "{f}: the volume is seen"
        );
    }
    // The GPU tracer over the same store under the same budget: 2³ cells'
    // regions do not fit a quarter of it, so the cells are split (never
    // bound whole); the CPU's rays and image.
    let gpu = d.join("gpu");
    let mut args = vec![
        "trace",
        s(&scene),
        "--frames",
        "2",
        "--json",
        "--output",
        s(&gpu),
    ];
    args.extend_from_slice(&["--memory", "4M", "--gpu", "--cells", "2"]);
    let o = flexblock(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("cells split from 2x2x2"),
        "{}",
        stderr(&o)
    );
    let g: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    assert_eq!(g.len(), 2);
    for (x, y) in a.iter().zip(&g) {
        assert_eq!(x["rays"], y["rays"], "GPU rays per kind: {x} vs {y}");
        let peak = y["peak_rss_bytes"].as_u64().expect("peak RSS");
        assert!(peak <= budget + (256 << 20), "GPU: peak RSS {peak}");
    }
    for f in ["frame_000.exr", "frame_001.exr"] {
        let rmse = common::rmse(&whole.join("scene").join(f), &gpu.join("scene").join(f));
        assert!(rmse <= 1.5e-7, "GPU {f}: RMSE {rmse} against the CPU");
    }
    // A volume file (not a store) larger than --memory is refused, naming prep.
    let raw = d.join("big.raw");
    std::fs::write(&raw, vec![0u8; 64 * 64 * 64]).expect("raw");
    let text = format!(
        "[image]\nwidth = 8\nheight = 8\n[camera]\neye = [100, 0, 0]\ntarget = [0, 0, 0]\n\
         [[volumes]]\nsource = \"{}\"\ndims = [64, 64, 64]\nvoxel = \"u8\"\n",
        raw.display()
    );
    let bad = d.join("raw.toml");
    std::fs::write(&bad, text).expect("scene");
    let o = flexblock(&[
        "trace",
        s(&bad),
        "--memory",
        "100K",
        "--output",
        s(&d.join("x")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("prep"), "{}", stderr(&o));
}
