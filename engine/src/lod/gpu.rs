//! The device side of level-of-detail frames: the persistent buffers (one
//! page table over every level, per-slot block bits, the request bitset,
//! priorities, ray counts and list, the slots' used bits), the two
//! pipelines (`raycast_lod.comp`, `lod_requests.comp`), their descriptor
//! sets, and the recording of one frame: entry and bit updates copied in,
//! the ray cast, the request gathering, the readbacks. It records; the
//! renderer submits.

use crate::bricks::BrickPool;
use crate::device::{Device, Submission};
use crate::error::{Error, Result};
use crate::memory::{Buffer, BufferDesc, GpuImage, ImageDesc};
use crate::pipeline::ComputePipeline;
use crate::sync;
use ash::vk;
use flexblock_shaders::{LOD_REQUESTS_SPV, MAX_LOD_LEVELS, PAGE_MISSING, RAYCAST_LOD_SPV};
use std::collections::HashMap;

const U: vk::DescriptorType = vk::DescriptorType::UNIFORM_BUFFER;
const S: vk::DescriptorType = vk::DescriptorType::STORAGE_BUFFER;
const C: vk::DescriptorType = vk::DescriptorType::COMBINED_IMAGE_SAMPLER;
const I: vk::DescriptorType = vk::DescriptorType::STORAGE_IMAGE;

/// `raycast_lod.comp`'s bindings: 0..=13, atlases 1..=7, the region.
const RAYCAST: [vk::DescriptorType; 22] = [
    U, C, S, I, S, U, S, S, S, S, S, S, S, S, C, C, C, C, C, C, C, S,
];
/// `lod_requests.comp`'s bindings.
const GATHER: [vk::DescriptorType; 5] = [S, S, S, S, S];

/// Bytes of the ray cast's counters: samples, fallback samples, two spare
/// words, then samples per level.
pub(super) const COUNTER_BYTES: u64 = 16 + 4 * MAX_LOD_LEVELS as u64;

/// Which compiled ray cast.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(super) struct Variant {
    pub shading: bool,
    pub block_skip: bool,
    pub tf_table: bool,
    pub atlases: u32,
    /// `flexblock_shaders::gradient::EXACT` or `FILTERED`.
    pub gradient: u32,
}

/// A storage buffer in device memory, filled by the GPU or by copies.
fn device_buffer(device: &Device, name: &str, size: u64) -> Result<Buffer> {
    device.create_buffer(
        name,
        BufferDesc::gpu_only(
            size.max(16),
            vk::BufferUsageFlags::STORAGE_BUFFER | vk::BufferUsageFlags::TRANSFER_SRC,
        ),
    )
}

/// A buffer the host writes each frame.
fn host_buffer(
    device: &Device,
    name: &str,
    size: u64,
    usage: vk::BufferUsageFlags,
) -> Result<Buffer> {
    device.create_buffer(name, BufferDesc::host_to_gpu(size.max(16), usage))
}

/// Every buffer of a [`Buffers`], in one order (`$b.field` for each).
macro_rules! buffers {
    (&$b:ident) => {
        [
            &$b.params,
            &$b.lod,
            &$b.tf,
            &$b.tf_table,
            &$b.pages,
            &$b.slot_bits,
            &$b.requests,
            &$b.req_bits,
            &$b.req_priority,
            &$b.req_rays,
            &$b.used,
            &$b.counters,
            &$b.gathered,
            &$b.updates,
            &$b.region,
        ]
    };
    ($b:ident) => {
        [
            $b.params,
            $b.lod,
            $b.tf,
            $b.tf_table,
            $b.pages,
            $b.slot_bits,
            $b.requests,
            $b.req_bits,
            $b.req_priority,
            $b.req_rays,
            $b.used,
            $b.counters,
            $b.gathered,
            $b.updates,
            $b.region,
        ]
    };
}

