//! Across processes under `mpirun` (docs/algorithms.md §15), built only with
//! the `mpi` feature (the README's test command builds it, and fails if
//! OpenMPI is missing): ranks as render nodes write the EXR of the
//! in-process `--nodes N` render by every exchange, for 2, 3 and 4 ranks,
//! several partitioners, orthographic and perspective; the exchange check
//! passes on real ranks; a rank that fails ends the job with its error.
//!
//! One `timeout`-wrapped `mpirun` per case; every exchange runs in it.
#![cfg(feature = "mpi")]

mod common;

use common::{demo_store, flexblock, rmse, s, stderr, view_args};
use flexblock_raytrace::Image;
use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// Wall-clock bound of one mpirun (a hang fails the test, never blocks it).
const LIMIT_S: u64 = 240;

/// `mpirun -n N flexblock ARGS`, with this machine's recipe: every rank
/// may use every core, one lavapipe and rayon thread each.
fn mpirun(n: usize, args: &[&str]) -> Output {
    mpirun_mpmd(&[(n, args)])
}

/// `mpirun -x NAME=VALUE … -n N flexblock ARGS`: leading `-x` pairs in
/// `args` go to mpirun.
fn mpirun_with(n: usize, args: &[&str]) -> Output {
    let split = args.chunks(2).take_while(|c| c[0] == "-x").count() * 2;
    let (env, rest) = args.split_at(split);
    let mut c = launcher(env);
    c.arg("-n")
        .arg(n.to_string())
        .arg(env!("CARGO_BIN_EXE_flexblock"))
        .args(rest);
    c.output().expect("mpirun runs")
}

/// `timeout LIMIT mpirun` with this machine's recipe and `extra` options.
fn launcher(extra: &[&str]) -> Command {
    let mut c = Command::new("timeout");
    c.arg(LIMIT_S.to_string()).arg("mpirun").args([
        "--allow-run-as-root",
        "--oversubscribe",
        "--bind-to",
        "none",
        "-x",
        "LP_NUM_THREADS=1",
        "-x",
        "RAYON_NUM_THREADS=1",
        "-x",
        "FLEXBLOCK_VALIDATION",
    ]);
    c.args(extra).env(
        "FLEXBLOCK_VALIDATION",
        std::env::var("FLEXBLOCK_VALIDATION").unwrap_or("1".into()),
    );
    c
}

/// `mpirun -n N1 flexblock A1 : -n N2 flexblock A2 …`
fn mpirun_mpmd(parts: &[(usize, &[&str])]) -> Output {
    let mut c = launcher(&[]);
    for (i, (n, args)) in parts.iter().enumerate() {
        if i > 0 {
            c.arg(":");
        }
        c.arg("-n")
            .arg(n.to_string())
            .arg(env!("CARGO_BIN_EXE_flexblock"))
            .args(*args);
    }
    c.output()
        .expect("mpirun runs (OpenMPI installed: scripts/setup.sh)")
}

fn view<'a>(store: &'a Path, out: &'a Path, projection: &'a str) -> Vec<&'a str> {
    let mut args = view_args(store, out);
    args.extend(["--projection", projection, "--device-memory", "512K"]);
    args
}

#[test]
fn ranks_render_the_in_process_nodes_image_by_every_exchange() {
    let dir = tempfile::tempdir().expect("dir");
    let store = demo_store(dir.path());
    let mut cases = Vec::new();
    for n in [2usize, 3, 4] {
        cases.push((n, "slab-kd", "orthographic"));
        cases.push((n, "slab-kd", "perspective"));
        cases.push((
            n,
            if n.is_power_of_two() { "kd" } else { "grid" },
            "perspective",
        ));
    }
    for (n, method, projection) in cases {
        let tag = format!("{method}-{n}-{projection}");
        let reference = dir.path().join(format!("{tag}-nodes.exr"));
        let mut args = view(&store, &reference, projection);
        let ns = n.to_string();
        args.extend(["--nodes", &ns, "--method", method]);
        let o = flexblock(&args);
        assert!(o.status.success(), "{tag} in process: {}", stderr(&o));
        let out = dir.path().join(format!("{tag}-ranks.exr"));
        let mut args = view(&store, &out, projection);
        // The table on stderr for one case, the JSON summary for the rest.
        let json = !(n == 2 && projection == "orthographic");
        args.extend(["--method", method, "--exchange", "direct,swap,radix"]);
        if json {
            args.push("--json");
        }
        let t = Instant::now();
        let o = mpirun(n, &args);
        let err = stderr(&o);
        assert!(o.status.success(), "{tag} under mpirun: {err}");
        println!("{tag}: mpirun {:.1} s", t.elapsed().as_secs_f64());
        assert!(!err.contains("validation message"), "{err}");
        if json {
            let text = String::from_utf8_lossy(&o.stdout);
            let line = text.lines().last().expect("a summary line");
            let summary: serde_json::Value = serde_json::from_str(line).expect("json");
            assert_eq!(summary["ranks"], n, "{text}");
            assert_eq!(summary["validation_messages"], 0, "on every rank: {err}");
            let ranks = summary["last_frame"]["ranks"].as_array().expect("per rank");
            assert_eq!(ranks.len(), n);
            for r in ranks {
                assert_eq!(r["exchanges"].as_array().map(Vec::len), Some(3), "{r}");
            }
        } else {
            assert!(
                err.contains("swap KiB") && err.contains("blend ms"),
                "{err}"
            );
        }
        for exchange in ["direct", "swap", "radix"] {
            let got = dir.path().join(format!("{tag}-ranks-{exchange}.exr"));
            let e = rmse(&got, &reference);
            println!("{tag} {exchange}: RMSE {e:.3e}");
            assert!(
                e < 1e-6,
                "{tag} {exchange}: RMSE {e:.3e} against --nodes {n}"
            );
            let meta = Image::read_exr(&got).expect("read").metadata;
            assert_eq!(meta.get("ranks"), Some(ns.as_str()));
            assert_eq!(meta.get("exchange"), Some(exchange));
        }
    }
}

