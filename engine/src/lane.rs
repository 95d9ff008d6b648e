//! The upload lane: brick copies submitted apart from the compute work, on
//! their own timeline, so that a discrete GPU's copy engine streams bricks
//! while its compute units ray cast.
//!
//! Where the device has a transfer-only queue family, the lane is a queue
//! of that family, and the brick atlas is created shared (`CONCURRENT`)
//! between the two families: uploads write slots while passes sample
//! others, so an exclusive atlas would need an ownership transfer of the
//! whole image around every batch, and would serialize the two queues.
//! Where it has none (lavapipe: one family, one queue), the lane can still
//! run on the compute queue itself (`UploadQueue::Separate`): the same
//! protocol — its own timeline, a wait for the passes that last read the
//! slots it overwrites, the passes' wait for its copies, transfer-stage
//! barriers only — then runs under the validation layer on any device.
//!
//! Both directions use binary semaphores, which the validation layer here
//! (1.3.239) models in its queue-submit synchronization check, where it
//! does not model timeline ones (that came with layers 1.3.296): so the
//! dependencies the frames rely on are the ones it checks. A pass waits
//! for every lane submission not yet waited for (one semaphore each). A
//! lane submission waits for the pass that last sampled the slots it
//! overwrites: every pass signals one semaphore, and the lane waits for
//! that pass's and all earlier ones not yet waited (passes complete in
//! order, so those cost no extra wait). The timelines serve host waits.

use crate::device::{Device, HookSemaphores, Submission, SubmitHook, SubmitSync};
use crate::error::{Error, Result, VkContext};
use crate::memory::{GpuImage, ImageDesc};
use crate::queues::UploadQueueInfo;
use ash::vk;
use std::sync::Mutex;

/// Pass semaphores signalled for the upload lane that stay pending, at
/// most (older ones are waited by the compute queue itself).
const STALE_PASS_SIGNALS: usize = 8;

/// A submission on the upload lane, by the value its timeline reaches.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub struct UploadSubmission(pub u64);

/// The lane's queue, command pool and timeline, attached to the device
/// that opened the queue (see `Device::upload_lane`).
pub struct UploadLane {
    /// The device's function table, to release the lane's objects on drop.
    raw: ash::Device,
    pub(crate) queue: vk::Queue,
    pub(crate) family: u32,
    /// A queue of its own family (else the compute queue itself).
    pub(crate) dedicated: bool,
    /// The family's copy granularity (texels; (1,1,1) on the compute queue).
    pub(crate) granularity: [u32; 3],
    pool: Mutex<vk::CommandPool>,
    pub(crate) timeline: vk::Semaphore,
    pub(crate) submitted: Mutex<u64>,
    deferred: Mutex<Vec<(u64, vk::CommandBuffer)>>,
    /// Binary semaphores: unused; signalled by a lane submission and not
    /// yet waited; waited by the compute submission of that value.
    free: Mutex<Vec<vk::Semaphore>>,
    signalled: Mutex<Vec<vk::Semaphore>>,
    waited: Mutex<Vec<(u64, vk::Semaphore)>>,
    /// Binary semaphores signalled by compute submissions (by value) for
    /// the lane, not yet waited; waited by the lane submission of a value.
    pass_signalled: Mutex<Vec<(u64, vk::Semaphore)>>,
    lane_waited: Mutex<Vec<(u64, vk::Semaphore)>>,
}

/// True when a queue family copying with image transfer `granularity` can
/// copy whole slots of side `side` at multiples of `side` (0: whole images
/// only).
fn granularity_allows(granularity: [u32; 3], side: u32) -> bool {
    granularity
        .iter()
        .all(|&g| g != 0 && side.is_multiple_of(g))
}

/// Removes and returns the items of `list` whose value is at most `done`.
fn take_done<T>(list: &Mutex<Vec<(u64, T)>>, done: u64) -> Vec<T> {
    let mut l = list.lock().unwrap_or_else(|p| p.into_inner());
    let (ready, keep): (Vec<_>, Vec<_>) = l.drain(..).partition(|(v, _)| *v <= done);
    *l = keep;
    ready.into_iter().map(|(_, t)| t).collect()
}

