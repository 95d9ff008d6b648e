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

/// The run's stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}
