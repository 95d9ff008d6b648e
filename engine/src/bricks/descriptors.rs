//! A frame's descriptor sets, from pools sized by the frame's plan: one
//! ray-cast set per pass, one liveness set per pass but the last, one
//! gradient set per pass that computes gradients. Every set taken is
//! counted against the pool it came from; a set that would not fit (a plan
//! that undercounted) gets another pool, never a failed allocation — the
//! Vulkan spec lets a driver fail an allocation past `maxSets` or a pool's
//! sizes with `VK_ERROR_OUT_OF_POOL_MEMORY` (RADV does; lavapipe does not,
//! so only this count shows it there).

use crate::device::{Device, Submission};
use crate::error::{Result, VkContext};
use ash::vk;

/// The descriptor types the brick passes use, in the order of the counts.
const TYPES: [vk::DescriptorType; 4] = [
    vk::DescriptorType::UNIFORM_BUFFER,
    vk::DescriptorType::COMBINED_IMAGE_SAMPLER,
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::STORAGE_IMAGE,
];

/// What one pool of a frame holds and what the frame took from it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PoolUsage {
    pub max_sets: u32,
    pub sets: u32,
    /// Descriptors per type (uniform buffers, combined image samplers,
    /// storage buffers, storage images): what the pool holds.
    pub capacity: [u32; 4],
    /// … and what the frame's sets took.
    pub used: [u32; 4],
}

impl PoolUsage {
    /// True when every set and descriptor taken fits the pool.
    pub fn fits(&self) -> bool {
        self.sets <= self.max_sets && (0..4).all(|t| self.used[t] <= self.capacity[t])
    }
}

/// Per type of `TYPES`: how many descriptors `bindings` take.
fn counts(bindings: &[vk::DescriptorType]) -> [u32; 4] {
    TYPES.map(|ty| bindings.iter().filter(|&&b| b == ty).count() as u32)
}

#[derive(Debug)]
struct Tracked {
    raw: vk::DescriptorPool,
    usage: PoolUsage,
}

/// The descriptor pools of one frame.
#[derive(Debug)]
pub(super) struct FramePools {
    pools: Vec<Tracked>,
    /// What the first pool was sized for (an overflow pool is sized alike).
    plan: (u32, [u32; 4]),
}

impl FramePools {
    /// Pools for `plan`: `(bindings of one set, sets of that layout)`.
    pub(super) fn new(device: &Device, plan: &[(&[vk::DescriptorType], u32)]) -> Result<Self> {
        let sets = plan.iter().map(|p| p.1).sum::<u32>().max(1);
        let mut capacity = [0u32; 4];
        for (bindings, n) in plan {
            for (cap, c) in capacity.iter_mut().zip(counts(bindings)) {
                *cap += c * n;
            }
        }
        let mut pools = Self {
            pools: Vec::new(),
            plan: (sets, capacity),
        };
        pools.add(device)?;
        Ok(pools)
    }

    fn add(&mut self, device: &Device) -> Result<()> {
        let (max_sets, capacity) = self.plan;
        let sizes: Vec<vk::DescriptorPoolSize> = TYPES
            .iter()
            .zip(capacity)
            .filter(|(_, n)| *n > 0)
            .map(|(&ty, n)| vk::DescriptorPoolSize::default().ty(ty).descriptor_count(n))
            .collect();
        let info = vk::DescriptorPoolCreateInfo::default()
            .max_sets(max_sets)
            .pool_sizes(&sizes);
        // SAFETY: valid create info.
        let raw = unsafe { device.raw.create_descriptor_pool(&info, None) }
            .vk("vkCreateDescriptorPool")?;
        self.pools.push(Tracked {
            raw,
            usage: PoolUsage {
                max_sets,
                capacity,
                ..Default::default()
            },
        });
        Ok(())
    }

    /// A set of `layout`, whose bindings are `bindings`, from the first
    /// pool it fits (a new pool when none has room).
    pub(super) fn allocate(
        &mut self,
        device: &Device,
        layout: vk::DescriptorSetLayout,
        bindings: &[vk::DescriptorType],
    ) -> Result<vk::DescriptorSet> {
        let need = counts(bindings);
        let fits = |u: &PoolUsage| {
            u.sets < u.max_sets && (0..4).all(|t| u.used[t] + need[t] <= u.capacity[t])
        };
        if !self.pools.iter().any(|p| fits(&p.usage)) {
            self.add(device)?;
        }
        let Some(p) = self.pools.iter_mut().find(|p| fits(&p.usage)) else {
            return Err(crate::error::Error::Unsupported(
                "a descriptor set larger than a frame's pool".into(),
            ));
        };
        let layouts = [layout];
        let alloc = vk::DescriptorSetAllocateInfo::default()
            .descriptor_pool(p.raw)
            .set_layouts(&layouts);
        // SAFETY: the pool has room for the set (counted above).
        let sets = unsafe { device.raw.allocate_descriptor_sets(&alloc) }
            .vk("vkAllocateDescriptorSets")?;
        p.usage.sets += 1;
        for (u, n) in p.usage.used.iter_mut().zip(need) {
            *u += n;
        }
        Ok(sets[0])
    }

    /// What each pool holds and what was taken from it.
    pub(super) fn usage(&self) -> Vec<PoolUsage> {
        self.pools.iter().map(|p| p.usage).collect()
    }

    /// Releases the pools once submission `after` has completed.
    pub(super) fn release_after(self, device: &Device, after: Submission) {
        for p in self.pools {
            device.release_descriptor_pool_after(p.raw, after);
        }
    }
}
