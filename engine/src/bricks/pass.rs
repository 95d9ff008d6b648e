//! The bricked ray-cast pass: pipelines (variants by specialization
//! constants: shading, hardware filtering, in-brick block skipping), the
//! descriptor sets of a frame (one per pass, differing only in the pass's
//! page table), and recording one dispatch over a screen rectangle. It
//! records; the frame submits.

use super::descriptors::FramePools;
use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::{Buffer, GpuImage};
use crate::pipeline::ComputePipeline;
use ash::vk;
use flexblock_shaders::{GRADIENTS_SPV, LIVENESS_SPV, LIVE_CELL, RAYCAST_BRICKED_SPV};
use std::collections::HashMap;

/// Bindings 0..=12, then atlases 1..=7 (13..=19) and their gradient
/// atlases (20..=26), all combined image samplers.
const BINDINGS: [vk::DescriptorType; 27] = with_atlases([
    vk::DescriptorType::UNIFORM_BUFFER,
    vk::DescriptorType::COMBINED_IMAGE_SAMPLER,
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::STORAGE_IMAGE,
    vk::DescriptorType::STORAGE_IMAGE,
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::UNIFORM_BUFFER,
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::COMBINED_IMAGE_SAMPLER,
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::STORAGE_BUFFER,
]);

/// `base` (N bindings), then `M - N` more: the first half combined image
/// samplers (atlases 1..=7), the rest of `second`'s type (their gradient
/// atlases, sampled or stored).
const fn extended<const N: usize, const M: usize>(
    base: [vk::DescriptorType; N],
    second: vk::DescriptorType,
) -> [vk::DescriptorType; M] {
    let mut out = [vk::DescriptorType::COMBINED_IMAGE_SAMPLER; M];
    let mut i = 0;
    while i < M {
        if i < N {
            out[i] = base[i];
        } else if i >= N + (M - N) / 2 {
            out[i] = second;
        }
        i += 1;
    }
    out
}

/// The ray cast's bindings with atlases 1..=7 and their (sampled)
/// gradient atlases after them.
const fn with_atlases(base: [vk::DescriptorType; 13]) -> [vk::DescriptorType; 27] {
    extended(base, vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
}
const GROUP: u32 = 8;

/// The ray-cast workgroups over screen rectangle `rect`.
pub(super) fn groups(rect: [u32; 4]) -> [u32; 3] {
    let (w, h) = (
        rect[2].saturating_sub(rect[0]),
        rect[3].saturating_sub(rect[1]),
    );
    if w == 0 || h == 0 {
        return [0, 0, 0];
    }
    [w.div_ceil(GROUP), h.div_ceil(GROUP), 1]
}
const LIVENESS_BINDINGS: [vk::DescriptorType; 4] = [
    vk::DescriptorType::STORAGE_IMAGE,
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::STORAGE_BUFFER,
];
/// Bindings 0..=3, then atlases 1..=7 (4..=10) and their gradient
/// atlases (11..=17, stored).
const GRADIENT_BINDINGS: [vk::DescriptorType; 18] = extended(
    [
        vk::DescriptorType::UNIFORM_BUFFER,
        vk::DescriptorType::COMBINED_IMAGE_SAMPLER,
        vk::DescriptorType::STORAGE_IMAGE,
        vk::DescriptorType::STORAGE_BUFFER,
    ],
    vk::DescriptorType::STORAGE_IMAGE,
);

/// Which compiled variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Variant {
    pub shading: bool,
    pub hw_filter: bool,
    pub block_skip: bool,
    /// `flexblock_shaders::gradient::*`.
    pub gradient: u32,
    pub tf_table: bool,
    /// `flexblock_shaders::colour::*`.
    pub colour: u32,
    /// Back to front (no early termination).
    pub reverse: bool,
    /// Atlas images of the pool (1..=8).
    pub atlases: u32,
}

/// What one frame's descriptor sets point at.
#[derive(Debug)]
pub struct Bindings<'a> {
    pub params: &'a Buffer,
    /// The pool's atlases (1..=8) and, with precomputed gradients, their
    /// gradient atlases (else empty).
    pub atlases: &'a [GpuImage],
    pub gradient_atlases: &'a [GpuImage],
    pub tf: &'a Buffer,
    pub accum: &'a GpuImage,
    pub resume: &'a GpuImage,
    pub counters: &'a Buffer,
    pub bricks: &'a Buffer,
    /// Every pass's header, then the frame's page table (`page_bytes`).
    pub pages: &'a Buffer,
    pub block_bits: &'a Buffer,
    pub tf_table: &'a Buffer,
    pub macro_bits: &'a Buffer,
    /// The render's region boxes.
    pub region: &'a Buffer,
}

