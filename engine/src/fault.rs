//! Injected faults, so the tests can show that GPU and process faults end
//! a command with a clear error instead of a hang or a crash:
//!
//! - `FLEXBLOCK_FAULT=device-lost@FRAME`: the submission of brick frame
//!   FRAME (0-based, per renderer) fails with `VK_ERROR_DEVICE_LOST`, as a
//!   driver reports a reset or hung GPU;
//! - `FLEXBLOCK_FAULT=oom@pool`: the brick pool's device memory cannot be
//!   allocated (`VK_ERROR_OUT_OF_DEVICE_MEMORY`);
//! - `FLEXBLOCK_KILL_RANK=R@PASS`: under `mpirun`, rank R kills itself
//!   with SIGKILL when it records pass PASS of a frame (mid-frame; the
//!   rank is read from OpenMPI's `OMPI_COMM_WORLD_RANK`).
//!
//! Unset, they cost one environment lookup per process.

use crate::error::{Error, Result};
use ash::vk;
use std::sync::OnceLock;

/// A fault `FLEXBLOCK_FAULT` asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Fault {
    DeviceLost { frame: u64 },
    OomPool,
}

fn fault() -> Option<Fault> {
    static FAULT: OnceLock<Option<Fault>> = OnceLock::new();
    *FAULT.get_or_init(|| {
        let v = std::env::var("FLEXBLOCK_FAULT").ok()?;
        let parsed = parse(&v);
        if parsed.is_none() {
            log::warn!("FLEXBLOCK_FAULT=`{v}` is not device-lost@FRAME or oom@pool: ignored");
        }
        parsed
    })
}

fn parse(v: &str) -> Option<Fault> {
    let (what, at) = v.trim().split_once('@')?;
    match (what, at) {
        ("device-lost", n) => n.parse().ok().map(|frame| Fault::DeviceLost { frame }),
        ("oom", "pool") => Some(Fault::OomPool),
        _ => None,
    }
}

/// The injected lost device at brick frame `frame`, as the driver's error.
pub(crate) fn at_frame(frame: u64) -> Result<()> {
    match fault() {
        Some(Fault::DeviceLost { frame: f }) if f == frame => Err(Error::Vk {
            call: "vkQueueSubmit",
            result: vk::Result::ERROR_DEVICE_LOST,
        }),
        _ => Ok(()),
    }
}

/// The injected out-of-memory at the brick pool's allocation.
pub(crate) fn at_pool() -> Result<()> {
    match fault() {
        Some(Fault::OomPool) => Err(Error::Vk {
            call: "vkAllocateMemory",
            result: vk::Result::ERROR_OUT_OF_DEVICE_MEMORY,
        }),
        _ => Ok(()),
    }
}

/// Kills this process (SIGKILL) at pass `pass` when it is the rank
/// `FLEXBLOCK_KILL_RANK` names.
pub(crate) fn at_pass(pass: usize) {
    static KILL: OnceLock<Option<(u64, usize)>> = OnceLock::new();
    let kill = KILL.get_or_init(|| {
        let v = std::env::var("FLEXBLOCK_KILL_RANK").ok()?;
        let (rank, at) = v.split_once('@')?;
        let me: u64 = std::env::var("OMPI_COMM_WORLD_RANK").ok()?.parse().ok()?;
        (rank.parse::<u64>().ok()? == me).then_some(())?;
        Some((me, at.parse().ok()?))
    });
    if let Some((rank, at)) = *kill {
        if at == pass {
            eprintln!("FLEXBLOCK_KILL_RANK: rank {rank} kills itself at pass {pass}");
            // SAFETY: kill(2) on our own pid; SIGKILL cannot be caught.
            unsafe { libc::kill(libc::getpid(), libc::SIGKILL) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_parse() {
        assert_eq!(parse("device-lost@3"), Some(Fault::DeviceLost { frame: 3 }));
        assert_eq!(parse("oom@pool"), Some(Fault::OomPool));
        assert_eq!(parse("oom@atlas"), None);
        assert_eq!(parse("device-lost@x"), None);
        assert_eq!(parse("nonsense"), None);
    }
}
