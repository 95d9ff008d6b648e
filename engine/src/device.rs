//! The Vulkan device: instance (with the validation layer when asked),
//! physical-device choice, one compute queue, the memory allocator, command
//! submission on a timeline semaphore, and deferred release of resources.
//!
//! Choice: discrete > integrated > virtual > CPU, the first of a kind in
//! enumeration order; `DeviceOptions::device` (or `FLEXBLOCK_DEVICE`) picks
//! the first device whose name contains that substring instead.

use crate::counters::{Counters, HostCounters, Wait};
use crate::debug::{self, MessageLog};
use crate::error::{Error, Result, VkContext};
use crate::memory::{Buffer, GpuImage};
use crate::queues::{transfer_only_family, UploadQueue, UploadQueueInfo};
use ash::vk;
use gpu_allocator::vulkan::{Allocator, AllocatorCreateDesc};
use raw_window_handle::{RawDisplayHandle, RawWindowHandle};
use std::any::Any;
use std::ffi::{c_char, CStr, CString};
use std::mem::ManuallyDrop;
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// Whether to load the Khronos validation layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Validation {
    Off,
    /// Use it when installed, else warn and go on (debug builds of the app).
    IfAvailable,
    /// Fail when it is not installed (tests).
    Required,
}

/// How to create a [`Device`].
#[derive(Clone, Debug)]
pub struct DeviceOptions {
    pub validation: Validation,
    /// Substring of the device name to prefer (case-insensitive).
    pub device: Option<String>,
    /// Upload through staging buffers even where device memory is
    /// host-visible (exercises the discrete-GPU path on unified memory).
    pub force_staging: bool,
    /// Where brick uploads are submitted (see [`UploadQueue`]).
    pub upload_queue: UploadQueue,
}

impl DeviceOptions {
    /// Options from the environment: `FLEXBLOCK_VALIDATION` (`1`/`0`;
    /// default on in debug builds), `FLEXBLOCK_DEVICE` (name substring),
    /// `FLEXBLOCK_FORCE_STAGING=1`.
    pub fn from_env() -> Self {
        let validation = match std::env::var("FLEXBLOCK_VALIDATION").as_deref() {
            Ok("0") | Ok("off") => Validation::Off,
            Ok("1") | Ok("on") => Validation::Required,
            _ if cfg!(debug_assertions) => Validation::IfAvailable,
            _ => Validation::Off,
        };
        Self {
            validation,
            device: std::env::var("FLEXBLOCK_DEVICE")
                .ok()
                .filter(|s| !s.is_empty()),
            force_staging: std::env::var("FLEXBLOCK_FORCE_STAGING").is_ok_and(|v| v == "1"),
            upload_queue: std::env::var("FLEXBLOCK_UPLOAD_QUEUE")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or_default(),
        }
    }

    /// Options for tests: like [`DeviceOptions::from_env`], but validation is
    /// required unless `FLEXBLOCK_VALIDATION=0` switches it off.
    pub fn for_tests() -> Self {
        let mut o = Self::from_env();
        if o.validation != Validation::Off {
            o.validation = Validation::Required;
        }
        o
    }
}

/// What the chosen physical device is and can do.
#[derive(Clone, Debug)]
pub struct DeviceInfo {
    pub name: String,
    pub kind: &'static str,
    pub api_version: (u32, u32, u32),
    /// Nanoseconds per timestamp tick.
    pub timestamp_period: f32,
    /// Valid bits of timestamps on the queue (0: no timestamps).
    pub timestamp_valid_bits: u32,
    pub max_image_dimension_3d: u32,
    pub max_image_dimension_2d: u32,
    pub max_storage_buffer_range: u32,
    pub min_storage_buffer_offset_alignment: u64,
    /// Largest single allocation (`maxMemoryAllocationSize`).
    pub max_allocation: u64,
    /// Size of the largest device-local heap.
    pub device_local_heap: u64,
    /// True when device-local memory is also host-visible (unified memory).
    pub unified_memory: bool,
    pub validation: bool,
    /// `shaderInt64` and `shaderBufferInt64Atomics` are enabled (the GPU
    /// tracer's cell-tree hash needs them).
    pub int64_atomics: bool,
    /// `VK_KHR_dynamic_rendering` is enabled (a window device that has it:
    /// the viewer's panel draws with it).
    pub dynamic_rendering: bool,
}

/// A command buffer being recorded by several steps before one
/// submission ([`Device::begin_recording`]).
#[derive(Debug)]
#[must_use]
pub(crate) struct Recording(vk::CommandBuffer);

impl Recording {
    /// The command buffer to record into.
    pub(crate) fn cmd(&self) -> vk::CommandBuffer {
        self.0
    }
}

/// What [`Device::block`] waits for.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Until {
    /// A timeline semaphore reaching a value.
    Reached(vk::Semaphore, u64),
    /// Everything submitted to every queue.
    Idle,
}

/// Binary semaphores a submission waits on (with the stages that wait)
/// and signals, beside the device's timeline.
#[derive(Clone, Copy, Debug, Default)]
pub struct SubmitSync<'a> {
    pub wait: &'a [(vk::Semaphore, vk::PipelineStageFlags)],
    pub signal: &'a [vk::Semaphore],
    /// More semaphores, chosen while the queue is held (the upload lane's).
    pub(crate) hook: Option<&'a dyn SubmitHook>,
}

