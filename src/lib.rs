//! multihit: the N closest ray/triangle intersections of every ray, in ray
//! order, gathered through the Vulkan driver's own BVH and any-hit shaders
//! (Amstutz, Gribble, Günther, Wald, JCGT 2015).
//!
//! ```
//! use multihit::{Context, ContextOptions, Query, Rays, Scene, Tracer};
//! let ctx = Context::new(&ContextOptions::default())?;
//! let scene = Scene::load("builtin:sheets")?;
//! let tracer = Tracer::new(&ctx, &scene)?;
//! let rays = Rays::camera(&scene.camera, 16, 16)?;
//! let hits = tracer.trace(&rays, &Query::closest(4))?;
//! let centre = hits.ray(8 * 16 + 8);
//! assert!(!centre.is_empty() && centre.len() <= 4);
//! assert!(centre.windows(2).all(|w| w[0].t <= w[1].t));
//! # Ok::<(), multihit::Error>(())
//! ```
//!
//! **Embedding** in an application's own device: [`Context::from_raw`]
//! takes its instance and device (the application keeps owning them),
//! [`GpuRays`] and [`GpuHits`] are device buffers, [`Tracer::record`]
//! records the passes into the application's command buffer, and
//! [`GLSL_HEADER`] lets its shaders read the hits in place
//! (`examples/xray.rs`).
//!
//! **Threads and lifetimes**: [`Context`], [`Tracer`], [`GpuRays`] and
//! [`GpuHits`] are `Send + Sync`; a `Tracer` may trace from several threads
//! (submissions share the context's queue behind a lock). Everything made
//! from a context holds an `Arc` of it, so the device outlives them; with
//! [`Context::from_raw`] the application must keep its device and instance
//! alive until the last of them is dropped. Work recorded with
//! [`Tracer::record`] must finish before the rays, hits or tracer it used
//! are dropped, and before [`Tracer::update_transforms`].

pub mod bvh;
mod cache_dir;
pub mod error;
mod geometry;
pub mod hits;
pub mod layout;
mod passes;
pub mod peer;
pub mod query;
pub mod rays;
pub mod reference;
pub mod scene;
pub mod solid;
pub mod tracer;
pub mod verify;
mod vk;

pub use error::{Error, Result};
pub use hits::{Hit, HitList, RayStats, SortSimd};
pub use passes::layout::PUSH_CONSTANT_SIZE;
pub use query::{
    with_traversals, Backend, HitLayout, MaxHits, Method, Output, Query, SortMode, Traversal,
};
pub use rays::{PacketSpread, Ray, Rays};
pub use scene::{BlasMode, BuildOptions, BuildOrder, Scene};
pub use tracer::{BuildStats, GpuHits, GpuRays, HitSample, PassTimes, Tracer};
pub use vk::AccelStats;
pub use vk::{Context, ContextOptions, DeviceInfo, EnabledFeatures, RawDevice};

/// The GLSL header of the hit records, rays, per-ray statistics and push
/// constants (`shaders/include/multihit.glsl`), for an application's own
/// shaders that read [`GpuHits`] on the device. Put it after `#version` and
/// a layout define (`LAYOUT_AOS` or `LAYOUT_SOA`, and `BARY_ON` when the
/// query recorded barycentrics), push [`GpuHits::push_constants`], then use
/// `load_stats(ray).count`, `load_hit(slot_of(ray, k))`: a stored hit has its
/// `t`, its `key` (the triangle's rank in instance, geometry, primitive
/// order: compare keys to compare ids) and `bary`; [`GpuHits::read`] decodes
/// keys into ids on the host. Generated from `src/layout/record.rs` and
/// `shaders/include/multihit.glsl`.
pub const GLSL_HEADER: &str = include_str!(concat!(env!("OUT_DIR"), "/multihit.glsl"));

/// The public types can cross threads.
const _: fn() = || {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Context>();
    send_sync::<Tracer>();
    send_sync::<GpuRays>();
    send_sync::<GpuHits>();
};
