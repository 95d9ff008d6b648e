//! Sort-last compositing across ranks (docs/algorithms.md §15): every rank holds
//! the images of its runs of cells, the frame's visibility order numbers
//! those images `0..M` front to back, and an exchange leaves the ordered
//! composite on rank 0.
//!
//! Each image is a *virtual rank*: a rank that owns several runs takes
//! part several times, so the image numbers, not the ranks, decide the
//! blend order. That is what makes binary swap and radix-k correct for any
//! partition: a group of consecutive virtual ranks always holds a
//! contiguous stretch of the visibility order.
//!
//! - **Direct send**: the screen is cut into one band of rows per rank;
//!   every image sends each band its part; a band's owner blends what it
//!   got in image order, then the bands are gathered.
//! - **Binary swap**: images beyond the largest power of two are first
//!   folded into their front neighbours; then `log2` rounds in which
//!   partners split their region in two, swap halves and blend (the
//!   lower-numbered partner is in front).
//! - **Radix-k**: the same rounds with groups of `k` (the image count's
//!   prime factors, pairs of 2 merged into 4): any `M`, no folding.
//!
//! Pieces are sparse (only their image's rectangle is sent), every
//! message between two ranks in a round travels as one batch, and a round's
//! batches move in ring steps (step `s`: send to `r + s`, receive from
//! `r − s`), each rank making at most one call per step, so blocking
//! transports cannot deadlock.

use crate::error::{Error, Result};
use crate::piece::{area, intersect, strip, Piece, Rect};
use crate::transport::Transport;
use crate::wire::Reader;
use std::collections::{BTreeSet, HashMap};
use std::time::Instant;

/// How the ranks combine their images.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Exchange {
    /// One band of rows per rank, gathered at the end.
    Direct,
    /// Binary swap with ordered blend (folding non-powers of two).
    #[default]
    Swap,
    /// Radix-k over the image count's factors.
    Radix,
}

impl Exchange {
    /// Every exchange, in the order tables list them.
    pub const ALL: [Exchange; 3] = [Exchange::Direct, Exchange::Swap, Exchange::Radix];

    /// The lower-case name the command line uses.
    pub fn name(self) -> &'static str {
        match self {
            Exchange::Direct => "direct",
            Exchange::Swap => "swap",
            Exchange::Radix => "radix",
        }
    }
}

/// What every rank knows about a frame's images before the exchange.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Composition {
    pub width: u32,
    pub height: u32,
    /// The rank holding each image, images front to back.
    pub owners: Vec<usize>,
}

/// What one exchange cost on this rank.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExchangeStats {
    /// Bytes this rank sent to other ranks (headers included).
    pub bytes_sent: u64,
    /// Messages this rank sent to other ranks.
    pub messages: u64,
    /// Wall time of the whole exchange, gather included, ms.
    pub exchange_ms: f64,
    /// Part of it spent blending, ms.
    pub composite_ms: f64,
    /// Rounds (folding and the final gather included).
    pub rounds: usize,
}

/// Radix-k's group sizes for `m` images: prime factors ascending, pairs of
/// 2 merged into 4 (`[]` for one image).
pub fn radix_factors(m: usize) -> Vec<u32> {
    let mut primes = Vec::new();
    let (mut n, mut p) = (m, 2);
    while n > 1 {
        if p * p > n {
            primes.push(n as u32);
            break;
        }
        if n % p == 0 {
            primes.push(p as u32);
            n /= p;
        } else {
            p += 1;
        }
    }
    let twos = primes.iter().filter(|&&p| p == 2).count();
    let mut out = vec![4; twos / 2];
    if twos % 2 == 1 {
        out.push(2);
    }
    out.extend(primes.into_iter().filter(|&p| p != 2));
    out
}

/// One piece in flight between two images (or an image and a band).
#[derive(Debug)]
struct Msg {
    from: u32,
    to: u32,
    piece: Piece,
}

/// Tags: each round of an exchange has its own.
const TAG_BASE: u32 = 100;

