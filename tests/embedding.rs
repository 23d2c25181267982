//! An application's own Vulkan device: it creates the instance and device,
//! hands them to the library, records the trace into its own command
//! buffer, submits on its own queue, waits on its own fence, and the hits
//! match the CPU reference. The validation layer (with synchronization
//! validation) watches the application's instance.

#[path = "common/app_device.rs"]
mod app_device;

use app_device::{App, MESSAGES};
use ash::{khr, vk};
use multihit::reference::{compare, CompareOptions, Reference};
use multihit::{Context, Error, GpuHits, GpuRays, HitList, Query, Rays, Scene, SortMode, Tracer};

/// Sorted, merged hits equal to the reference's crossings.
fn assert_exact(what: &str, hits: &HitList, reference: &[Vec<multihit::reference::Crossing>]) {
    let c = compare(
        hits,
        reference,
        CompareOptions {
            merge: true,
            sorted: true,
        },
    );
    assert!(
        c.exact(),
        "{what}: {:.2}% exact\n{}",
        c.exact_percent(),
        c.examples.join("\n")
    );
}

#[test]
fn an_application_device_records_and_submits_its_own_trace() {
    let app = App::new();
    {
        let ctx = Context::from_raw(app.raw()).expect("the library accepts the app's device");
        let scene = Scene::load("builtin:m35").unwrap();
        let tracer = Tracer::new(&ctx, &scene).unwrap();
        let rays = Rays::camera(&scene.camera, 32, 24).unwrap();
        let reference = Reference::new(&scene).trace(&rays);
        let gpu_rays = GpuRays::upload(&ctx, &rays).unwrap();
        for q in [
            Query::default(),
            Query {
                sort: SortMode::PostPass,
                ..Query::default()
            },
            Query {
                method: multihit::Method::Cull,
                max_hits: multihit::MaxHits::N(2),
                ..Query::default()
            },
        ] {
            let out = GpuHits::new(&tracer, &gpu_rays, &q).unwrap();
            // The application's command buffer, queue and fence.
            app.submit(|cmd| tracer.record(cmd, &gpu_rays, &out).unwrap());
            let hits = out.read().unwrap();
            assert_exact(&q.label(), &hits, &reference);
            assert!(hits.hits.len() > 100);
        }
        // The library dropped its objects; the device is still the app's.
    }
    unsafe { app.device.device_wait_idle() }.expect("the app's device is alive");
    let msgs = MESSAGES.lock().unwrap();
    assert!(msgs.is_empty(), "validation messages:\n{}", msgs.join("\n"));
}

#[test]
fn a_device_without_what_multihit_needs_is_refused_by_name() {
    let app = App::new();
    let mut raw = app.raw();
    raw.enabled_extensions
        .retain(|e| e.as_c_str() != khr::ray_tracing_pipeline::NAME);
    raw.enabled_features.buffer_device_address = false;
    let e = Context::from_raw(raw).err().expect("refused");
    let text = e.to_string();
    assert!(matches!(e, Error::MissingFeature(_)), "{text}");
    assert!(
        text.contains("VK_KHR_ray_tracing_pipeline") && text.contains("bufferDeviceAddress"),
        "{text}"
    );
}

