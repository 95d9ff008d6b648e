//! flexblock across processes (docs/algorithms.md §15), free of MPI at its core.
//!
//! Ranks talk through a [`Transport`]: blocking, tagged point-to-point
//! messages. On it sit the ordered image exchanges ([`composite`] by
//! [`Exchange::Direct`], [`Exchange::Swap`] or [`Exchange::Radix`]), which
//! leave the front-to-back composite of every rank's node images on rank 0,
//! and the bulk-synchronous ray forwarding of [`forward_rounds`]. [`ThreadTransport`]
//! runs ranks as threads (the tests' transport); the `mpi` feature adds
//! `MpiTransport` over rsmpi / OpenMPI, the only code that links MPI.

mod error;
mod exchange;
#[cfg(feature = "mpi")]
mod mpi;
mod piece;
mod rays;
pub mod testing;
mod transport;
mod wire;

#[cfg(feature = "mpi")]
pub use crate::mpi::MpiTransport;
pub use error::{Error, Result};
pub use exchange::{composite, radix_factors, Composition, Exchange, ExchangeStats};
pub use piece::{area, intersect, strip, Piece, Rect};
pub use rays::{all_to_all, forward_rounds, ForwardStats, RoundOut};
pub use transport::{all_gather, all_sum, barrier, broadcast, gather, ThreadTransport, Transport};

/// True when this process was started by an MPI launcher (`mpirun`,
/// `mpiexec`, `srun` with PMI): the environment names its rank.
pub fn launched_by_mpirun() -> bool {
    [
        "OMPI_COMM_WORLD_SIZE",
        "PMI_SIZE",
        "PMIX_RANK",
        "MPI_LOCALNRANKS",
    ]
    .iter()
    .any(|v| std::env::var_os(v).is_some())
}

/// This process's rank as its MPI launcher set it in the environment
/// (`None` when not launched by one), readable before MPI starts.
pub fn launcher_rank() -> Option<usize> {
    ["OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK"]
        .iter()
        .find_map(|v| std::env::var(v).ok()?.parse().ok())
}
