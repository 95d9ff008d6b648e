//! Compute pipelines from embedded SPIR-V, with boolean specialization
//! constants selecting compiled-out variants.

use crate::device::Device;
use crate::error::{Error, Result, VkContext};
use ash::vk;

/// A compute pipeline with its layout and single descriptor-set layout.
#[derive(Debug)]
pub struct ComputePipeline {
    pub raw: vk::Pipeline,
    pub layout: vk::PipelineLayout,
    pub set_layout: vk::DescriptorSetLayout,
    pub name: String,
}

impl ComputePipeline {
    /// Builds pipeline `name` from `spirv` with descriptor `bindings` (binding
    /// `i` has type `bindings[i]`) and 32-bit specialization constants `spec`
    /// (constant id `i` = `spec[i]`; a bool constant takes 0 or 1).
    pub fn new(
        device: &Device,
        name: &str,
        spirv: &[u8],
        bindings: &[vk::DescriptorType],
        spec: &[u32],
    ) -> Result<Self> {
        let code = ash::util::read_spv(&mut std::io::Cursor::new(spirv))
            .map_err(|e| Error::Unsupported(format!("shader `{name}`: bad SPIR-V: {e}")))?;
        let dev = &device.raw;
        let module_info = vk::ShaderModuleCreateInfo::default().code(&code);
        // SAFETY: valid SPIR-V produced at build time.
        let module =
            unsafe { dev.create_shader_module(&module_info, None) }.vk("vkCreateShaderModule")?;
        let layout_bindings: Vec<_> = bindings
            .iter()
            .enumerate()
            .map(|(i, &ty)| {
                vk::DescriptorSetLayoutBinding::default()
                    .binding(i as u32)
                    .descriptor_type(ty)
                    .descriptor_count(1)
                    .stage_flags(vk::ShaderStageFlags::COMPUTE)
            })
            .collect();
        let set_info = vk::DescriptorSetLayoutCreateInfo::default().bindings(&layout_bindings);
        let set_layout = unsafe { dev.create_descriptor_set_layout(&set_info, None) }
            .vk("vkCreateDescriptorSetLayout")?;
        let set_layouts = [set_layout];
        let layout_info = vk::PipelineLayoutCreateInfo::default().set_layouts(&set_layouts);
        let layout = unsafe { dev.create_pipeline_layout(&layout_info, None) }
            .vk("vkCreatePipelineLayout")?;
        let values: Vec<u32> = spec.to_vec();
        let entries: Vec<_> = (0..values.len() as u32)
            .map(|i| {
                vk::SpecializationMapEntry::default()
                    .constant_id(i)
                    .offset(4 * i)
                    .size(4)
            })
            .collect();
        let data: &[u8] = bytemuck::cast_slice(&values);
        let spec_info = vk::SpecializationInfo::default()
            .map_entries(&entries)
            .data(data);
        let stage = vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::COMPUTE)
            .module(module)
            .name(c"main")
            .specialization_info(&spec_info);
        let info = vk::ComputePipelineCreateInfo::default()
            .stage(stage)
            .layout(layout);
        let result =
            unsafe { dev.create_compute_pipelines(vk::PipelineCache::null(), &[info], None) };
        unsafe { dev.destroy_shader_module(module, None) };
        let raw = result.map_err(|(_, e)| Error::Vk {
            call: "vkCreateComputePipelines",
            result: e,
        })?[0];
        device.set_name(raw, name);
        Ok(Self {
            raw,
            layout,
            set_layout,
            name: name.to_string(),
        })
    }

    /// Records binding this pipeline with `set` and dispatching `groups`.
    pub fn dispatch(
        &self,
        device: &Device,
        cmd: vk::CommandBuffer,
        set: vk::DescriptorSet,
        groups: [u32; 3],
    ) {
        self.bind(device, cmd, set);
        // SAFETY: recording into `cmd` with this pipeline bound.
        unsafe {
            device
                .raw
                .cmd_dispatch(cmd, groups[0], groups[1], groups[2])
        };
    }

    /// Records binding this pipeline and `set`.
    fn bind(&self, device: &Device, cmd: vk::CommandBuffer, set: vk::DescriptorSet) {
        let d = &device.raw;
        // SAFETY: recording into `cmd`; the pipeline and set are live until
        // the submission completes (the callers' contract).
        unsafe {
            d.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::COMPUTE, self.raw);
            d.cmd_bind_descriptor_sets(
                cmd,
                vk::PipelineBindPoint::COMPUTE,
                self.layout,
                0,
                &[set],
                &[],
            );
        }
    }

    /// Records binding this pipeline with `set` and an indirect dispatch
    /// whose group counts a previous stage wrote into `args` at `offset`.
    pub fn dispatch_indirect(
        &self,
        device: &Device,
        cmd: vk::CommandBuffer,
        set: vk::DescriptorSet,
        args: vk::Buffer,
        offset: u64,
    ) {
        self.bind(device, cmd, set);
        // SAFETY: as for `dispatch`; `args` holds a VkDispatchIndirectCommand
        // at `offset`, made visible to indirect reads by the caller.
        unsafe { device.raw.cmd_dispatch_indirect(cmd, args, offset) };
    }

    /// Destroys the pipeline; the caller guarantees no pending work uses it.
    pub fn destroy(self, device: &Device) {
        unsafe {
            device.raw.destroy_pipeline(self.raw, None);
            device.raw.destroy_pipeline_layout(self.layout, None);
            device
                .raw
                .destroy_descriptor_set_layout(self.set_layout, None);
        }
    }
}

/// A descriptor pool of `sizes` holding one set per entry of `layouts`,
/// and those sets (the pool is destroyed again if they cannot be had).
/// The caller releases the pool after the last submission using them.
pub(crate) fn pool_with_sets(
    device: &Device,
    sizes: &[vk::DescriptorPoolSize],
    layouts: &[vk::DescriptorSetLayout],
) -> Result<(vk::DescriptorPool, Vec<vk::DescriptorSet>)> {
    let info = vk::DescriptorPoolCreateInfo::default()
        .max_sets(layouts.len().max(1) as u32)
        .pool_sizes(sizes);
    // SAFETY: valid create info.
    let pool =
        unsafe { device.raw.create_descriptor_pool(&info, None) }.vk("vkCreateDescriptorPool")?;
    if layouts.is_empty() {
        return Ok((pool, Vec::new()));
    }
    let alloc = vk::DescriptorSetAllocateInfo::default()
        .descriptor_pool(pool)
        .set_layouts(layouts);
    // SAFETY: the pool was sized for these sets.
    match unsafe { device.raw.allocate_descriptor_sets(&alloc) } {
        Ok(sets) => Ok((pool, sets)),
        Err(e) => {
            // SAFETY: nothing uses the new pool.
            unsafe { device.raw.destroy_descriptor_pool(pool, None) };
            Err(Error::Vk {
                call: "vkAllocateDescriptorSets",
                result: e,
            })
        }
    }
}
