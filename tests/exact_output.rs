//! Exact-size output (count pass, GPU scan, one allocation of the total,
//! gather into each ray's slice) returns what fixed-capacity output returns,
//! bit for bit, and what the reference says, in less memory.

mod common;

use common::{assert_exact, assert_validation_silent, ctx, options};
use multihit::reference::{compare, Reference};
use multihit::{
    Backend, HitLayout, HitList, MaxHits, Output, Query, Rays, Scene, SortMode, Tracer,
};

fn same(a: &HitList, b: &HitList) -> bool {
    a.offsets == b.offsets
        && a.hits.iter().zip(&b.hits).all(|(x, y)| {
            x.t.to_bits() == y.t.to_bits() && (x.prim, x.geom, x.inst) == (y.prim, y.geom, y.inst)
        })
}

#[test]
fn exact_output_equals_fixed_output_and_the_reference_on_every_builtin() {
    let ctx = ctx();
    let backends = common::backends(&ctx, false);
    for name in multihit::scene::builtin_names() {
        let scene = Scene::load(&format!("builtin:{name}")).unwrap();
        let tracer = Tracer::new(&ctx, &scene).unwrap();
        // Small for soup (100k triangles at depth ~5 is slow on lavapipe).
        let res = if *name == "soup" { 12 } else { 24 };
        let rays = Rays::camera(&scene.camera, res, res).unwrap();
        let reference = Reference::new(&scene).trace(&rays);
        for &backend in &backends {
            for (layout, sort, max_hits) in [
                (HitLayout::Aos, SortMode::Progressive, MaxHits::All),
                (HitLayout::Soa, SortMode::PostPass, MaxHits::All),
                (HitLayout::Aos, SortMode::None, MaxHits::All),
                (HitLayout::Soa, SortMode::Progressive, MaxHits::N(2)),
                (HitLayout::Aos, SortMode::PostPass, MaxHits::N(4)),
            ] {
                let fixed = Query {
                    backend,
                    layout,
                    sort,
                    max_hits,
                    ..Query::default()
                };
                let exact = Query {
                    output: Output::Exact,
                    ..fixed.clone()
                };
                let a = tracer.trace(&rays, &fixed).unwrap();
                let (b, times) = tracer.trace_frames(&rays, &exact, 0, 1).unwrap();
                let what = format!("{name} {}", exact.label());
                if sort == SortMode::None {
                    // Arrival order: compare as sets, via the reference.
                    assert_eq!(a.offsets, b.offsets, "{what}");
                } else {
                    assert!(same(&a, &b), "{what}: exact differs from fixed");
                }
                assert_exact(&what, &compare(&b, &reference, options(&exact)));
                assert_eq!(b.overflowed_rays(), 0, "{what}");
                assert!(times[0].count_ms >= 0.0);
            }
        }
    }
    assert_validation_silent(&ctx);
}

#[test]
fn exact_output_takes_the_memory_the_hits_need() {
    let ctx = ctx();
    let scene = Scene::load("builtin:sheets").unwrap();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let rays = Rays::camera(&scene.camera, 32, 32).unwrap();
    let gpu = multihit::GpuRays::upload(&ctx, &rays).unwrap();
    let fixed = multihit::GpuHits::new(&tracer, &gpu, &Query::default()).unwrap();
    assert_eq!(fixed.hit_bytes(), 1024 * 128 * 8);
    let q = Query {
        output: Output::Exact,
        ..Query::default()
    };
    let e = multihit::GpuHits::new(&tracer, &gpu, &q)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("Tracer::trace"), "{e}");
    let hits = tracer.trace(&rays, &q).unwrap();
    // Slots = candidates (duplicates at shared edges included), at least the hits.
    let slots: u64 = hits.stats.iter().map(|s| s.candidates as u64).sum();
    assert!(slots >= hits.hits.len() as u64 && slots < hits.hits.len() as u64 * 2);
    // Far more rays than one scan block (1024 values per workgroup): 1.1M
    // rays go through three scan levels (1.1M -> 1075 -> 2 -> 1).
    let deep = (0..hits.len()).max_by_key(|&i| hits.ray(i).len()).unwrap();
    let many = Rays::from_list(vec![rays.rays[deep]; 1_100_000]).unwrap();
    let n4 = Query {
        output: Output::Exact,
        max_hits: MaxHits::N(4),
        ..Query::default()
    };
    let out = tracer.trace(&many, &n4).unwrap();
    let one = out.ray(0).to_vec();
    assert!(!one.is_empty());
    assert!((0..many.len()).step_by(997).all(|i| out.ray(i) == &one[..]));
    assert_eq!(out.hits.len(), one.len() * many.len());
    assert!(Query {
        backend: Backend::Wgsl,
        ..q.clone()
    }
    .validate()
    .is_err());
    assert!(Query {
        method: multihit::Method::Cull,
        max_hits: MaxHits::N(2),
        ..q
    }
    .validate()
    .is_err());
    assert_validation_silent(&ctx);
}