/// Semaphores a module adds to a compute submission: [`SubmitHook::take`]
/// picks them while the queue's lock is held, so they are in queue order,
/// and exactly one of [`SubmitHook::submitted`] or [`SubmitHook::failed`]
/// follows, still under the lock.
pub(crate) trait SubmitHook: std::fmt::Debug {
    fn take(&self, raw: &ash::Device) -> Result<HookSemaphores>;
    fn submitted(&self, taken: HookSemaphores, value: u64);
    fn failed(&self, taken: HookSemaphores);
}

/// What a [`SubmitHook`] took: binary semaphores to wait for (at the
/// compute stage) and to signal.
#[derive(Debug, Default)]
pub(crate) struct HookSemaphores {
    pub wait: Vec<vk::Semaphore>,
    /// How many of `wait` came first in some order the hook keeps.
    pub split: usize,
    pub signal: Option<vk::Semaphore>,
}

/// A submitted batch of work, identified by the timeline value it signals.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Submission(pub u64);

enum Deferred {
    Buffer(Buffer),
    Image(GpuImage),
    Commands(vk::CommandBuffer),
    DescriptorPool(vk::DescriptorPool),
}

/// The GPU: instance, device, queue, allocator and submission state.
pub struct Device {
    _entry: ash::Entry,
    pub(crate) instance: ash::Instance,
    messenger: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    debug_device: Option<ash::ext::debug_utils::Device>,
    messages: Arc<MessageLog>,
    pub(crate) physical: vk::PhysicalDevice,
    pub raw: ash::Device,
    pub(crate) queue: vk::Queue,
    queue_family: u32,
    allocator: ManuallyDrop<Mutex<Allocator>>,
    command_pool: Mutex<vk::CommandPool>,
    pub(crate) timeline: vk::Semaphore,
    submitted: Mutex<u64>,
    /// The queue opened for uploads, if any.
    pub(crate) upload_queue: Option<UploadQueueInfo>,
    /// State that a module built on the device keeps for it (the upload
    /// lane's), made on first use and dropped before the device.
    attached: OnceLock<Box<dyn Any + Send + Sync>>,
    deferred: Mutex<Vec<(u64, Deferred)>>,
    /// Submissions and host waits (counted in `queue_submit_one` and `block`).
    counters: Counters,
    info: DeviceInfo,
    pub(crate) force_staging: bool,
    surface: Option<Surface>,
}

/// Where validation messages go: the messenger (when validation is on)
/// and the log it fills.
struct DebugSink {
    messenger: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    messages: Arc<MessageLog>,
    validation: bool,
}

/// A window's surface and the instance functions that query it.
pub(crate) struct Surface {
    pub(crate) loader: ash::khr::surface::Instance,
    pub(crate) raw: vk::SurfaceKHR,
}

impl std::fmt::Debug for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Device")
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

struct Candidate {
    physical: vk::PhysicalDevice,
    name: String,
    kind: vk::PhysicalDeviceType,
    family: u32,
    api: u32,
}

impl Device {
    /// Creates the instance and device described by `options`.
    pub fn new(options: &DeviceOptions) -> Result<Self> {
        Self::create(options, None)
    }

    /// Like [`Device::new`], for a window: the instance also enables the
    /// surface extensions the window system needs, a surface is created for
    /// `window`, the chosen queue family can present to it, and the device
    /// enables `VK_KHR_swapchain` (see `present::Swapchain`).
    pub fn for_window(
        options: &DeviceOptions,
        display: RawDisplayHandle,
        window: RawWindowHandle,
    ) -> Result<Self> {
        Self::create(options, Some((display, window)))
    }

    fn create(
        options: &DeviceOptions,
        window: Option<(RawDisplayHandle, RawWindowHandle)>,
    ) -> Result<Self> {
        // SAFETY: loading the system Vulkan loader; it stays loaded in `_entry`.
        let entry = unsafe { ash::Entry::load()? };
        let validation = match options.validation {
            Validation::Off => false,
            v => {
                let present = layer_present(&entry)?;
                if !present && v == Validation::Required {
                    return Err(Error::Unsupported(
                        "the Khronos validation layer is not installed (apt-get install \
                         vulkan-validationlayers, or scripts/setup.sh); set FLEXBLOCK_VALIDATION=0 to run without it"
                            .into(),
                    ));
                }
                if !present {
                    log::warn!("validation layer not installed; running without it");
                }
                present
            }
        };
        let surface_exts: &[*const c_char] = match window {
            Some((display, _)) => ash_window::enumerate_required_extensions(display)
                .vk("vkEnumerateInstanceExtensionProperties (surface extensions)")?,
            None => &[],
        };
        let messages = Arc::new(MessageLog::default());
        let instance = create_instance(&entry, validation, &messages, surface_exts)?;
        let messenger = if validation {
            let du = ash::ext::debug_utils::Instance::new(&entry, &instance);
            let info = messenger_info(&messages);
            // SAFETY: valid instance and create info; `messages` outlives the messenger.
            let m = unsafe { du.create_debug_utils_messenger(&info, None) }
                .vk("vkCreateDebugUtilsMessengerEXT")?;
            Some((du, m))
        } else {
            None
        };
        // SAFETY: on failure, nothing but the messenger and the surface was
        // created from the instance.
        let teardown = |surface: Option<&Surface>| unsafe {
            if let Some(s) = surface {
                s.loader.destroy_surface(s.raw, None);
            }
            if let Some((du, m)) = &messenger {
                du.destroy_debug_utils_messenger(*m, None);
            }
            instance.destroy_instance(None);
        };
        let surface = match window {
            None => None,
            Some((display, handle)) => {
                // SAFETY: the handles come from a live window that outlives
                // the device (the viewer drops the device first).
                match unsafe {
                    ash_window::create_surface(&entry, &instance, display, handle, None)
                } {
                    Ok(raw) => Some(Surface {
                        loader: ash::khr::surface::Instance::new(&entry, &instance),
                        raw,
                    }),
                    Err(e) => {
                        teardown(None);
                        return Err(Error::Vk {
                            call: "vkCreate*SurfaceKHR",
                            result: e,
                        });
                    }
                }
            }
        };
        let chosen = match choose_physical(&instance, options.device.as_deref(), surface.as_ref()) {
            Ok(c) => c,
            Err(e) => {
                teardown(surface.as_ref());
                return Err(e);
            }
        };
        let debug = DebugSink {
            messenger,
            messages,
            validation,
        };
        Self::finish(
            entry,
            instance,
            debug,
            chosen,
            (options.force_staging, options.upload_queue),
            surface,
        )
    }

