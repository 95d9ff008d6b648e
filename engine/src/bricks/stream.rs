//! Streaming bricks from a [`BrickSource`] into the pool (docs/algorithms.md
//! §12): a pool of reader threads reads records ahead of need, in schedule
//! order, into a bounded number of host buffers (`--memory`); the frame
//! converts each into the texel format in a persistent host-visible
//! staging ring, from which the GPU copies whole slots. A staging chunk is
//! reused only once the submission that copied from it has completed on
//! the timeline — checked on the host, because the validation layer cannot
//! see host writes.

use crate::conv::VoxelFormat;
use crate::device::{Device, Submission};
use crate::error::{Error, Result};
use crate::lane::UploadSubmission;
use crate::memory::{Buffer, BufferDesc};
use crate::Wait;
use flexblock_partition::{sanitize_f32, BrickSource, VoxelType};
use std::collections::{HashMap, VecDeque};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

type Job = (usize, Vec<u8>);
type Done = (usize, Vec<u8>, Result<(), flexblock_partition::Error>, f64);

/// Reader threads with a bounded number of buffers in flight.
#[derive(Debug)]
pub struct Readers {
    source: Arc<dyn BrickSource>,
    jobs: Option<Sender<Job>>,
    done: Receiver<Done>,
    threads: Vec<JoinHandle<()>>,
    /// Buffers not in use.
    spare: Vec<Vec<u8>>,
    /// Tiles wanted next, in order, not yet issued.
    queue: VecDeque<usize>,
    /// Tiles issued or read, not yet taken: `None` while in flight.
    pending: HashMap<usize, Option<Vec<u8>>>,
    /// Seconds spent reading, summed over threads, since the last take.
    pub read_s: f64,
    /// Bytes read since the last take of the figures.
    pub read_bytes: u64,
}

impl Readers {
    /// `threads` readers sharing `buffers` record buffers (at least 1 each).
    pub fn new(source: Arc<dyn BrickSource>, threads: usize, buffers: usize) -> Self {
        let (jobs, rx) = channel::<Job>();
        let (tx, done) = channel::<Done>();
        let rx = Arc::new(Mutex::new(rx));
        let threads: Vec<JoinHandle<()>> = (0..threads.max(1))
            .map(|i| {
                let (rx, tx, src) = (Arc::clone(&rx), tx.clone(), Arc::clone(&source));
                std::thread::Builder::new()
                    .name(format!("brick reader {i}"))
                    .spawn(move || loop {
                        let job = rx.lock().map(|r| r.recv());
                        let Ok(Ok((tile, mut buf))) = job else { return };
                        let t = src.layout().tile_at(tile);
                        let start = Instant::now();
                        let r = src.read_brick(t, &mut buf);
                        if tx
                            .send((tile, buf, r, start.elapsed().as_secs_f64()))
                            .is_err()
                        {
                            return;
                        }
                    })
                    .expect("spawn a brick reader thread")
            })
            .collect();
        let bytes = source.layout().record_bytes();
        Self {
            spare: (0..buffers.max(threads.len().max(1)))
                .map(|_| vec![0u8; bytes])
                .collect(),
            source,
            jobs: Some(jobs),
            done,
            threads,
            queue: VecDeque::new(),
            pending: HashMap::new(),
            read_s: 0.0,
            read_bytes: 0,
        }
    }

    /// Bytes of host memory the buffers hold.
    pub fn buffer_bytes(&self) -> u64 {
        (self.spare.len() + self.pending.len()) as u64 * self.source.layout().record_bytes() as u64
    }

    /// Replaces the read-ahead queue with `tiles`, in the order they will
    /// be taken (tiles already issued stay issued).
    pub fn want(&mut self, tiles: impl IntoIterator<Item = usize>) {
        self.queue = tiles
            .into_iter()
            .filter(|t| !self.pending.contains_key(t))
            .collect();
        self.issue();
    }

    fn issue(&mut self) {
        while !self.spare.is_empty() {
            let Some(t) = self.queue.pop_front() else {
                break;
            };
            if self.pending.contains_key(&t) {
                continue;
            }
            let buf = self.spare.pop().unwrap_or_default();
            if let Some(j) = &self.jobs {
                if j.send((t, buf)).is_err() {
                    break;
                }
            }
            self.pending.insert(t, None);
        }
    }

    fn receive(&mut self) -> Result<()> {
        let done = self
            .done
            .recv()
            .map_err(|_| Error::Unsupported("brick reader threads stopped".into()))?;
        self.arrived(done)
    }

