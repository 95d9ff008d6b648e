//! Crash-safe `prep` (issue #14): a real `kill -9` of the child process at
//! points spread over its run, for first runs and for re-runs over a
//! complete store. After a killed re-run the store still opens and
//! verifies (the old one or the new one, never neither); after a killed
//! first run it either opens and verifies or is reported incomplete, and
//! a re-run completes it.

mod common;

use common::{flexblock, stderr};
use std::path::Path;
use std::time::{Duration, Instant};

fn prep_args(out: &Path, brick: &str) -> Vec<String> {
    [
        "prep",
        "--demo-size",
        "192",
        "--nonzero",
        "--brick",
        brick,
        "--out",
        out.to_str().expect("utf8"),
    ]
    .map(String::from)
    .to_vec()
}

/// Runs prep and kills it (SIGKILL) after `after`; true when it was killed
/// before finishing.
fn prep_killed_after(out: &Path, brick: &str, after: Duration) -> bool {
    let args = prep_args(out, brick);
    common::killed_after(&args.iter().map(String::as_str).collect::<Vec<_>>(), after)
}

/// `flexblock info STORE` (full verification): Ok, or its stderr.
fn verifies(store: &Path) -> Result<(), String> {
    let o = flexblock(&["info", store.to_str().expect("utf8")]);
    if o.status.success() {
        Ok(())
    } else {
        Err(stderr(&o))
    }
}

#[test]
fn kill_9_at_any_point_leaves_a_store_that_opens_or_an_incomplete_one() {
    let dir = tempfile::tempdir().expect("dir");
    let store = dir.path().join("s.store");
    // How long a whole run takes here.
    let t = Instant::now();
    let o = flexblock(
        &prep_args(&store, "16")
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let full = t.elapsed();
    verifies(&store).expect("a complete store");
    let points = [0.05, 0.2, 0.35, 0.5, 0.65, 0.8, 0.9, 0.97];
    // Re-runs over a complete store, alternating the brick size so the
    // old and the new store differ.
    let mut killed = 0;
    for (i, f) in points.iter().enumerate() {
        let brick = if i % 2 == 0 { "32" } else { "16" };
        if prep_killed_after(&store, brick, full.mul_f64(*f)) {
            killed += 1;
        }
        if let Err(e) = verifies(&store) {
            panic!("re-run killed at {:.0}% of its run: neither the old store nor the new one opens: {e}", f * 100.0);
        }
    }
    assert!(
        killed >= points.len() / 2,
        "only {killed} runs were killed before finishing"
    );
    // First runs into an empty directory.
    for (i, f) in points.iter().enumerate() {
        let fresh = dir.path().join(format!("first-{i}.store"));
        prep_killed_after(&fresh, "16", full.mul_f64(*f));
        if !fresh.exists() {
            continue; // killed before it created anything
        }
        if let Err(e) = verifies(&fresh) {
            assert!(
                e.contains("incomplete store"),
                "first run killed at {:.0}%: {e}",
                f * 100.0
            );
            let o = flexblock(
                &prep_args(&fresh, "16")
                    .iter()
                    .map(String::as_str)
                    .collect::<Vec<_>>(),
            );
            assert!(o.status.success(), "{}", stderr(&o));
            verifies(&fresh).expect("a re-run completes it");
        }
    }
}