/// Moving instances rebuilds the TLAS only; results follow the new
/// transforms exactly, and hit buffers made before are refused.
#[test]
fn moving_instances_rebuilds_the_tlas_and_traces_the_moved_scene() {
    let ctx = Context::new(&multihit::ContextOptions {
        validation: Some(true),
        ..Default::default()
    })
    .unwrap();
    let mut scene = Scene::load("builtin:sheets").unwrap();
    // With the compute backend's own BVH (two levels here), which moves too.
    let options = multihit::BuildOptions {
        own_bvh: true,
        ..Default::default()
    };
    let mut tracer = Tracer::with_options(&ctx, &scene, options).unwrap();
    let rays = Rays::camera(&scene.camera, 24, 24).unwrap();
    let q = Query::default();
    let gpu_rays = GpuRays::upload(&ctx, &rays).unwrap();
    let stale = GpuHits::new(&tracer, &gpu_rays, &q).unwrap();
    // Spread the sheets apart and turn them.
    let moved: Vec<glam::DAffine3> = scene
        .instances
        .iter()
        .enumerate()
        .map(|(k, inst)| {
            glam::DAffine3::from_rotation_x(0.2 * k as f64)
                * inst.transform
                * glam::DAffine3::from_translation(glam::DVec3::new(0.0, 0.05 * k as f64, 0.0))
        })
        .collect();
    let ms = tracer.update_transforms(&moved).unwrap();
    assert!(ms >= 0.0);
    for (inst, t) in scene.instances.iter_mut().zip(&moved) {
        inst.transform = *t;
    }
    let hits = tracer.trace(&rays, &q).unwrap();
    let reference = Reference::new(&scene).trace(&rays);
    assert_exact("moved sheets", &hits, &reference);
    for traversal in [multihit::Traversal::Lane, multihit::Traversal::Auto] {
        let c = Query {
            backend: multihit::Backend::Compute,
            traversal,
            ..Query::default()
        };
        let hits = tracer.trace(&rays, &c).unwrap();
        assert_exact("moved sheets, compute backend", &hits, &reference);
    }
    let err = ctx_record_err(&tracer, &gpu_rays, &stale);
    assert!(err.contains("update_transforms"), "{err}");
    assert!(tracer.update_transforms(&moved[1..]).is_err());
    assert!(ctx.take_validation_messages().is_empty());
}

fn ctx_record_err(tracer: &Tracer, rays: &GpuRays, out: &GpuHits) -> String {
    // Recording is refused before anything is written into the buffer.
    tracer
        .record(vk::CommandBuffer::null(), rays, out)
        .unwrap_err()
        .to_string()
}

/// Rays the application already has on the device (here: another upload's
/// buffer, by address) trace like uploaded ones.
#[test]
fn rays_from_a_device_address_trace_like_uploaded_ones() {
    let ctx = Context::new(&multihit::ContextOptions {
        validation: Some(true),
        ..Default::default()
    })
    .unwrap();
    let scene = Scene::load("builtin:truck").unwrap();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let rays = Rays::camera(&scene.camera, 20, 16).unwrap();
    let owner = GpuRays::upload(&ctx, &rays).unwrap();
    // SAFETY: `owner` holds 320 valid rays and outlives the trace below.
    let borrowed = unsafe { GpuRays::from_address(owner.address(), 320, Some(20)) }.unwrap();
    // Misaligned or empty: an error, not a trace reading across records.
    // SAFETY: both fail before anything is recorded.
    assert!(unsafe { GpuRays::from_address(owner.address() + 4, 319, None) }.is_err());
    assert!(unsafe { GpuRays::from_address(owner.address(), 0, None) }.is_err());
    let q = Query::closest(3);
    let run = |r: &GpuRays| {
        let out = GpuHits::new(&tracer, r, &q).unwrap();
        assert_eq!(out.query(), &q);
        assert_eq!(out.hit_bytes(), 320 * 3 * 8);
        tracer.record_and_wait(r, &out).unwrap();
        out.read().unwrap()
    };
    let a = run(&owner);
    let b = run(&borrowed);
    assert_eq!(a.hits, b.hits);
    assert_eq!(a.hits, tracer.trace(&rays, &q).unwrap().hits);
    // The WGSL backend binds its ray buffer, so it needs an upload.
    if ctx.info().ray_query {
        let w = Query {
            backend: multihit::Backend::Wgsl,
            ..q.clone()
        };
        let e = GpuHits::new(&tracer, &borrowed, &w)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("GpuRays::upload"), "{e}");
    }
    assert!(ctx.take_validation_messages().is_empty());
}