    /// A finished read: its record waits to be taken, or its error.
    fn arrived(&mut self, (tile, buf, r, secs): Done) -> Result<()> {
        self.read_s += secs;
        self.read_bytes += buf.len() as u64;
        match r {
            Ok(()) => {
                self.pending.insert(tile, Some(buf));
                Ok(())
            }
            Err(e) => {
                self.pending.remove(&tile);
                self.spare.push(buf);
                Err(e.into())
            }
        }
    }

    /// The record of `tile`, waiting for it (reading it now if it was not
    /// asked for). Give the buffer back with [`Readers::recycle`].
    pub fn take(&mut self, tile: usize) -> Result<Vec<u8>> {
        loop {
            match self.pending.get(&tile) {
                Some(Some(_)) => {
                    return Ok(self.pending.remove(&tile).flatten().unwrap_or_default())
                }
                Some(None) => self.receive()?,
                None => {
                    // Not asked for in this order: read it next. When every
                    // buffer holds a read-ahead record, take one more
                    // buffer rather than wait on reads that cannot finish.
                    if self.spare.is_empty() && self.pending.values().all(Option::is_some) {
                        self.spare
                            .push(vec![0u8; self.source.layout().record_bytes()]);
                    }
                    self.queue.retain(|&t| t != tile);
                    self.queue.push_front(tile);
                    self.issue();
                    if !self.pending.contains_key(&tile) {
                        self.receive()?;
                    }
                }
            }
        }
    }

    /// Takes in every record the threads have finished, without waiting
    /// (a failed read is an error).
    pub fn poll(&mut self) -> Result<()> {
        while let Ok(done) = self.done.try_recv() {
            self.arrived(done)?;
        }
        Ok(())
    }

    /// True when `tile`'s record has been read and waits to be taken
    /// (after [`Readers::poll`]).
    pub fn is_ready(&self, tile: usize) -> bool {
        matches!(self.pending.get(&tile), Some(Some(_)))
    }

    /// Gives back the buffers of records read but not taken that are not
    /// among `tiles` (a read ahead that guessed wrong), and issues the
    /// next reads with them. Records still being read are kept.
    pub fn discard_except(&mut self, tiles: &[usize]) {
        let stale: Vec<usize> = self
            .pending
            .iter()
            .filter(|(t, r)| r.is_some() && !tiles.contains(t))
            .map(|(&t, _)| t)
            .collect();
        for t in stale {
            if let Some(Some(buf)) = self.pending.remove(&t) {
                self.spare.push(buf);
            }
        }
        self.issue();
    }

    /// Returns a buffer from [`Readers::take`] and issues the next reads.
    pub fn recycle(&mut self, buf: Vec<u8>) {
        self.spare.push(buf);
        self.issue();
    }
}