#[test]
fn the_exchange_check_passes_on_real_ranks() {
    for n in [2usize, 3, 4, 5] {
        let o = mpirun(
            n,
            &[
                "exchange",
                "--check",
                "--sizes",
                "64,97",
                "--images-per-rank",
                "2",
                "--sparse",
                "--repeats",
                "1",
                "--json",
            ],
        );
        assert!(o.status.success(), "{n} ranks: {}", stderr(&o));
        let text = String::from_utf8_lossy(&o.stdout);
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).expect("json line"))
            .collect();
        assert_eq!(lines.len(), 6, "{text}");
        for l in &lines {
            assert_eq!(l["ranks"], n);
            assert!(l["rmse_vs_chain"].as_f64().expect("checked") < 1e-6, "{l}");
        }
    }
}

/// Asserts the job started at `t` failed on its own, not by the timeout;
/// returns its stderr.
fn ended_in_failure(o: &Output, t: Instant) -> String {
    let err = stderr(o);
    assert!(!o.status.success(), "{err}");
    assert_ne!(
        o.status.code(),
        Some(124),
        "the job hung until timeout: {err}"
    );
    assert!(
        t.elapsed() < Duration::from_secs(LIMIT_S),
        "{:?}",
        t.elapsed()
    );
    err
}

#[test]
fn a_rank_with_a_missing_store_ends_the_job_with_its_error() {
    let dir = tempfile::tempdir().expect("dir");
    let store = demo_store(dir.path());
    let out = dir.path().join("x.exr");
    let missing = dir.path().join("no-such.store");
    let good = view(&store, &out, "perspective");
    let bad = view(&missing, &out, "perspective");
    let t = Instant::now();
    let o = mpirun_mpmd(&[(1, &good), (1, &bad)]);
    let err = ended_in_failure(&o, t);
    assert!(
        err.contains("rank 1 of 2") && err.contains("no-such.store"),
        "the failing rank and path are named: {err}"
    );
}

#[test]
fn a_rank_that_panics_ends_the_job_naming_itself() {
    let dir = tempfile::tempdir().expect("dir");
    let store = demo_store(dir.path());
    let out = dir.path().join("x.exr");
    let mut args = vec!["-x", "FLEXBLOCK_PANIC_RANK=2"];
    args.extend(view(&store, &out, "perspective"));
    let t = Instant::now();
    let o = mpirun_with(3, &args);
    let err = ended_in_failure(&o, t);
    assert!(
        err.contains("rank 2 of 3: panicked") && err.contains("panics on purpose"),
        "the panicking rank is named: {err}"
    );
    assert!(!out.exists(), "no frame was written");
}

