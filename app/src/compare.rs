//! `flexblock compare A.exr B.exr`: how far apart two renders are (RMSE
//! and largest absolute difference over every channel), e.g. a render
//! across MPI ranks against the in-process `--nodes N` one. `--max-rmse`
//! makes a larger difference an error (exit code 1).

use anyhow::{bail, Context, Result};
use clap::Args;
use flexblock_raytrace::Image;
use std::path::PathBuf;

/// Options of `flexblock compare`.
#[derive(Args, Debug)]
pub struct CompareArgs {
    /// The image to check (RGBA32F EXR, as `render` and `trace` write).
    pub a: PathBuf,
    /// The reference image, of the same size.
    pub b: PathBuf,
    /// Fail when the RMSE reaches this.
    #[arg(long, value_name = "E")]
    pub max_rmse: Option<f64>,
    /// Also write the absolute difference to this EXR.
    #[arg(long, value_name = "FILE.exr")]
    pub difference: Option<PathBuf>,
}

/// Runs `flexblock compare`.
pub fn run(args: &CompareArgs) -> Result<()> {
    let read = |p: &PathBuf| Image::read_exr(p).with_context(|| format!("reading {}", p.display()));
    let (a, b) = (read(&args.a)?, read(&args.b)?);
    let (rmse, max) = a.compare(&b).with_context(|| {
        format!(
            "{} is {}x{}, {} is {}x{}",
            args.a.display(),
            a.width,
            a.height,
            args.b.display(),
            b.width,
            b.height
        )
    })?;
    println!(
        "RMSE {rmse:.3e}, max abs {max:.3e} over {}x{} RGBA",
        a.width, a.height
    );
    if let Some(path) = &args.difference {
        a.difference(&b)
            .write_exr(path)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(bound) = args.max_rmse.filter(|&m| rmse.is_nan() || rmse >= m) {
        bail!(
            "{} differs from {}: RMSE {rmse:.3e} (bound {bound:.0e})",
            args.a.display(),
            args.b.display()
        );
    }
    Ok(())
}