    fn finish(
        entry: ash::Entry,
        instance: ash::Instance,
        debug: DebugSink,
        c: Candidate,
        (force_staging, upload_queue): (bool, UploadQueue),
        surface: Option<Surface>,
    ) -> Result<Self> {
        let DebugSink {
            messenger,
            messages,
            validation,
        } = debug;
        // SAFETY: `c.physical` came from this instance.
        let props = unsafe { instance.get_physical_device_properties(c.physical) };
        let families = unsafe { instance.get_physical_device_queue_family_properties(c.physical) };
        let priorities = [1.0f32];
        let transfer_family = match upload_queue {
            UploadQueue::Inline => None,
            UploadQueue::Auto | UploadQueue::Separate => transfer_only_family(&families),
        };
        let mut queue_info = vec![vk::DeviceQueueCreateInfo::default()
            .queue_family_index(c.family)
            .queue_priorities(&priorities)];
        if let Some(f) = transfer_family {
            queue_info.push(
                vk::DeviceQueueCreateInfo::default()
                    .queue_family_index(f)
                    .queue_priorities(&priorities),
            );
        }
        let (raw, int64_atomics, dynamic_rendering) =
            create_logical(&instance, c.physical, &queue_info, surface.is_some())?;
        let queue = unsafe { raw.get_device_queue(c.family, 0) };
        let upload_queue = match (transfer_family, upload_queue) {
            (Some(f), _) => Some(UploadQueueInfo {
                queue: unsafe { raw.get_device_queue(f, 0) },
                family: f,
                dedicated: true,
                granularity: {
                    let g = families[f as usize].min_image_transfer_granularity;
                    [g.width, g.height, g.depth]
                },
            }),
            (None, UploadQueue::Separate) => Some(UploadQueueInfo {
                queue,
                family: c.family,
                dedicated: false,
                granularity: [1, 1, 1],
            }),
            (None, _) => None,
        };
        let allocator = Allocator::new(&AllocatorCreateDesc {
            instance: instance.clone(),
            device: raw.clone(),
            physical_device: c.physical,
            debug_settings: Default::default(),
            buffer_device_address: false,
            allocation_sizes: Default::default(),
        })
        .map_err(|source| Error::Alloc {
            name: "allocator".into(),
            source,
        })?;
        let command_pool = create_command_pool(&raw, c.family)?;
        let timeline = create_timeline(&raw)?;
        let debug_device = validation.then(|| ash::ext::debug_utils::Device::new(&instance, &raw));
        let mut info = device_info(
            &instance,
            &c,
            &props,
            &families,
            (validation, int64_atomics),
        );
        info.dynamic_rendering = dynamic_rendering;
        if let Some(cap) = crate::memory::allocation_cap()? {
            info.max_allocation = info.max_allocation.min(cap);
        }
        log::info!(
            "vulkan device: {} ({}, Vulkan {}.{}.{}){}",
            info.name,
            info.kind,
            info.api_version.0,
            info.api_version.1,
            info.api_version.2,
            if validation { ", validation on" } else { "" }
        );
        Ok(Self {
            _entry: entry,
            instance,
            messenger,
            debug_device,
            messages,
            physical: c.physical,
            raw,
            queue,
            queue_family: c.family,
            allocator: ManuallyDrop::new(Mutex::new(allocator)),
            command_pool: Mutex::new(command_pool),
            timeline,
            submitted: Mutex::new(0),
            upload_queue,
            attached: OnceLock::new(),
            deferred: Mutex::new(Vec::new()),
            counters: Counters::default(),
            info,
            force_staging,
            surface,
        })
    }

    /// The window surface, for a device made by [`Device::for_window`].
    pub(crate) fn surface(&self) -> Option<&Surface> {
        self.surface.as_ref()
    }

    /// The queue family all work is submitted to.
    pub fn queue_family(&self) -> u32 {
        self.queue_family
    }

    /// What the device is.
    pub fn info(&self) -> &DeviceInfo {
        &self.info
    }

    /// The validation layer's messages (errors and warnings of type
    /// VALIDATION) received so far.
    pub fn validation_messages(&self) -> Vec<String> {
        self.messages.validation_messages()
    }

    /// Counts of all messages the messenger received (zero without validation).
    pub fn message_counts(&self) -> crate::debug::MessageCounts {
        self.messages.counts()
    }

    /// Like [`Device::validation_messages`], and clears them.
    pub fn take_validation_messages(&self) -> Vec<String> {
        self.messages.take_validation_messages()
    }

