//! The one thing the exchanges need from the machinery that moves bytes
//! between ranks: blocking point-to-point messages, addressed by rank and
//! tagged. [`ThreadTransport`] runs ranks as threads of one process (the
//! tests' transport); the `mpi` feature adds `MpiTransport`. The collective
//! helpers here (broadcast, gather, sums) are built on the trait, so every
//! transport gets them with the same message order.

use crate::error::{Error, Result};
use std::sync::mpsc::{channel, Receiver, Sender};

/// Blocking, ordered, tagged messages between `size()` ranks.
///
/// Between one pair of ranks messages arrive in the order sent. `send` may
/// block until the receiver posts its receive (as `MPI_Send` does for large
/// messages), so callers pair sends and receives deadlock-free: every
/// exchange here is written as steps in which each rank makes at most one
/// call, and [`Transport::sendrecv`] serves ranks that do both.
pub trait Transport {
    /// This rank, `0..size()`.
    fn rank(&self) -> usize;
    /// Ranks taking part.
    fn size(&self) -> usize;
    /// Sends `data` to rank `to` with `tag`.
    fn send(&self, to: usize, tag: u32, data: &[u8]) -> Result<()>;
    /// Receives the next message from rank `from`, which must carry `tag`.
    fn recv(&self, from: usize, tag: u32) -> Result<Vec<u8>>;
    /// Sends `data` to `to` and receives from `from` at once (both `tag`),
    /// without deadlock when the ranks form a cycle (`MPI_Sendrecv`).
    fn sendrecv(&self, to: usize, data: &[u8], from: usize, tag: u32) -> Result<Vec<u8>>;
}

/// Ranks as threads of one process: one channel per ordered pair of ranks,
/// so a send never blocks and a rank that ends (returns, fails or panics)
/// makes its peers' receives fail instead of hang.
#[derive(Debug)]
pub struct ThreadTransport {
    rank: usize,
    to: Vec<Sender<Message>>,
    from: Vec<Receiver<Message>>,
}

/// A tagged message in a thread transport's channel.
type Message = (u32, Vec<u8>);

impl ThreadTransport {
    /// Runs `work` on `n` ranks, each a scoped thread with its own
    /// transport, and returns every rank's result in rank order (a
    /// panicking rank gives `Err` with its message; its peers' receives
    /// from it fail).
    pub fn run<R: Send>(
        n: usize,
        work: impl Fn(&ThreadTransport) -> R + Sync,
    ) -> Vec<std::thread::Result<R>> {
        let mut senders: Vec<Vec<Sender<Message>>> = (0..n).map(|_| Vec::new()).collect();
        let mut receivers: Vec<Vec<Receiver<Message>>> = (0..n).map(|_| Vec::new()).collect();
        for from in senders.iter_mut() {
            for to in receivers.iter_mut() {
                let (s, r) = channel();
                from.push(s);
                to.push(r);
            }
        }
        let transports: Vec<ThreadTransport> = senders
            .into_iter()
            .zip(receivers)
            .enumerate()
            .map(|(rank, (to, from))| ThreadTransport { rank, to, from })
            .collect();
        let work = &work;
        std::thread::scope(|s| {
            let handles: Vec<_> = transports
                .into_iter()
                .map(|t| s.spawn(move || work(&t)))
                .collect();
            handles.into_iter().map(|h| h.join()).collect()
        })
    }
}

impl Transport for ThreadTransport {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.to.len()
    }
    fn send(&self, to: usize, tag: u32, data: &[u8]) -> Result<()> {
        let peer = self.to.get(to).ok_or_else(|| {
            Error::Invalid(format!(
                "rank {}: no rank {to} among {}",
                self.rank,
                self.size()
            ))
        })?;
        // A receiver that has ended is reported by the receive it never
        // makes; sending into its channel is harmless.
        let _ = peer.send((tag, data.to_vec()));
        Ok(())
    }
    fn recv(&self, from: usize, tag: u32) -> Result<Vec<u8>> {
        let rank = self.rank;
        let channel = self.from.get(from).ok_or_else(|| {
            Error::Invalid(format!("rank {rank}: no rank {from} among {}", self.size()))
        })?;
        let (got, data) = channel.recv().map_err(|_| Error::HungUp {
            rank,
            peer: from,
            tag,
        })?;
        if got != tag {
            return Err(Error::Protocol {
                rank,
                peer: from,
                tag,
                reason: format!("got message {got} instead"),
            });
        }
        Ok(data)
    }
    fn sendrecv(&self, to: usize, data: &[u8], from: usize, tag: u32) -> Result<Vec<u8>> {
        self.send(to, tag, data)?;
        self.recv(from, tag)
    }
}

/// Tags of the collective helpers (the exchanges use tags below these;
/// MPI guarantees tags up to 32767).
const TAG_BROADCAST: u32 = 30_000;
const TAG_GATHER: u32 = 30_001;

