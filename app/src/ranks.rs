//! Running under `mpirun`: the same `flexblock` binary, built with the
//! `mpi` feature, becomes one rank of a job (docs/algorithms.md §15). A rank
//! that fails prints its rank and error and aborts the whole job
//! (`MPI_Abort`, also from a panic), so the job ends instead of leaving
//! the other ranks waiting. Commands that make no sense per rank say so.

use crate::Command;
#[cfg(feature = "mpi")]
use anyhow::{bail, Result};
#[cfg(feature = "mpi")]
use flexblock_cluster::Transport;

/// Runs `command` as this process's rank; returns the exit code.
#[cfg(feature = "mpi")]
pub fn main(command: Command) -> i32 {
    crate::alloc::keep_large_buffers();
    let Some(t) = flexblock_cluster::MpiTransport::from_launcher() else {
        eprintln!("error: launched by mpirun, but MPI could not be initialised");
        return 1;
    };
    t.abort_on_panic();
    match run(command, &t) {
        Ok(()) => 0,
        Err(e) => t.abort(1, &format!("{e:#}")),
    }
}

/// Without the `mpi` feature a rank cannot talk to the others: say how to
/// build one that can.
#[cfg(not(feature = "mpi"))]
pub fn main(command: Command) -> i32 {
    eprintln!(
        "error: `flexblock {}` was launched by mpirun, but this flexblock was built without MPI: build it with `cargo build --release --features mpi` (needs libopenmpi-dev, openmpi-bin and libclang-dev; `scripts/setup.sh` installs them)",
        command.name()
    );
    1
}

/// The commands that run across ranks.
#[cfg(feature = "mpi")]
pub fn run(command: Command, t: &dyn Transport) -> Result<()> {
    match command {
        Command::Render(args) => crate::render_ranks::run(&args, t),
        Command::Exchange(args) => crate::exchange::run_on(&args, t),
        Command::Trace(args) => crate::trace_ranks::run(&args, t),
        other => bail!(
            "`flexblock {}` does not run across ranks: run it without mpirun (render, trace and exchange do)",
            other.name()
        ),
    }
}

/// A node's images as the pieces an exchange blends: image `run` of the
/// frame's order over its rectangle (ranks, and nodes on threads).
pub(crate) fn pieces(
    own: &flexblock_engine::OwnImages,
) -> anyhow::Result<Vec<(usize, flexblock_cluster::Piece)>> {
    use anyhow::Context;
    own.images
        .iter()
        .map(|im| {
            flexblock_cluster::Piece::new(im.rect, im.pixels.clone())
                .map(|p| (im.run, p))
                .with_context(|| format!("run {}: image does not fill {:?}", im.run, im.rect))
        })
        .collect()
}
