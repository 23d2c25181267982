//! Acceleration structure builds: the same scene built in each order and
//! BLAS mode, timed.

use super::{measure, Protocol};
use multihit::error::Result;
use multihit::query::{Backend, MaxHits, Method, Query};
use multihit::rays::Rays;
use multihit::scene::{BlasMode, BuildOptions, BuildOrder, Scene};
use multihit::tracer::Tracer;
use multihit::verify::ReferenceSample;
use multihit::Context;
use std::sync::Arc;

/// One way of building a scene's acceleration structures, measured: the
/// build, then first-hit and all-hit traces on one backend.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BuildRow {
    pub scene: String,
    /// `ORDER/BLAS` as requested, or `presorted` (the scene's triangles
    /// pre-sorted on the host, built in that file order).
    pub variant: String,
    pub order: String,
    /// The BLAS mode used, BLAS count and TLAS instances.
    pub blas: String,
    pub blas_count: usize,
    pub tlas_instances: usize,
    /// Host ms computing the order, and building BLASes + TLAS (host clock
    /// around the device work).
    pub order_ms: f64,
    pub build_ms: f64,
    pub backend: Backend,
    /// Median GPU ms and rates of first-hit (the backend's closest-hit
    /// kernel; WGSL: N = 1 with culling) and of all-hit gathering
    /// (AoS, progressive sort).
    pub first_hit_ms: f64,
    pub first_hit_mrays_per_s: f64,
    pub all_hit_ms: f64,
    pub all_hit_mhits_per_s: f64,
    /// The lower of the two traces' exact share against the reference.
    pub exact_percent: Option<f64>,
}

/// The build options `bench` compares on a scene: every order with one
/// BLAS per mesh, every order merged where the scene has meshes to merge.
pub fn build_variants(scene: &Scene) -> Vec<BuildOptions> {
    let orders = [
        BuildOrder::File,
        BuildOrder::Morton,
        BuildOrder::Median,
        BuildOrder::Sah,
    ];
    let mut uses = vec![0usize; scene.meshes.len()];
    for i in &scene.instances {
        uses[i.mesh] += 1;
    }
    let mergeable = uses.iter().filter(|&&u| u == 1).count() >= 2;
    let mut out = Vec::new();
    for blas in [BlasMode::PerMesh, BlasMode::Merged] {
        if blas == BlasMode::Merged && !mergeable {
            continue;
        }
        for order in orders {
            out.push(BuildOptions {
                order,
                blas,
                ..Default::default()
            });
        }
    }
    out
}

/// Builds `scene` each way of [`build_variants`] (and pre-sorted by hand,
/// built in file order) and times first-hit and all-hit traces of `rays`
/// on each backend. `progress` is told each variant.
pub fn measure_builds(
    ctx: &Arc<Context>,
    scene: &Scene,
    rays: &Rays,
    backends: &[Backend],
    protocol: Protocol,
    reference: Option<&ReferenceSample>,
    mut progress: impl FnMut(&str),
) -> Result<Vec<BuildRow>> {
    let presorted = scene.presorted(BuildOptions::default().order);
    let mut variants: Vec<(String, &Scene, BuildOptions)> = build_variants(scene)
        .into_iter()
        .map(|o| (format!("{}/{}", o.order.name(), o.blas.name()), scene, o))
        .collect();
    variants.push((
        "presorted".into(),
        &presorted,
        BuildOptions {
            order: BuildOrder::File,
            ..BuildOptions::default()
        },
    ));
    let mut rows = Vec::new();
    for (variant, s, options) in variants {
        progress(&variant);
        let tracer = Tracer::with_options(ctx, s, options)?;
        let b = tracer.build_stats().clone();
        for &backend in backends {
            // WGSL has no first-hit kernel: N = 1 with culling is the
            // closest hit there.
            let first = if backend != Backend::Wgsl {
                Query {
                    backend,
                    ..Query::first_hit()
                }
            } else {
                Query {
                    backend,
                    method: Method::Cull,
                    max_hits: MaxHits::N(1),
                    ..Query::default()
                }
            };
            let all = Query {
                backend,
                ..Query::default()
            };
            // Pre-sorted scenes number triangles their own way: not checked.
            let check = if std::ptr::eq(s, scene) {
                reference
            } else {
                None
            };
            let (f, _) = measure(s, &tracer, rays, &first, protocol, check)?;
            let (a, _) = measure(s, &tracer, rays, &all, protocol, check)?;
            let exact = match (f.exact_percent(), a.exact_percent()) {
                (Some(x), Some(y)) => Some(x.min(y)),
                _ => None,
            };
            rows.push(BuildRow {
                scene: scene.name.clone(),
                variant: variant.clone(),
                order: b.order.clone(),
                blas: b.blas_mode.clone(),
                blas_count: b.blas_count,
                tlas_instances: b.tlas_instance_count,
                order_ms: b.order_ms,
                build_ms: b.accel.build_ms,
                backend,
                first_hit_ms: f.total_ms.median,
                first_hit_mrays_per_s: f.mrays_per_s,
                all_hit_ms: a.total_ms.median,
                all_hit_mhits_per_s: a.mhits_per_s,
                exact_percent: exact,
            });
        }
    }
    Ok(rows)
}