impl UploadLane {
    /// The lane on the upload queue `q` of device `raw`.
    fn new(raw: &ash::Device, q: UploadQueueInfo) -> Result<Self> {
        let pool = crate::device::create_command_pool(raw, q.family)?;
        let timeline = crate::device::create_timeline(raw).inspect_err(|_| {
            // SAFETY: the pool is new and unused.
            unsafe { raw.destroy_command_pool(pool, None) }
        })?;
        log::info!(
            "brick uploads on {} (queue family {})",
            if q.dedicated {
                "a transfer-only queue"
            } else {
                "the compute queue's upload lane"
            },
            q.family
        );
        Ok(Self {
            raw: raw.clone(),
            queue: q.queue,
            family: q.family,
            dedicated: q.dedicated,
            granularity: q.granularity,
            pool: Mutex::new(pool),
            timeline,
            submitted: Mutex::new(0),
            deferred: Mutex::new(Vec::new()),
            free: Mutex::new(Vec::new()),
            signalled: Mutex::new(Vec::new()),
            waited: Mutex::new(Vec::new()),
            pass_signalled: Mutex::new(Vec::new()),
            lane_waited: Mutex::new(Vec::new()),
        })
    }

    /// True when whole slots of side `side` at multiples of `side` can be
    /// copied on this queue (its image transfer granularity divides them;
    /// a granularity of 0 allows whole images only).
    pub fn copies_slots_of(&self, side: u32) -> bool {
        granularity_allows(self.granularity, side)
    }

    /// A queue of its own transfer-only family (else the compute queue).
    pub fn dedicated(&self) -> bool {
        self.dedicated
    }

    /// Semaphores passes signalled for the lane that no submission has
    /// waited for yet (bounded; for tests and diagnostics).
    pub fn pending_pass_signals(&self) -> usize {
        self.pass_signalled
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .len()
    }

    /// The queue family the lane submits to.
    pub fn family(&self) -> u32 {
        self.family
    }

    pub(crate) fn allocate(&self, raw: &ash::Device) -> Result<vk::CommandBuffer> {
        crate::device::allocate_primary(raw, &self.pool)
    }

    pub(crate) fn free(&self, raw: &ash::Device, cmd: vk::CommandBuffer) {
        let pool = self.pool.lock().unwrap_or_else(|p| p.into_inner());
        // SAFETY: the command buffer is not pending.
        unsafe { raw.free_command_buffers(*pool, &[cmd]) };
    }

    pub(crate) fn defer(&self, cmd: vk::CommandBuffer, value: u64) {
        self.deferred
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((value, cmd));
    }

    /// A binary semaphore to signal (unsignalled and unused).
    pub(crate) fn binary(&self, raw: &ash::Device) -> Result<vk::Semaphore> {
        if let Some(s) = self.free.lock().unwrap_or_else(|p| p.into_inner()).pop() {
            return Ok(s);
        }
        // SAFETY: valid device; a plain binary semaphore.
        unsafe { raw.create_semaphore(&vk::SemaphoreCreateInfo::default(), None) }
            .vk("vkCreateSemaphore")
    }

    /// The semaphores of every lane submission not yet waited for, handed
    /// to the compute submission that will wait for them.
    pub(crate) fn take_signalled(&self) -> Vec<vk::Semaphore> {
        std::mem::take(&mut *self.signalled.lock().unwrap_or_else(|p| p.into_inner()))
    }

    /// `sems` were waited by compute submission `value`: reusable once it
    /// completes.
    pub(crate) fn waited_by(&self, sems: Vec<vk::Semaphore>, value: u64) {
        self.waited
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .extend(sems.into_iter().map(|s| (value, s)));
    }

    /// `sems` were taken for a compute submission that failed: still
    /// signalled, they go back to be waited by the next one.
    pub(crate) fn untake(&self, sems: Vec<vk::Semaphore>) {
        self.signalled
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .extend(sems);
    }