/// Composites `own` — this rank's images as `(image number, piece)`; an
/// image of this rank left out is transparent — by `method`. Returns the
/// frame on rank 0 (`None` elsewhere) and what the exchange cost here.
pub fn composite(
    t: &dyn Transport,
    job: &Composition,
    own: Vec<(usize, Piece)>,
    method: Exchange,
) -> Result<(Option<Piece>, ExchangeStats)> {
    let start = Instant::now();
    let mut ex = Exchanger::new(t, job);
    let frame: Rect = [0, 0, job.width, job.height];
    let mut mine: HashMap<usize, Piece> = HashMap::new();
    for (v, p) in own {
        if job.owners.get(v) != Some(&t.rank()) {
            return Err(Error::Invalid(format!(
                "rank {}: image {v} is not this rank's (owners {:?})",
                t.rank(),
                job.owners
            )));
        }
        if intersect(p.rect, frame) != p.rect {
            return Err(Error::Invalid(format!(
                "rank {}: image {v} covers {:?}, outside the {}x{} frame",
                t.rank(),
                p.rect,
                job.width,
                job.height
            )));
        }
        if mine.insert(v, p).is_some() {
            return Err(Error::Invalid(format!(
                "rank {}: image {v} given twice",
                t.rank()
            )));
        }
    }
    for (v, &o) in job.owners.iter().enumerate() {
        if o >= t.size() {
            return Err(Error::Invalid(format!(
                "image {v} belongs to rank {o}, but there are {} ranks",
                t.size()
            )));
        }
        if o == t.rank() {
            mine.entry(v).or_default();
        }
    }
    // Final pieces: (region, piece) pairs that tile the frame.
    let finals = match method {
        _ if job.owners.is_empty() => Vec::new(),
        Exchange::Direct => ex.direct(mine)?,
        Exchange::Swap => {
            let (act, held) = ex.fold(mine)?;
            let rounds = vec![2; act.len().trailing_zeros() as usize];
            ex.rounds(&act, held, &rounds)?
        }
        Exchange::Radix => {
            let act: Vec<usize> = (0..job.owners.len()).collect();
            let held = mine.into_iter().map(|(v, p)| (v, (frame, p))).collect();
            ex.rounds(&act, held, &radix_factors(job.owners.len()))?
        }
    };
    let image = ex.gather(finals)?;
    ex.stats.exchange_ms = start.elapsed().as_secs_f64() * 1e3;
    Ok((image, ex.stats))
}

struct Exchanger<'a> {
    t: &'a dyn Transport,
    job: &'a Composition,
    stats: ExchangeStats,
    tag: u32,
}

impl<'a> Exchanger<'a> {
    fn new(t: &'a dyn Transport, job: &'a Composition) -> Self {
        Self {
            t,
            job,
            stats: ExchangeStats::default(),
            tag: TAG_BASE,
        }
    }

    fn frame(&self) -> Rect {
        [0, 0, self.job.width, self.job.height]
    }

    /// Blends `pieces` (front to back), timing it.
    fn blend(&mut self, pieces: Vec<Piece>) -> Piece {
        let t = Instant::now();
        let mut acc = Piece::empty();
        for p in pieces {
            acc = Piece::over_owned(acc, p);
        }
        self.stats.composite_ms += t.elapsed().as_secs_f64() * 1e3;
        acc
    }

    /// Direct send: band `r` of the rows to rank `r`.
    fn direct(&mut self, mine: HashMap<usize, Piece>) -> Result<Vec<(Rect, Piece)>> {
        let n = self.t.size() as u32;
        let band = |r: u32| {
            let h = u64::from(self.job.height);
            let at = |i: u32| (h * u64::from(i) / u64::from(n)) as u32;
            [0, at(r), self.job.width, at(r + 1)]
        };
        let mut out = Outbox::new(self.t.rank(), n as usize);
        for (&v, p) in &mine {
            for r in 0..n {
                out.crop(r as usize, (v as u32, r), p, band(r));
            }
        }
        let links: BTreeSet<(usize, usize)> = self
            .job
            .owners
            .iter()
            .flat_map(|&o| (0..n as usize).map(move |r| (o, r)))
            .collect();
        let mut got = self.route(out, &links)?;
        got.sort_by_key(|m| m.from);
        let pieces: Vec<Piece> = got.into_iter().map(|m| m.piece).collect();
        let me = self.t.rank() as u32;
        let acc = self.blend(pieces);
        Ok(vec![(band(me), acc)])
    }