/// The pass: pipelines and the atlas sampler. The sampler filters linearly:
/// the exact path reads texels with `texelFetch`, which ignores it, and the
/// hardware-filtered knobs use `texture`.
#[derive(Debug)]
pub struct BrickedPass {
    pipelines: HashMap<Variant, ComputePipeline>,
    gradients: Option<ComputePipeline>,
    liveness: Option<ComputePipeline>,
    linear: vk::Sampler,
}

impl BrickedPass {
    /// Creates the pass (pipelines are built on first use of a variant).
    pub fn new(device: &Device) -> Result<Self> {
        let sampler = |filter: vk::Filter, name: &str| device.create_sampler(filter, name);
        Ok(Self {
            pipelines: HashMap::new(),
            gradients: None,
            liveness: None,
            linear: sampler(vk::Filter::LINEAR, "atlas sampler")?,
        })
    }

    /// Builds the pipeline of `v` (and the gradient pass it needs) unless
    /// it exists; then [`BrickedPass::get`].
    pub fn ensure(&mut self, device: &Device, v: Variant) -> Result<()> {
        if self.liveness.is_none() {
            self.liveness = Some(ComputePipeline::new(
                device,
                "liveness",
                LIVENESS_SPV,
                &LIVENESS_BINDINGS,
                &[],
            )?);
        }
        if v.gradient == flexblock_shaders::gradient::PRECOMPUTED && self.gradients.is_none() {
            self.gradients = Some(ComputePipeline::new(
                device,
                "gradients",
                GRADIENTS_SPV,
                &GRADIENT_BINDINGS,
                &[v.atlases],
            )?);
        }
        if let std::collections::hash_map::Entry::Vacant(e) = self.pipelines.entry(v) {
            let name = format!(
                "raycast-bricked{}{}{}{}{}",
                if v.shading { "+shading" } else { "" },
                if v.hw_filter { "+hwfilter" } else { "" },
                if v.block_skip { "+blockskip" } else { "" },
                ["", "+filtered-gradient", "+precomputed-gradient"][v.gradient.min(2) as usize],
                if v.tf_table { "+tf-table" } else { "" },
            ) + ["", "+colour", "+colour-alpha"][v.colour.min(2) as usize]
                + if v.reverse { "+back-to-front" } else { "" }
                + &format!("+{}-atlases", v.atlases);
            let spec = [
                u32::from(v.shading),
                u32::from(v.hw_filter),
                u32::from(v.block_skip),
                v.gradient,
                u32::from(v.tf_table),
                v.colour,
                u32::from(v.reverse),
                v.atlases,
            ];
            e.insert(ComputePipeline::new(
                device,
                &name,
                RAYCAST_BRICKED_SPV,
                &BINDINGS,
                &spec,
            )?);
        }
        Ok(())
    }

    /// The pipeline of `v` (after [`BrickedPass::ensure`]).
    pub fn get(&self, v: Variant) -> Result<&ComputePipeline> {
        self.pipelines
            .get(&v)
            .ok_or_else(|| Error::Unsupported("bricked pipeline missing after creation".into()))
    }