/// The frame's persistent buffers.
#[derive(Debug)]
pub(super) struct Buffers {
    pub params: Buffer,
    pub lod: Buffer,
    pub tf: Buffer,
    pub tf_table: Buffer,
    pub pages: Buffer,
    pub slot_bits: Buffer,
    pub requests: Buffer,
    pub req_bits: Buffer,
    pub req_priority: Buffer,
    pub req_rays: Buffer,
    pub used: Buffer,
    pub counters: Buffer,
    /// The gathered requests (host-visible, written by the GPU).
    pub gathered: Buffer,
    /// Entry and block-bit updates the frame copies in.
    pub updates: Buffer,
    /// The render's region boxes (host-written).
    pub region: Buffer,
    /// Bumped whenever a buffer is replaced by a larger one (descriptor
    /// sets made before point at the old one; a handle compare would not
    /// do, as a freed handle's value can come back).
    pub generation: u64,
}

/// Sizes of the persistent buffers.
#[derive(Clone, Copy, Debug)]
pub(super) struct Sizes {
    /// Page entries over every level.
    pub entries: u64,
    pub slots: u64,
    /// Block-bit words per slot.
    pub words: u64,
    /// Requests one frame can list.
    pub capacity: u64,
}

impl Buffers {
    pub(super) fn new(device: &Device, s: Sizes) -> Result<Self> {
        let uniform = vk::BufferUsageFlags::UNIFORM_BUFFER;
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER;
        let gathered = device.create_buffer(
            "lod gathered requests",
            BufferDesc {
                size: 16 + s.capacity * 16,
                usage: storage,
                location: gpu_allocator::MemoryLocation::GpuToCpu,
            },
        )?;
        Ok(Self {
            params: host_buffer(device, "lod params", 256, uniform)?,
            lod: host_buffer(
                device,
                "lod levels",
                std::mem::size_of::<flexblock_shaders::LodParams>() as u64,
                uniform,
            )?,
            tf: host_buffer(device, "lod transfer function", 4096, storage)?,
            tf_table: host_buffer(device, "lod tf tables", 16, storage)?,
            pages: device_buffer(device, "lod page table", s.entries * 8)?,
            slot_bits: device_buffer(device, "lod slot block bits", s.slots * s.words * 4)?,
            requests: device_buffer(device, "lod request list", 16 + s.capacity * 4)?,
            req_bits: device_buffer(device, "lod request bits", s.entries.div_ceil(32) * 4)?,
            req_priority: device_buffer(device, "lod request priorities", s.entries * 4)?,
            req_rays: device_buffer(device, "lod request rays", s.entries * 4)?,
            used: device_buffer(device, "lod used slots", s.slots.div_ceil(32) * 4)?,
            counters: device_buffer(device, "lod counters", COUNTER_BYTES)?,
            gathered,
            updates: host_buffer(
                device,
                "lod updates",
                1 << 16,
                vk::BufferUsageFlags::TRANSFER_SRC,
            )?,
            region: host_buffer(device, "lod region", 1024, storage)?,
            generation: 0,
        })
    }

    fn all(&self) -> [&Buffer; 15] {
        buffers!(&self)
    }

    fn into_all(self) -> [Buffer; 15] {
        buffers!(self)
    }