    /// Binary swap's folding: images past the largest power of two `P`
    /// are blended into their front neighbours (`2i + 1` into `2i`).
    /// Returns the active images in order and what this rank holds.
    #[allow(clippy::type_complexity)]
    fn fold(
        &mut self,
        mut mine: HashMap<usize, Piece>,
    ) -> Result<(Vec<usize>, HashMap<usize, (Rect, Piece)>)> {
        let m = self.job.owners.len();
        let frame = self.frame();
        if m <= 1 || m.is_power_of_two() {
            let act = (0..m).collect();
            return Ok((
                act,
                mine.into_iter().map(|(v, p)| (v, (frame, p))).collect(),
            ));
        }
        let e = m - (1 << (usize::BITS - 1 - m.leading_zeros()));
        let owners = &self.job.owners;
        let links: BTreeSet<(usize, usize)> =
            (0..e).map(|i| (owners[2 * i + 1], owners[2 * i])).collect();
        let mut out = Outbox::new(self.t.rank(), self.t.size());
        for i in 0..e {
            if let Some(p) = mine.remove(&(2 * i + 1)) {
                out.piece(owners[2 * i], ((2 * i + 1) as u32, (2 * i) as u32), p);
            }
        }
        let got = self.route(out, &links)?;
        for msg in got {
            let front = mine.remove(&(msg.to as usize)).unwrap_or_default();
            let b = self.blend(vec![front, msg.piece]);
            mine.insert(msg.to as usize, b);
        }
        let act: Vec<usize> = (0..m - e)
            .map(|j| if j < e { 2 * j } else { j + e })
            .collect();
        let held = mine.into_iter().map(|(v, p)| (v, (frame, p))).collect();
        Ok((act, held))
    }

    /// Radix rounds over the active images `act` (front to back): in round
    /// `i` the images that differ only in mixed-radix digit `i` form a
    /// group of `factors[i]`; each cuts the group's common region into
    /// strips, keeps the strip of its digit and blends the group's pieces
    /// of it in digit order.
    fn rounds(
        &mut self,
        act: &[usize],
        mut held: HashMap<usize, (Rect, Piece)>,
        factors: &[u32],
    ) -> Result<Vec<(Rect, Piece)>> {
        let count: usize = factors.iter().map(|&k| k as usize).product();
        if count != act.len() {
            return Err(Error::Invalid(format!(
                "radix rounds {factors:?} cover {count} images, not {}",
                act.len()
            )));
        }
        let owners = &self.job.owners;
        let mut stride = 1usize;
        for &k in factors {
            let k = k as usize;
            let group = |j: usize| {
                let d = (j / stride) % k;
                (d, j - d * stride)
            };
            let mut links = BTreeSet::new();
            for j in 0..act.len() {
                let (d, base) = group(j);
                for m in (0..k).filter(|&m| m != d) {
                    links.insert((owners[act[j]], owners[act[base + m * stride]]));
                }
            }
            let mut out = Outbox::new(self.t.rank(), self.t.size());
            let mut kept = HashMap::new();
            for (j, &v) in act.iter().enumerate() {
                let Some((region, piece)) = held.remove(&v) else {
                    continue;
                };
                let (d, base) = group(j);
                for m in 0..k {
                    let part = strip(region, k as u32, m as u32);
                    if m == d {
                        kept.insert(j, (part, piece.crop(part)));
                    } else {
                        let to = base + m * stride;
                        out.crop(owners[act[to]], (j as u32, to as u32), &piece, part);
                    }
                }
            }
            let mut got: HashMap<usize, Vec<Msg>> = HashMap::new();
            for msg in self.route(out, &links)? {
                got.entry(msg.to as usize).or_default().push(msg);
            }
            for (j, (part, own)) in kept {
                let mut mine = got.remove(&j).unwrap_or_default();
                mine.push(Msg {
                    from: j as u32,
                    to: j as u32,
                    piece: own,
                });
                mine.sort_by_key(|m| m.from);
                let pieces: Vec<Piece> = mine.into_iter().map(|m| m.piece).collect();
                let b = self.blend(pieces);
                held.insert(act[j], (part, b));
            }
            stride *= k;
        }
        Ok(held.into_values().collect())
    }

    /// Sends each final piece to rank 0, which pastes them into the frame.
    fn gather(&mut self, finals: Vec<(Rect, Piece)>) -> Result<Option<Piece>> {
        let frame = self.frame();
        let links: BTreeSet<(usize, usize)> = (1..self.t.size()).map(|r| (r, 0)).collect();
        let mut out = Outbox::new(self.t.rank(), self.t.size());
        for (_, piece) in finals {
            out.piece(0, (0, 0), piece);
        }
        let got = self.route(out, &links)?;
        if self.t.rank() != 0 {
            return Ok(None);
        }
        let mut image = Piece::transparent(frame);
        for m in &got {
            image.paste(&m.piece);
        }
        Ok(Some(image))
    }

