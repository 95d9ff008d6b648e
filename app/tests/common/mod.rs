//! Shared by the CLI test binaries: run the built `flexblock` (validation
//! on unless `FLEXBLOCK_VALIDATION` says otherwise) and read its stderr.

use std::process::{Command, Output};

/// Runs `flexblock` with `args`.
pub fn flexblock(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flexblock"))
        .args(args)
        .env(
            "FLEXBLOCK_VALIDATION",
            std::env::var("FLEXBLOCK_VALIDATION").unwrap_or("1".into()),
        )
        .output()
        .expect("run flexblock")
}

/// [`flexblock`] with one lavapipe thread per device (`LP_NUM_THREADS=1`):
/// for measurements, whose node images are timed one at a time.
#[allow(dead_code)]
pub fn flexblock_one_thread(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flexblock"))
        .args(args)
        .env("LP_NUM_THREADS", "1")
        .env(
            "FLEXBLOCK_VALIDATION",
            std::env::var("FLEXBLOCK_VALIDATION").unwrap_or("1".into()),
        )
        .output()
        .expect("run flexblock")
}

/// The run's stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A path as the `&str` an argument list takes.
#[allow(dead_code)] // not every test binary uses every helper
pub fn s(p: &std::path::Path) -> &str {
    p.to_str().expect("utf8 path")
}

/// `prep`s the demo volume (48³, bricks of 16, nonzero voxels) into
/// `dir/demo.store`.
#[allow(dead_code)]
pub fn demo_store(dir: &std::path::Path) -> std::path::PathBuf {
    demo_store_as(&dir.join("demo.store"), &[])
}

/// [`demo_store`] into `store`, with `extra` arguments to `prep` (e.g.
/// `--levels 0`).
#[allow(dead_code)]
pub fn demo_store_as(store: &std::path::Path, extra: &[&str]) -> std::path::PathBuf {
    let mut args = vec!["prep", "--demo-size", "48", "--brick", "16", "--nonzero"];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", s(store)]);
    let o = flexblock(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    store.to_path_buf()
}

/// `prep`s a raw u8 volume of `dims` (`WxHxD`) into `store` (bricks of
/// 16, nonzero voxels kept).
#[allow(dead_code)]
pub fn prep_u8(raw: &std::path::Path, dims: &str, store: &std::path::Path) {
    let o = flexblock(&[
        "prep",
        s(raw),
        "--dims",
        dims,
        "--voxel",
        "u8",
        "--nonzero",
        "--brick",
        "16",
        "--out",
        s(store),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// RMSE between two EXR files of the same size.
#[allow(dead_code)]
pub fn rmse(a: &std::path::Path, b: &std::path::Path) -> f64 {
    let a = flexblock_raytrace::Image::read_exr(a).expect("read");
    let b = flexblock_raytrace::Image::read_exr(b).expect("read");
    a.compare(&b).expect("same size").0
}

/// `render` of `store` into `out` with the CLI tests' view: 40×36, shaded,
/// exact gradients, early termination off, azimuth 37°, elevation −25°.
#[allow(dead_code)]
pub fn view_args<'a>(store: &'a std::path::Path, out: &'a std::path::Path) -> Vec<&'a str> {
    vec![
        "render",
        "--store",
        s(store),
        "--ert",
        "1",
        "--size",
        "40x36",
        "--shading",
        "--gradient",
        "exact",
        "--azimuth",
        "37",
        "--elevation",
        "-25",
        "-o",
        s(out),
    ]
}

/// Runs `flexblock` with `args` (validation off, output dropped) and kills
/// it with SIGKILL after `after`; true when it was killed before finishing.
#[allow(dead_code)]
pub fn killed_after(args: &[&str], after: std::time::Duration) -> bool {
    let mut child = Command::new(env!("CARGO_BIN_EXE_flexblock"))
        .args(args)
        .env("FLEXBLOCK_VALIDATION", "0")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn flexblock");
    std::thread::sleep(after);
    let killed = matches!(child.try_wait(), Ok(None));
    if killed {
        child.kill().expect("kill -9");
    }
    child.wait().expect("wait");
    killed
}
