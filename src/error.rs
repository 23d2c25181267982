//! The library's one error type. Vulkan errors keep their `vk::Result` and say
//! what was being done; bad input gets its own variants with a clear message.

use ash::vk;

/// Errors returned by every fallible call of the library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("cannot load the Vulkan loader (libvulkan.so.1): {0}; run scripts/setup.sh or install libvulkan1")]
    Loader(String),
    #[error("Vulkan call failed while {what}: {result}")]
    Vulkan {
        what: &'static str,
        result: vk::Result,
    },
    #[error("GPU memory allocation failed for {what}: {source}")]
    Alloc {
        what: String,
        #[source]
        source: gpu_allocator::AllocationError,
    },
    #[error("no Vulkan device with ray tracing pipelines found{0}")]
    NoDevice(String),
    #[error("device lacks {0}")]
    MissingFeature(String),
    #[error("invalid scene: {0}")]
    Scene(String),
    #[error("cannot read {path}: {message}")]
    Io { path: String, message: String },
    #[error("invalid rays: {0}")]
    Rays(String),
    #[error("invalid query: {0}")]
    Query(String),
    #[error("exceeds device limit: {0}")]
    Limit(String),
    #[error("traversal failed: {0}")]
    Traversal(String),
    /// A multihit bug, not bad input.
    #[error("internal error (a multihit bug; please report it): {0}")]
    Internal(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Attaches what was being done to a raw `VkResult`.
pub(crate) trait VkContext<T> {
    fn vk(self, what: &'static str) -> Result<T>;
}

impl<T> VkContext<T> for std::result::Result<T, vk::Result> {
    fn vk(self, what: &'static str) -> Result<T> {
        self.map_err(|result| Error::Vulkan { what, result })
    }
}
