//! `partition --method auto` against what the partitions *measure*: on two
//! built volumes, each with a family of methods that must lose by its
//! construction, every tree method is timed in the same interleaved
//! rounds (median of 3 per view) beside a calibration fitted in those
//! rounds (`--calibrate --measure`), and auto's pick — made before any of
//! them was timed — must measure fastest, or within the rounds' noise of
//! the fastest, and faster than every method of the family that must
//! lose. (Measured here the losers took 1.3–1.45× the pick on a quiet host
//! and 1.15× on a loaded one: the margin is the volumes' structure, the
//! assertion only its direction, so that the host's load cannot fail it.)
//!
//! The volumes (128³, 16³ bricks, default TF over [1, 200]; 70 is
//! translucent, so a ray crosses all of it; 1 is transparent but stored):
//! - *corner*: a translucent 56³ cube in one corner, the rest 1 (the store
//!   keeps the whole box). A grid (and kd, slab-kd, which split stored
//!   bricks, all alike here) leaves the cube on one node of 4; walls
//!   balance work under the TF and split it.
//! - *halves*: a translucent 64³ cube at the centre; around it the x < 64
//!   half is 1 (stored, transparent), the rest empty. The 2D grid cuts the
//!   box at its centre, through the cube: balanced. kd and slab-kd cut at
//!   the stored bricks' median, near the cube's x < 64 face: one side of
//!   the cut gets most of the cube.

mod common;

use common::{flexblock, flexblock_one_thread, prep_u8, s, stderr};
use std::path::{Path, PathBuf};

const N: usize = 128;

/// Preps a 128³ u8 volume whose voxel (x, y, z) is `f(x, y, z)`.
fn built_store(dir: &Path, name: &str, f: impl Fn(usize, usize, usize) -> u8) -> PathBuf {
    let mut v = vec![0u8; N * N * N];
    for z in 0..N {
        for y in 0..N {
            for x in 0..N {
                v[(z * N + y) * N + x] = f(x, y, z);
            }
        }
    }
    // The TF's range: one voxel at the top of it.
    v[N * N * N - 1] = 200;
    let raw = dir.join(format!("{name}.raw"));
    std::fs::write(&raw, &v).expect("raw");
    let store = dir.join(format!("{name}.store"));
    prep_u8(&raw, "128x128x128", &store);
    store
}

/// Calibrates, then measures every tree method and auto at 4 nodes in one
/// command that calibrates again in the same rounds; the rows by method.
fn measured_rows(store: &Path, dir: &Path) -> Vec<serde_json::Value> {
    let common = [
        "--calibrate-nodes",
        "2,8",
        "--views",
        "4",
        "--size",
        "128x128",
    ];
    let mut args = vec!["partition", "--store", s(store), "--calibrate"];
    args.extend(common);
    let o = flexblock(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.join("parts");
    let mut args = vec![
        "partition",
        "--store",
        s(store),
        "--nodes",
        "4",
        "--method",
        "auto",
        "--measure",
        "--calibrate",
        "--json",
        "--out",
        s(&out),
    ];
    args.extend(common);
    let o = flexblock_one_thread(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("calibrated in the same rounds"),
        "{}",
        stderr(&o)
    );
    serde_json::from_slice(&o.stdout).expect("json")
}

/// `method`'s measured (computed parallel) frame time and rounds' CV.
fn measured(rows: &[serde_json::Value], method: &str) -> (f64, f64) {
    let r = rows
        .iter()
        .find(|r| r["method"] == method)
        .unwrap_or_else(|| panic!("{method} in {rows:?}"));
    let ms = r["parallel_ms_computed"].as_f64().expect("measured");
    let cv = r["repeat_cv"].as_f64().expect("cv");
    assert!(ms > 0.0 && cv.is_finite(), "{r}");
    (ms, cv)
}

/// Auto's pick measures fastest or within max(10 %, 3 × its CV) of the
/// fastest tree method, and every method in `losers` measures slower than
/// the pick. Returns the pick.
fn check(rows: &[serde_json::Value], losers: &[&str]) -> String {
    let auto = rows.last().expect("the auto row");
    assert_eq!(auto["method"], "auto");
    let pick = auto["auto"]["method"].as_str().expect("pick").to_string();
    let (pick_ms, cv) = measured(rows, &pick);
    let table: Vec<(String, f64)> = rows[..rows.len() - 1]
        .iter()
        .map(|r| {
            let m = r["method"].as_str().expect("method").to_string();
            let ms = measured(rows, &m).0;
            (m, ms)
        })
        .collect();
    println!("auto picked {pick}; measured {table:?}, CV {cv:.3}");
    let fastest = table.iter().map(|t| t.1).fold(f64::INFINITY, f64::min);
    let tolerance = 0.10f64.max(3.0 * cv);
    assert!(
        pick_ms <= fastest * (1.0 + tolerance),
        "auto's {pick} {pick_ms:.2} ms vs fastest {fastest:.2} ms (tolerance {tolerance:.3}): {table:?}"
    );
    for l in losers {
        let ms = measured(rows, l).0;
        assert!(
            ms > pick_ms,
            "{l} {ms:.2} ms should measure slower than auto's {pick} {pick_ms:.2} ms: {table:?}"
        );
    }
    pick
}

#[test]
fn auto_picks_what_measures_fastest_on_two_built_volumes() {
    let dir = tempfile::tempdir().expect("dir");
    // Corner: every method that cuts the box or the stored bricks leaves
    // the cube on one node; moving walls must win.
    let corner = built_store(dir.path(), "corner", |x, y, z| {
        if x < 56 && y < 56 && z < 56 {
            70
        } else {
            1
        }
    });
    let rows = measured_rows(&corner, dir.path());
    let pick = check(&rows, &["grid", "grid-3d", "kd", "slab-kd"]);
    assert_eq!(pick, "moving-walls");
    // Halves: the grid's centre cut splits the visible cube; kd and
    // slab-kd follow the stored bricks and must lose.
    let halves = built_store(dir.path(), "halves", |x, y, z| {
        let inside = |v: usize| (32..96).contains(&v);
        if inside(x) && inside(y) && inside(z) {
            70
        } else if x < 64 {
            1
        } else {
            0
        }
    });
    let rows = measured_rows(&halves, dir.path());
    let pick = check(&rows, &["kd", "slab-kd"]);
    assert!(!pick.contains("kd"), "{pick}");
}