    pub(crate) fn allocator(&self) -> MutexGuard<'_, Allocator> {
        // A panic while holding the allocator leaves it usable: recover it.
        self.allocator.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Gives `object` a debug name (shown in validation messages).
    pub(crate) fn set_name<H: vk::Handle>(&self, object: H, name: &str) {
        if let (Some(dd), Ok(name)) = (&self.debug_device, CString::new(name)) {
            let info = vk::DebugUtilsObjectNameInfoEXT::default()
                .object_handle(object)
                .object_name(&name);
            // SAFETY: `object` is a live handle of this device.
            let _ = unsafe { dd.set_debug_utils_object_name(&info) };
        }
    }

    /// Records commands with `record` and submits them; returns the
    /// submission to wait on. The command buffer is released once done.
    pub fn submit(
        &self,
        name: &str,
        record: impl FnOnce(vk::CommandBuffer) -> Result<()>,
    ) -> Result<Submission> {
        self.submit_synced(name, SubmitSync::default(), record)
    }

    /// Like [`Device::submit`], also waiting on and signalling the binary
    /// semaphores of `sync` (a swapchain's acquire and present semaphores).
    pub fn submit_synced(
        &self,
        name: &str,
        sync: SubmitSync<'_>,
        record: impl FnOnce(vk::CommandBuffer) -> Result<()>,
    ) -> Result<Submission> {
        let cmd = allocate_primary(&self.raw, &self.command_pool)?;
        if let Err(e) = self.record_once(cmd, name, record) {
            self.free_commands(cmd);
            return Err(e);
        }
        self.submit_ended(cmd, sync)
    }

    /// Starts commands for one submission that several steps record into
    /// (a frame's, until it must submit); [`Device::submit_recording`]
    /// submits them.
    pub(crate) fn begin_recording(&self, name: &str) -> Result<Recording> {
        let cmd = allocate_primary(&self.raw, &self.command_pool)?;
        self.set_name(cmd, name);
        let begin = vk::CommandBufferBeginInfo::default()
            .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
        // SAFETY: a fresh primary command buffer of our pool.
        if let Err(e) = unsafe { self.raw.begin_command_buffer(cmd, &begin) } {
            self.free_commands(cmd);
            return Err(Error::Vk {
                call: "vkBeginCommandBuffer",
                result: e,
            });
        }
        Ok(Recording(cmd))
    }

    /// Ends `rec` and submits it with `sync` (as [`Device::submit_synced`]).
    pub(crate) fn submit_recording(
        &self,
        rec: Recording,
        sync: SubmitSync<'_>,
    ) -> Result<Submission> {
        let cmd = rec.0;
        // SAFETY: a command buffer in the recording state.
        if let Err(e) = unsafe { self.raw.end_command_buffer(cmd) } {
            self.free_commands(cmd);
            return Err(Error::Vk {
                call: "vkEndCommandBuffer",
                result: e,
            });
        }
        self.submit_ended(cmd, sync)
    }

    /// Drops `rec` unsubmitted (its frame failed).
    pub(crate) fn abandon_recording(&self, rec: Recording) {
        // SAFETY: never submitted.
        unsafe {
            let _ = self.raw.end_command_buffer(rec.0);
        }
        self.free_commands(rec.0);
    }

    /// Submits the recorded (ended) `cmd` on the compute queue after the
    /// previous submission, signalling the timeline; frees `cmd` when done.
    fn submit_ended(&self, cmd: vk::CommandBuffer, sync: SubmitSync<'_>) -> Result<Submission> {
        let mut submitted = self.submitted.lock().unwrap_or_else(|p| p.into_inner());
        let value = *submitted + 1;
        // Binary semaphores take no value, but the counts must match.
        let taken = match sync.hook.map(|h| h.take(&self.raw)).transpose() {
            Ok(t) => t,
            Err(e) => {
                self.free_commands(cmd);
                return Err(e);
            }
        };
        // Binary semaphores take no value, but the counts must match.
        let mut signals = vec![self.timeline];
        signals.extend_from_slice(sync.signal);
        signals.extend(taken.as_ref().and_then(|t| t.signal));
        let mut values = vec![0; signals.len()];
        values[0] = value;
        let mut waits: Vec<(vk::Semaphore, u64, vk::PipelineStageFlags)> =
            sync.wait.iter().map(|w| (w.0, 0, w.1)).collect();
        waits.extend(taken.iter().flat_map(|t| {
            t.wait
                .iter()
                .map(|&s| (s, 0, vk::PipelineStageFlags::COMPUTE_SHADER))
        }));
        // SAFETY: the queue is synchronised by `submitted`'s lock.
        if let Err(e) =
            unsafe { self.queue_submit_one(self.queue, cmd, &waits, (&signals, &values)) }
        {
            self.free_commands(cmd);
            if let (Some(h), Some(t)) = (sync.hook, taken) {
                h.failed(t);
            }
            return Err(Error::Vk {
                call: "vkQueueSubmit",
                result: e,
            });
        }
        *submitted = value;
        if let (Some(h), Some(t)) = (sync.hook, taken) {
            h.submitted(t, value);
        }
        drop(submitted);
        self.defer(Deferred::Commands(cmd), Submission(value));
        Ok(Submission(value))
    }

    /// Begins `cmd` (one-time submit), names it, records into it and ends it.
    pub(crate) fn record_once(
        &self,
        cmd: vk::CommandBuffer,
        name: &str,
        record: impl FnOnce(vk::CommandBuffer) -> Result<()>,
    ) -> Result<()> {
        self.set_name(cmd, name);
        let begin = vk::CommandBufferBeginInfo::default()
            .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
        // SAFETY: a fresh primary command buffer of one of our pools.
        unsafe { self.raw.begin_command_buffer(cmd, &begin) }
            .vk("vkBeginCommandBuffer")
            .and_then(|()| record(cmd))
            .and_then(|()| unsafe { self.raw.end_command_buffer(cmd) }.vk("vkEndCommandBuffer"))
    }

