//! Vulkan plumbing: device, memory, acceleration structures, pipelines.
//! Nothing here knows about multi-hit; the passes in `crate::passes` do.

mod accel;
mod buffer;
mod context;
mod device;
mod pipeline;
mod pipeline_cache;
mod pool;

pub use accel::{build_blases, build_tlas, AccelStats, AccelStruct, BlasGeometry, TlasInstance};
pub use buffer::Buffer;
pub(crate) use context::Submitted;
pub use context::{Context, ContextOptions, DeviceInfo, EnabledFeatures, RawDevice};
pub use gpu_allocator::MemoryLocation;
pub use pipeline::{
    shader_barrier, ComputePipeline, DescriptorSet, RayTracingPipeline, RtShaders, Timestamps,
};
pub use pool::{BufferPool, Pooled};
