//! The walker's device buffers, one per binding of the stages, in binding
//! order: allocated for a frame's sizes (and kept for the next frame of
//! the same sizes, `kept.rs`), each frame's rays and scene uploaded, bound
//! to every stage's set, and read back (the cell-tree; traced frames: ray counts per
//! kind and the image); the per-batch parameters and the
//! overflow flags' errors.

use super::{Walk, BINDINGS, QUEUES_BYTES};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::{Buffer, BufferDesc};
use crate::sync;
use crate::trace::rays::RayStreams;
use crate::trace::scene::SceneJob;
use crate::trace::tree::CanonicalTree;
use crate::Wait;
use ash::vk;
use flexblock_raytrace::tracer::RayCounts;
use flexblock_shaders::trace::consts::{
    FIXED_ONE, OVERFLOW_DEPOSITS, OVERFLOW_EXITS, OVERFLOW_PAGES, OVERFLOW_RAYS, OVERFLOW_TREE,
};
use flexblock_shaders::trace::{SceneHeader, TraceParams, VolumeSpan};
use std::mem::size_of;

/// The device buffers of a frame, in binding order (kept for the next
/// frame of the same sizes).
pub(super) struct Buffers {
    pub(super) all: Vec<Buffer>,
    /// Ray slots the ray streams hold.
    pub(super) slots: u32,
}

/// What a traced frame's rays did: counts per kind, the image, slots used.
pub(super) struct Traced {
    pub(super) created: RayCounts,
    pub(super) finished: RayCounts,
    pub(super) pixels: Vec<[f32; 4]>,
    pub(super) slots_used: u32,
    pub(super) pool_misses: u32,
}

/// Bytes of the `Resident` block: two `uvec4` per volume.
pub(super) const RESIDENT_BYTES: u64 = 2 * 4 * 16;

/// Bytes of the `Tally` block: the next ray slot and per-kind counts.
const TALLY_BYTES: u64 = 48;

fn counts(k: &[u32]) -> RayCounts {
    RayCounts {
        eye: u64::from(k[0]),
        shadow: u64::from(k[1]),
        reflection: u64::from(k[2]),
        refraction: u64::from(k[3]),
    }
}

impl Buffers {
    pub(super) fn raw(&self, binding: usize) -> vk::Buffer {
        self.all[binding].raw
    }
}