    /// Submits recorded `cmd` to `queue`, waiting for `waits` (semaphore,
    /// timeline value or 0 for a binary one, stage) and signalling
    /// `signals` with `values` (0 for binary ones).
    ///
    /// # Safety
    /// `queue` must be externally synchronised by the caller.
    pub(crate) unsafe fn queue_submit_one(
        &self,
        queue: vk::Queue,
        cmd: vk::CommandBuffer,
        waits: &[(vk::Semaphore, u64, vk::PipelineStageFlags)],
        (signals, values): (&[vk::Semaphore], &[u64]),
    ) -> std::result::Result<(), vk::Result> {
        let sems: Vec<vk::Semaphore> = waits.iter().map(|w| w.0).collect();
        let wait_values: Vec<u64> = waits.iter().map(|w| w.1).collect();
        let stages: Vec<vk::PipelineStageFlags> = waits.iter().map(|w| w.2).collect();
        let mut timeline_info = vk::TimelineSemaphoreSubmitInfo::default()
            .signal_semaphore_values(values)
            .wait_semaphore_values(&wait_values);
        let cmds = [cmd];
        let submit = vk::SubmitInfo::default()
            .command_buffers(&cmds)
            .wait_semaphores(&sems)
            .wait_dst_stage_mask(&stages)
            .signal_semaphores(signals)
            .push_next(&mut timeline_info);
        self.counters.submitted();
        // SAFETY: recorded command buffer; the caller synchronises `queue`.
        unsafe { self.raw.queue_submit(queue, &[submit], vk::Fence::null()) }
    }

    /// Blocks the host until `until` is reached, for reason `why`: the one
    /// place the engine waits on the GPU. Every call counts as a host wait
    /// (a point where the host cannot go on without the GPU's results,
    /// whether or not they were already there: on lavapipe the work often
    /// ran inside `vkQueueSubmit`); the time actually blocked is measured.
    pub(crate) fn block(&self, until: Until, why: Wait) -> Result<()> {
        let start = std::time::Instant::now();
        match until {
            Until::Reached(sem, value) => {
                let (sems, values) = ([sem], [value]);
                let info = vk::SemaphoreWaitInfo::default()
                    .semaphores(&sems)
                    .values(&values);
                // SAFETY: waiting on our own timeline semaphore.
                unsafe { self.raw.wait_semaphores(&info, u64::MAX) }.vk("vkWaitSemaphores")?;
            }
            // SAFETY: the device is live; callers wait for idle only when
            // no other thread submits.
            Until::Idle => unsafe { self.raw.device_wait_idle() }.vk("vkDeviceWaitIdle")?,
        }
        self.counters.blocked(why, start.elapsed());
        Ok(())
    }

    /// Counts `bytes` of an image copied back to the host (recorded
    /// where the copy is, so a present path can be shown to have none).
    pub fn count_image_readback(&self, bytes: u64) {
        self.counters.read_back(bytes);
    }

    /// Submissions and host waits so far (take two and subtract with
    /// [`HostCounters::since`] for an interval).
    pub fn counters(&self) -> HostCounters {
        self.counters.snapshot()
    }

    /// The compute queue's lock (held by every submit to it).
    pub(crate) fn queue_lock(&self) -> MutexGuard<'_, u64> {
        self.submitted.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Queues a present on the device's queue (synchronised with
    /// submissions); `Ok(true)` when the swapchain is suboptimal.
    pub(crate) fn queue_present(
        &self,
        loader: &ash::khr::swapchain::Device,
        info: &vk::PresentInfoKHR<'_>,
    ) -> std::result::Result<bool, vk::Result> {
        let _queue = self.submitted.lock().unwrap_or_else(|p| p.into_inner());
        // SAFETY: the queue is externally synchronised by the lock.
        unsafe { loader.queue_present(self.queue, info) }
    }

    /// Blocks until `s` has finished on the GPU, then releases what waited
    /// for it.
    pub fn wait(&self, s: Submission, why: Wait) -> Result<()> {
        self.block(Until::Reached(self.timeline, s.0), why)?;
        self.collect_garbage();
        Ok(())
    }

    /// The last timeline value the GPU has completed.
    pub fn completed(&self) -> Result<u64> {
        unsafe { self.raw.get_semaphore_counter_value(self.timeline) }
            .vk("vkGetSemaphoreCounterValue")
    }

    /// Releases `buffer` once submission `after` has completed.
    pub fn release_buffer_after(&self, buffer: Buffer, after: Submission) {
        self.defer(Deferred::Buffer(buffer), after);
    }

    /// Releases `image` once submission `after` has completed.
    pub fn release_image_after(&self, image: GpuImage, after: Submission) {
        self.defer(Deferred::Image(image), after);
    }

    pub(crate) fn release_descriptor_pool_after(
        &self,
        pool: vk::DescriptorPool,
        after: Submission,
    ) {
        self.defer(Deferred::DescriptorPool(pool), after);
    }

    /// The most recent submission (release after it to release after all).
    pub fn last_submission(&self) -> Submission {
        Submission(*self.submitted.lock().unwrap_or_else(|p| p.into_inner()))
    }

    /// The state of type `T` a module keeps for this device, made by
    /// `init` on first use. One type per device: asking for another type
    /// than the one attached is an error.
    pub(crate) fn attached<T: Any + Send + Sync>(
        &self,
        init: impl FnOnce(&Self) -> Result<T>,
    ) -> Result<&T> {
        if self.attached.get().is_none() {
            let state = init(self)?;
            // A racing first use may have attached first; it wins.
            let _ = self.attached.set(Box::new(state));
        }
        self.attached
            .get()
            .and_then(|b| b.downcast_ref::<T>())
            .ok_or_else(|| Error::Unsupported("device state of another kind attached".into()))
    }

