//! `flexblock render` (filled in with the engine).

use crate::input::InputArgs;
use anyhow::Result;

/// Options of `flexblock render`.
#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    #[command(flatten)]
    pub input: InputArgs,
}

pub fn run(args: &RenderArgs) -> Result<()> {
    let v = args.input.load_volume()?;
    anyhow::bail!(
        "GPU rendering of {}x{}x{} is not wired yet",
        v.dims[0],
        v.dims[1],
        v.dims[2]
    )
}