/// `trace_complete`: rays past the capacity are traced again with room for
/// all their hits; the result is what a large enough buffer returns.
#[test]
fn trace_complete_retraces_only_the_rays_that_overflowed() {
    let ctx = ctx();
    // 16 layers: a capacity of 4 overflows every ray through them.
    let scene = Scene::load("builtin:sheets").unwrap();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let rays = Rays::camera(&scene.camera, 16, 16).unwrap();
    let small = Query {
        capacity: 4,
        ..Query::default()
    };
    let roomy = Query {
        capacity: 64,
        ..Query::default()
    };
    let (complete, redone) = tracer.trace_complete(&rays, &small).unwrap();
    let plain = tracer.trace(&rays, &small).unwrap();
    let big = tracer.trace(&rays, &roomy).unwrap();
    assert!(plain.overflowed_rays() > 0 && big.overflowed_rays() == 0);
    assert_eq!(redone, plain.overflowed_rays());
    assert_eq!(complete.overflowed_rays(), 0);
    assert!(
        same(&complete, &big),
        "the spliced hits differ from one big buffer"
    );
    let reference = Reference::new(&scene).trace(&rays);
    assert_exact(
        "trace_complete",
        &compare(&complete, &reference, options(&small)),
    );
    assert!(tracer.trace_complete(&rays, &Query::closest(2)).is_err());
    assert_validation_silent(&ctx);
}

/// The overflowed rays a readback collects (`HitList::overflow_list`, what
/// `trace_complete` traces again) are the ones a scan of every ray's
/// statistics finds, in one launch, in launches read into one list and
/// after the second trace.
#[test]
fn readbacks_list_the_rays_that_overflowed() {
    let ctx = ctx();
    let scene = Scene::load("builtin:sheets").unwrap();
    let mut tracer = Tracer::new(&ctx, &scene).unwrap();
    let rays = Rays::camera(&scene.camera, 16, 16).unwrap();
    let q = Query {
        capacity: 4,
        ..Query::default()
    };
    let one = tracer.trace(&rays, &q).unwrap();
    // Three image rows' slots a launch: six launches.
    tracer.set_memory_budget(3 * 16 * q.slots_per_ray() as u64 * q.record_size());
    let tiled = tracer.trace(&rays, &q).unwrap();
    for list in [&one, &tiled] {
        let scanned = list.overflowed_indices();
        assert!(!scanned.is_empty());
        assert_eq!(list.overflow_list.as_ref(), Some(&scanned));
    }
    // After the second trace: the rays that still overflow (none).
    let (complete, redone) = tracer.trace_complete(&rays, &q).unwrap();
    assert!(redone > 0);
    assert_eq!(complete.overflow_list, Some(complete.overflowed_indices()));
    // N-limited traces never overflow and collect nothing.
    let closest = tracer.trace(&rays, &Query::closest(2)).unwrap();
    assert_eq!(closest.overflow_list, None);
    assert_validation_silent(&ctx);
}

/// `--max-hits all` without a cap (the CLI's default): per-ray slots from a
/// sample of the rays, tiles each completed by tracing their overflowed
/// rays again. Bit for bit what one buffer large enough for every ray
/// returns, on every built-in scene, with several tiles.
#[test]
fn sampled_capacity_tiles_equal_one_large_buffer_on_every_builtin() {
    let ctx = ctx();
    for name in multihit::scene::builtin_names() {
        let scene = Scene::load(&format!("builtin:{name}")).unwrap();
        let options = multihit::BuildOptions {
            own_bvh: true,
            ..Default::default()
        };
        let mut tracer = Tracer::with_options(&ctx, &scene, options).unwrap();
        // Past 4096 rays, so the capacity is sampled (soup: small, for time).
        let res = if *name == "soup" { 12 } else { 68 };
        let rays = Rays::camera(&scene.camera, res, res).unwrap();
        for backend in [Backend::Compute, Backend::Pipeline] {
            let base = Query {
                backend,
                ..Query::default()
            };
            let cap = tracer.sample_capacity(&rays, &base, 0.995).unwrap();
            assert!(cap >= 1, "{name}: capacity {cap}");
            let q = Query {
                capacity: cap,
                ..base.clone()
            };
            // About 3 tiles.
            let per_ray = q.slots_per_ray() as u64 * q.record_size();
            tracer.set_memory_budget(per_ray * (rays.len() as u64 / 3 + 1));
            let mut tiled = HitList {
                offsets: vec![0],
                ..HitList::default()
            };
            let mut tiles = 0;
            tracer
                .trace_tiles_complete(&rays, &q, |start, hits, _, _| {
                    assert_eq!(start, tiled.len(), "{name}: tiles out of order");
                    assert_eq!(hits.overflowed_rays(), 0, "{name}");
                    tiled.append(hits);
                    tiles += 1;
                    Ok(())
                })
                .unwrap();
            tracer.set_memory_budget(1 << 30);
            let big = tracer
                .trace(
                    &rays,
                    &Query {
                        capacity: 4096,
                        ..base.clone()
                    },
                )
                .unwrap();
            assert_eq!(big.overflowed_rays(), 0, "{name}");
            let most = (0..big.len()).map(|i| big.ray(i).len()).max().unwrap_or(0);
            if rays.len() > 4096 && most < 128 {
                assert!(
                    cap as usize <= most.max(1),
                    "{name}: sampled {cap} slots, no ray has more than {most} hits"
                );
            }
            assert!(tiles >= 2, "{name}: {tiles} tile(s)");
            assert!(
                same(&tiled, &big),
                "{name} {backend:?}: sampled capacity {cap} differs from one large buffer"
            );
        }
    }
    assert_validation_silent(&ctx);
}