    /// Returns an unused semaphore (a submission that would have signalled
    /// it failed).
    pub(crate) fn give_back(&self, s: vk::Semaphore) {
        self.free.lock().unwrap_or_else(|p| p.into_inner()).push(s);
    }

    /// Pass semaphores no lane submission waited for, beyond the newest
    /// `keep`: the compute queue waits for them itself (their signals are
    /// earlier on that queue, so this costs nothing), which bounds them when
    /// frames upload nothing; a later lane copy behind such a pass relies on
    /// its timeline wait.
    pub(crate) fn take_stale_pass_signals(&self, keep: usize) -> Vec<vk::Semaphore> {
        let mut p = self
            .pass_signalled
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        let n = p.len().saturating_sub(keep);
        p.drain(..n).map(|(_, s)| s).collect()
    }

    /// `sems` (from `take_stale_pass_signals`) were not waited after all.
    pub(crate) fn untake_stale(&self, sems: Vec<vk::Semaphore>) {
        let mut p = self
            .pass_signalled
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        let back: Vec<(u64, vk::Semaphore)> = sems.into_iter().map(|s| (0, s)).collect();
        p.splice(0..0, back);
    }

    /// Compute submission `value` signalled `s` for the lane.
    pub(crate) fn pass_signalled(&self, value: u64, s: vk::Semaphore) {
        self.pass_signalled
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((value, s));
    }

    /// Recycles what completed lane submissions (the lane at `done`)
    /// waited for.
    fn recycle_lane(&self, done: u64) {
        let ready = take_done(&self.lane_waited, done);
        self.free
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .extend(ready);
    }

    /// Returns the semaphores waited by completed compute submissions
    /// (the compute timeline at `done`) to the free list.
    pub(crate) fn recycle(&self, done: u64) {
        let ready = take_done(&self.waited, done);
        self.free
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .extend(ready);
    }

    /// Frees the command buffers of completed lane submissions.
    pub(crate) fn collect(&self, raw: &ash::Device, done: u64) {
        self.recycle_lane(done);
        for c in take_done(&self.deferred, done) {
            self.free(raw, c);
        }
    }
}

impl Drop for UploadLane {
    /// Destroys the lane's objects (the device is idle: it drops what is
    /// attached to it after waiting for the GPU).
    fn drop(&mut self) {
        let raw = self.raw.clone();
        let raw = &raw;
        let leftover = std::mem::take(self.deferred.get_mut().unwrap_or_else(|p| p.into_inner()));
        for (_, c) in leftover {
            self.free(raw, c);
        }
        let mut binaries = std::mem::take(self.free.get_mut().unwrap_or_else(|p| p.into_inner()));
        binaries.extend(std::mem::take(
            self.signalled.get_mut().unwrap_or_else(|p| p.into_inner()),
        ));
        for list in [
            &mut self.waited,
            &mut self.pass_signalled,
            &mut self.lane_waited,
        ] {
            binaries.extend(
                std::mem::take(list.get_mut().unwrap_or_else(|p| p.into_inner()))
                    .into_iter()
                    .map(|(_, s)| s),
            );
        }
        // SAFETY: idle device; nothing uses the pool or the semaphores.
        unsafe {
            for s in binaries {
                raw.destroy_semaphore(s, None);
            }
            raw.destroy_semaphore(self.timeline, None);
            if let Ok(pool) = self.pool.get_mut() {
                raw.destroy_command_pool(*pool, None);
            }
        }
    }
}

impl std::fmt::Debug for UploadLane {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UploadLane")
            .field("family", &self.family)
            .field("dedicated", &self.dedicated)
            .field("granularity", &self.granularity)
            .finish_non_exhaustive()
    }
}

/// A pass's share of the lane protocol, added to its compute submission
/// while the queue is held (see `SubmitHook`).
#[derive(Debug)]
struct PassHook<'a> {
    lane: &'a UploadLane,
    /// Wait for every lane submission not waited for yet.
    after_uploads: bool,
    /// Signal a semaphore the lane waits for before overwriting what the
    /// pass reads.
    signal_for_uploads: bool,
}