    /// Records the initial state: every entry missing, no request, no
    /// block bit, the list's capacity in its header.
    pub(super) fn record_init(&self, device: &Device, cmd: vk::CommandBuffer, capacity: u32) {
        let d = &device.raw;
        // SAFETY: recording; the buffers are live and not in use.
        unsafe {
            d.cmd_fill_buffer(cmd, self.pages.raw, 0, vk::WHOLE_SIZE, PAGE_MISSING << 28);
            for b in [
                &self.slot_bits,
                &self.req_bits,
                &self.req_priority,
                &self.req_rays,
            ] {
                d.cmd_fill_buffer(cmd, b.raw, 0, vk::WHOLE_SIZE, 0);
            }
            let header: [u32; 4] = [0, capacity, 0, 0];
            d.cmd_update_buffer(cmd, self.requests.raw, 0, bytemuck::cast_slice(&header));
        }
        sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::TRANSFER_WRITE);
    }

    /// Records the clearing of every request (after a frame listed fewer
    /// than it made: the bits of the unlisted ones are still set).
    pub(super) fn record_clear_requests(&self, device: &Device, cmd: vk::CommandBuffer) {
        // SAFETY: recording; the previous frame's reads are ordered before.
        unsafe {
            for b in [&self.req_bits, &self.req_priority, &self.req_rays] {
                device.raw.cmd_fill_buffer(cmd, b.raw, 0, vk::WHOLE_SIZE, 0);
            }
        }
    }

    /// Grows the update staging to `bytes` (the caller has waited for the
    /// frame that read it).
    pub(super) fn ensure_updates(&mut self, device: &Device, bytes: u64) -> Result<()> {
        // The updates are copied from, never bound: no new sets needed.
        grow(
            device,
            &mut self.updates,
            bytes,
            "lod updates",
            vk::BufferUsageFlags::TRANSFER_SRC,
        )?;
        Ok(())
    }

    /// Grows the region buffer to `bytes`.
    pub(super) fn ensure_region(&mut self, device: &Device, bytes: u64) -> Result<()> {
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER;
        if grow(device, &mut self.region, bytes, "lod region", storage)? {
            self.generation += 1;
        }
        Ok(())
    }

    /// Grows the TF and table buffers to hold `points` and `table` bytes.
    pub(super) fn ensure_tf(&mut self, device: &Device, points: u64, table: u64) -> Result<()> {
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER;
        let a = grow(
            device,
            &mut self.tf,
            points,
            "lod transfer function",
            storage,
        )?;
        let b = grow(device, &mut self.tf_table, table, "lod tf tables", storage)?;
        if a || b {
            self.generation += 1;
        }
        Ok(())
    }

    pub(super) fn destroy(self, device: &Device) {
        for b in self.into_all() {
            device.destroy_buffer(b);
        }
    }

    /// Bytes of device and host memory the buffers hold.
    pub(super) fn bytes(&self) -> u64 {
        self.all().iter().map(|b| b.desc.size).sum()
    }
}

/// Replaces `buffer` by a larger host-visible one when it holds fewer than
/// `size` bytes (the old one is released after the last submission).
fn grow(
    device: &Device,
    buffer: &mut Buffer,
    size: u64,
    name: &str,
    usage: vk::BufferUsageFlags,
) -> Result<bool> {
    if buffer.desc.size >= size {
        return Ok(false);
    }
    let new = host_buffer(device, name, size.next_power_of_two(), usage)?;
    let old = std::mem::replace(buffer, new);
    device.release_buffer_after(old, device.last_submission());
    Ok(true)
}

/// The image-sized targets: the accumulation and one readback (image,
/// counters, used bits).
#[derive(Debug)]
pub(super) struct Targets {
    pub size: (u32, u32),
    pub accum: GpuImage,
    pub readback: Buffer,
    /// Which targets these are (descriptor sets name them by it).
    pub generation: u64,
}

impl Targets {
    pub(super) fn new(
        device: &Device,
        (w, h): (u32, u32),
        used_bytes: u64,
        generation: u64,
    ) -> Result<Self> {
        let max = device.info().max_image_dimension_2d;
        if w > max || h > max {
            return Err(Error::Unsupported(format!(
                "image {w}x{h} exceeds this device's limit of {max} per side"
            )));
        }
        Ok(Self {
            size: (w, h),
            accum: device.create_image("lod accumulation", ImageDesc::storage_rgba32f(w, h))?,
            readback: device.create_buffer(
                "lod readback",
                BufferDesc::readback(Self::pixel_bytes((w, h)) + COUNTER_BYTES + used_bytes),
            )?,
            generation,
        })
    }

    pub(super) fn pixel_bytes((w, h): (u32, u32)) -> u64 {
        u64::from(w) * u64::from(h) * 16
    }