/// The uncapped call's launches are sized to the hits (`HitSample::
/// tile_rays`): once the rays are many enough that the fewest rays per
/// launch do not dominate, the device's hit slots take at most twice the
/// bytes of the hit records returned, with one launch at a time and with
/// two in flight (`Tracer::set_overlap`), and the hits are bit for bit
/// those of one large buffer.
#[test]
fn uncapped_hit_slots_stay_within_twice_the_hits() {
    let ctx = ctx();
    let scene = Scene::load("builtin:shells").unwrap();
    let options = multihit::BuildOptions {
        own_bvh: true,
        ..Default::default()
    };
    let mut tracer = Tracer::with_options(&ctx, &scene, options).unwrap();
    let base = Query {
        backend: Backend::Compute,
        ..Query::default()
    };
    for overlap in [false, true] {
        tracer.set_overlap(overlap);
        // A first sample says how many rays make the floor small beside them.
        let probe = Rays::camera(&scene.camera, 96, 96).unwrap();
        let s = tracer.sample_hits(&probe, &base, 0.995).unwrap();
        assert!(s.mean > 1.0 && s.capacity as f64 >= s.mean, "{s:?}");
        assert_eq!(s.in_flight, if overlap { 2 } else { 1 });
        let want = 1.5 * (s.in_flight * s.min_tile) as f64 * s.capacity as f64 / s.mean;
        let res = (want.sqrt().ceil() as u32).next_multiple_of(8);
        let rays = Rays::camera(&scene.camera, res, res).unwrap();
        tracer.take_hit_slot_peak();
        let (hits, q, _, _) = tracer.trace_uncapped(&rays, &base).unwrap();
        let peak = tracer.take_hit_slot_peak();
        let bytes = hits.hits.len() as u64 * q.record_size();
        assert!(
            peak <= 2 * bytes,
            "{res}x{res}, overlap {overlap}: {peak} bytes of hit slots for {bytes} bytes of hits"
        );
        // Room for every ray's hits (shells has at most a few dozen), so
        // one buffer holds them all (checked).
        let big = tracer
            .trace(
                &rays,
                &Query {
                    capacity: 64,
                    ..base.clone()
                },
            )
            .unwrap();
        assert_eq!(big.overflowed_rays(), 0);
        assert!(
            same(&hits, &big),
            "{res}x{res}, overlap {overlap}: hits differ from one buffer"
        );
    }
    assert_validation_silent(&ctx);
}

/// `trace_uncapped` samples the rays and traces them in several launches:
/// wherever the bad rays lie (in the sample or not, in one launch or
/// another), the error names the first by its index among all the rays.
#[test]
fn uncapped_traces_name_the_first_bad_ray() {
    let ctx = ctx();
    let scene = Scene::load("builtin:grid").unwrap();
    let mut tracer = Tracer::new(&ctx, &scene).unwrap();
    // 25,600 rays: a sample, then launches of about 4000 (the memory
    // budget's), so that bad rays lie in several.
    let good = Rays::camera(&scene.camera, 160, 160).unwrap();
    let q = Query::default();
    let slots = tracer.sample_for_trace(&good, &q).unwrap().capacity as u64;
    tracer.set_memory_budget(4000 * slots * q.record_size());
    let mut launches = 0;
    tracer
        .trace_tiles(
            &good,
            &Query {
                capacity: slots as u32,
                ..q.clone()
            },
            |_, _| {
                launches += 1;
                Ok(())
            },
        )
        .unwrap();
    assert!(launches >= 6, "{launches} launches");
    assert!(tracer.trace_uncapped(&good, &q).is_ok());
    for bad in [[300, 20_000], [9_000, 24_000], [20_000, 25_599]] {
        let mut rays = good.clone();
        for &b in &bad {
            rays.rays[b].dir[1] = f32::NAN;
        }
        let err = tracer
            .trace_uncapped(&rays, &Query::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!("ray {} is not finite", bad[0])),
            "{bad:?}: {err}"
        );
    }
    let mut rays = good.clone();
    rays.rays[12_345].dir = [0.0; 3];
    let err = tracer.trace_uncapped(&rays, &Query::default()).unwrap_err();
    assert!(
        err.to_string().contains("ray 12345 has a zero direction"),
        "{err}"
    );
    assert_validation_silent(&ctx);
}