#[test]
fn a_command_that_does_not_run_across_ranks_says_so() {
    let o = mpirun(2, &["info"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("does not run across ranks"),
        "{}",
        stderr(&o)
    );
}

/// `trace` across 2 and 4 ranks over three frames of an orbit: the
/// single-process image (to the rounding of the ranks' sum), exactly its
/// ray counts by type and its cell-tree (node count); from frame 1 every
/// rank follows the schedule rank 0 planned from the merged tree, and each
/// rank's fetches equal that schedule's replay on the frame's tree
/// (`replay_ranks`, checked against an independent simulation in
/// `raytrace/tests/celltree_ranks.rs`).
#[test]
fn ranks_trace_the_single_process_image_and_counts() {
    let dir = tempfile::tempdir().expect("dir");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/scenes");
    let lines = |o: &Output| -> Vec<serde_json::Value> {
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).expect("a JSON line"))
            .collect()
    };
    for scene in ["tunnel", "lake"] {
        let file = root.join(format!("{scene}.toml"));
        let one = dir.path().join("one");
        let args = |out: &Path, capacity: &str| {
            vec![
                "trace".to_string(),
                s(&file).to_string(),
                "--size".into(),
                "48x40".into(),
                "--cells".into(),
                "2".into(),
                "--capacity".into(),
                capacity.into(),
                "--frames".into(),
                "3".into(),
                "--orbit-deg".into(),
                "15".into(),
                "--json".into(),
                "--output".into(),
                s(out).to_string(),
            ]
        };
        for (n, capacity) in [(2usize, "1"), (4, "2")] {
            let a = args(&one, capacity);
            let a: Vec<&str> = a.iter().map(String::as_str).collect();
            let o = flexblock(&a);
            assert!(o.status.success(), "{}", stderr(&o));
            let single = lines(&o);
            let out = dir.path().join(format!("ranks-{n}"));
            let a = args(&out, capacity);
            let a: Vec<&str> = a.iter().map(String::as_str).collect();
            let o = mpirun(n, &a);
            assert!(o.status.success(), "{scene} on {n} ranks: {}", stderr(&o));
            let ranked = lines(&o);
            assert_eq!(ranked.len(), 3, "{scene} on {n} ranks: three frames");
            for (f, (r, one_frame)) in ranked.iter().zip(&single).enumerate() {
                let what = format!("{scene} on {n} ranks, frame {f}");
                assert_eq!(r["rays"], one_frame["rays"], "{what}: ray counts");
                assert_eq!(
                    r["cell_tree_nodes"], one_frame["cell_tree_nodes"],
                    "{what}: the merged cell-tree"
                );
                assert!(
                    r["rounds"].as_u64().expect("rounds") > 1,
                    "rays crossed ranks"
                );
                assert_eq!(
                    r["fetches_per_rank"], r["fetches_simulated_per_rank"],
                    "{what}: fetches against the schedule's replay"
                );
                let scheduler = r["scheduler"].as_str().expect("scheduler");
                assert_eq!(f == 0, scheduler == "max-work", "{what}: {scheduler}");
                let name = format!("frame_{f:03}.exr");
                let e = rmse(&out.join(scene).join(&name), &one.join(scene).join(&name));
                println!(
                    "{what}: RMSE {e:.3e}, {} rounds, {scheduler}, fetches {} (one process {})",
                    r["rounds"], r["fetches_per_rank"], one_frame["fetches_cell_tree"]
                );
                assert!(e < 1e-6, "{what}: RMSE {e:.3e}");
            }
        }
    }
}

/// `--lod 1` across 3 ranks: each rank renders its cells of the coarsened
/// partition from level 1 of the shared store; rank 0's EXR is the
/// one-process, one-node level-1 render (early termination off).
#[test]
fn ranks_at_a_pyramid_level_render_the_one_process_level_image() {
    let dir = tempfile::tempdir().expect("dir");
    let store = demo_store(dir.path());
    let reference = dir.path().join("lod1.exr");
    let mut args = view(&store, &reference, "perspective");
    args.extend(["--lod", "1"]);
    let o = flexblock(&args);
    assert!(o.status.success(), "one process: {}", stderr(&o));
    let out = dir.path().join("lod1-ranks.exr");
    let mut args = view(&store, &out, "perspective");
    args.extend(["--lod", "1", "--method", "slab-kd", "--exchange", "swap"]);
    let o = mpirun(3, &args);
    let err = stderr(&o);
    assert!(o.status.success(), "under mpirun: {err}");
    assert!(!err.contains("validation message"), "{err}");
    let got = if out.exists() {
        out.clone()
    } else {
        dir.path().join("lod1-ranks-swap.exr")
    };
    let e = rmse(&got, &reference);
    println!("lod 1, 3 ranks: RMSE {e:.3e}");
    assert!(e < 1e-6, "RMSE {e:.3e} against one process");
    let meta = Image::read_exr(&got).expect("read").metadata;
    assert_eq!(meta.get("level"), Some("1"), "{meta:?}");
}

/// A rank killed with SIGKILL in the middle of a frame (at its second
/// pass: `FLEXBLOCK_KILL_RANK=1@1`, the rank killing itself) ends the job
/// non-zero within 30 s, and no frame is written.
#[test]
fn a_rank_killed_mid_frame_ends_the_job_within_30_s() {
    let dir = tempfile::tempdir().expect("dir");
    let store = demo_store(dir.path());
    let out = dir.path().join("x.exr");
    let mut args = vec!["-x", "FLEXBLOCK_KILL_RANK=1@1"];
    args.extend(view(&store, &out, "perspective"));
    let t = Instant::now();
    let o = mpirun_with(3, &args);
    let err = ended_in_failure(&o, t);
    assert!(
        t.elapsed() < Duration::from_secs(30),
        "{:?}: {err}",
        t.elapsed()
    );
    assert!(err.contains("rank 1 kills itself at pass 1"), "{err}");
    assert!(!out.exists(), "no frame was written");
}
