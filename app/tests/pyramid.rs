//! `flexblock pyramid` and the store's lock: the levels added to a store
//! prepped without them are the levels prep writes; a real `kill -9` at
//! points spread over a pyramid run leaves a store that verifies, the old
//! one (no levels) or the complete new one, and a re-run completes it; a
//! second writer on a locked store fails at once naming the lock; a store
//! whose manifest cannot be read is left as it is; a render keeps the
//! store it opened while a re-run publishes another.

mod common;

use common::{flexblock, s, stderr};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn prep(out: &Path, levels: Option<&str>) {
    prep_sized(out, "160", levels);
}

fn prep_sized(out: &Path, size: &str, levels: Option<&str>) {
    let mut a = vec![
        "prep",
        "--demo-size",
        size,
        "--nonzero",
        "--brick",
        "16",
        "--out",
        s(out),
    ];
    if let Some(l) = levels {
        a.extend_from_slice(&["--levels", l]);
    }
    let o = flexblock(&a);
    assert!(o.status.success(), "{}", stderr(&o));
}

fn manifest(store: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(store.join("manifest.json")).expect("manifest"))
        .expect("json")
}

/// `flexblock info STORE` (full verification): its JSON, or its stderr.
fn info(store: &Path) -> Result<serde_json::Value, String> {
    let o = flexblock(&["info", s(store), "--json"]);
    if o.status.success() {
        Ok(serde_json::from_slice(&o.stdout).expect("json"))
    } else {
        Err(stderr(&o))
    }
}

