//! A frame traced as several ranks' parts in one process (docs/algorithms.md
//! §15): the rounds `forward_rounds` runs between processes, with the rays
//! routed by hand through the wire encoding ([`encode_rays`]) — for tests
//! and for studying a rank count without MPI. Every rank's rays for one
//! round are delivered before the next, exactly as between processes.

use super::part::{cell_owner, decode_rays, encode_rays};
use super::queues::{Frame, QueueTracer};
use super::ray::RayCounts;
use crate::celltree_ranks::PartTree;
use crate::error::Error;
use crate::schedule::Scheduler;
use crate::{Camera, Result};

/// Rounds after which a frame is taken not to end (a bug, not a frame).
const MAX_ROUNDS: usize = 10_000;

/// The ranks' shares of one frame.
#[derive(Debug)]
pub struct PartsFrame {
    /// Each rank's frame (sum the images for the frame).
    pub frames: Vec<Frame>,
    /// Each rank's part of the cell-tree (empty when none is built).
    pub trees: Vec<PartTree>,
    /// Rounds until the created and finished counts agreed.
    pub rounds: usize,
}

/// The frame seen by `camera` traced as `schedulers.len()` ranks, rank `r`
/// picking its cells with `schedulers[r]`. Fails if a rank is sent a ray
/// for a cell it does not own or sends one for its own.
pub fn trace_parts(
    tracer: &QueueTracer<'_>,
    camera: &Camera,
    schedulers: &mut [Box<dyn Scheduler>],
) -> Result<PartsFrame> {
    let ranks = schedulers.len();
    let cells = tracer.grid.len();
    let pixels = tracer.size.0 * tracer.size.1;
    let mut parts = (0..ranks)
        .map(|r| tracer.part(camera, r, ranks))
        .collect::<Result<Vec<_>>>()?;
    // inbox[to][from]: what `from` sent `to` in the last round.
    let mut inbox: Vec<Vec<Vec<u8>>> = vec![vec![Vec::new(); ranks]; ranks];
    let mut rounds = 0;
    loop {
        rounds += 1;
        if rounds > MAX_ROUNDS {
            return Err(Error::invalid("rounds", format!("more than {MAX_ROUNDS}")));
        }
        let mut next: Vec<Vec<Vec<u8>>> = vec![vec![Vec::new(); ranks]; ranks];
        for (r, part) in parts.iter_mut().enumerate() {
            let incoming = inbox[r]
                .iter()
                .map(|b| decode_rays(b, pixels))
                .collect::<Result<Vec<_>>>()?;
            if let Some(&(c, _)) = incoming
                .iter()
                .flatten()
                .find(|(c, _)| cell_owner(*c, cells, ranks) != r)
            {
                return Err(Error::invalid(
                    "ray cell",
                    format!("rank {r} was sent a ray for cell {c}, not its own"),
                ));
            }
            for (c, ray) in part.run(tracer, schedulers[r].as_mut(), incoming)? {
                let to = cell_owner(c, cells, ranks);
                if to == r {
                    return Err(Error::invalid(
                        "ray cell",
                        format!("rank {r} sent a ray for its own cell {c}"),
                    ));
                }
                encode_rays(&[(c, ray)], &mut next[to][r]);
            }
        }
        inbox = next;
        let (mut created, mut finished) = (RayCounts::default(), RayCounts::default());
        for p in &parts {
            let (c, f) = p.counts();
            created.merge(&c);
            finished.merge(&f);
        }
        if created == finished {
            if inbox.iter().flatten().any(|b| !b.is_empty()) {
                return Err(Error::invalid(
                    "rounds",
                    "the counts agree with rays in flight",
                ));
            }
            break;
        }
    }
    let trees = parts
        .iter()
        .map(|p| p.tree().cloned().unwrap_or_default())
        .collect();
    let frames = parts
        .into_iter()
        .zip(schedulers.iter())
        .map(|(p, s)| p.finish(tracer, camera, s.as_ref()))
        .collect();
    Ok(PartsFrame {
        frames,
        trees,
        rounds,
    })
}
