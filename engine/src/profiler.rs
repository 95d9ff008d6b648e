//! GPU timing: a timestamp query pair around each named pass, read back
//! after the submission completes and reported in milliseconds.

use crate::device::Device;
use crate::error::{Result, VkContext};
use ash::vk;

/// GPU time of one named pass.
#[derive(Clone, Debug, PartialEq)]
pub struct PassTime {
    pub name: String,
    pub ms: f64,
}

/// A timestamp query pool for up to `capacity` passes per frame.
#[derive(Debug)]
pub struct Profiler {
    pool: vk::QueryPool,
    capacity: u32,
    names: Vec<String>,
    mask: u64,
    period_ns: f64,
}

/// An open pass, closed by [`Profiler::end`].
#[derive(Debug)]
#[must_use]
pub struct Scope(u32);

impl Profiler {
    /// A profiler for `capacity` passes; `None` when the queue has no
    /// timestamps (the caller then reports wall time only).
    pub fn new(device: &Device, capacity: u32) -> Result<Option<Self>> {
        let bits = device.info().timestamp_valid_bits;
        if bits == 0 {
            return Ok(None);
        }
        let info = vk::QueryPoolCreateInfo::default()
            .query_type(vk::QueryType::TIMESTAMP)
            .query_count(capacity * 2);
        // SAFETY: valid create info.
        let pool = unsafe { device.raw.create_query_pool(&info, None) }.vk("vkCreateQueryPool")?;
        device.set_name(pool, "profiler timestamps");
        Ok(Some(Self {
            pool,
            capacity,
            names: Vec::new(),
            mask: if bits >= 64 {
                u64::MAX
            } else {
                (1u64 << bits) - 1
            },
            period_ns: f64::from(device.info().timestamp_period),
        }))
    }

    /// Starts a frame: resets all queries (recorded into `cmd`).
    pub fn reset(&mut self, device: &Device, cmd: vk::CommandBuffer) {
        self.names.clear();
        // SAFETY: recording; the pool is not in use by pending work (frames are waited for).
        unsafe {
            device
                .raw
                .cmd_reset_query_pool(cmd, self.pool, 0, self.capacity * 2)
        };
    }

    /// Opens pass `name`; returns `None` when the frame's capacity is used up.
    pub fn begin(&mut self, device: &Device, cmd: vk::CommandBuffer, name: &str) -> Option<Scope> {
        let i = self.names.len() as u32;
        if i >= self.capacity {
            return None;
        }
        self.names.push(name.to_string());
        unsafe {
            device.raw.cmd_write_timestamp(
                cmd,
                vk::PipelineStageFlags::TOP_OF_PIPE,
                self.pool,
                2 * i,
            )
        };
        Some(Scope(i))
    }

    /// Closes a pass.
    pub fn end(&self, device: &Device, cmd: vk::CommandBuffer, scope: Scope) {
        unsafe {
            device.raw.cmd_write_timestamp(
                cmd,
                vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                self.pool,
                2 * scope.0 + 1,
            )
        };
    }

    /// Records `record` into `cmd` between the timestamps of pass `name`
    /// (untimed when there is no profiler or the frame's capacity is used).
    pub fn scoped<T>(
        profiler: &mut Option<Profiler>,
        device: &Device,
        cmd: vk::CommandBuffer,
        name: &str,
        record: impl FnOnce() -> T,
    ) -> T {
        let scope = profiler.as_mut().and_then(|p| p.begin(device, cmd, name));
        let out = record();
        if let (Some(p), Some(s)) = (profiler.as_ref(), scope) {
            p.end(device, cmd, s);
        }
        out
    }

    /// The times of this frame's passes; call after its submission completed.
    pub fn read(&self, device: &Device) -> Result<Vec<PassTime>> {
        let n = self.names.len();
        if n == 0 {
            return Ok(Vec::new());
        }
        let mut ticks = vec![0u64; 2 * n];
        // SAFETY: the queries were written by a completed submission.
        unsafe {
            device.raw.get_query_pool_results(
                self.pool,
                0,
                &mut ticks,
                vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
            )
        }
        .vk("vkGetQueryPoolResults")?;
        Ok(self
            .names
            .iter()
            .enumerate()
            .map(|(i, name)| {
                let d = (ticks[2 * i + 1] & self.mask).wrapping_sub(ticks[2 * i] & self.mask)
                    & self.mask;
                PassTime {
                    name: name.clone(),
                    ms: d as f64 * self.period_ns * 1e-6,
                }
            })
            .collect())
    }

    /// Destroys the pool; the caller guarantees no pending work uses it.
    pub fn destroy(self, device: &Device) {
        unsafe { device.raw.destroy_query_pool(self.pool, None) };
    }
}
