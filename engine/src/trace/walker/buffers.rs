//! The walker's device buffers, one per binding of the stages, in binding
//! order: created with the frame's rays and volume uploaded, bound to every
//! stage's set, and read back (the cell-tree and the rays' final state);
//! the per-batch parameters and the overflow flags' errors.

use super::{Walk, BINDINGS, QUEUES_BYTES};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::{Buffer, BufferDesc};
use crate::sync;
use crate::trace::rays::RayStreams;
use crate::trace::tree::CanonicalTree;
use crate::trace::volume::VolumeJob;
use ash::vk;
use flexblock_shaders::trace::consts::{OVERFLOW_EXITS, OVERFLOW_PAGES, OVERFLOW_TREE};
use flexblock_shaders::trace::TraceParams;

/// The device buffers of one frame, in binding order.
pub(super) struct Buffers {
    pub(super) all: Vec<Buffer>,
}

impl Buffers {
    pub(super) fn raw(&self, binding: usize) -> vk::Buffer {
        self.all[binding].raw
    }
}

impl Buffers {
    /// The frame's buffers in binding order, with the rays and the free
    /// page stack uploaded.
    pub(super) fn create(
        device: &Device,
        s: &RayStreams,
        p: &TraceParams,
        paths: Option<&(Vec<u32>, Vec<[u32; 4]>)>,
        volume: Option<&VolumeJob>,
    ) -> Result<Buffers> {
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER | vk::BufferUsageFlags::TRANSFER_SRC;
        let n = s.len().max(1) as u64;
        let cap = u64::from(p.tree_capacity);
        let pages = u64::from(p.max_pages);
        let cells = u64::from(p.n[3]);
        let sizes: [(&str, u64); BINDINGS] = [
            ("trace params", 80),
            ("trace ray walk", n * 32),
            ("trace ray ids", n * 32),
            ("trace ray places", n * 4),
            ("trace tree keys", cap * 8),
            ("trace tree nodes", cap * 16),
            ("trace queues", QUEUES_BYTES),
            ("trace page table", cells * pages * 4),
            ("trace pages", pages * u64::from(p.page_size) * 4),
            ("trace free pages", 16 + pages * 4),
            ("trace exits", 16 + u64::from(p.exit_capacity) * 8),
            ("trace control", 16),
            ("trace args", 32),
            (
                "trace paths",
                paths.map_or(4, |x| x.0.len().max(1) as u64 * 4),
            ),
            ("trace path positions", n * 16),
            ("trace ray origins", n * 32),
            ("trace ray shading", n * 64),
            ("trace volume params", 176),
            (
                "trace transfer function",
                volume.map_or(32, |v| v.points.len().max(1) as u64 * 32),
            ),
            (
                "trace volume values",
                volume.map_or(4, |v| v.values.len().max(1) as u64 * 4),
            ),
            (
                "trace empty blocks",
                volume.map_or(4, |v| v.blocks.len().max(1) as u64 * 4),
            ),
        ];
        let mut all = Vec::with_capacity(BINDINGS);
        let made = (|| -> Result<()> {
            for (i, &(name, size)) in sizes.iter().enumerate() {
                let desc = match i {
                    0 => BufferDesc::host_to_gpu(size, vk::BufferUsageFlags::STORAGE_BUFFER),
                    12 => {
                        BufferDesc::gpu_only(size, storage | vk::BufferUsageFlags::INDIRECT_BUFFER)
                    }
                    _ => BufferDesc::gpu_only(size, storage),
                };
                all.push(device.create_buffer(name, desc)?);
            }
            device.upload_buffer(&mut all[1], bytemuck::cast_slice(&s.walk))?;
            device.upload_buffer(&mut all[2], bytemuck::cast_slice(&s.ids))?;
            device.upload_buffer(&mut all[3], bytemuck::cast_slice(&s.place))?;
            let mut free: Vec<u32> = vec![p.max_pages, 0, 0, 0];
            free.extend(0..p.max_pages);
            device.upload_buffer(&mut all[9], bytemuck::cast_slice(&free))?;
            let (cells, spans) = match paths {
                Some((c, sp)) => (c.clone(), sp.clone()),
                None => (vec![0], vec![[0u32; 4]; s.len().max(1)]),
            };
            device.upload_buffer(&mut all[13], bytemuck::cast_slice(&cells))?;
            device.upload_buffer(&mut all[14], bytemuck::cast_slice(&spans))?;
            if let Some(v) = volume {
                device.upload_buffer(&mut all[15], bytemuck::cast_slice(&s.origin))?;
                device.upload_buffer(&mut all[16], bytemuck::cast_slice(&s.shade))?;
                device.upload_buffer(&mut all[17], bytemuck::bytes_of(&v.params))?;
                device.upload_buffer(&mut all[18], bytemuck::cast_slice(&v.points))?;
                device.upload_buffer(&mut all[19], bytemuck::cast_slice(&v.values))?;
                if !v.blocks.is_empty() {
                    device.upload_buffer(&mut all[20], bytemuck::cast_slice(&v.blocks))?;
                }
            }
            Ok(())
        })();
        match made {
            Ok(()) => Ok(Buffers { all }),
            Err(e) => {
                let last = device.last_submission();
                for b in all {
                    device.release_buffer_after(b, last);
                }
                Err(e)
            }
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

    /// Reads the cell-tree and the rays' final walk state back.
    pub(super) fn read_back(
        &self,
        device: &Device,
        streams: &mut RayStreams,
        params: &TraceParams,
        variant: Walk,
    ) -> Result<CanonicalTree> {
        let cap = params.tree_capacity as u64;
        let n = streams.len() as u64;
        let mut parts = vec![
            (4usize, cap * 8),
            (5, cap * 16),
            (1, n * 32),
            (2, n * 32),
            (3, n * 4),
        ];
        let marched = matches!(variant, Walk::March { .. });
        if marched {
            parts.extend([(15, n * 32), (16, n * 64)]);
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
        let result = sub.and_then(|s| device.wait(s)).and_then(|()| {
            let bytes =
                |i: usize| -> Result<&[u8]> {
                    out[i].1.allocation.mapped_slice().ok_or_else(|| {
                        Error::Unsupported("readback memory is not host-visible".into())
                    })
                };
            let keys: &[u64] = bytemuck::cast_slice(&bytes(0)?[..(cap * 8) as usize]);
            let nodes: &[[u32; 4]] = bytemuck::cast_slice(&bytes(1)?[..(cap * 16) as usize]);
            let used: Vec<bool> = keys.iter().map(|&k| k != u64::MAX).collect();
            let tree = CanonicalTree::of_gpu(nodes, &used).map_err(Error::Unsupported)?;
            streams.walk = bytemuck::cast_slice(&bytes(2)?[..(n * 32) as usize]).to_vec();
            streams.ids = bytemuck::cast_slice(&bytes(3)?[..(n * 32) as usize]).to_vec();
            streams.place = bytemuck::cast_slice(&bytes(4)?[..(n * 4) as usize]).to_vec();
            if marched {
                streams.origin = bytemuck::cast_slice(&bytes(5)?[..(n * 32) as usize]).to_vec();
                streams.shade = bytemuck::cast_slice(&bytes(6)?[..(n * 64) as usize]).to_vec();
            }
            Ok(tree)
        });
        let last = device.last_submission();
        for (_, buf) in out {
            device.release_buffer_after(buf, last);
        }
        result
    }
}

/// Writes the batch's parameters into the mapped parameter buffer.
pub(super) fn write_params(buf: &Buffer, p: &TraceParams) -> Result<()> {
    let ptr = buf
        .allocation
        .mapped_ptr()
        .ok_or_else(|| Error::Unsupported("host-to-GPU memory is not host-visible".into()))?;
    let bytes = bytemuck::bytes_of(p);
    if (bytes.len() as u64) > buf.desc.size {
        return Err(Error::Unsupported("trace params buffer too small".into()));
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
