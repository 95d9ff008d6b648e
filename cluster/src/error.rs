//! The crate's one error type: every variant names the rank at fault.

/// Errors from exchanging data between ranks.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A peer went away (its process or thread ended) before a message.
    #[error("rank {rank}: rank {peer} hung up before sending message {tag}")]
    HungUp { rank: usize, peer: usize, tag: u32 },
    /// A message arrived out of protocol: a wrong tag, a short or garbled
    /// body.
    #[error("rank {rank}: message {tag} from rank {peer}: {reason}")]
    Protocol {
        rank: usize,
        peer: usize,
        tag: u32,
        reason: String,
    },
    /// Arguments that cannot describe an exchange.
    #[error("{0}")]
    Invalid(String),
    /// The MPI library reported an error.
    #[error("rank {rank}: MPI: {reason}")]
    Mpi { rank: usize, reason: String },
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