    fn defer(&self, what: Deferred, after: Submission) {
        self.deferred
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((after.0, what));
        self.collect_garbage();
    }

    /// Frees every deferred resource whose submission has completed.
    pub fn collect_garbage(&self) {
        let done = self.completed().unwrap_or(0);
        let ready: Vec<Deferred> = {
            let mut d = self.deferred.lock().unwrap_or_else(|p| p.into_inner());
            let (ready, keep): (Vec<_>, Vec<_>) = d.drain(..).partition(|(v, _)| *v <= done);
            *d = keep;
            ready.into_iter().map(|(_, r)| r).collect()
        };
        for r in ready {
            self.destroy(r);
        }
    }

    fn destroy(&self, r: Deferred) {
        match r {
            Deferred::Buffer(b) => self.destroy_buffer(b),
            Deferred::Image(i) => self.destroy_image(i),
            Deferred::Commands(c) => self.free_commands(c),
            // SAFETY: the pool's sets are no longer in use by the GPU.
            Deferred::DescriptorPool(p) => unsafe { self.raw.destroy_descriptor_pool(p, None) },
        }
    }

    fn free_commands(&self, cmd: vk::CommandBuffer) {
        let pool = self.command_pool.lock().unwrap_or_else(|p| p.into_inner());
        // SAFETY: the command buffer is not pending (never submitted or completed).
        unsafe { self.raw.free_command_buffers(*pool, &[cmd]) };
    }

    /// Waits until the GPU is idle and frees everything deferred.
    pub fn wait_idle(&self) -> Result<()> {
        self.block(Until::Idle, Wait::Idle)?;
        self.collect_garbage();
        Ok(())
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        // SAFETY: teardown in reverse order of creation after the GPU is idle.
        unsafe {
            let _ = self.block(Until::Idle, Wait::Idle);
            self.collect_garbage();
            let leftover: Vec<_> = self
                .deferred
                .get_mut()
                .map(std::mem::take)
                .unwrap_or_default();
            for (_, r) in leftover {
                self.destroy(r);
            }
            self.raw.destroy_semaphore(self.timeline, None);
            // What modules attached releases its objects on drop.
            drop(self.attached.take());
            if let Ok(pool) = self.command_pool.get_mut() {
                self.raw.destroy_command_pool(*pool, None);
            }
            let allocator = ManuallyDrop::take(&mut self.allocator);
            if let Ok(a) = allocator.lock() {
                a.report_memory_leaks(log::Level::Warn);
            }
            drop(allocator);
            self.raw.destroy_device(None);
            if let Some(s) = self.surface.take() {
                s.loader.destroy_surface(s.raw, None);
            }
            if let Some((du, m)) = self.messenger.take() {
                du.destroy_debug_utils_messenger(m, None);
            }
            self.instance.destroy_instance(None);
        }
    }
}