#[test]
fn pyramid_adds_the_levels_prep_writes() {
    let dir = tempfile::tempdir().expect("dir");
    let (with, without) = (
        dir.path().join("with.store"),
        dir.path().join("without.store"),
    );
    prep(&with, None);
    prep(&without, Some("0"));
    assert_eq!(manifest(&without)["levels"], serde_json::json!([]));
    let o = flexblock(&["pyramid", s(&without), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (manifest(&with), manifest(&without));
    assert!(
        a["levels"].as_array().is_some_and(|l| l.len() == 4),
        "{}",
        a["levels"]
    );
    // The same levels, record for record (checksums included), and the
    // same histogram.
    assert_eq!(a["levels"], b["levels"]);
    assert_eq!(a["histogram"], b["histogram"]);
    assert_eq!(
        info(&without).expect("verifies")["levels"]
            .as_array()
            .map(Vec::len),
        Some(5)
    );
    // And away again.
    let o = flexblock(&["pyramid", s(&without), "--levels", "0"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(manifest(&without)["levels"], serde_json::json!([]));
    info(&without).expect("verifies");
    let leftovers: Vec<String> = names_of(&without)
        .into_iter()
        .filter(|n| n.contains(".L") || n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn kill_9_during_pyramid_leaves_the_old_store_or_the_complete_new_one() {
    let dir = tempfile::tempdir().expect("dir");
    let store = dir.path().join("s.store");
    prep_sized(&store, "256", Some("0"));
    // How long a whole run takes here (then back to no levels).
    let t = Instant::now();
    let o = flexblock(&["pyramid", s(&store)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let full = t.elapsed();
    let all = manifest(&store)["levels"].as_array().map_or(0, Vec::len);
    assert_eq!(all, 4);
    let points = [0.1, 0.25, 0.4, 0.55, 0.7, 0.85, 0.95];
    let mut killed = 0;
    for f in points {
        let o = flexblock(&["pyramid", s(&store), "--levels", "0"]);
        assert!(o.status.success(), "{}", stderr(&o));
        if common::killed_after(&["pyramid", s(&store)], full.mul_f64(f)) {
            killed += 1;
        }
        let j = info(&store).unwrap_or_else(|e| {
            panic!(
                "pyramid killed at {:.0}% of its run: the store does not verify: {e}",
                f * 100.0
            )
        });
        let levels = j["levels"].as_array().map_or(0, Vec::len);
        assert!(
            levels == 1 || levels == all + 1,
            "levels 0 only or all: {levels}"
        );
    }
    assert!(
        killed >= points.len() / 2,
        "only {killed} runs were killed before finishing"
    );
    let o = flexblock(&["pyramid", s(&store)]);
    assert!(o.status.success(), "a re-run completes it: {}", stderr(&o));
    info(&store).expect("verifies");
    // The killed runs' scratch slices and unpublished manifests are gone.
    let stale: Vec<String> = names_of(&store)
        .into_iter()
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(stale.is_empty(), "{stale:?}");
}

#[test]
fn a_second_writer_fails_at_once_naming_the_lock() {
    let dir = tempfile::tempdir().expect("dir");
    let store = dir.path().join("s.store");
    prep(&store, Some("0"));
    let lock = std::fs::OpenOptions::new()
        .write(true)
        .open(store.join(".lock"))
        .expect("lock file");
    fs4::FileExt::try_lock(&lock).expect("lock");
    for args in [
        vec!["prep", "--demo-size", "32", "--nonzero", "--out", s(&store)],
        vec!["pyramid", s(&store)],
    ] {
        let t = Instant::now();
        let o = flexblock(&args);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(
            t.elapsed() < Duration::from_secs(1),
            "at once: {:?}",
            t.elapsed()
        );
        assert!(
            stderr(&o).contains(".lock") && stderr(&o).contains("locked"),
            "{}",
            stderr(&o)
        );
    }
    drop(lock);
    info(&store).expect("the store is untouched");
}

/// The names of the files in `store`.
fn names_of(store: &Path) -> Vec<String> {
    std::fs::read_dir(store)
        .expect("ls")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect()
}

/// Every file of `store` but its lock, by name, with its bytes.
fn files_of(store: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(store)
        .expect("ls")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.file_name().is_some_and(|n| n != ".lock"))
        .map(|p| (p.display().to_string(), std::fs::read(&p).expect("read")))
        .collect();
    v.sort();
    v
}

#[test]
fn a_store_whose_manifest_cannot_be_read_is_left_as_it_is() {
    let dir = tempfile::tempdir().expect("dir");
    let store = dir.path().join("s.store");
    prep(&store, Some("0"));
    let mpath = store.join("manifest.json");
    let mut m = manifest(&store);
    m["version"] = 99.into();
    std::fs::write(&mpath, serde_json::to_vec(&m).expect("json")).expect("write");
    let before = files_of(&store);
    let o = flexblock(&["prep", "--demo-size", "32", "--nonzero", "--out", s(&store)]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("cannot be read") && stderr(&o).contains("left as it is"),
        "{}",
        stderr(&o)
    );
    let after = files_of(&store);
    assert!(before == after, "the store's files changed");
}

/// A version-2 store (level 0 only, no histogram) still opens and renders
/// at full resolution; a level is an error naming `flexblock pyramid`,
/// which upgrades it to version 3 with its levels.
#[test]
fn a_version_2_store_renders_and_pyramid_upgrades_it() {
    let dir = tempfile::tempdir().expect("dir");
    let store = dir.path().join("s.store");
    prep(&store, Some("0"));
    let mut m = manifest(&store);
    m["version"] = 2.into();
    let obj = m.as_object_mut().expect("object");
    obj.remove("levels");
    obj.remove("histogram");
    std::fs::write(
        store.join("manifest.json"),
        serde_json::to_vec(&m).expect("json"),
    )
    .expect("write");
    let out = dir.path().join("v2.exr");
    let mut args = common::view_args(&store, &out);
    let o = flexblock(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    args.extend(["--lod", "1"]);
    let o = flexblock(&args);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("flexblock pyramid"), "{}", stderr(&o));
    let o = flexblock(&["pyramid", s(&store)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m = manifest(&store);
    assert_eq!(m["version"], 3);
    assert!(m["histogram"]["bins"]
        .as_array()
        .is_some_and(|b| b.len() == 4096));
    let o = flexblock(&args);
    assert!(o.status.success(), "--lod 1 after pyramid: {}", stderr(&o));
}

/// A `render` that opened a store keeps rendering that store while a
/// re-run of `prep` publishes another one into the same directory: its
/// open record files outlive their names, so every frame is the old
/// store's (the last written, compared bit for bit with a render of the
/// old store made before).
#[test]
fn a_render_keeps_its_store_while_a_re_run_publishes() {
    let dir = tempfile::tempdir().expect("dir");
    let store = dir.path().join("s.store");
    prep_sized(&store, "96", Some("0"));
    let render = |out: &Path, frames: &str| -> Vec<String> {
        let mut a: Vec<String> = common::view_args(&store, out)
            .iter()
            .map(|s| s.to_string())
            .collect();
        a.extend(["--frames", frames, "--orbit-deg", "0"].map(String::from));
        a
    };
    let before = dir.path().join("before.exr");
    let args = render(&before, "1");
    let o = flexblock(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let during = dir.path().join("during.exr");
    let mut child = Command::new(env!("CARGO_BIN_EXE_flexblock"))
        .args(render(&during, "80"))
        .env("FLEXBLOCK_VALIDATION", "0")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn render");
    std::thread::sleep(Duration::from_millis(700));
    // Another store into the same directory: another volume and brick size.
    let o = flexblock(&[
        "prep",
        "--demo-size",
        "80",
        "--nonzero",
        "--brick",
        "32",
        "--out",
        s(&store),
    ]);
    let republished_while_rendering = matches!(child.try_wait(), Ok(None));
    assert!(o.status.success(), "{}", stderr(&o));
    let out = child.wait_with_output().expect("render");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        republished_while_rendering,
        "the re-run finished after the render"
    );
    let r = common::rmse(&during, &before);
    assert_eq!(r, 0.0, "the render's last frame is the old store's");
    assert_eq!(
        manifest(&store)["brick_size"],
        32,
        "the new store is published"
    );
    // … and it renders otherwise, so the comparison above tells them apart.
    let after = dir.path().join("after.exr");
    let args = render(&after, "1");
    let o = flexblock(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(common::rmse(&after, &before) > 1e-3);
}

/// A disk that fills up during a re-run of `prep`: with
/// `FLEXBLOCK_FAIL_WRITE_AFTER=N` the N-th store write and every one after
/// it fail with ENOSPC. For every N up to the run's writes the old store
/// stays byte-identical and verifies; past them the run succeeds.
#[test]
fn a_disk_full_at_any_write_leaves_the_old_store_as_it_was() {
    let dir = tempfile::tempdir().expect("dir");
    let store = dir.path().join("s.store");
    let prep_args = |size: &str| {
        vec![
            "prep",
            "--demo-size",
            size,
            "--nonzero",
            "--brick",
            "8",
            "--out",
            s(&store),
        ]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>()
    };
    let o = flexblock(
        &prep_args("24")
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let old = files_of(&store);
    let mut n = 1u32;
    loop {
        let o = Command::new(env!("CARGO_BIN_EXE_flexblock"))
            .args(prep_args("20"))
            .env("FLEXBLOCK_VALIDATION", "0")
            .env("FLEXBLOCK_FAIL_WRITE_AFTER", n.to_string())
            .output()
            .expect("prep");
        if o.status.success() {
            println!("prep got through at write {n}");
            break;
        }
        assert!(
            stderr(&o).contains("No space left"),
            "write {n}: {}",
            stderr(&o)
        );
        assert!(
            files_of(&store) == old,
            "write {n} failed and the old store changed"
        );
        if n % 16 == 1 {
            info(&store).unwrap_or_else(|e| panic!("write {n}: {e}"));
        }
        n += 1;
        assert!(n < 5000, "the run never got through");
    }
    assert!(n > 20, "a run of only {n} writes");
    assert!(
        files_of(&store) != old,
        "the run that got through published"
    );
    info(&store).expect("the new store verifies");
}
