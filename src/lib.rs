//! multihit: the N closest ray/triangle intersections of every ray, in ray
//! order, gathered through the Vulkan driver's own BVH and any-hit shaders
//! (Amstutz, Gribble, Günther, Wald, JCGT 2015).

pub mod bench;
pub mod error;
pub mod hits;
pub mod passes;
pub mod query;
pub mod rays;
pub mod reference;
pub mod report;
pub mod scene;
pub mod stability;
pub mod tracer;
pub mod verify;
pub mod vk;

pub use error::{Error, Result};
pub use hits::{Hit, HitList, RayStats, SortSimd};
pub use query::{Backend, HitLayout, MaxHits, Method, Query, SortMode};
pub use rays::{Ray, Rays};
pub use scene::Scene;
pub use tracer::{GpuHits, GpuRays, PassTimes, Tracer};
pub use vk::{Context, ContextOptions, DeviceInfo, EnabledFeatures, RawDevice};
