//! GPU timing: a timestamp query pair around each named pass, read back
//! after the submission completes and reported in milliseconds. The query
//! pools grow with the frame, so a frame of many passes is timed whole.

use crate::device::Device;
use crate::error::{Result, VkContext};
use ash::vk;

/// GPU time of one named pass.
#[derive(Clone, Debug, PartialEq)]
pub struct PassTime {
    pub name: String,
    pub ms: f64,
}

/// Timestamp query pools for a frame's passes: `capacity` scopes to start
/// with, and another pool of as many whenever a frame opens more, so a
/// frame is never undercounted (a pool that cannot be made is reported by
/// [`Profiler::read`]).
#[derive(Debug)]
pub struct Profiler {
    /// Each pool holds `chunk` scopes (two queries each).
    pools: Vec<vk::QueryPool>,
    chunk: u32,
    names: Vec<String>,
    /// Why the profiler could not grow this frame (read reports it).
    failed: Option<String>,
    mask: u64,
    period_ns: f64,
}

/// An open pass, closed by [`Profiler::end`].
#[derive(Debug)]
#[must_use]
pub struct Scope(u32);

impl Profiler {
    /// A profiler for `capacity` passes before it first grows; `None`
    /// when the queue has no timestamps (the caller then reports wall time
    /// only).
    pub fn new(device: &Device, capacity: u32) -> Result<Option<Self>> {
        let bits = device.info().timestamp_valid_bits;
        if bits == 0 {
            return Ok(None);
        }
        let chunk = capacity.max(1);
        Ok(Some(Self {
            pools: vec![query_pool(device, chunk)?],
            chunk,
            names: Vec::new(),
            failed: None,
            mask: if bits >= 64 {
                u64::MAX
            } else {
                (1u64 << bits) - 1
            },
            period_ns: f64::from(device.info().timestamp_period),
        }))
    }

    /// Scopes the profiler holds without growing.
    pub fn capacity(&self) -> u32 {
        self.chunk * self.pools.len() as u32
    }

    /// Starts a frame: resets all queries (recorded into `cmd`).
    pub fn reset(&mut self, device: &Device, cmd: vk::CommandBuffer) {
        self.names.clear();
        self.failed = None;
        for &pool in &self.pools {
            // SAFETY: recording; the pool is not in use by pending work
            // (the frame that used it was waited for).
            unsafe {
                device
                    .raw
                    .cmd_reset_query_pool(cmd, pool, 0, self.chunk * 2)
            };
        }
    }

    /// Opens pass `name`, growing by another pool (reset in `cmd`) when
    /// the frame has used every scope; `None` only when that failed (and
    /// [`Profiler::read`] then says so).
    pub fn begin(&mut self, device: &Device, cmd: vk::CommandBuffer, name: &str) -> Option<Scope> {
        let i = self.names.len() as u32;
        if i >= self.capacity() {
            match query_pool(device, self.chunk) {
                Ok(pool) => {
                    // SAFETY: recording; a new pool, reset before its use.
                    unsafe {
                        device
                            .raw
                            .cmd_reset_query_pool(cmd, pool, 0, self.chunk * 2)
                    };
                    self.pools.push(pool);
                }
                Err(e) => {
                    self.failed
                        .get_or_insert_with(|| format!("profiler scope {i} ({name}): {e}"));
                    return None;
                }
            }
        }
        self.names.push(name.to_string());
        let (pool, q) = self.query(i);
        // SAFETY: recording; the query was reset in this frame.
        unsafe {
            device
                .raw
                .cmd_write_timestamp(cmd, vk::PipelineStageFlags::TOP_OF_PIPE, pool, q)
        };
        Some(Scope(i))
    }

    /// Closes a pass.
    pub fn end(&self, device: &Device, cmd: vk::CommandBuffer, scope: Scope) {
        let (pool, q) = self.query(scope.0);
        // SAFETY: recording; the query was reset in this frame.
        unsafe {
            device
                .raw
                .cmd_write_timestamp(cmd, vk::PipelineStageFlags::BOTTOM_OF_PIPE, pool, q + 1)
        };
    }

    /// Scope `i`'s pool and its first query.
    fn query(&self, i: u32) -> (vk::QueryPool, u32) {
        (self.pools[(i / self.chunk) as usize], 2 * (i % self.chunk))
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

    /// The times of this frame's passes (every scope it opened); call
    /// after its submission completed. An error if the profiler could not
    /// grow to hold them.
    pub fn read(&self, device: &Device) -> Result<Vec<PassTime>> {
        if let Some(why) = &self.failed {
            return Err(crate::Error::Unsupported(format!(
                "GPU timings incomplete: {why}"
            )));
        }
        let n = self.names.len() as u32;
        let mut ticks = vec![0u64; 2 * n as usize];
        for (k, dst) in ticks.chunks_mut(2 * self.chunk as usize).enumerate() {
            // SAFETY: the queries were written by a completed submission.
            unsafe {
                device.raw.get_query_pool_results(
                    self.pools[k],
                    0,
                    dst,
                    vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
                )
            }
            .vk("vkGetQueryPoolResults")?;
        }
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

    /// Destroys the pools; the caller guarantees no pending work uses them.
    pub fn destroy(self, device: &Device) {
        for pool in self.pools {
            // SAFETY: no pending work uses the pool.
            unsafe { device.raw.destroy_query_pool(pool, None) };
        }
    }
}

/// A timestamp pool of `scopes` query pairs.
fn query_pool(device: &Device, scopes: u32) -> Result<vk::QueryPool> {
    let info = vk::QueryPoolCreateInfo::default()
        .query_type(vk::QueryType::TIMESTAMP)
        .query_count(scopes * 2);
    // SAFETY: valid create info.
    let pool = unsafe { device.raw.create_query_pool(&info, None) }.vk("vkCreateQueryPool")?;
    device.set_name(pool, "profiler timestamps");
    Ok(pool)
}
