//! Ray forwarding between ranks (docs/algorithms.md §15), for any ray format:
//! bulk-synchronous rounds. In each round every rank runs its local work
//! with the rays it received, and sends each other rank one batch (bytes)
//! of the rays that entered that rank's cells; the round ends with the
//! global counts of rays created and finished, and the rounds end when they
//! agree — a ray in flight is created but not finished, so agreement means
//! no ray is left anywhere.

use crate::error::{Error, Result};
use crate::transport::{all_sum, Transport};

/// Tag of the ray batches.
const TAG_RAYS: u32 = 200;

/// What one rank's work in a round produced.
#[derive(Debug, Default)]
pub struct RoundOut {
    /// One batch per rank (this rank's own is ignored; empty ones are
    /// sent too, so every rank knows a round's batches are all in).
    pub batches: Vec<Vec<u8>>,
    /// Rays this rank has created and finished since the frame began.
    pub created: u64,
    pub finished: u64,
}

/// What the forwarding cost on this rank.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ForwardStats {
    pub rounds: usize,
    pub bytes_sent: u64,
    /// Time in the exchanges (batches and counts), ms.
    pub exchange_ms: f64,
}

/// Every rank's batch for this rank, in rank order (its own `outgoing[me]`
/// kept), by ring steps (send to `r + s`, receive from `r − s`).
pub fn all_to_all(t: &dyn Transport, outgoing: Vec<Vec<u8>>, tag: u32) -> Result<Vec<Vec<u8>>> {
    let (me, n) = (t.rank(), t.size());
    if outgoing.len() != n {
        return Err(Error::Invalid(format!(
            "rank {me}: {} batches for {n} ranks",
            outgoing.len()
        )));
    }
    let mut incoming = vec![Vec::new(); n];
    let mut outgoing = outgoing;
    incoming[me] = std::mem::take(&mut outgoing[me]);
    for s in 1..n {
        let (to, from) = ((me + s) % n, (me + n - s) % n);
        incoming[from] = t.sendrecv(to, &outgoing[to], from, tag)?;
    }
    Ok(incoming)
}

/// Runs `work` in rounds until the global created and finished counts
/// agree. `work` gets the batches the other ranks sent this rank in the
/// previous round (empty in the first) and returns its [`RoundOut`].
pub fn forward_rounds(
    t: &dyn Transport,
    mut work: impl FnMut(Vec<Vec<u8>>) -> Result<RoundOut>,
) -> Result<ForwardStats> {
    let me = t.rank();
    let mut stats = ForwardStats::default();
    let mut incoming = vec![Vec::new(); t.size()];
    loop {
        stats.rounds += 1;
        let out = work(std::mem::take(&mut incoming))?;
        let clock = std::time::Instant::now();
        stats.bytes_sent += out
            .batches
            .iter()
            .enumerate()
            .filter(|&(r, _)| r != me)
            .map(|(_, b)| b.len() as u64)
            .sum::<u64>();
        incoming = all_to_all(t, out.batches, TAG_RAYS)?;
        incoming[me].clear();
        let sums = all_sum(t, &[out.created, out.finished])?;
        stats.exchange_ms += clock.elapsed().as_secs_f64() * 1e3;
        if sums[0] == sums[1] {
            if incoming.iter().any(|b| !b.is_empty()) {
                return Err(Error::Invalid(format!(
                    "rank {me}: every ray finished, yet rays arrived"
                )));
            }
            return Ok(stats);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ThreadTransport;

    /// A toy: each "ray" is a hop count; a rank decrements it and passes
    /// it to the next rank until it reaches zero.
    #[test]
    fn rounds_end_when_every_hop_is_done() {
        for n in 1..=6usize {
            let out = ThreadTransport::run(n, |t| {
                let me = t.rank();
                let (mut created, mut finished) = (0u64, 0u64);
                let mut first = true;
                let stats = forward_rounds(t, |incoming| {
                    let mut hops: Vec<u8> = incoming.concat();
                    if first {
                        first = false;
                        hops.push((me * 3 + 2) as u8);
                        created += 1;
                    }
                    let mut batches = vec![Vec::new(); n];
                    for h in hops {
                        if h == 0 {
                            finished += 1;
                        } else {
                            batches[(me + 1) % n].push(h - 1);
                        }
                    }
                    // A hop to oneself (one rank) stays local: run it now.
                    let mine = std::mem::take(&mut batches[me]);
                    let mut local = mine;
                    while let Some(h) = local.pop() {
                        if h == 0 {
                            finished += 1;
                        } else {
                            local.push(h - 1);
                        }
                    }
                    Ok(RoundOut {
                        batches,
                        created,
                        finished,
                    })
                })
                .expect("rounds");
                (stats.rounds, finished)
            });
            let results: Vec<(usize, u64)> = out.into_iter().map(|r| r.expect("rank")).collect();
            let total: u64 = results.iter().map(|r| r.1).sum();
            assert_eq!(total, n as u64, "{n} ranks: every ray finished once");
            let longest = (n - 1) * 3 + 2;
            let rounds = results[0].0;
            assert!(
                results.iter().all(|r| r.0 == rounds),
                "same rounds everywhere"
            );
            if n > 1 {
                assert_eq!(
                    rounds,
                    longest + 1,
                    "{n} ranks: one round per hop, plus the last"
                );
            }
        }
    }
}