/// Rank `root`'s `data` on every rank (`data` is read on the root only).
pub fn broadcast(t: &dyn Transport, root: usize, data: &[u8]) -> Result<Vec<u8>> {
    if t.rank() == root {
        for r in (0..t.size()).filter(|&r| r != root) {
            t.send(r, TAG_BROADCAST, data)?;
        }
        Ok(data.to_vec())
    } else {
        t.recv(root, TAG_BROADCAST)
    }
}

/// Returns on every rank only once every rank has called it (a gather to
/// rank 0 and a broadcast back).
pub fn barrier(t: &dyn Transport) -> Result<()> {
    gather(t, 0, &[])?;
    broadcast(t, 0, &[]).map(|_| ())
}

/// Every rank's `data`, in rank order, on `root` (`None` elsewhere).
pub fn gather(t: &dyn Transport, root: usize, data: &[u8]) -> Result<Option<Vec<Vec<u8>>>> {
    if t.rank() != root {
        t.send(root, TAG_GATHER, data)?;
        return Ok(None);
    }
    (0..t.size())
        .map(|r| {
            if r == root {
                Ok(data.to_vec())
            } else {
                t.recv(r, TAG_GATHER)
            }
        })
        .collect::<Result<Vec<_>>>()
        .map(Some)
}

/// Every rank's `data`, in rank order, on every rank.
pub fn all_gather(t: &dyn Transport, data: &[u8]) -> Result<Vec<Vec<u8>>> {
    let all = gather(t, 0, data)?;
    let packed = all.map(|parts| encode_parts(&parts)).unwrap_or_default();
    decode_parts(&broadcast(t, 0, &packed)?, t.rank())
}

/// The element-wise sums of every rank's `values` (all the same length),
/// on every rank.
pub fn all_sum(t: &dyn Transport, values: &[u64]) -> Result<Vec<u64>> {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let mut sum = vec![0u64; values.len()];
    for (r, part) in all_gather(t, &bytes)?.iter().enumerate() {
        if part.len() != bytes.len() {
            return Err(Error::Protocol {
                rank: t.rank(),
                peer: r,
                tag: TAG_GATHER,
                reason: format!("{} bytes of sums, expected {}", part.len(), bytes.len()),
            });
        }
        for (s, c) in sum.iter_mut().zip(part.chunks_exact(8)) {
            *s += u64::from_le_bytes(c.try_into().unwrap_or_default());
        }
    }
    Ok(sum)
}

fn encode_parts(parts: &[Vec<u8>]) -> Vec<u8> {
    let mut out = (parts.len() as u64).to_le_bytes().to_vec();
    for p in parts {
        out.extend_from_slice(&(p.len() as u64).to_le_bytes());
        out.extend_from_slice(p);
    }
    out
}

fn decode_parts(bytes: &[u8], rank: usize) -> Result<Vec<Vec<u8>>> {
    let bad = |reason: &str| Error::Protocol {
        rank,
        peer: 0,
        tag: TAG_BROADCAST,
        reason: reason.to_string(),
    };
    let mut r = crate::wire::Reader::new(bytes);
    let n = r.u64().ok_or_else(|| bad("no part count"))?;
    let mut out = Vec::new();
    for _ in 0..n {
        let len = r.u64().ok_or_else(|| bad("no part length"))?;
        out.push(
            r.bytes(len)
                .ok_or_else(|| bad("a part runs past the message"))?
                .to_vec(),
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collectives_agree_on_every_rank() {
        for n in 1..=5 {
            let out = ThreadTransport::run(n, |t| {
                let b = broadcast(t, n - 1, &[7, n as u8]).expect("broadcast");
                let all = all_gather(t, &[t.rank() as u8; 3]).expect("all_gather");
                let s = all_sum(t, &[1, t.rank() as u64]).expect("all_sum");
                barrier(t).expect("barrier");
                (b, all, s)
            });
            for r in out {
                let (b, all, s) = r.expect("rank ran");
                assert_eq!(b, vec![7, n as u8]);
                assert_eq!(all, (0..n).map(|r| vec![r as u8; 3]).collect::<Vec<_>>());
                assert_eq!(s, vec![n as u64, (n * (n - 1) / 2) as u64]);
            }
        }
    }

    #[test]
    fn a_rank_that_ends_makes_its_peers_fail_not_hang() {
        let out = ThreadTransport::run(3, |t| {
            if t.rank() == 2 {
                return Err(Error::Invalid("rank 2 failed on purpose".into()));
            }
            gather(t, 0, b"x").map(|_| ())
        });
        assert!(matches!(out[0], Ok(Err(Error::HungUp { peer: 2, .. }))));
        assert!(matches!(out[1], Ok(Ok(()))));
    }

    #[test]
    fn a_wrong_tag_is_a_protocol_error() {
        let out = ThreadTransport::run(2, |t| {
            if t.rank() == 0 {
                t.send(1, 5, b"a")
            } else {
                t.recv(0, 6).map(|_| ())
            }
        });
        assert!(matches!(out[1], Ok(Err(Error::Protocol { tag: 6, .. }))));
    }
}
