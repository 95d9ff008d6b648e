//! Real volumes for tests, fetched (once, cached) by `scripts/fetch-data.sh`.
//! A test that needs one calls [`real_data`]; failure to fetch fails the
//! test with the script's message — never a silent skip.

use std::path::PathBuf;
use std::sync::OnceLock;

/// Path of `name` in the data cache, fetching it first if needed.
pub fn real_data(name: &str) -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    let dir = DIR.get_or_init(|| {
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
        let out = std::process::Command::new("bash")
            .arg(root.join("scripts/fetch-data.sh"))
            .output()
            .expect("run scripts/fetch-data.sh");
        assert!(
            out.status.success(),
            "scripts/fetch-data.sh failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
    });
    let p = dir.join(name);
    assert!(
        p.is_file(),
        "{} missing after scripts/fetch-data.sh",
        p.display()
    );
    p
}