    /// Delivers one round's messages: local ones directly, the others as
    /// one batch per destination rank in ring steps over the rank pairs in
    /// `links` (which every rank computes alike).
    fn route(&mut self, out: Outbox, links: &BTreeSet<(usize, usize)>) -> Result<Vec<Msg>> {
        let (t, me, n) = (self.t, self.t.rank(), self.t.size());
        let tag = self.tag;
        self.tag += 1;
        self.stats.rounds += 1;
        let Outbox {
            mut batches,
            counts,
            local: mut got,
            ..
        } = out;
        if let Some(to) = (0..n).find(|&r| counts[r] > 0 && !links.contains(&(me, r))) {
            return Err(Error::Invalid(format!(
                "rank {me}: a piece for rank {to} outside this round's links"
            )));
        }
        let frame = self.frame();
        for s in 1..n {
            let (to, from) = ((me + s) % n, (me + n - s) % n);
            let send = links.contains(&(me, to));
            let recv = links.contains(&(from, me));
            let mut body = Vec::new();
            if send {
                body = std::mem::take(&mut batches[to]);
                body[..4].copy_from_slice(&counts[to].to_le_bytes());
                self.stats.bytes_sent += body.len() as u64;
                self.stats.messages += 1;
            }
            let reply = match (send, recv) {
                (true, true) => Some(t.sendrecv(to, &body, from, tag)?),
                (true, false) => {
                    t.send(to, tag, &body)?;
                    None
                }
                (false, true) => Some(t.recv(from, tag)?),
                (false, false) => None,
            };
            if let Some(reply) = reply {
                decode_batch(&reply, frame, &mut got).ok_or_else(|| Error::Protocol {
                    rank: me,
                    peer: from,
                    tag,
                    reason: format!("a garbled batch of {} bytes", reply.len()),
                })?;
            }
        }
        Ok(got)
    }
}

/// One round's outgoing pieces: those for this rank as pieces, the others
/// encoded straight into one batch per rank (a count, patched when sent,
/// then `from`, `to` and the piece for each).
struct Outbox {
    me: usize,
    batches: Vec<Vec<u8>>,
    counts: Vec<u32>,
    local: Vec<Msg>,
}

impl Outbox {
    fn new(me: usize, ranks: usize) -> Self {
        Self {
            me,
            batches: vec![0u32.to_le_bytes().to_vec(); ranks],
            counts: vec![0; ranks],
            local: Vec::new(),
        }
    }

    /// The part of `src` inside `rect`, from image `from` to image (or
    /// band) `to` on rank `rank`; nothing when that part is empty.
    fn crop(&mut self, rank: usize, (from, to): (u32, u32), src: &Piece, rect: Rect) {
        if rank == self.me {
            let piece = src.crop(rect);
            if area(piece.rect) > 0 {
                self.local.push(Msg { from, to, piece });
            }
            return;
        }
        let b = &mut self.batches[rank];
        let at = b.len();
        b.extend_from_slice(&from.to_le_bytes());
        b.extend_from_slice(&to.to_le_bytes());
        if src.encode_crop(rect, b) {
            self.counts[rank] += 1;
        } else {
            b.truncate(at);
        }
    }

    /// All of `piece` (nothing when it is empty).
    fn piece(&mut self, rank: usize, (from, to): (u32, u32), piece: Piece) {
        if rank == self.me {
            if area(piece.rect) > 0 {
                self.local.push(Msg { from, to, piece });
            }
            return;
        }
        let rect = piece.rect;
        self.crop(rank, (from, to), &piece, rect);
    }
}

fn decode_batch(bytes: &[u8], frame: Rect, out: &mut Vec<Msg>) -> Option<()> {
    let mut r = Reader::new(bytes);
    let n = r.u32()?;
    for _ in 0..n {
        let from = r.u32()?;
        let to = r.u32()?;
        let piece = Piece::decode(&mut r, frame)?;
        out.push(Msg { from, to, piece });
    }
    r.done().then_some(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radix_factors_multiply_back() {
        assert_eq!(radix_factors(1), Vec::<u32>::new());
        assert_eq!(radix_factors(8), vec![4, 2]);
        assert_eq!(radix_factors(12), vec![4, 3]);
        assert_eq!(radix_factors(7), vec![7]);
        for m in 1..200 {
            let p: u32 = radix_factors(m).iter().product();
            assert_eq!(p as usize, m);
        }
    }
}