    pub(super) fn release_after(self, device: &Device, after: Submission) {
        device.release_image_after(self.accum, after);
        device.release_buffer_after(self.readback, after);
    }
}

/// The pipelines, the atlas sampler, and the descriptor sets of the
/// current targets.
#[derive(Debug)]
pub(super) struct Passes {
    raycast: HashMap<Variant, ComputePipeline>,
    gather: ComputePipeline,
    sampler: vk::Sampler,
    /// The pool and its two sets (ray cast of `variant`, gathering), for
    /// the accumulation image `image`.
    sets: Option<Sets>,
}

#[derive(Debug)]
struct Sets {
    pool: vk::DescriptorPool,
    raycast: vk::DescriptorSet,
    gather: vk::DescriptorSet,
    variant: Variant,
    /// The targets' and the buffers' generations the sets point at.
    generations: (u64, u64),
}

impl Passes {
    pub(super) fn new(device: &Device) -> Result<Self> {
        Ok(Self {
            raycast: HashMap::new(),
            gather: ComputePipeline::new(device, "lod-requests", LOD_REQUESTS_SPV, &GATHER, &[])?,
            sampler: device.create_sampler(vk::Filter::LINEAR, "lod atlas sampler")?,
            sets: None,
        })
    }

    fn pipeline(&mut self, device: &Device, v: Variant) -> Result<&ComputePipeline> {
        if let std::collections::hash_map::Entry::Vacant(e) = self.raycast.entry(v) {
            let name = format!(
                "raycast-lod{}{}{}{}+{}-atlases",
                if v.shading { "+shading" } else { "" },
                if v.block_skip { "+blockskip" } else { "" },
                if v.tf_table { "+tf-table" } else { "" },
                if v.gradient == flexblock_shaders::gradient::FILTERED {
                    "+filtered-gradient"
                } else {
                    ""
                },
                v.atlases
            );
            let spec = [
                u32::from(v.shading),
                u32::from(v.block_skip),
                u32::from(v.tf_table),
                v.atlases,
                v.gradient,
            ];
            e.insert(ComputePipeline::new(
                device,
                &name,
                RAYCAST_LOD_SPV,
                &RAYCAST,
                &spec,
            )?);
        }
        self.raycast
            .get(&v)
            .ok_or_else(|| Error::Unsupported("lod pipeline missing after creation".into()))
    }