impl Drop for Readers {
    fn drop(&mut self) {
        self.jobs = None;
        while self.done.try_recv().is_ok() {}
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Converts a little-endian record of `voxel` values into texels of
/// `format` (i16 biased to unsigned, f32 by [`sanitize_f32`], rgb8 widened
/// to rgba8 with alpha 255) in `dst`.
pub fn to_texels(voxel: VoxelType, format: &VoxelFormat, src: &[u8], dst: &mut [u8]) -> Result<()> {
    let voxels = src.len() / voxel.bytes();
    if dst.len() != voxels * format.bytes || !src.len().is_multiple_of(voxel.bytes()) {
        return Err(Error::Unsupported(format!(
            "staging: {} bytes of {voxel} into {} bytes of {:?}",
            src.len(),
            dst.len(),
            format.format
        )));
    }
    match voxel {
        VoxelType::U8 => dst.copy_from_slice(src),
        VoxelType::U16 => {
            for (d, s) in dst.chunks_exact_mut(2).zip(src.chunks_exact(2)) {
                d.copy_from_slice(&u16::from_le_bytes([s[0], s[1]]).to_ne_bytes());
            }
        }
        VoxelType::I16 => {
            for (d, s) in dst.chunks_exact_mut(2).zip(src.chunks_exact(2)) {
                let v = (i32::from(i16::from_le_bytes([s[0], s[1]])) + 32768) as u16;
                d.copy_from_slice(&v.to_ne_bytes());
            }
        }
        VoxelType::F32 => {
            for (d, s) in dst.chunks_exact_mut(4).zip(src.chunks_exact(4)) {
                let v = sanitize_f32(f32::from_le_bytes([s[0], s[1], s[2], s[3]]));
                d.copy_from_slice(&v.to_ne_bytes());
            }
        }
        VoxelType::Rgba8 => dst.copy_from_slice(src),
        VoxelType::Rgb8 => {
            for (d, s) in dst.chunks_exact_mut(4).zip(src.chunks_exact(3)) {
                d.copy_from_slice(&[s[0], s[1], s[2], 255]);
            }
        }
    }
    Ok(())
}

/// The submission that last copied from a staging chunk: on the compute
/// queue's timeline, or on the upload lane's.
#[derive(Clone, Copy, Debug)]
enum CopiedBy {
    Main(Submission),
    Lane(UploadSubmission),
}

/// A ring of slot-sized chunks in one persistent host-visible buffer.
#[derive(Debug)]
pub struct StagingRing {
    pub buffer: Buffer,
    chunk: u64,
    /// Per chunk: the submission that last copied from it.
    busy_until: Vec<CopiedBy>,
    next: usize,
    /// Chunks handed out since the last [`StagingRing::submitted`].
    open: Vec<usize>,
    /// Seconds spent waiting for the GPU to release chunks, since the last
    /// [`StagingRing::take_wait_s`].
    wait_s: f64,
}

impl StagingRing {
    /// `chunks` chunks of `chunk` bytes.
    pub fn new(device: &Device, chunk: u64, chunks: usize) -> Result<Self> {
        let chunks = chunks.max(1);
        let buffer =
            device.create_buffer("staging ring", BufferDesc::staging(chunk * chunks as u64))?;
        if buffer.allocation.mapped_ptr().is_none() {
            device.destroy_buffer(buffer);
            return Err(Error::Unsupported(
                "staging memory is not host-visible".into(),
            ));
        }
        Ok(Self {
            buffer,
            chunk,
            busy_until: vec![CopiedBy::Main(Submission(0)); chunks],
            next: 0,
            open: Vec::new(),
            wait_s: 0.0,
        })
    }

    /// Number of chunks.
    pub fn chunks(&self) -> usize {
        self.busy_until.len()
    }

    /// Chunks handed out and not yet submitted.
    pub fn open_chunks(&self) -> usize {
        self.open.len()
    }

    /// The next chunk (waiting until the GPU is done with it) as its byte
    /// offset and mapped memory. Fails if every chunk is handed out and not
    /// yet submitted (the caller must submit first).
    pub fn acquire(&mut self, device: &Device) -> Result<(u64, &mut [u8])> {
        if self.open.len() == self.chunks() {
            return Err(Error::Unsupported(
                "staging ring: every chunk awaits submission".into(),
            ));
        }
        let i = self.next;
        self.next = (self.next + 1) % self.chunks();
        let until = self.busy_until[i];
        let done = |device: &Device| -> Result<(u64, u64, &'static str)> {
            Ok(match until {
                CopiedBy::Main(s) => (device.completed()?, s.0, "the compute timeline"),
                CopiedBy::Lane(s) => (device.upload_completed()?, s.0, "the upload lane"),
            })
        };
        let (reached, needed, _) = done(device)?;
        if reached < needed {
            let t = Instant::now();
            match until {
                CopiedBy::Main(s) => device.wait(s, Wait::Staging)?,
                CopiedBy::Lane(s) => device.wait_upload(s, Wait::Staging)?,
            }
            self.wait_s += t.elapsed().as_secs_f64();
        }
        // The host-side check the validation layer cannot make.
        let (reached, needed, timeline) = done(device)?;
        if reached < needed {
            return Err(Error::Unsupported(format!(
                "staging chunk {i} reused at {reached} on {timeline} before its copy ({needed}) completed"
            )));
        }
        self.open.push(i);
        let off = i as u64 * self.chunk;
        let mem = self
            .buffer
            .allocation
            .mapped_slice_mut()
            .ok_or_else(|| Error::Unsupported("staging memory is not host-visible".into()))?;
        Ok((off, &mut mem[off as usize..(off + self.chunk) as usize]))
    }

    /// Forgets the chunks handed out for copies that were never submitted
    /// (their frame failed): each counts as read by `after` (the last
    /// submission), so none is reused before the GPU is past it.
    pub fn abandon_open(&mut self, after: Submission) {
        for i in self.open.drain(..) {
            self.busy_until[i] = CopiedBy::Main(after);
        }
    }

    /// Seconds waited for chunks since the last call.
    pub fn take_wait_s(&mut self) -> f64 {
        std::mem::take(&mut self.wait_s)
    }

    /// Marks the chunks handed out since the last call as read by `sub`.
    pub fn submitted(&mut self, sub: Submission) {
        for i in self.open.drain(..) {
            self.busy_until[i] = CopiedBy::Main(sub);
        }
    }

    /// Marks the chunks handed out since the last call as read by upload
    /// lane submission `sub`.
    pub fn submitted_upload(&mut self, sub: UploadSubmission) {
        for i in self.open.drain(..) {
            self.busy_until[i] = CopiedBy::Lane(sub);
        }
    }

    /// Releases the buffer once all submitted work has completed.
    pub fn release(self, device: &Device) {
        device.release_buffer_after(self.buffer, device.last_submission());
    }
}
