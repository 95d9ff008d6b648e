//! `flexblock pyramid STORE`: add the multi-resolution levels to a store
//! written without them (or write them anew with another `--levels`),
//! published crash-safely under the store's lock as a re-run of `prep` is.

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

/// Options of `flexblock pyramid`.
#[derive(Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct PyramidArgs {
    /// The store (from `flexblock prep`).
    #[arg(value_name = "STORE")]
    pub store: PathBuf,

    /// Levels above full resolution. Default: up to the first level that
    /// fits in one brick; 0 removes the levels.
    #[arg(long, value_name = "N")]
    pub levels: Option<u32>,

    /// Print the store's levels as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `flexblock pyramid`.
pub fn run(args: &PyramidArgs) -> Result<()> {
    let t = std::time::Instant::now();
    let m = flexblock_partition::store::add_levels(&args.store, args.levels)
        .with_context(|| format!("adding levels to {}", args.store.display()))?;
    let seconds = t.elapsed().as_secs_f64();
    let levels: Vec<_> = m
        .levels
        .iter()
        .map(|l| serde_json::json!({"level": l.level, "dims": l.dims, "records": l.records.len()}))
        .collect();
    if args.json {
        crate::emit(&serde_json::to_string(&serde_json::json!({
            "store": args.store,
            "version": m.version,
            "levels": levels,
            "seconds": seconds,
        }))?);
    } else {
        eprintln!(
            "{}: {} levels above full resolution in {seconds:.2} s (`flexblock info` lists them; `render --lod N` renders one)",
            args.store.display(),
            m.levels.len()
        );
    }
    Ok(())
}