impl SubmitHook for PassHook<'_> {
    fn take(&self, raw: &ash::Device) -> Result<HookSemaphores> {
        let signal = match self.signal_for_uploads {
            true => Some(self.lane.binary(raw)?),
            false => None,
        };
        let mut wait = match self.after_uploads {
            true => self.lane.take_signalled(),
            false => Vec::new(),
        };
        let split = wait.len();
        if signal.is_some() {
            wait.extend(self.lane.take_stale_pass_signals(STALE_PASS_SIGNALS - 1));
        }
        Ok(HookSemaphores {
            wait,
            split,
            signal,
        })
    }

    fn submitted(&self, taken: HookSemaphores, value: u64) {
        self.lane.waited_by(taken.wait, value);
        if let Some(s) = taken.signal {
            self.lane.pass_signalled(value, s);
        }
    }

    fn failed(&self, mut taken: HookSemaphores) {
        let stale = taken.wait.split_off(taken.split);
        self.lane.untake(taken.wait);
        self.lane.untake_stale(stale);
        if let Some(s) = taken.signal {
            self.lane.give_back(s);
        }
    }
}

impl Device {
    /// The upload lane, when the device opened an upload queue. It is made
    /// on first use, once: a lane that cannot be made is logged then, and
    /// uploads stay inline for the device's life (so the atlas's sharing
    /// and the uploads agree).
    pub fn upload_lane(&self) -> Option<&UploadLane> {
        let q = self.upload_queue?;
        let made = self.attached(|d| {
            Ok(UploadLane::new(&d.raw, q)
                .inspect_err(|e| log::warn!("no upload lane, uploads stay inline: {e}"))
                .ok())
        });
        made.ok().and_then(Option::as_ref)
    }

    /// Submits a pass (see [`Device::submit_synced`]) that takes part in
    /// the lane's protocol: with `after_uploads` it waits, at the compute
    /// stage, for every lane submission not waited for yet (the copies it
    /// samples, and all before them); with `signal_for_uploads` it signals
    /// a semaphore the lane waits for before overwriting what it reads. A
    /// device without a lane submits it plainly.
    pub fn submit_pass(
        &self,
        name: &str,
        flags: (bool, bool),
        record: impl FnOnce(vk::CommandBuffer) -> Result<()>,
    ) -> Result<Submission> {
        let rec = self.begin_recording(name)?;
        if let Err(e) = record(rec.cmd()) {
            self.abandon_recording(rec);
            return Err(e);
        }
        self.submit_pass_recording(rec, flags)
    }

    /// Like [`Device::submit_pass`], for commands recorded by several steps.
    pub(crate) fn submit_pass_recording(
        &self,
        rec: crate::device::Recording,
        (after_uploads, signal_for_uploads): (bool, bool),
    ) -> Result<Submission> {
        let lane = self.upload_lane();
        if let Some(l) = lane {
            l.recycle(self.completed()?);
        }
        let hook = lane.map(|lane| PassHook {
            lane,
            after_uploads,
            signal_for_uploads,
        });
        let sync = SubmitSync {
            hook: hook.as_ref().map(|h| h as &dyn SubmitHook),
            ..Default::default()
        };
        self.submit_recording(rec, sync)
    }

    /// Like [`Device::create_image`], shared (`CONCURRENT`) between the
    /// compute queue's family and the upload lane's where the lane is a
    /// queue of another family (the brick atlas: uploads write some slots
    /// while passes sample others); exclusive otherwise.
    pub fn create_image_for_uploads(&self, name: &str, desc: ImageDesc) -> Result<GpuImage> {
        match self.upload_lane().filter(|l| l.dedicated()) {
            Some(l) => self.create_image_in(name, desc, &[self.queue_family(), l.family()]),
            None => self.create_image(name, desc),
        }
    }