/// Creates the logical device with `queues`, timeline semaphores, 64-bit
/// integer atomics where offered (the GPU tracer's wait-free cell-tree
/// hash needs one 64-bit CAS per insert) and, for a window, the swapchain
/// extension; returns it and whether those atomics are on.
fn create_logical(
    instance: &ash::Instance,
    physical: vk::PhysicalDevice,
    queues: &[vk::DeviceQueueCreateInfo<'_>],
    window: bool,
) -> Result<(ash::Device, bool, bool)> {
    let mut have12 = vk::PhysicalDeviceVulkan12Features::default();
    let mut have = vk::PhysicalDeviceFeatures2::default().push_next(&mut have12);
    // SAFETY: plain query on a live physical device (Vulkan 1.1 core).
    unsafe { instance.get_physical_device_features2(physical, &mut have) };
    let int64_atomics =
        have.features.shader_int64 == vk::TRUE && have12.shader_buffer_int64_atomics == vk::TRUE;
    let core = vk::PhysicalDeviceFeatures::default().shader_int64(int64_atomics);
    let mut v12 = vk::PhysicalDeviceVulkan12Features::default()
        .timeline_semaphore(true)
        .shader_buffer_int64_atomics(int64_atomics);
    // A window's panel draws with dynamic rendering, where the device has it.
    let dynamic = window && has_extension(instance, physical, ash::khr::dynamic_rendering::NAME);
    let mut device_exts: Vec<*const c_char> = if window {
        vec![ash::khr::swapchain::NAME.as_ptr()]
    } else {
        vec![]
    };
    if dynamic {
        device_exts.push(ash::khr::dynamic_rendering::NAME.as_ptr());
    }
    let mut rendering =
        vk::PhysicalDeviceDynamicRenderingFeaturesKHR::default().dynamic_rendering(true);
    let mut info = vk::DeviceCreateInfo::default()
        .queue_create_infos(queues)
        .enabled_extension_names(&device_exts)
        .enabled_features(&core)
        .push_next(&mut v12);
    if dynamic {
        info = info.push_next(&mut rendering);
    }
    // SAFETY: valid physical device and create info.
    let raw = unsafe { instance.create_device(physical, &info, None) }.vk("vkCreateDevice")?;
    Ok((raw, int64_atomics, dynamic))
}

/// True when `physical` offers device extension `name`.
fn has_extension(
    instance: &ash::Instance,
    physical: vk::PhysicalDevice,
    name: &std::ffi::CStr,
) -> bool {
    // SAFETY: plain enumeration on a live physical device.
    unsafe { instance.enumerate_device_extension_properties(physical) }
        .is_ok_and(|exts| exts.iter().any(|e| e.extension_name_as_c_str() == Ok(name)))
}

/// What physical device `c` is and can do.
fn device_info(
    instance: &ash::Instance,
    c: &Candidate,
    props: &vk::PhysicalDeviceProperties,
    families: &[vk::QueueFamilyProperties],
    (validation, int64_atomics): (bool, bool),
) -> DeviceInfo {
    let l = &props.limits;
    let mut m3 = vk::PhysicalDeviceMaintenance3Properties::default();
    let mut p2 = vk::PhysicalDeviceProperties2::default().push_next(&mut m3);
    // SAFETY: plain query on a live physical device (Vulkan 1.1 core).
    unsafe { instance.get_physical_device_properties2(c.physical, &mut p2) };
    let max_allocation = m3.max_memory_allocation_size;
    let mem = unsafe { instance.get_physical_device_memory_properties(c.physical) };
    let heaps = &mem.memory_heaps[..mem.memory_heap_count as usize];
    let device_local_heap = heaps
        .iter()
        .filter(|h| h.flags.contains(vk::MemoryHeapFlags::DEVICE_LOCAL))
        .map(|h| h.size)
        .max()
        .unwrap_or(0);
    let unified_memory = mem.memory_types[..mem.memory_type_count as usize]
        .iter()
        .any(|t| {
            t.property_flags.contains(
                vk::MemoryPropertyFlags::DEVICE_LOCAL | vk::MemoryPropertyFlags::HOST_VISIBLE,
            ) && heaps[t.heap_index as usize].size == device_local_heap
        });
    DeviceInfo {
        name: c.name.clone(),
        kind: crate::conv::device_type_name(c.kind),
        api_version: (
            vk::api_version_major(c.api),
            vk::api_version_minor(c.api),
            vk::api_version_patch(c.api),
        ),
        timestamp_period: l.timestamp_period,
        timestamp_valid_bits: families[c.family as usize].timestamp_valid_bits,
        max_image_dimension_3d: l.max_image_dimension3_d,
        max_image_dimension_2d: l.max_image_dimension2_d,
        max_storage_buffer_range: l.max_storage_buffer_range,
        min_storage_buffer_offset_alignment: l.min_storage_buffer_offset_alignment,
        max_allocation,
        device_local_heap,
        unified_memory,
        validation,
        int64_atomics,
        dynamic_rendering: false,
    }
}

fn layer_present(entry: &ash::Entry) -> Result<bool> {
    // SAFETY: plain enumeration.
    let layers = unsafe { entry.enumerate_instance_layer_properties() }
        .vk("vkEnumerateInstanceLayerProperties")?;
    Ok(layers
        .iter()
        .any(|l| l.layer_name_as_c_str().is_ok_and(|n| n == VALIDATION_LAYER)))
}

fn messenger_info(messages: &Arc<MessageLog>) -> vk::DebugUtilsMessengerCreateInfoEXT<'static> {
    vk::DebugUtilsMessengerCreateInfoEXT::default()
        .message_severity(
            vk::DebugUtilsMessageSeverityFlagsEXT::ERROR
                | vk::DebugUtilsMessageSeverityFlagsEXT::WARNING
                | vk::DebugUtilsMessageSeverityFlagsEXT::INFO,
        )
        .message_type(
            vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
        )
        .pfn_user_callback(Some(debug::callback))
        .user_data(Arc::as_ptr(messages) as *mut std::ffi::c_void)
}

fn create_instance(
    entry: &ash::Entry,
    validation: bool,
    messages: &Arc<MessageLog>,
    surface_exts: &[*const c_char],
) -> Result<ash::Instance> {
    let app = vk::ApplicationInfo::default()
        .application_name(c"flexblock")
        .engine_name(c"flexblock")
        .api_version(vk::API_VERSION_1_2);
    let layers: Vec<*const c_char> = if validation {
        vec![VALIDATION_LAYER.as_ptr()]
    } else {
        vec![]
    };
    let mut exts: Vec<*const c_char> = if validation {
        vec![
            ash::ext::debug_utils::NAME.as_ptr(),
            ash::ext::validation_features::NAME.as_ptr(),
        ]
    } else {
        vec![]
    };
    exts.extend_from_slice(surface_exts);
    // Messages during instance creation and destruction go to the same log.
    let mut during = messenger_info(messages);
    // Synchronization validation sees hazards within and (with the layer's
    // QueueSubmit check, VK_LAYER_ENABLES=...QUEUE_SUBMIT) between command
    // buffers; never host writes (docs/algorithms.md §12).
    let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
    let mut features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
    let mut info = vk::InstanceCreateInfo::default()
        .application_info(&app)
        .enabled_layer_names(&layers)
        .enabled_extension_names(&exts);
    if validation {
        info = info.push_next(&mut during).push_next(&mut features);
    }
    // SAFETY: valid create info; pointers live until the call returns.
    unsafe { entry.create_instance(&info, None) }.vk("vkCreateInstance")
}

/// A command pool of `family` whose buffers can be reset one by one.
pub(crate) fn create_command_pool(raw: &ash::Device, family: u32) -> Result<vk::CommandPool> {
    let info = vk::CommandPoolCreateInfo::default()
        .queue_family_index(family)
        .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
    // SAFETY: valid device and create info.
    unsafe { raw.create_command_pool(&info, None) }.vk("vkCreateCommandPool")
}