    /// Makes the sets for `v` over `b`, `pool` and `t` unless they exist.
    pub(super) fn ensure(
        &mut self,
        device: &Device,
        v: Variant,
        b: &Buffers,
        pool: &BrickPool,
        t: &Targets,
    ) -> Result<()> {
        let generations = (t.generation, b.generation);
        if self
            .sets
            .as_ref()
            .is_some_and(|s| s.variant == v && s.generations == generations)
        {
            return Ok(());
        }
        if let Some(old) = self.sets.take() {
            device.release_descriptor_pool_after(old.pool, device.last_submission());
        }
        let layouts = [self.pipeline(device, v)?.set_layout, self.gather.set_layout];
        let size = |ty, n| vk::DescriptorPoolSize::default().ty(ty).descriptor_count(n);
        let sizes = [size(U, 2), size(C, 8), size(S, 11 + 5), size(I, 1)];
        let (dpool, sets) = crate::pipeline::pool_with_sets(device, &sizes, &layouts)?;
        let buf = |b: &Buffer| {
            [vk::DescriptorBufferInfo::default()
                .buffer(b.raw)
                .range(vk::WHOLE_SIZE)]
        };
        let atlas = |i: usize| {
            [vk::DescriptorImageInfo::default()
                .sampler(self.sampler)
                .image_view(pool.atlases.get(i).unwrap_or(&pool.atlases[0]).view)
                .image_layout(vk::ImageLayout::GENERAL)]
        };
        let atlases: Vec<_> = (0..crate::bricks::pool::MAX_ATLASES).map(atlas).collect();
        let accum = [vk::DescriptorImageInfo::default()
            .image_view(t.accum.view)
            .image_layout(vk::ImageLayout::GENERAL)];
        let r = |binding: u32| {
            vk::WriteDescriptorSet::default()
                .dst_set(sets[0])
                .dst_binding(binding)
                .descriptor_type(RAYCAST[binding as usize])
        };
        let g = |binding: u32| {
            vk::WriteDescriptorSet::default()
                .dst_set(sets[1])
                .dst_binding(binding)
                .descriptor_type(S)
        };
        let infos = [
            buf(&b.params),
            buf(&b.tf),
            buf(&b.counters),
            buf(&b.lod),
            buf(&b.pages),
            buf(&b.slot_bits),
            buf(&b.tf_table),
            buf(&b.requests),
            buf(&b.req_bits),
            buf(&b.req_priority),
            buf(&b.req_rays),
            buf(&b.used),
            buf(&b.gathered),
            buf(&b.region),
        ];
        let mut writes = vec![
            r(0).buffer_info(&infos[0]),
            r(1).image_info(&atlases[0]),
            r(2).buffer_info(&infos[1]),
            r(3).image_info(&accum),
            r(4).buffer_info(&infos[2]),
            r(5).buffer_info(&infos[3]),
            r(6).buffer_info(&infos[4]),
            r(7).buffer_info(&infos[5]),
            r(8).buffer_info(&infos[6]),
            r(9).buffer_info(&infos[7]),
            r(10).buffer_info(&infos[8]),
            r(11).buffer_info(&infos[9]),
            r(12).buffer_info(&infos[10]),
            r(13).buffer_info(&infos[11]),
            g(0).buffer_info(&infos[7]),
            g(1).buffer_info(&infos[8]),
            g(2).buffer_info(&infos[9]),
            g(3).buffer_info(&infos[10]),
            g(4).buffer_info(&infos[12]),
        ];
        for (i, a) in atlases.iter().enumerate().skip(1) {
            writes.push(r(13 + i as u32).image_info(a));
        }
        writes.push(r(21).buffer_info(&infos[13]));
        // SAFETY: every resource is live; the sets are new.
        unsafe { device.raw.update_descriptor_sets(&writes, &[]) };
        self.sets = Some(Sets {
            pool: dpool,
            raycast: sets[0],
            gather: sets[1],
            variant: v,
            generations,
        });
        Ok(())
    }

    /// Records the ray cast over a `size` rectangle of the image, then the
    /// gathering of its `capacity` requests (after [`Passes::ensure`]).
    pub(super) fn record(
        &self,
        device: &Device,
        cmd: vk::CommandBuffer,
        size: (u32, u32),
        capacity: u32,
    ) -> Result<()> {
        let Some(sets) = &self.sets else {
            return Err(Error::Unsupported("lod descriptor sets missing".into()));
        };
        let pipeline = self
            .raycast
            .get(&sets.variant)
            .ok_or_else(|| Error::Unsupported("lod pipeline missing".into()))?;
        pipeline.dispatch(
            device,
            cmd,
            sets.raycast,
            [size.0.div_ceil(8), size.1.div_ceil(8), 1],
        );
        // The ray cast's requests are gathered (read and cleared) next.
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::COMPUTE_RW);
        self.gather.dispatch(
            device,
            cmd,
            sets.gather,
            [capacity.div_ceil(64).max(1), 1, 1],
        );
        Ok(())
    }

    pub(super) fn destroy(mut self, device: &Device) {
        if let Some(s) = self.sets.take() {
            // SAFETY: the device is idle.
            unsafe { device.raw.destroy_descriptor_pool(s.pool, None) };
        }
        for (_, p) in self.raycast.drain() {
            p.destroy(device);
        }
        self.gather.destroy(device);
        // SAFETY: the device is idle.
        unsafe { device.raw.destroy_sampler(self.sampler, None) };
    }
}