    /// One set per pass (`passes`) for `b`, from the frame's `pools`.
    pub(super) fn descriptor_sets(
        &self,
        device: &Device,
        pipeline: &ComputePipeline,
        b: &Bindings<'_>,
        pools: &mut FramePools,
        passes: usize,
    ) -> Result<Vec<vk::DescriptorSet>> {
        let sets = (0..passes)
            .map(|_| pools.allocate(device, pipeline.set_layout, &BINDINGS))
            .collect::<Result<Vec<_>>>()?;
        let buf = |b: &Buffer| {
            [vk::DescriptorBufferInfo::default()
                .buffer(b.raw)
                .range(vk::WHOLE_SIZE)]
        };
        let (params, tf, counters, bricks, bits, table) = (
            buf(b.params),
            buf(b.tf),
            buf(b.counters),
            buf(b.bricks),
            buf(b.block_bits),
            buf(b.tf_table),
        );
        let (macro_bits, region) = (buf(b.macro_bits), buf(b.region));
        let sampled = |i: &GpuImage| {
            [vk::DescriptorImageInfo::default()
                .sampler(self.linear)
                .image_view(i.view)
                .image_layout(vk::ImageLayout::GENERAL)]
        };
        // Atlas i (unused bindings: atlas 0), gradient atlas i (without
        // gradients: atlas 0, never read).
        let atlas = |i: usize| sampled(b.atlases.get(i).unwrap_or(&b.atlases[0]));
        let grads = |i: usize| {
            sampled(
                b.gradient_atlases
                    .get(i)
                    .or(b.gradient_atlases.first())
                    .unwrap_or(&b.atlases[0]),
            )
        };
        let atlas_infos: Vec<_> = (0..super::pool::MAX_ATLASES).map(atlas).collect();
        let grad_infos: Vec<_> = (0..super::pool::MAX_ATLASES).map(grads).collect();
        let storage = |i: &GpuImage| {
            [vk::DescriptorImageInfo::default()
                .image_view(i.view)
                .image_layout(vk::ImageLayout::GENERAL)]
        };
        let (accum, resume) = (storage(b.accum), storage(b.resume));
        for (p, &set) in sets.iter().enumerate() {
            let pages = [vk::DescriptorBufferInfo::default()
                .buffer(b.pages.raw)
                .offset(p as u64 * super::frame_data::PASS_HEADER)
                .range(vk::WHOLE_SIZE)];
            let w = |binding: u32| {
                vk::WriteDescriptorSet::default()
                    .dst_set(set)
                    .dst_binding(binding)
                    .descriptor_type(BINDINGS[binding as usize])
            };
            let mut writes = vec![
                w(0).buffer_info(&params),
                w(1).image_info(&atlas_infos[0]),
                w(2).buffer_info(&tf),
                w(3).image_info(&accum),
                w(4).image_info(&resume),
                w(5).buffer_info(&counters),
                w(6).buffer_info(&bricks),
                w(7).buffer_info(&pages),
                w(8).buffer_info(&bits),
                w(9).image_info(&grad_infos[0]),
                w(10).buffer_info(&table),
                w(11).buffer_info(&macro_bits),
                w(12).buffer_info(&region),
            ];
            for i in 1..super::pool::MAX_ATLASES {
                writes.push(w(12 + i as u32).image_info(&atlas_infos[i]));
                writes.push(w(19 + i as u32).image_info(&grad_infos[i]));
            }
            // SAFETY: every resource is live; the sets are not in use.
            unsafe { device.raw.update_descriptor_sets(&writes, &[]) };
        }
        Ok(sets)
    }

    /// Records one dispatch of `pipeline` with `set` over the pixels of
    /// `rect` (`[x0, y0, x1, y1)`, also in the set's page table).
    pub fn record(
        device: &Device,
        cmd: vk::CommandBuffer,
        pipeline: &ComputePipeline,
        set: vk::DescriptorSet,
        rect: [u32; 4],
    ) {
        let [x, y, z] = groups(rect);
        if x * y * z == 0 {
            return;
        }
        pipeline.dispatch(device, cmd, set, [x, y, z]);
    }

    /// Records a ray cast whose groups the GPU decided (`args` at
    /// `offset`: [`groups`] of the pass's rectangle, or none).
    pub(super) fn record_indirect(
        device: &Device,
        cmd: vk::CommandBuffer,
        pipeline: &ComputePipeline,
        set: vk::DescriptorSet,
        (args, offset): (&Buffer, u64),
    ) {
        pipeline.dispatch_indirect(device, cmd, set, args.raw, offset);
    }

    /// Records the gradient precomputation for the `count` slots listed
    /// in `slots` (at `offset`, bytes): reads `atlas`, writes `gradients`.
    /// The caller orders the uploads before and the ray cast after it.
    #[allow(clippy::too_many_arguments, reason = "one dispatch's resources")]
    pub(super) fn record_gradients(
        &self,
        device: &Device,
        cmd: vk::CommandBuffer,
        bricks: &Buffer,
        (atlases, gradients): (&[GpuImage], &[GpuImage]),
        slots: &Buffer,
        offset: u64,
        count: u32,
        side: u32,
        pools: &mut FramePools,
    ) -> Result<()> {
        if count == 0 {
            return Ok(());
        }
        let Some(pipeline) = self.gradients.as_ref() else {
            return Err(Error::Unsupported(
                "gradient pipeline missing after creation".into(),
            ));
        };
        let set = pools.allocate(device, pipeline.set_layout, &GRADIENT_BINDINGS)?;
        let ubo = [vk::DescriptorBufferInfo::default()
            .buffer(bricks.raw)
            .range(vk::WHOLE_SIZE)];
        let n = super::pool::MAX_ATLASES;
        let src: Vec<_> = (0..n)
            .map(|i| {
                [vk::DescriptorImageInfo::default()
                    .sampler(self.linear)
                    .image_view(atlases.get(i).unwrap_or(&atlases[0]).view)
                    .image_layout(vk::ImageLayout::GENERAL)]
            })
            .collect();
        let dst: Vec<_> = (0..n)
            .map(|i| {
                [vk::DescriptorImageInfo::default()
                    .image_view(gradients.get(i).unwrap_or(&gradients[0]).view)
                    .image_layout(vk::ImageLayout::GENERAL)]
            })
            .collect();
        let list = [vk::DescriptorBufferInfo::default()
            .buffer(slots.raw)
            .offset(offset)
            .range(u64::from(count) * 4)];
        let w = |binding: u32| {
            vk::WriteDescriptorSet::default()
                .dst_set(set)
                .dst_binding(binding)
                .descriptor_type(GRADIENT_BINDINGS[binding as usize])
        };
        let mut writes = vec![
            w(0).buffer_info(&ubo),
            w(1).image_info(&src[0]),
            w(2).image_info(&dst[0]),
            w(3).buffer_info(&list),
        ];
        for i in 1..n {
            writes.push(w(3 + i as u32).image_info(&src[i]));
            writes.push(w(10 + i as u32).image_info(&dst[i]));
        }
        let groups = side.div_ceil(4);
        // SAFETY: every resource is live for the frame; the set is new.
        unsafe { device.raw.update_descriptor_sets(&writes, &[]) };
        pipeline.dispatch(device, cmd, set, [groups, groups, groups * count]);
        Ok(())
    }