/// A timeline semaphore at value 0.
pub(crate) fn create_timeline(raw: &ash::Device) -> Result<vk::Semaphore> {
    let mut type_info = vk::SemaphoreTypeCreateInfo::default()
        .semaphore_type(vk::SemaphoreType::TIMELINE)
        .initial_value(0);
    let info = vk::SemaphoreCreateInfo::default().push_next(&mut type_info);
    // SAFETY: valid device and create info.
    unsafe { raw.create_semaphore(&info, None) }.vk("vkCreateSemaphore")
}

/// One primary command buffer from `pool` (the mutex synchronises it).
pub(crate) fn allocate_primary(
    raw: &ash::Device,
    pool: &Mutex<vk::CommandPool>,
) -> Result<vk::CommandBuffer> {
    let pool = pool.lock().unwrap_or_else(|p| p.into_inner());
    let info = vk::CommandBufferAllocateInfo::default()
        .command_pool(*pool)
        .level(vk::CommandBufferLevel::PRIMARY)
        .command_buffer_count(1);
    // SAFETY: valid pool, externally synchronised by the mutex.
    Ok(unsafe { raw.allocate_command_buffers(&info) }.vk("vkAllocateCommandBuffers")?[0])
}

fn choose_physical(
    instance: &ash::Instance,
    want: Option<&str>,
    surface: Option<&Surface>,
) -> Result<Candidate> {
    // SAFETY: plain enumeration on a live instance.
    let physicals =
        unsafe { instance.enumerate_physical_devices() }.vk("vkEnumeratePhysicalDevices")?;
    let mut candidates = Vec::new();
    for p in physicals {
        let props = unsafe { instance.get_physical_device_properties(p) };
        let name = props
            .device_name_as_c_str()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|_| "unnamed device".into());
        let families = unsafe { instance.get_physical_device_queue_family_properties(p) };
        // A compute family; for a window, one that can also present.
        let family = (0..families.len()).find(|&i| {
            families[i].queue_flags.contains(vk::QueueFlags::COMPUTE)
                && surface.is_none_or(|s| {
                    // SAFETY: plain query; `i` is a family of `p`.
                    unsafe {
                        s.loader
                            .get_physical_device_surface_support(p, i as u32, s.raw)
                    }
                    .unwrap_or(false)
                })
        });
        let mut v12 = vk::PhysicalDeviceVulkan12Features::default();
        let mut f2 = vk::PhysicalDeviceFeatures2::default().push_next(&mut v12);
        unsafe { instance.get_physical_device_features2(p, &mut f2) };
        let ok = props.api_version >= vk::API_VERSION_1_2 && v12.timeline_semaphore == vk::TRUE;
        match (family, ok) {
            (Some(f), true) => candidates.push(Candidate {
                physical: p,
                name,
                kind: props.device_type,
                family: f as u32,
                api: props.api_version,
            }),
            _ => log::info!("skipping Vulkan device {name}: needs Vulkan 1.2 with timeline semaphores and a compute queue{}", if surface.is_some() { " that can present to the window" } else { "" }),
        }
    }
    let listed: Vec<(String, vk::PhysicalDeviceType)> = candidates
        .iter()
        .map(|c| (c.name.clone(), c.kind))
        .collect();
    let i = pick_device(&listed, want)?;
    Ok(candidates.swap_remove(i))
}

/// Index of the device to use among `(name, type)` in enumeration order:
/// the first whose name contains `want` (case-insensitive) when given,
/// else the first of the best type (discrete > integrated > virtual > CPU).
pub(crate) fn pick_device(
    devices: &[(String, vk::PhysicalDeviceType)],
    want: Option<&str>,
) -> Result<usize> {
    let names = || {
        devices
            .iter()
            .map(|d| d.0.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    if let Some(want) = want {
        let w = want.to_lowercase();
        return devices
            .iter()
            .position(|d| d.0.to_lowercase().contains(&w))
            .ok_or_else(|| {
                Error::NoDevice(format!(
                    "no device name contains `{want}`; available: {}",
                    names()
                ))
            });
    }
    (0..devices.len())
        .min_by_key(|&i| (crate::conv::device_type_rank(devices[i].1), i))
        .ok_or_else(|| {
            Error::NoDevice("no Vulkan 1.2 device with a compute queue (install mesa-vulkan-drivers for lavapipe)".into())
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use vk::PhysicalDeviceType as T;

    fn list(v: &[(&str, T)]) -> Vec<(String, T)> {
        v.iter().map(|(n, t)| (n.to_string(), *t)).collect()
    }

    #[test]
    fn discrete_beats_integrated_beats_cpu() {
        let d = list(&[
            ("llvmpipe", T::CPU),
            ("Intel UHD", T::INTEGRATED_GPU),
            ("RTX A", T::DISCRETE_GPU),
            ("RTX B", T::DISCRETE_GPU),
        ]);
        assert_eq!(pick_device(&d, None).ok(), Some(2));
        assert_eq!(pick_device(&d[..2], None).ok(), Some(1));
        assert_eq!(pick_device(&d[..1], None).ok(), Some(0));
    }

    #[test]
    fn substring_overrides_and_lists_devices_when_missing() {
        let d = list(&[
            ("llvmpipe (LLVM 15)", T::CPU),
            ("NVIDIA H100", T::DISCRETE_GPU),
        ]);
        assert_eq!(pick_device(&d, Some("LLVMpipe")).ok(), Some(0));
        let err = pick_device(&d, Some("radeon"))
            .expect_err("no match")
            .to_string();
        assert!(
            err.contains("radeon") && err.contains("NVIDIA H100"),
            "{err}"
        );
        assert!(pick_device(&[], None).is_err());
    }
}
