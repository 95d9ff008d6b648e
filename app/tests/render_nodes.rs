//! `flexblock render --nodes` end to end: every tree method at the node
//! counts it supports writes the EXR of the one-node render (early
//! termination off, budgets forcing multipass), by chain and by tree
//! compositing, and from a partition file; methods and files that cannot
//! be rendered are clear errors.

mod common;

use common::{demo_store, flexblock, flexblock_one_thread, prep_u8, rmse, s, stderr, view_args};
use std::path::Path;

fn render(store: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = view_args(store, out);
    args.extend_from_slice(extra);
    flexblock(&args)
}

#[test]
fn every_tree_method_writes_the_one_node_image() {
    let dir = tempfile::tempdir().expect("dir");
    let store = demo_store(dir.path());
    let one = dir.path().join("one.exr");
    let o = render(&store, &one, &["--device-memory", "64K"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for (method, n) in [
        ("walls", "8"),
        ("grid", "3"),
        ("grid-3d", "8"),
        ("kd", "4"),
        ("slab-kd", "5"),
    ] {
        for composite in ["chain", "tree"] {
            let out = dir.path().join(format!("{method}-{n}-{composite}.exr"));
            let o = render(
                &store,
                &out,
                &[
                    "--nodes",
                    n,
                    "--method",
                    method,
                    "--composite",
                    composite,
                    "--device-memory",
                    "512K",
                ],
            );
            let err = stderr(&o);
            assert!(o.status.success(), "{method} {n}: {err}");
            assert!(
                err.contains("GPU ms") && err.contains("composite ("),
                "{err}"
            );
            assert!(
                err.contains("parallel GPU") && err.contains("computed"),
                "{err}"
            );
            let e = rmse(&out, &one);
            println!("{method} N={n} {composite}: RMSE {e:.3e}");
            assert!(e < 1e-6, "{method} N={n} {composite}: RMSE {e:.3e}");
        }
    }
}

#[test]
fn a_partition_file_renders_and_bad_partitions_are_clear_errors() {
    let dir = tempfile::tempdir().expect("dir");
    let store = demo_store(dir.path());
    let parts = dir.path().join("parts");
    let o = flexblock(&[
        "partition",
        "--store",
        s(&store),
        "--nodes",
        "4",
        "--method",
        "slab-kd,grouping",
        "--out",
        s(&parts),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let one = dir.path().join("one.exr");
    assert!(render(&store, &one, &[]).status.success());
    let file = parts.join("slab-kd-4.json");
    let out = dir.path().join("file.exr");
    let o = render(&store, &out, &["--partition", s(&file)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(rmse(&out, &one) < 1e-6);
    // Wrong node count, a grouping file, kd at 3 nodes, grouping by method.
    let o = render(&store, &out, &["--partition", s(&file), "--nodes", "3"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("slab-kd-4.json") && stderr(&o).contains("--nodes"),
        "{}",
        stderr(&o)
    );
    // A grouping file renders orthographic views (and names itself when
    // its node count disagrees).
    let g = parts.join("grouping-4.json");
    let o = render(
        &store,
        &out,
        &["--partition", s(&g), "--projection", "orthographic"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let o = render(
        &store,
        &out,
        &[
            "--partition",
            s(&g),
            "--nodes",
            "2",
            "--projection",
            "orthographic",
        ],
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("grouping-4.json"), "{}", stderr(&o));
    let o = render(&store, &out, &["--nodes", "3", "--method", "kd"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("power-of-two"), "{}", stderr(&o));
    let o = render(&store, &out, &["--nodes", "2", "--method", "nonsense"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unknown --method"), "{}", stderr(&o));
}

#[test]
fn calibration_writes_a_profile_that_partitioning_reads() {
    let dir = tempfile::tempdir().expect("dir");
    let store = demo_store(dir.path());
    let profile = dir.path().join("profile.json");
    let o = flexblock(&[
        "partition",
        "--store",
        s(&store),
        "--calibrate",
        "--calibrate-nodes",
        "8",
        "--views",
        "4",
        "--size",
        "32x32",
        "--profile",
        s(&profile),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("held out"), "{}", stderr(&o));
    let text = std::fs::read_to_string(&profile).expect("profile");
    assert!(text.contains("flexblock-cost-profile"), "{text}");
    let o = flexblock(&[
        "partition",
        "--store",
        s(&store),
        "--nodes",
        "4",
        "--method",
        "moving-walls,slab-kd",
        "--one-cell-per-node",
        "--profile",
        s(&profile),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    for r in rows.as_array().expect("rows") {
        assert!(r["predicted_ms"].as_f64().is_some_and(|v| v > 0.0), "{r}");
        assert!(
            r["max_over_mean_work"].as_f64().is_some_and(|v| v >= 1.0),
            "{r}"
        );
        assert_eq!(r["predicted_by"], "profile");
    }
    let walls = &rows[0];
    assert_eq!(walls["cells"], 4, "one cell per node: {walls}");
    // Measured: the computed parallel time (from node times on one device)
    // and, with each node on its own thread and device, the measured one.
    let grid = [
        "partition",
        "--store",
        s(&store),
        "--nodes",
        "2",
        "--method",
        "grid",
    ];
    let mut args = grid.to_vec();
    args.extend([
        "--measure",
        "--drift-reference",
        "--views",
        "4",
        "--size",
        "32x32",
    ]);
    args.extend(["--profile", s(&profile), "--json"]);
    let o = flexblock_one_thread(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let r = &rows[0];
    assert!(
        r["parallel_ms_computed"].as_f64().is_some_and(|v| v > 0.0),
        "{r}"
    );
    // The drift reference: rendered beside every view, its own error and
    // the partition's relative to it.
    for k in [
        "reference_ms",
        "reference_drift",
        "view_prediction_error_vs_reference",
    ] {
        assert!(r[k].as_f64().is_some_and(f64::is_finite), "{k}: {r}");
    }
    assert!(r["reference_ms"].as_f64().is_some_and(|v| v > 0.0), "{r}");
    let on = r["parallel_ms_measured_on"].as_str().expect("labelled");
    if std::thread::available_parallelism().map_or(1, |c| c.get()) >= 2 {
        assert!(
            r["parallel_ms_measured"].as_f64().is_some_and(|v| v > 0.0),
            "{r}"
        );
        assert!(on.starts_with("measured: 2 threads"), "{on}");
    } else {
        assert!(
            r["parallel_ms_measured"].is_null() && on.starts_with("not measured"),
            "{r}"
        );
    }
    // Calibrated in the same rounds as the measurement: a profile that is
    // not there yet is written, and the partition is predicted by it on the
    // very views it was measured on.
    let refit = dir.path().join("refit.json");
    let mut args = grid.to_vec();
    args.extend(["--measure", "--calibrate", "--calibrate-nodes", "8"]);
    args.extend([
        "--views",
        "4",
        "--size",
        "32x32",
        "--profile",
        s(&refit),
        "--json",
    ]);
    let o = flexblock(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("calibrated in the same rounds"),
        "{}",
        stderr(&o)
    );
    let text = std::fs::read_to_string(&refit).expect("the refitted profile");
    assert!(text.contains("per_lookup_ms"), "{text}");
    let rows: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let r = &rows[0];
    for k in [
        "predicted_held_out_ms",
        "view_prediction_error",
        "repeat_cv",
    ] {
        assert!(r[k].as_f64().is_some_and(f64::is_finite), "{k}: {r}");
    }
    // A missing or foreign profile names the file.
    for bad in [dir.path().join("missing.json"), store.join("manifest.json")] {
        let mut args = grid.to_vec();
        args.extend(["--profile", s(&bad)]);
        let o = flexblock(&args);
        assert!(!o.status.success());
        let name = bad.file_name().and_then(|n| n.to_str()).expect("name");
        assert!(stderr(&o).contains(name), "{}", stderr(&o));
    }
}

#[test]
fn brick_grouping_renders_orthographic_views_only() {
    let dir = tempfile::tempdir().expect("dir");
    let store = demo_store(dir.path());
    let ortho = ["--projection", "orthographic"];
    let one = dir.path().join("one.exr");
    assert!(render(&store, &one, &ortho).status.success());
    let out = dir.path().join("grouping.exr");
    let mut args = ortho.to_vec();
    args.extend(["--nodes", "3", "--method", "grouping"]);
    let o = render(&store, &out, &args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("brick grouping"), "{}", stderr(&o));
    // Samples outside every coarse brick with data are not rendered; in
    // the demo no such sample is visible, so the image is the one-node one.
    let e = rmse(&out, &one);
    println!("grouping N=3: RMSE {e:.3e}");
    assert!(e < 1e-6, "RMSE {e:.3e}");
    let o = render(&store, &out, &["--nodes", "3", "--method", "grouping"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("orthographic views only"),
        "{}",
        stderr(&o)
    );
}

/// `--method auto` on `partition` and `render --nodes`: every tree method
/// scored by the calibrated profile's view predictor, the lowest predicted
/// kept. On a volume whose visible data is one corner cube (the rest
/// transparent under the TF, so the store keeps the whole box), a grid puts
/// the cube on one node; auto picks a method that splits it, predicted
/// well below the grid. Without a profile auto names --calibrate.
#[test]
fn auto_picks_the_partition_predicted_fastest() {
    let dir = tempfile::tempdir().expect("dir");
    let n = 64usize;
    let mut v = vec![1u8; n * n * n];
    for z in 0..24 {
        for y in 0..24 {
            for x in 0..24 {
                v[(z * n + y) * n + x] = 200;
            }
        }
    }
    let raw = dir.path().join("corner.raw");
    std::fs::write(&raw, &v).expect("raw");
    let store = dir.path().join("corner.store");
    prep_u8(&raw, "64x64x64", &store);
    // No profile yet: auto says how to make one.
    let o = flexblock(&[
        "partition",
        "--store",
        s(&store),
        "--nodes",
        "4",
        "--method",
        "auto",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--calibrate"), "{}", stderr(&o));
    let o = flexblock(&[
        "partition",
        "--store",
        s(&store),
        "--calibrate",
        "--calibrate-nodes",
        "2,8",
        "--views",
        "4",
        "--size",
        "32x32",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("view fit"), "{}", stderr(&o));
    let profile: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(store.join("cost-profile.json")).expect("profile"),
    )
    .expect("json");
    for k in [
        "per_image_ms",
        "per_pixel_ms",
        "per_sample_ms",
        "held_out_error",
        "held_out_cv",
    ] {
        assert!(
            profile["view"][k].as_f64().is_some_and(f64::is_finite),
            "{k}: {profile}"
        );
    }
    let out = dir.path().join("parts");
    let o = flexblock(&[
        "partition",
        "--store",
        s(&store),
        "--nodes",
        "4",
        "--method",
        "auto",
        "--views",
        "4",
        "--size",
        "32x32",
        "--json",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).expect("json");
    let auto = rows.last().expect("the auto row");
    assert_eq!(auto["method"], "auto");
    let chosen = auto["auto"]["method"].as_str().expect("method");
    let predicted = |m: &str| {
        rows.iter()
            .find(|r| r["method"] == m)
            .and_then(|r| r["predicted_view_ms"].as_f64())
            .unwrap_or_else(|| panic!("{m}: predicted_view_ms in {rows:?}"))
    };
    let best = rows[..rows.len() - 1]
        .iter()
        .map(|r| predicted(r["method"].as_str().expect("method")))
        .fold(f64::INFINITY, f64::min);
    assert_eq!(predicted(chosen), best, "auto keeps the lowest prediction");
    assert_eq!(auto["auto"]["predicted_ms"].as_f64(), Some(best));
    assert_ne!(auto["auto"]["runner_up"], chosen);
    // The grid leaves the cube on one node (at 32² a node image's fixed
    // cost is most of its time, so the margin is small).
    assert_ne!(chosen, "grid");
    assert!(
        best < predicted("grid"),
        "{chosen} {best:.2} ms vs grid {:.2} ms",
        predicted("grid")
    );
    assert!(out.join("auto-4.json").is_file());
    // render --nodes --method auto reads the store's profile.
    let exr = dir.path().join("auto.exr");
    let o = render(&store, &exr, &["--nodes", "4", "--method", "auto"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("auto: "), "{}", stderr(&o));
}
