//! `flexblock`: the command-line front end. It parses arguments, shows
//! progress and wires the library crates together; no algorithm lives here.

mod alloc;
mod bench;
mod calibrate;
mod compare;
mod exchange;
mod info;
mod input;
mod mosaic;
mod partition;
mod partition_measure;
mod predict;
mod prep;
mod pyramid;
mod ranks;
mod render;
mod render_lod;
mod render_nodes;
#[cfg(feature = "mpi")]
mod render_ranks;
mod report;
mod rounds;
mod trace;
mod trace_gpu;
#[cfg(feature = "mpi")]
mod trace_ranks;
mod view;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// flexblock renders volumes far larger than one machine's memory: it
/// preprocesses out of core, partitions for load balance, and ray casts or
/// ray traces on the GPU (Vulkan).
///
/// Every subcommand takes the same input arguments: a raw VOLUME with
/// --dims, --voxel, --endian, --offset and --spacing, or no VOLUME for the
/// built-in demo volume.
///
/// Examples:
///   flexblock render --output out/demo.exr
///   flexblock prep --nonzero --out demo.store && flexblock render --store demo.store
///   flexblock render head.raw --dims 128x128x84 --voxel u8 --offset 62 --shading
///   flexblock render ct.raw --dims 512x512x300 --voxel i16 --endian big --spacing 0.5,0.5,1
///   flexblock info ch2.nii.gz
///   flexblock prep ch2.nii.gz --out ch2.store --threshold 60:255 --seed 90,108,90 --memory 256M
///   flexblock prep frog.vti --out frog.store --mask frog.vti --labels 1-29
///   mpirun -n 4 --bind-to none flexblock render --store ch2.store   (built with --features mpi)
#[derive(Parser, Debug)]
#[command(name = "flexblock", version, about, long_about, verbatim_doc_comment)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Ray cast a store or a volume on the GPU from bricks, through a
    /// bounded device brick pool in as many passes as it needs, to an
    /// RGBA32F EXR and a PNG preview.
    ///
    /// Examples:
    ///   flexblock render --store ch2.store --shading
    ///   flexblock render --store big.store --device-memory 512M --frames 8 --orbit-deg 5 --json
    ///   flexblock render head.raw --dims 128x128x84 --voxel u8 --offset 62 --exact
    #[command(verbatim_doc_comment)]
    Render(render::RenderArgs),
    /// Preprocess out of core: segment (threshold + seeds, or a mask), crop,
    /// and write a cropped-slice store with slab projections and bricks.
    Prep(prep::PrepArgs),
    /// Add the multi-resolution levels to a store (or write them anew with
    /// another --levels), crash-safely, as a re-run of prep publishes.
    ///
    /// Examples:
    ///   flexblock pyramid ch2.store
    ///   flexblock pyramid big.store --levels 3 --json
    #[command(verbatim_doc_comment)]
    Pyramid(pyramid::PyramidArgs),
    /// Describe a volume (range, histogram) or verify and describe a store.
    Info(info::InfoArgs),
    /// Partition a store for N render nodes and compare partitioners.
    Partition(partition::PartitionArgs),
    /// Ray trace a scene on the CPU with per-cell ray queues, over a camera
    /// orbit, and compare max-work and cell-tree fetch scheduling.
    ///
    /// Each frame is traced under max-work and under the schedule planned
    /// from the previous frame's cell-tree (peeled, or beam-searched over the
    /// tree where that is shorter); the table gives rays by type, cell-tree
    /// nodes, both schedulers' fetches and the lower bound Σ maxGen.
    ///
    /// Examples:
    ///   flexblock trace assets/scenes/tunnel.toml
    ///   flexblock trace assets/scenes/lake.toml --frames 30 --cells 3 --report out/trace-report
    ///   flexblock trace assets/scenes/head-mirrors.toml --frames 30 --orbit-deg 12 --json
    #[command(verbatim_doc_comment)]
    Trace(trace::TraceArgs),
    /// Measure what accuracy costs in time for every knob (ray casting,
    /// ray tracing, partitioning) on this device: bench.json, plots with
    /// their Pareto fronts, and report.md.
    ///
    /// Examples:
    ///   flexblock bench --quick
    ///   flexblock bench --output out/bench --sections raycast,dp
    #[command(verbatim_doc_comment)]
    Bench(bench::BenchArgs),
    /// Open a window on a store or a volume: the same frames as `render`
    /// (same arguments, same camera), with mouse orbit / pan / zoom, keys
    /// for every quality knob, and progressive refinement (coarse while
    /// moving, full quality once input is quiet).
    ///
    /// Mouse: left drag orbit, right (or shift+left) drag pan, wheel zoom.
    /// Keys: 0-4 transfer functions, [ ] step, e early termination,
    /// s shading, f filter, g gradients, t ray cast / ray trace (the CPU
    /// queue tracer of `trace`), p screenshot to EXR, r reset, h help, q quit.
    ///
    /// Examples:
    ///   flexblock view
    ///   flexblock view --store ch2.store --shading --size 800x800
    ///   flexblock view --scene assets/scenes/lake.toml
    ///   xvfb-run -a flexblock view --script shot:out/view.png,quit
    #[command(verbatim_doc_comment)]
    View(view::ViewArgs),
    /// Measure the image exchanges between ranks (direct send, binary swap,
    /// radix-k) against rank count and image size; under mpirun the ranks
    /// are MPI processes, otherwise threads (--threads N).
    ///
    /// Examples:
    ///   flexblock exchange --threads 4 --sizes 512
    ///   mpirun -n 4 --bind-to none flexblock exchange --check --json
    #[command(verbatim_doc_comment)]
    Exchange(exchange::ExchangeArgs),
    /// Compare two EXR renders: RMSE and largest absolute difference
    /// (`--max-rmse E` fails above E).
    ///
    /// Example:
    ///   flexblock compare out/ch2-ranks.exr out/ch2-nodes.exr --max-rmse 1e-6
    #[command(verbatim_doc_comment)]
    Compare(compare::CompareArgs),
}

impl Command {
    /// The subcommand's name on the command line.
    fn name(&self) -> &'static str {
        match self {
            Command::Render(_) => "render",
            Command::Prep(_) => "prep",
            Command::Pyramid(_) => "pyramid",
            Command::Info(_) => "info",
            Command::Partition(_) => "partition",
            Command::Trace(_) => "trace",
            Command::Bench(_) => "bench",
            Command::View(_) => "view",
            Command::Exchange(_) => "exchange",
            Command::Compare(_) => "compare",
        }
    }
}

fn main() {
    // Under mpirun only rank 0 says what it is doing; every rank warns.
    let level = match flexblock_cluster::launcher_rank() {
        Some(r) if r > 0 => "warn",
        _ => "info",
    };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(level))
        .format_target(false)
        .init();
    let cli = Cli::parse();
    if flexblock_cluster::launched_by_mpirun() {
        std::process::exit(ranks::main(cli.command));
    }
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// Prints a line to stdout; a closed pipe (`| head`) ends the program
/// quietly instead of panicking.
pub(crate) fn emit(text: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if writeln!(out, "{text}").and_then(|_| out.flush()).is_err() {
        std::process::exit(0);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Render(args) => render::run(&args),
        Command::Prep(args) => prep::run(&args),
        Command::Pyramid(args) => pyramid::run(&args),
        Command::Info(args) => info::run(&args),
        Command::Partition(args) => partition::run(&args),
        Command::Trace(args) => trace::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::View(args) => view::run(&args),
        Command::Exchange(args) => exchange::run(&args),
        Command::Compare(args) => compare::run(&args),
    }
}
