//! The MPI transport (cargo feature `mpi`): rsmpi over OpenMPI, the only
//! code in flexblock that links MPI. `MPI_Init` runs only when the process
//! was launched by `mpirun` ([`crate::launched_by_mpirun`]), so the same
//! binary still runs alone.
//!
//! MPI's default error handler aborts the job on a communication error,
//! so the calls here do not return MPI errors; what can fail is the size of
//! a message (MPI counts are `i32`). A rank that fails calls
//! [`MpiTransport::abort`], and [`MpiTransport::abort_on_panic`] makes a
//! panic do the same: the job ends instead of leaving its peers blocked in
//! a receive.

use crate::error::{Error, Result};
use crate::transport::Transport;
use mpi::point_to_point::{Destination, Source};
use mpi::topology::{Communicator, SimpleCommunicator};

/// `MPI_COMM_WORLD` as a [`Transport`]; finalizes MPI when dropped.
pub struct MpiTransport {
    world: SimpleCommunicator,
    rank: usize,
    size: usize,
    _universe: mpi::environment::Universe,
}

impl std::fmt::Debug for MpiTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "MpiTransport {{ rank: {}, size: {} }}",
            self.rank, self.size
        )
    }
}

impl MpiTransport {
    /// Initializes MPI when this process was launched by `mpirun`
    /// (`None` otherwise, or when MPI was already initialized).
    pub fn from_launcher() -> Option<Self> {
        if !crate::launched_by_mpirun() {
            return None;
        }
        let universe = mpi::initialize()?;
        let world = universe.world();
        let (rank, size) = (world.rank() as usize, world.size() as usize);
        Some(Self {
            world,
            rank,
            size,
            _universe: universe,
        })
    }

    /// Ends the whole job with `code` after printing `message` as this
    /// rank's error (`MPI_Abort`).
    pub fn abort(&self, code: i32, message: &str) -> ! {
        say(&format!(
            "rank {} of {}: error: {message}\n",
            self.rank, self.size
        ));
        self.world.abort(code)
    }

    /// From now on a panic on any thread prints this rank and the panic,
    /// then aborts the job (exit code 70).
    pub fn abort_on_panic(&self) {
        let (rank, size) = (self.rank, self.size);
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            say(&format!("rank {rank} of {size}: panicked\n"));
            previous(info);
            SimpleCommunicator::world().abort(70);
        }));
    }

    fn count(&self, data: &[u8]) -> Result<()> {
        if data.len() > i32::MAX as usize {
            return Err(Error::Mpi {
                rank: self.rank,
                reason: format!(
                    "a message of {} bytes is over MPI's 2 GiB count",
                    data.len()
                ),
            });
        }
        Ok(())
    }

    fn peer(&self, r: usize) -> Result<mpi::topology::Process<'_>> {
        if r >= self.size {
            return Err(Error::Invalid(format!(
                "rank {}: no rank {r} among {}",
                self.rank, self.size
            )));
        }
        Ok(self.world.process_at_rank(r as i32))
    }
}

impl Transport for MpiTransport {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }
    fn send(&self, to: usize, tag: u32, data: &[u8]) -> Result<()> {
        self.count(data)?;
        self.peer(to)?.send_with_tag(data, tag as i32);
        Ok(())
    }
    fn recv(&self, from: usize, tag: u32) -> Result<Vec<u8>> {
        let (data, _) = self.peer(from)?.receive_vec_with_tag::<u8>(tag as i32);
        Ok(data)
    }
    fn sendrecv(&self, to: usize, data: &[u8], from: usize, tag: u32) -> Result<Vec<u8>> {
        self.count(data)?;
        let (dest, src) = (self.peer(to)?, self.peer(from)?);
        // One message each way, exactly what a plain `send` or `recv` on
        // the other side expects: post the send, receive, then complete
        // the send (no size message of its own, which a peer's plain
        // receive would take for the data).
        let data = mpi::request::scope(|scope| {
            let sent = dest.immediate_send_with_tag(scope, data, tag as i32);
            let (got, _) = src.receive_vec_with_tag::<u8>(tag as i32);
            sent.wait();
            got
        });
        Ok(data)
    }
}

/// Writes `line` to stderr in one write: `eprintln!` writes each
/// formatted piece on its own (stderr is unbuffered), and mpirun's abort
/// banner from another process could land between them.
fn say(line: &str) {
    use std::io::Write;
    let _ = std::io::stderr().lock().write_all(line.as_bytes());
}