impl Buffers {
    /// Buffers of `sizes` (from [`binding_sizes`]) in binding order, for
    /// frames of `slots` ray slots; nothing uploaded yet.
    pub(super) fn allocate(
        device: &Device,
        sizes: &[(&'static str, u64); BINDINGS],
        slots: u32,
    ) -> Result<Buffers> {
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER | vk::BufferUsageFlags::TRANSFER_SRC;
        let mut all = Vec::with_capacity(BINDINGS);
        for (i, &(name, size)) in sizes.iter().enumerate() {
            let desc = match i {
                0 | 29 => BufferDesc::host_to_gpu(size, vk::BufferUsageFlags::STORAGE_BUFFER),
                // Written by both sides between submissions, read by the host.
                30 | 31 => BufferDesc {
                    size,
                    usage: vk::BufferUsageFlags::STORAGE_BUFFER,
                    location: gpu_allocator::MemoryLocation::GpuToCpu,
                },
                12 => BufferDesc::gpu_only(size, storage | vk::BufferUsageFlags::INDIRECT_BUFFER),
                _ => BufferDesc::gpu_only(size, storage),
            };
            match device.create_buffer(name, desc) {
                Ok(b) => all.push(b),
                Err(e) => {
                    Buffers { all, slots }.release(device);
                    return Err(e);
                }
            }
        }
        Ok(Buffers { all, slots })
    }

    /// Uploads a frame's rays, free page stack, paths and scene (queued
    /// after all earlier work, not waited for). The buffers may have
    /// served an earlier frame of the same sizes: everything a frame reads
    /// before writing is uploaded here or cleared by its start batch.
    pub(super) fn upload(
        &mut self,
        device: &Device,
        s: &RayStreams,
        p: &TraceParams,
        paths: Option<&(Vec<u32>, Vec<[u32; 4]>)>,
        scene: Option<&SceneJob>,
    ) -> Result<()> {
        let all = &mut self.all;
        device.upload_buffer_unwaited(&mut all[1], bytemuck::cast_slice(&s.walk))?;
        device.upload_buffer_unwaited(&mut all[2], bytemuck::cast_slice(&s.ids))?;
        device.upload_buffer_unwaited(&mut all[3], bytemuck::cast_slice(&s.place))?;
        let mut free: Vec<u32> = vec![p.max_pages, 0, 0, 0];
        free.extend(0..p.max_pages);
        device.upload_buffer_unwaited(&mut all[9], bytemuck::cast_slice(&free))?;
        let (cells, spans) = match paths {
            Some((c, sp)) => (c.clone(), sp.clone()),
            None => (vec![0], vec![[0u32; 4]; s.len().max(1)]),
        };
        device.upload_buffer_unwaited(&mut all[13], bytemuck::cast_slice(&cells))?;
        device.upload_buffer_unwaited(&mut all[14], bytemuck::cast_slice(&spans))?;
        if let Some(v) = scene {
            device.upload_buffer_unwaited(&mut all[15], bytemuck::cast_slice(&s.origin))?;
            device.upload_buffer_unwaited(&mut all[16], bytemuck::cast_slice(&s.shade))?;
            device.upload_buffer_unwaited(&mut all[17], bytemuck::cast_slice(&v.params))?;
            let uploads: [(usize, &[u8]); 4] = [
                (18, bytemuck::cast_slice(&v.points)),
                (20, bytemuck::cast_slice(&v.blocks)),
                (22, bytemuck::cast_slice(&v.objects)),
                (23, bytemuck::cast_slice(&v.materials)),
            ];
            for (binding, bytes) in uploads {
                if !bytes.is_empty() {
                    device.upload_buffer_unwaited(&mut all[binding], bytes)?;
                }
            }
            if !v.lights.is_empty() {
                device.upload_buffer_unwaited(&mut all[24], bytemuck::cast_slice(&v.lights))?;
            }
            let mut info = bytemuck::bytes_of(&v.header).to_vec();
            info.extend_from_slice(bytemuck::cast_slice(&v.spans));
            device.upload_buffer_unwaited(&mut all[21], &info)?;
            // The next free ray slot follows the eye rays; counts zero.
            let mut tally = [0u32; TALLY_BYTES as usize / 4];
            tally[0] = s.len() as u32;
            device.upload_buffer_unwaited(&mut all[26], bytemuck::cast_slice(&tally))?;
        }
        Ok(())
    }

    /// Frees the buffers once the work submitted so far completes.
    pub(super) fn release(self, device: &Device) {
        let last = device.last_submission();
        for b in self.all {
            device.release_buffer_after(b, last);
        }
    }

    /// Points every stage's set at the frame's buffers.
    pub(super) fn bind(&self, device: &Device, sets: &[vk::DescriptorSet]) {
        let infos: Vec<[vk::DescriptorBufferInfo; 1]> = self
            .all
            .iter()
            .map(|x| {
                [vk::DescriptorBufferInfo::default()
                    .buffer(x.raw)
                    .range(vk::WHOLE_SIZE)]
            })
            .collect();
        let mut writes = Vec::new();
        for &set in sets {
            for (i, info) in infos.iter().enumerate() {
                writes.push(
                    vk::WriteDescriptorSet::default()
                        .dst_set(set)
                        .dst_binding(i as u32)
                        .descriptor_type(vk::DescriptorType::STORAGE_BUFFER)
                        .buffer_info(info),
                );
            }
        }
        // SAFETY: live buffers; the sets are new and unused.
        unsafe { device.raw.update_descriptor_sets(&writes, &[]) };
    }

    /// Reads the cell-tree back and, for a traced frame, the ray counts
    /// per kind and the image.
    pub(super) fn read_back(
        &self,
        device: &Device,
        params: &TraceParams,
        variant: Walk,
    ) -> Result<(CanonicalTree, Option<Traced>)> {
        let cap = u64::from(params.tree_capacity);
        let mut parts = vec![(4usize, cap * 8), (5, cap * 16)];
        let traced = matches!(variant, Walk::March(_));
        if traced {
            parts.extend([(26, TALLY_BYTES), (25, self.all[25].desc.size)]);
        }
        let mut out = Vec::new();
        for &(binding, size) in &parts {
            out.push((
                binding,
                device.create_buffer("trace readback", BufferDesc::readback(size))?,
            ));
        }
        let sub = device.submit("trace readback", |cmd| {
            sync::memory(device, cmd, sync::PREVIOUS_FRAME, sync::TRANSFER_READ);
            for ((binding, size), (_, dst)) in parts.iter().zip(&out) {
                let region = [vk::BufferCopy::default().size(*size)];
                // SAFETY: recording; both buffers are live and large enough.
                unsafe {
                    device
                        .raw
                        .cmd_copy_buffer(cmd, self.raw(*binding), dst.raw, &region)
                };
            }
            sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::HOST_READ);
            Ok(())
        });
        let result = sub
            .and_then(|s| device.wait(s, Wait::Setup))
            .and_then(|()| {
                let bytes = |i: usize| -> Result<&[u8]> {
                    out[i].1.allocation.mapped_slice().ok_or_else(|| {
                        Error::Unsupported("readback memory is not host-visible".into())
                    })
                };
                let keys: &[u64] = bytemuck::cast_slice(&bytes(0)?[..(cap * 8) as usize]);
                let nodes: &[[u32; 4]] = bytemuck::cast_slice(&bytes(1)?[..(cap * 16) as usize]);
                let used: Vec<bool> = keys.iter().map(|&k| k != u64::MAX).collect();
                let tree = CanonicalTree::of_gpu(nodes, &used).map_err(Error::Unsupported)?;
                if !traced {
                    return Ok((tree, None));
                }
                let tally: &[u32] = bytemuck::cast_slice(&bytes(2)?[..TALLY_BYTES as usize]);
                let sums: &[i64] = bytemuck::cast_slice(bytes(3)?);
                let pixels = sums
                    .chunks_exact(4)
                    .map(|p| std::array::from_fn(|c| (p[c] as f64 / FIXED_ONE) as f32))
                    .collect();
                Ok((
                    tree,
                    Some(Traced {
                        created: counts(&tally[4..8]),
                        finished: counts(&tally[8..12]),
                        pixels,
                        slots_used: tally[0].min(self.slots),
                        pool_misses: tally[1],
                    }),
                ))
            });
        let last = device.last_submission();
        for (_, buf) in out {
            device.release_buffer_after(buf, last);
        }
        result
    }
}

/// Each binding's buffer name and size for a frame of `slots` ray slots.
pub(super) fn binding_sizes(
    slots: u32,
    p: &TraceParams,
    paths: Option<&(Vec<u32>, Vec<[u32; 4]>)>,
    scene: Option<&SceneJob>,
    pool_floats: u64,
) -> [(&'static str, u64); BINDINGS] {
    let n = u64::from(slots.max(1));
    let pixels = scene.map_or(1, |sc| u64::from(sc.header.slots[2]).max(1));
    // Bytes of a scene array of `len` records of `bytes` (one at least).
    let of = |len: fn(&SceneJob) -> usize, bytes: u64| {
        scene.map_or(bytes, |v| len(v).max(1) as u64 * bytes)
    };
    let cap = u64::from(p.tree_capacity);
    let pages = u64::from(p.max_pages);
    let cells = u64::from(p.n[3]);
    [
        ("trace params", 80),
        ("trace ray walk", n * 32),
        ("trace ray ids", n * 32),
        ("trace ray places", n * 4),
        ("trace tree keys", cap * 8),
        ("trace tree nodes", cap * 16),
        ("trace queues", QUEUES_BYTES),
        // The cells' page tables, then the outside region's.
        ("trace page table", (cells + 1) * pages * 4),
        ("trace pages", pages * u64::from(p.page_size) * 4),
        ("trace free pages", 16 + pages * 4),
        ("trace exits", 16 + u64::from(p.exit_capacity) * 8),
        ("trace control", 16),
        ("trace args", 48),
        (
            "trace paths",
            paths.map_or(4, |x| x.0.len().max(1) as u64 * 4),
        ),
        ("trace path positions", n * 16),
        ("trace ray origins", n * 32),
        ("trace ray shading", n * 64),
        (
            "trace volume params",
            of(
                |v| v.params.len(),
                size_of::<flexblock_shaders::RaycastParams>() as u64,
            ),
        ),
        (
            "trace transfer function",
            of(
                |v| v.points.len(),
                size_of::<flexblock_shaders::TfPoint>() as u64,
            ),
        ),
        ("trace cell pool", pool_floats.max(1) * 4),
        ("trace empty blocks", of(|v| v.blocks.len(), 4)),
        (
            "trace scene",
            (std::mem::size_of::<SceneHeader>() + 4 * std::mem::size_of::<VolumeSpan>()) as u64,
        ),
        ("trace objects", of(|v| v.objects.len(), 64)),
        ("trace materials", of(|v| v.materials.len(), 32)),
        ("trace lights", of(|v| v.lights.len(), 32)),
        ("trace image", pixels * 4 * 8),
        ("trace tally", TALLY_BYTES),
        (
            "trace shadow requests",
            16 + scene.map_or(1, |v| u64::from(v.header.slots[3]).max(1)) * 80,
        ),
        ("trace free ray slots", 16 + n * 4),
        ("trace resident cell", RESIDENT_BYTES),
        (
            "trace schedule state",
            super::gpu_schedule::STATE_WORDS as u64 * 4,
        ),
        (
            "trace schedule data",
            super::gpu_schedule::data_bytes(cells.max(1) as usize),
        ),
    ]
}

/// Writes the batch's parameters into the mapped parameter buffer.
pub(super) fn write_params(buf: &Buffer, p: &TraceParams) -> Result<()> {
    write_mapped(buf, bytemuck::bytes_of(p))
}

/// Writes `bytes` at the start of a mapped host-to-GPU buffer.
pub(super) fn write_mapped(buf: &Buffer, bytes: &[u8]) -> Result<()> {
    let ptr = buf
        .allocation
        .mapped_ptr()
        .ok_or_else(|| Error::Unsupported("host-to-GPU memory is not host-visible".into()))?;
    if (bytes.len() as u64) > buf.desc.size {
        return Err(Error::Unsupported(
            "trace host-to-GPU buffer too small".into(),
        ));
    }
    // SAFETY: a live host-visible (coherent) mapping of at least
    // `bytes.len()` bytes, and no GPU work in flight reads it: every batch
    // is waited for before the next parameters are written.
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), ptr.as_ptr().cast::<u8>(), bytes.len())
    };
    Ok(())
}

/// An overflow flag as an error naming what to enlarge.
pub(super) fn check_overflow(flags: u32, p: &TraceParams) -> Result<()> {
    let mut what = Vec::new();
    if flags & OVERFLOW_PAGES != 0 {
        what.push(format!(
            "the queue page pool ({} pages of {} rays; WalkOptions::max_pages)",
            p.max_pages, p.page_size
        ));
    }
    if flags & OVERFLOW_EXITS != 0 {
        what.push(format!("the exit records ({})", p.exit_capacity));
    }
    if flags & OVERFLOW_RAYS != 0 {
        what.push("the ray slots (WalkOptions::ray_slots)".to_string());
    }
    if flags & OVERFLOW_DEPOSITS != 0 {
        what.push("a deposit outside the image or not finite (a bug)".to_string());
    }
    if flags & OVERFLOW_TREE != 0 {
        what.push(format!(
            "the cell-tree hash ({} slots; WalkOptions::tree_capacity)",
            p.tree_capacity
        ));
    }
    if what.is_empty() {
        Ok(())
    } else {
        Err(Error::Unsupported(format!(
            "GPU tracer overflow: {} is full — no ray was dropped; the frame stops here",
            what.join(" and ")
        )))
    }
}