    /// Records the liveness pass over `resume` (`width × height`) into the
    /// `words` of `live` at `offset` (bytes), zeroed by the host.
    #[allow(clippy::too_many_arguments, reason = "one dispatch's resources")]
    pub(super) fn record_liveness(
        &self,
        device: &Device,
        cmd: vk::CommandBuffer,
        resume: &GpuImage,
        live: &Buffer,
        offset: u64,
        words: u64,
        (width, height): (u32, u32),
        (next_header, args): ((&Buffer, u64), &Buffer),
        pools: &mut FramePools,
    ) -> Result<()> {
        let Some(pipeline) = self.liveness.as_ref() else {
            return Err(Error::Unsupported("liveness pipeline missing".into()));
        };
        let set = pools.allocate(device, pipeline.set_layout, &LIVENESS_BINDINGS)?;
        let image = [vk::DescriptorImageInfo::default()
            .image_view(resume.view)
            .image_layout(vk::ImageLayout::GENERAL)];
        let buffer = [vk::DescriptorBufferInfo::default()
            .buffer(live.raw)
            .offset(offset)
            .range(words * 4)];
        let header = [vk::DescriptorBufferInfo::default()
            .buffer(next_header.0.raw)
            .offset(next_header.1)
            .range(32)];
        let args = [vk::DescriptorBufferInfo::default()
            .buffer(args.raw)
            .offset(0)
            .range(vk::WHOLE_SIZE)];
        let w = |binding: usize| {
            vk::WriteDescriptorSet::default()
                .dst_set(set)
                .dst_binding(binding as u32)
                .descriptor_type(LIVENESS_BINDINGS[binding])
        };
        let writes = [
            w(0).image_info(&image),
            w(1).buffer_info(&buffer),
            w(2).buffer_info(&header),
            w(3).buffer_info(&args),
        ];
        // SAFETY: live resources of this frame; the set is new.
        unsafe { device.raw.update_descriptor_sets(&writes, &[]) };
        let groups = [width.div_ceil(LIVE_CELL), height.div_ceil(LIVE_CELL), 1];
        pipeline.dispatch(device, cmd, set, groups);
        Ok(())
    }

    /// Destroys the pass; the caller guarantees no pending work uses it.
    pub fn destroy(mut self, device: &Device) {
        for (_, p) in self.pipelines.drain() {
            p.destroy(device);
        }
        for p in [self.gradients.take(), self.liveness.take()]
            .into_iter()
            .flatten()
        {
            p.destroy(device);
        }
        // SAFETY: per the contract, no pending work uses the sampler.
        unsafe { device.raw.destroy_sampler(self.linear, None) };
    }
}

/// What a frame of `passes` passes, `gradient_passes` of which compute
/// gradients, takes: per layout (its bindings), the sets.
pub(super) fn set_plan(
    passes: usize,
    gradient_passes: usize,
) -> [(&'static [vk::DescriptorType], u32); 3] {
    [
        (&BINDINGS, passes as u32),
        (&LIVENESS_BINDINGS, passes.saturating_sub(1) as u32),
        (&GRADIENT_BINDINGS, gradient_passes as u32),
    ]
}

#[cfg(test)]
mod binding_tests {
    use super::*;

    #[test]
    fn atlas_bindings_follow_the_base_ones() {
        use vk::DescriptorType as T;
        assert!(BINDINGS[13..]
            .iter()
            .all(|&t| t == T::COMBINED_IMAGE_SAMPLER));
        assert_eq!(BINDINGS[12], T::STORAGE_BUFFER);
        assert_eq!(GRADIENT_BINDINGS[3], T::STORAGE_BUFFER);
        assert!(GRADIENT_BINDINGS[4..11]
            .iter()
            .all(|&t| t == T::COMBINED_IMAGE_SAMPLER));
        assert!(GRADIENT_BINDINGS[11..]
            .iter()
            .all(|&t| t == T::STORAGE_IMAGE));
    }
}
