//! `flexblock exchange`: what the image exchanges between ranks cost —
//! direct send, binary swap and radix-k — against the number of ranks and
//! the image size, on this machine. Under `mpirun` the ranks are MPI
//! processes; otherwise `--threads N` runs them as threads over the thread
//! transport. `--check` also compares every composite on rank 0 with a
//! serial front-to-back chain and fails on a difference.

use crate::render::ExchangeArg;
use anyhow::{bail, Context, Result};
use clap::Args;
use flexblock_cluster::testing::{chain, image, rmse};
use flexblock_cluster::{barrier, composite, gather, Composition, Exchange, ExchangeStats};
use flexblock_cluster::{Piece, ThreadTransport, Transport};

/// Options of `flexblock exchange`.
#[derive(Args, Debug)]
pub struct ExchangeArgs {
    /// Ranks, as threads of this process, when not launched by mpirun
    /// (under mpirun: the job's ranks).
    #[arg(long, default_value_t = 4, value_name = "N")]
    pub threads: usize,

    /// Square frame sizes in pixels, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "256,512,1024")]
    pub sizes: Vec<u32>,

    /// Images per rank (each a virtual rank; image v is on rank v mod N,
    /// so a rank's images are not neighbours in the order).
    #[arg(long, default_value_t = 1, value_name = "K")]
    pub images_per_rank: usize,

    /// Exchanges to measure, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "direct,swap,radix"
    )]
    pub exchange: Vec<ExchangeArg>,

    /// Timed repeats per case (after one untimed warm-up); the median of
    /// the slowest rank is reported.
    #[arg(long, default_value_t = 5, value_name = "R")]
    pub repeats: usize,

    /// Images over random rectangles (sparse, as node images are) instead
    /// of the whole frame.
    #[arg(long)]
    pub sparse: bool,

    /// Compare every composite on rank 0 with a serial chain of the same
    /// images (RMSE < 1e-6) and fail otherwise.
    #[arg(long)]
    pub check: bool,

    /// One JSON object per case on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Runs the measurement with ranks as threads.
pub fn run(args: &ExchangeArgs) -> Result<()> {
    if args.threads == 0 {
        bail!("--threads must be at least 1");
    }
    crate::alloc::keep_large_buffers();
    let results = ThreadTransport::run(args.threads, |t| {
        run_on(args, t).map_err(|e| format!("{e:#}"))
    });
    for (r, res) in results.into_iter().enumerate() {
        match res {
            Ok(Ok(())) => {}
            Ok(Err(e)) => bail!("rank {r}: {e}"),
            Err(_) => bail!("rank {r} panicked"),
        }
    }
    Ok(())
}

/// Runs the measurement as rank `t.rank()` of `t.size()`.
pub fn run_on(args: &ExchangeArgs, t: &dyn Transport) -> Result<()> {
    let (rank, n) = (t.rank(), t.size());
    if args.images_per_rank == 0 || args.repeats == 0 || args.sizes.contains(&0) {
        bail!("--images-per-rank, --repeats and every --sizes entry must be at least 1");
    }
    let m = n * args.images_per_rank;
    let owners: Vec<usize> = (0..m).map(|v| v % n).collect();
    if rank == 0 && !args.json {
        eprintln!(
            "{n} ranks, {m} images ({}), median of {} repeats (slowest rank each)",
            if args.sparse {
                "random rectangles"
            } else {
                "whole frame"
            },
            args.repeats
        );
        eprintln!(
            "{:>6} {:>8} {:>10} {:>10} {:>13} {:>11} {:>9}",
            "size", "exchange", "ms", "blend ms", "KiB max/rank", "MiB total", "check"
        );
    }
    for &size in &args.sizes {
        let own: Vec<(usize, Piece)> = (rank..m)
            .step_by(n)
            .map(|v| {
                (
                    v,
                    image(v as u64 * 7919 + u64::from(size), size, size, !args.sparse),
                )
            })
            .collect();
        let job = Composition {
            width: size,
            height: size,
            owners: owners.clone(),
        };
        let reference = (args.check && rank == 0).then(|| {
            let all: Vec<Piece> = (0..m)
                .map(|v| image(v as u64 * 7919 + u64::from(size), size, size, !args.sparse))
                .collect();
            chain(&all, size, size)
        });
        for &e in &args.exchange {
            let method: Exchange = e.into();
            let mut runs: Vec<Vec<ExchangeStats>> = Vec::new();
            let mut error = None;
            for rep in 0..=args.repeats {
                // Start together: nobody's clock runs while a peer is late.
                barrier(t)?;
                let (frame, stats) = composite(t, &job, own.clone(), method)?;
                if let (Some(f), Some(r), 0) = (&frame, &reference, rep) {
                    error = Some(rmse(&f.pixels, r));
                }
                let all = gather(t, 0, &serde_json::to_vec(&stats)?)?;
                if rep > 0 {
                    if let Some(all) = all {
                        runs.push(
                            all.iter()
                                .map(|b| serde_json::from_slice(b))
                                .collect::<Result<_, _>>()
                                .context("a rank's exchange stats")?,
                        );
                    }
                }
            }
            if rank != 0 {
                continue;
            }
            report(args, n, size, method, &runs, error)?;
        }
    }
    Ok(())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn report(
    args: &ExchangeArgs,
    ranks: usize,
    size: u32,
    method: Exchange,
    runs: &[Vec<ExchangeStats>],
    error: Option<f64>,
) -> Result<()> {
    let slowest = |f: fn(&ExchangeStats) -> f64| {
        median(
            runs.iter()
                .map(|r| r.iter().map(f).fold(0.0, f64::max))
                .collect(),
        )
    };
    let ms = slowest(|s| s.exchange_ms);
    let blend = slowest(|s| s.composite_ms);
    let first = &runs[0];
    let max_bytes = first.iter().map(|s| s.bytes_sent).max().unwrap_or(0);
    let total: u64 = first.iter().map(|s| s.bytes_sent).sum();
    if args.json {
        let line = serde_json::json!({
            "ranks": ranks, "images": ranks * args.images_per_rank, "size": size,
            "exchange": method.name(), "exchange_ms": ms, "blend_ms": blend,
            "max_bytes_per_rank": max_bytes, "total_bytes": total,
            "bytes_per_rank": first.iter().map(|s| s.bytes_sent).collect::<Vec<_>>(),
            "rmse_vs_chain": error,
        });
        crate::emit(&line.to_string());
    } else {
        let check = error.map_or_else(|| "-".to_string(), |e| format!("{e:.1e}"));
        eprintln!(
            "{:>6} {:>8} {ms:>10.2} {blend:>10.2} {:>13.0} {:>11.2} {check:>9}",
            format!("{size}²"),
            method.name(),
            max_bytes as f64 / 1024.0,
            total as f64 / 1048576.0
        );
    }
    if let Some(e) = error.filter(|&e| e.is_nan() || e >= 1e-6) {
        bail!(
            "{} over {ranks} ranks at {size}²: RMSE {e:.3e} against the serial chain (bound 1e-6)",
            method.name()
        );
    }
    Ok(())
}
