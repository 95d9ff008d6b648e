//! The crate's one error type. Vulkan failures keep the failing call's name.

use ash::vk;

/// Errors from the GPU side.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("could not load the Vulkan library: {0} (install libvulkan1, e.g. scripts/setup.sh)")]
    Loading(#[from] ash::LoadingError),
    #[error("{call} failed: {}", describe(*result))]
    Vk {
        call: &'static str,
        result: vk::Result,
    },
    #[error("GPU memory for `{name}`: {source}")]
    Alloc {
        name: String,
        #[source]
        source: gpu_allocator::AllocationError,
    },
    #[error("no suitable Vulkan device: {0}")]
    NoDevice(String),
    #[error("{0}")]
    Unsupported(String),
    #[error(transparent)]
    Raytrace(#[from] flexblock_raytrace::Error),
    #[error(transparent)]
    Volume(#[from] flexblock_partition::Error),
}

/// A Vulkan result as a user reads it: what it means for the command.
fn describe(result: vk::Result) -> String {
    match result {
        vk::Result::ERROR_DEVICE_LOST => {
            "the GPU device was lost (ERROR_DEVICE_LOST: the driver reset it or it hung); nothing more can run on it, so the command stops".into()
        }
        vk::Result::ERROR_OUT_OF_DEVICE_MEMORY => {
            "out of device memory (ERROR_OUT_OF_DEVICE_MEMORY)".into()
        }
        vk::Result::ERROR_OUT_OF_HOST_MEMORY => "out of host memory (ERROR_OUT_OF_HOST_MEMORY)".into(),
        r => r.to_string(),
    }
}

impl Error {
    /// True for a failure to allocate memory (device or host).
    pub fn is_out_of_memory(&self) -> bool {
        match self {
            Error::Vk { result, .. } => matches!(
                *result,
                vk::Result::ERROR_OUT_OF_DEVICE_MEMORY | vk::Result::ERROR_OUT_OF_HOST_MEMORY
            ),
            Error::Alloc { source, .. } => {
                matches!(source, gpu_allocator::AllocationError::OutOfMemory)
            }
            _ => false,
        }
    }
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Attaches the name of the Vulkan call to its result.
pub(crate) trait VkContext<T> {
    fn vk(self, call: &'static str) -> Result<T>;
}

impl<T> VkContext<T> for std::result::Result<T, vk::Result> {
    fn vk(self, call: &'static str) -> Result<T> {
        self.map_err(|result| Error::Vk { call, result })
    }
}
