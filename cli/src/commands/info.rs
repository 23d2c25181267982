//! `multihit info`.

use super::{BuildArgs, DeviceArgs};
use anyhow::Result;
use clap::Args;
use std::process::ExitCode;

#[derive(Args)]
pub struct InfoArgs {
    #[command(flatten)]
    device: DeviceArgs,
    /// Also upload this scene and print what it takes on the device.
    #[arg(long, value_name = "SCENE")]
    scene: Option<String>,
    #[command(flatten)]
    build: BuildArgs,
    /// Also build the compute backend's own BVH and report its build time and size.
    #[arg(long)]
    own_bvh: bool,
    /// Also walk that BVH on the host with the scene's camera rays at this resolution (e.g.
    /// 256x256), as an all-hit traversal: nodes entered and triangles tested per ray, per
    /// 8-ray group (lane kernel) and per 4x2 packet, the work a build variant should lower.
    #[arg(long, value_name = "RES", value_parser = super::parse_res, requires = "own_bvh")]
    walk: Option<(u32, u32)>,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: InfoArgs) -> Result<ExitCode> {
    let ctx = a.device.context(false)?;
    let i = ctx.info();
    let scene = match &a.scene {
        Some(spec) => {
            let scene = super::load_scene(spec)?;
            let mut options = a.build.options();
            options.own_bvh = a.own_bvh;
            let tracer = multihit::Tracer::with_options(&ctx, &scene, options)?;
            // The walk builds the same tree again on the host: the tracer
            // keeps only the device copy.
            let walk = match a.walk {
                Some((w, h)) => {
                    let rays = multihit::Rays::camera(&scene.camera, w, h)?;
                    let leaf = options.leaves.triangles(ctx.info().is_cpu());
                    let bvh = multihit::bvh::Bvh::build_leaves(
                        &scene,
                        options.instancing,
                        options.splits,
                        leaf,
                    );
                    Some(bvh.walk(&rays.rays, w as usize))
                }
                None => None,
            };
            Some((scene, tracer.build_stats().clone(), walk))
        }
        None => None,
    };
    if a.json {
        let doc = match &scene {
            Some((s, b, walk)) => serde_json::json!({
                "device": i,
                "scene": {
                    "name": s.name,
                    "meshes": s.meshes.len(),
                    "instances": s.instances.len(),
                    "triangles_unique": s.unique_triangle_count(),
                    "triangles_instanced": s.instance_triangle_count(),
                    "bounds": [s.bounds().0.to_array(), s.bounds().1.to_array()],
                    "memory": b,
                    "own_bvh_walk": walk,
                },
            }),
            None => serde_json::to_value(i)?,
        };
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(ExitCode::SUCCESS);
    }
    let mib = |b: u64| format!("{b} bytes ({:.0} MiB)", b as f64 / (1u64 << 20) as f64);
    println!("device                 {} ({})", i.name, i.device_type);
    println!("driver                 {} {}", i.driver_name, i.driver_info);
    println!("Vulkan                 {}", i.api_version);
    println!(
        "ray tracing pipeline   yes (VK_KHR_ray_tracing_pipeline, VK_KHR_acceleration_structure)"
    );
    println!(
        "ray query              {}",
        if i.ray_query { "yes" } else { "no" }
    );
    println!(
        "maxStorageBufferRange  {}",
        mib(i.max_storage_buffer_range as u64)
    );
    match i.max_buffer_size {
        Some(b) => println!("maxBufferSize          {}", mib(b)),
        None => println!("maxBufferSize          not reported"),
    }
    println!(
        "maxMemoryAllocationSize {}",
        mib(i.max_memory_allocation_size)
    );
    println!("subgroup size          {}", i.subgroup_size);
    println!(
        "SBT                    handle {} B, handle alignment {} B, base alignment {} B",
        i.shader_group_handle_size, i.shader_group_handle_alignment, i.shader_group_base_alignment
    );
    println!(
        "maxRayDispatchInvocationCount {}",
        i.max_ray_dispatch_invocation_count
    );
    println!("maxRayRecursionDepth   {}", i.max_ray_recursion_depth);
    println!(
        "acceleration structures maxGeometryCount {}, maxPrimitiveCount {}, maxInstanceCount {}",
        i.max_geometry_count, i.max_primitive_count, i.max_instance_count
    );
    println!(
        "timestamps             {}",
        if i.timestamps {
            format!("yes, {} ns per tick", i.timestamp_period_ns)
        } else {
            "no".into()
        }
    );
    println!(
        "validation layer       {}",
        if i.validation { "on" } else { "off" }
    );
    if let Some((s, b, walk)) = &scene {
        let kib = |x: u64| format!("{x} bytes ({:.1} MiB)", x as f64 / (1u64 << 20) as f64);
        println!(
            "scene                  {}: {} meshes, {} instances",
            s.name,
            s.meshes.len(),
            s.instances.len()
        );
        let (lo, hi) = s.bounds();
        println!(
            "bounds                 {:.4},{:.4},{:.4} .. {:.4},{:.4},{:.4}",
            lo.x, lo.y, lo.z, hi.x, hi.y, hi.z
        );
        println!(
            "triangles              {} unique, {} traced (instanced meshes are shared, not copied)",
            s.unique_triangle_count(),
            s.instance_triangle_count()
        );
        println!(
            "build order            {} (computed in {:.1} ms on the host)",
            b.order, b.order_ms
        );
        println!(
            "BLASes                 {} {} ({}), {} TLAS instances",
            b.blas_count, b.blas_mode, b.blas_reason, b.tlas_instance_count
        );
        println!("vertex buffer          {}", kib(b.vertex_bytes));
        println!("index buffer           {}", kib(b.index_bytes));
        if b.build_index_bytes > 0 {
            println!(
                "build-order indices    {} (kept to rebuild merged BLASes when parts move)",
                kib(b.build_index_bytes)
            );
        }
        println!("id table               {}", kib(b.id_table_bytes));
        println!(
            "BLAS                   {} built, {} compacted ({:.0}%)",
            kib(b.accel.blas_bytes),
            kib(b.accel.blas_bytes_compacted),
            100.0 * b.accel.blas_bytes_compacted as f64 / b.accel.blas_bytes.max(1) as f64
        );
        println!("TLAS                   {}", kib(b.accel.tlas_bytes));
        println!("largest build scratch  {}", kib(b.accel.scratch_bytes));
        if b.own_bvh_bytes > 0 {
            println!(
                "own BVH (compute)      {}, {}, {} in {:.1} ms on the host (binned SAH{}, leaves of at most {} triangles, {} threads)",
                kib(b.own_bvh_bytes),
                if b.own_bvh_levels == 2 {
                    "two levels (a BVH per mesh under one of instances)"
                } else {
                    "one level (instances flattened)"
                },
                if b.own_bvh_cached {
                    "loaded from the BVH cache"
                } else {
                    "built"
                },
                b.own_bvh_ms,
                if b.own_bvh_splits == multihit::bvh::Splits::Spatial {
                    " and spatial splits"
                } else {
                    ""
                },
                b.own_bvh_leaf,
                rayon::current_num_threads()
            );
            println!(
                "own BVH references     {} to {} triangles (+{:.0}% from spatial splits)",
                b.own_bvh_references,
                b.own_bvh_triangles,
                100.0 * (b.own_bvh_references as f64 / b.own_bvh_triangles.max(1) as f64 - 1.0)
            );
        }
        if let Some(w) = walk {
            println!(
                "own BVH walk (all hits, {} camera rays, host): per ray {:.1} nodes, {:.1} triangle tests; \
                 per 8-ray group (lanes) {:.1} nodes, {:.1} tests; per 4x2 packet {:.1} nodes, {:.1} tests",
                w.rays,
                w.steps_per_ray,
                w.tests_per_ray,
                w.lane_group_steps,
                w.lane_group_tests,
                w.packet_steps,
                w.packet_tests
            );
        }
        println!(
            "build time             {:.1} ms BLAS + TLAS (host clock, with waits), {:.1} ms ordering",
            b.accel.build_ms, b.order_ms
        );
    }
    Ok(ExitCode::SUCCESS)
}