    /// Records `record` and submits it on the upload lane, after main
    /// submission `after` (the passes that last read what it overwrites)
    /// at the transfer stage. Only transfer-stage commands and barriers may
    /// be recorded (the lane may be a transfer-only queue).
    pub fn submit_upload(
        &self,
        name: &str,
        after: Submission,
        record: impl FnOnce(vk::CommandBuffer) -> Result<()>,
    ) -> Result<UploadSubmission> {
        let Some(lane) = self.upload_lane() else {
            return Err(Error::Unsupported("this device has no upload lane".into()));
        };
        lane.collect(&self.raw, self.upload_completed()?);
        lane.recycle(self.completed()?);
        let signal = lane.binary(&self.raw)?;
        let cmd = match lane.allocate(&self.raw) {
            Ok(c) => c,
            Err(e) => {
                lane.give_back(signal);
                return Err(e);
            }
        };
        if let Err(e) = self.record_once(cmd, name, record) {
            lane.free(&self.raw, cmd);
            lane.give_back(signal);
            return Err(e);
        }
        // On the compute queue, the queue's own lock serialises submits.
        let _queue = (!lane.dedicated).then(|| self.queue_lock());
        let mut submitted = lane.submitted.lock().unwrap_or_else(|p| p.into_inner());
        let value = *submitted + 1;
        // The passes up to `after` that signalled for the lane.
        let passes = take_done(&lane.pass_signalled, after.0);
        // The timeline wait covers a pass that signalled nothing for the
        // lane (the atlas's layout, or a submission before the lane's
        // first use); value 0 needs no wait.
        let stage = vk::PipelineStageFlags::TRANSFER;
        let mut waits: Vec<(vk::Semaphore, u64, vk::PipelineStageFlags)> = (after.0 > 0)
            .then_some((self.timeline, after.0, stage))
            .into_iter()
            .collect();
        waits.extend(passes.iter().map(|&s| (s, 0, stage)));
        let signals = [lane.timeline, signal];
        let values = [value, 0];
        // SAFETY: the queue is externally synchronised (the lane's lock,
        // and the compute queue's when the lane shares it).
        if let Err(e) =
            unsafe { self.queue_submit_one(lane.queue, cmd, &waits, (&signals, &values)) }
        {
            lane.free(&self.raw, cmd);
            lane.give_back(signal);
            // Still signalled: the next lane submission waits for them.
            let mut p = lane
                .pass_signalled
                .lock()
                .unwrap_or_else(|p| p.into_inner());
            p.extend(passes.into_iter().map(|s| (after.0, s)));
            return Err(Error::Vk {
                call: "vkQueueSubmit",
                result: e,
            });
        }
        *submitted = value;
        lane.lane_waited
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .extend(passes.into_iter().map(|s| (value, s)));
        lane.signalled
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(signal);
        lane.defer(cmd, value);
        Ok(UploadSubmission(value))
    }

    /// The last lane value the GPU has completed (0 without a lane).
    pub fn upload_completed(&self) -> Result<u64> {
        match self.upload_lane() {
            // SAFETY: our own timeline semaphore.
            Some(l) => unsafe { self.raw.get_semaphore_counter_value(l.timeline) }
                .vk("vkGetSemaphoreCounterValue"),
            None => Ok(0),
        }
    }

    /// Blocks until lane submission `s` has finished.
    pub fn wait_upload(&self, s: UploadSubmission, why: crate::Wait) -> Result<()> {
        let Some(lane) = self.upload_lane() else {
            return Ok(());
        };
        self.block(crate::device::Until::Reached(lane.timeline, s.0), why)?;
        lane.collect(&self.raw, s.0);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slot_copies_need_a_granularity_that_divides_the_slot() {
        assert!(granularity_allows([1, 1, 1], 36));
        assert!(granularity_allows([4, 4, 4], 36));
        assert!(!granularity_allows([16, 16, 8], 36));
        // 0: whole images only.
        assert!(!granularity_allows([0, 0, 0], 36));
    }
}
