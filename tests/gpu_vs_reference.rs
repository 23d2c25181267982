//! GPU results against the independent CPU reference, hit by hit.

mod common;

use common::*;
use multihit::reference::{compare, Reference};
use multihit::scene::{builtin_names, grid_stress_rays};
use multihit::verify::Configurations;
use multihit::{Backend, HitLayout, MaxHits, Method, Query, Ray, Rays, Scene, SortMode, Tracer};

fn some_configs() -> Vec<Query> {
    vec![
        Query::first_hit(),
        Query::default(),
        Query {
            layout: HitLayout::Soa,
            sort: SortMode::PostPass,
            max_hits: MaxHits::N(4),
            ..Query::default()
        },
        Query {
            sort: SortMode::None,
            ..Query::default()
        },
        Query {
            layout: HitLayout::Soa,
            max_hits: MaxHits::N(1),
            ..Query::default()
        },
        Query {
            sort: SortMode::PostPass,
            max_hits: MaxHits::N(16),
            ..Query::default()
        },
        Query {
            method: Method::Cull,
            max_hits: MaxHits::N(1),
            ..Query::default()
        },
        Query {
            method: Method::Cull,
            layout: HitLayout::Soa,
            sort: SortMode::None,
            max_hits: MaxHits::N(4),
            ..Query::default()
        },
        Query {
            backend: Backend::RayQuery,
            ..Query::default()
        },
        Query {
            method: Method::NextHit,
            max_hits: MaxHits::N(4),
            ..Query::default()
        },
        Query {
            method: Method::NextHit,
            backend: Backend::RayQuery,
            layout: HitLayout::Soa,
            ..Query::default()
        },
        Query {
            backend: Backend::RayQuery,
            method: Method::Cull,
            sort: SortMode::PostPass,
            max_hits: MaxHits::N(2),
            ..Query::default()
        },
        Query {
            backend: Backend::Wgsl,
            layout: HitLayout::Soa,
            ..Query::default()
        },
        Query {
            backend: Backend::Wgsl,
            method: Method::Cull,
            sort: SortMode::None,
            max_hits: MaxHits::N(3),
            ..Query::default()
        },
    ]
}

/// Ray queries where the device has them (NVIDIA's H100/H200 driver does not).
fn backends() -> Vec<Backend> {
    if ctx().info().ray_query {
        vec![Backend::Pipeline, Backend::RayQuery, Backend::Wgsl]
    } else {
        vec![Backend::Pipeline]
    }
}

#[test]
fn every_builtin_scene_is_exact() {
    for name in builtin_names() {
        let scene = Scene::load(&format!("builtin:{name}")).unwrap();
        // Small: lavapipe on 2 cores; `multihit verify` runs 128x128.
        let rays = Rays::camera(&scene.camera, 24, 24).unwrap();
        let ctx = ctx();
        let tracer = Tracer::new(&ctx, &scene).unwrap();
        let reference = Reference::new(&scene).trace(&rays);
        for q in some_configs()
            .into_iter()
            .filter(|q| backends().contains(&q.backend))
        {
            let hits = tracer.trace(&rays, &q).unwrap();
            let c = compare(&hits, &reference, options(&q));
            assert_exact(&format!("{name} {}", q.label()), &c);
            assert!(c.gpu_hits > 0, "{name} {}: no hits at all", q.label());
        }
        assert_validation_silent(&ctx);
    }
}

#[test]
fn grid_stress_rays_every_configuration() {
    let scene = Scene::load("builtin:grid").unwrap();
    let rays = Rays::from_list(grid_stress_rays()).unwrap();
    let ctx = ctx();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let reference = Reference::new(&scene).trace(&rays);
    let configs = Configurations {
        backends: backends(),
        methods: vec![Method::Gather, Method::Cull, Method::NextHit],
        max_hits: vec![MaxHits::N(1), MaxHits::N(3), MaxHits::All],
        ..Default::default()
    };
    for q in configs.queries() {
        let hits = tracer.trace(&rays, &q).unwrap();
        assert_exact(
            &format!("grid {}", q.label()),
            &compare(&hits, &reference, options(&q)),
        );
    }
    // Most of these crossings sit exactly on shared edges and vertices, where
    // the driver reports several triangles; merged, each surface is one hit.
    let hits = tracer.trace(&rays, &Query::default()).unwrap();
    let straight_down = &hits.ray(64 * 65 / 2 + 32); // centre of the grid, on a vertex
    assert_eq!(straight_down.len(), 8, "{straight_down:?}");
    // Coincident geometries 0 and 1 at identical t: ordered by geometry id.
    assert_eq!((straight_down[0].t, straight_down[0].geom), (1.0, 0));
    assert_eq!((straight_down[1].t, straight_down[1].geom), (1.0, 1));
    assert_validation_silent(&ctx);
}

#[test]
fn without_merging_duplicates_come_back_and_still_match() {
    let scene = Scene::load("builtin:grid").unwrap();
    let rays = Rays::from_list(grid_stress_rays()).unwrap();
    let merged = Query::default();
    let raw = Query {
        merge: false,
        ..Query::default()
    };
    let c = gpu_vs_reference(&scene, &rays, &raw);
    assert_exact("grid unmerged", &c);
    let cm = gpu_vs_reference(&scene, &rays, &merged);
    assert!(
        c.gpu_hits > cm.gpu_hits,
        "unmerged {} vs merged {}",
        c.gpu_hits,
        cm.gpu_hits
    );
}

#[test]
fn overflow_keeps_the_closest_and_is_counted() {
    let scene = Scene::load("builtin:shells").unwrap();
    let rays = Rays::camera(&scene.camera, 16, 16).unwrap();
    let ctx = ctx();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let reference = Reference::new(&scene).trace(&rays);
    for sort in [SortMode::Progressive, SortMode::PostPass, SortMode::None] {
        let q = Query {
            capacity: 4,
            sort,
            ..Query::default()
        };
        let hits = tracer.trace(&rays, &q).unwrap();
        let c = compare(&hits, &reference, options(&q));
        assert_exact(&format!("capacity 4 {}", q.label()), &c);
        for (i, r) in reference.iter().enumerate() {
            let required = r.iter().filter(|x| x.required).count();
            assert!(hits.ray(i).len() <= 4);
            if required > 4 {
                assert!(
                    hits.overflowed(i),
                    "ray {i}: {required} crossings but not overflowed"
                );
            }
            if r.len() <= 4 {
                assert!(
                    !hits.overflowed(i),
                    "ray {i}: {} crossings but overflowed",
                    r.len()
                );
            }
        }
        assert!(hits.overflowed_rays() > 0);
    }
    assert_validation_silent(&ctx);
}

#[test]
fn ray_intervals_are_honoured() {
    let scene = Scene::load("builtin:grid").unwrap();
    // Layers at z = 0, 0.5, 1 and (second instance) 2, 2.5, 3; start at z = -1.
    let rays: Vec<Ray> = grid_stress_rays()
        .into_iter()
        .map(|mut r| {
            r.tmin = 1.25;
            r.tmax = 3.25;
            r
        })
        .collect();
    let rays = Rays::from_list(rays).unwrap();
    let q = Query::default();
    let c = gpu_vs_reference(&scene, &rays, &q);
    assert_exact("grid tmin/tmax", &c);
    let ctx = ctx();
    let hits = Tracer::new(&ctx, &scene).unwrap().trace(&rays, &q).unwrap();
    for h in &hits.hits {
        assert!(h.t >= 1.25 && h.t <= 3.25, "{h:?}");
    }
}

#[test]
fn barycentrics_reproduce_the_hit_point() {
    let scene = Scene::load("builtin:sheets").unwrap();
    let rays = Rays::camera(&scene.camera, 16, 16).unwrap();
    for layout in [HitLayout::Aos, HitLayout::Soa] {
        let q = Query {
            barycentrics: true,
            layout,
            ..Query::default()
        };
        let ctx = ctx();
        let hits = Tracer::new(&ctx, &scene).unwrap().trace(&rays, &q).unwrap();
        assert_exact("sheets bary", &gpu_vs_reference(&scene, &rays, &q));
        let mut checked = 0;
        for i in 0..hits.len() {
            let r = &rays.rays[i];
            for h in hits.ray(i) {
                let inst = &scene.instances[h.inst as usize];
                let g = &scene.meshes[inst.mesh].geometries[h.geom as usize];
                let v = g.triangles[h.prim as usize].map(|k| {
                    inst.transform
                        .transform_point3(glam::DVec3::from(g.positions[k as usize].map(f64::from)))
                });
                let [u, w] = h.bary.map(f64::from);
                assert!(u >= -1e-4 && w >= -1e-4 && u + w <= 1.0 + 1e-4, "{h:?}");
                let p = v[0] * (1.0 - u - w) + v[1] * u + v[2] * w;
                let o = glam::DVec3::from(r.origin.map(f64::from));
                let d = glam::DVec3::from(r.dir.map(f64::from));
                let q = o + d * h.t as f64;
                assert!((p - q).length() < 1e-4, "ray {i} {h:?}: {p} vs {q}");
                checked += 1;
            }
        }
        assert!(checked > 100);
    }
}

#[test]
fn empty_ray_list_gives_empty_hits() {
    let scene = Scene::load("builtin:grid").unwrap();
    let ctx = ctx();
    let hits = Tracer::new(&ctx, &scene)
        .unwrap()
        .trace(&Rays::from_list(vec![]).unwrap(), &Query::default())
        .unwrap();
    assert_eq!(hits.len(), 0);
    assert!(hits.hits.is_empty());
}

#[test]
fn hit_buffers_past_max_storage_buffer_range() {
    // Shaders reach hit slots through buffer device addresses, so a hit
    // buffer may exceed maxStorageBufferRange (128 MiB on lavapipe).
    let scene = Scene::load("builtin:truck").unwrap();
    let rays = Rays::camera(&scene.camera, 64, 64).unwrap();
    let ctx = ctx();
    let range = ctx.info().max_storage_buffer_range as u64;
    let record = Query::default().record_size();
    let capacity = (range / (rays.len() as u64 * record) + 1) as u32;
    if capacity > multihit::query::MAX_SLOTS_PER_RAY {
        eprintln!("maxStorageBufferRange {range} too large to exceed here; nothing to test");
        return;
    }
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let reference = Reference::new(&scene).trace(&rays);
    for layout in [HitLayout::Aos, HitLayout::Soa] {
        let q = Query {
            capacity,
            layout,
            ..Query::default()
        };
        assert!(rays.len() as u64 * capacity as u64 * q.record_size() > range);
        let hits = tracer.trace(&rays, &q).unwrap();
        assert_exact(
            &format!("capacity {capacity} {}", q.label()),
            &compare(&hits, &reference, options(&q)),
        );
    }
    assert_validation_silent(&ctx);
}

/// Eight coincident copies of one quad (geometries 0..7, identical t), above
/// two more layers: the N-th hit of N-closest ties with up to seven others.
fn tie_scene() -> Scene {
    use multihit::scene::{Geometry, Instance, Mesh};
    let quad = |z: f32| {
        Geometry::new(
            &[
                [-1.0, -1.0, z],
                [1.0, -1.0, z],
                [1.0, 1.0, z],
                [-1.0, 1.0, z],
            ],
            &[[0, 1, 2], [0, 2, 3]],
        )
        .unwrap()
    };
    let mut geometries: Vec<Geometry> = (0..8).map(|_| quad(0.5)).collect();
    geometries.insert(0, quad(0.0));
    geometries.push(quad(1.0));
    let mesh = Mesh {
        name: "ties".into(),
        geometries,
    };
    let inst = Instance {
        name: "ties".into(),
        mesh: 0,
        transform: glam::DAffine3::IDENTITY,
    };
    Scene::new("ties", vec![mesh], vec![inst]).unwrap()
}

#[test]
fn culling_honours_ties_at_the_nth_hit() {
    let scene = tie_scene();
    let rays: Vec<Ray> = (0..32 * 32)
        .map(|i| {
            let (x, y) = ((i % 32) as f32 / 16.0 - 0.97, (i / 32) as f32 / 16.0 - 0.97);
            Ray::new([x, y, -1.0], [0.01 * x, 0.02 * y, 1.0])
        })
        .collect();
    let rays = Rays::from_list(rays).unwrap();
    let ctx = ctx();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let reference = multihit::reference::Reference::new(&scene).trace(&rays);
    for backend in backends() {
        for n in 1..=10 {
            let keep = Query {
                backend,
                max_hits: MaxHits::N(n),
                ..Query::default()
            };
            let a = tracer.trace(&rays, &keep).unwrap();
            for method in [Method::Cull, Method::NextHit] {
                let q = Query {
                    method,
                    ..keep.clone()
                };
                if q.validate().is_err() {
                    continue; // WGSL: no next-hit kernel
                }
                let b = tracer.trace(&rays, &q).unwrap();
                assert_exact(
                    &format!("ties {}", q.label()),
                    &compare(&b, &reference, options(&q)),
                );
                // Same hits, bit for bit: equal-t hits come out by geometry id.
                assert_eq!(a.hits, b.hits, "{} vs {}", keep.label(), q.label());
                if (2..=9).contains(&n) {
                    assert!(b.ray(0)[n as usize - 1].geom == n - 1, "{:?}", b.ray(0));
                }
            }
        }
    }
    assert_validation_silent(&ctx);
}

#[test]
fn ray_query_backend_unavailable_is_a_clear_error() {
    let ctx = ctx();
    let scene = Scene::load("builtin:grid").unwrap();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    for backend in [Backend::RayQuery, Backend::Wgsl] {
        let q = Query {
            backend,
            ..Query::default()
        };
        let r = tracer.trace(&Rays::from_list(grid_stress_rays()).unwrap(), &q);
        if ctx.info().ray_query {
            assert!(r.is_ok());
        } else {
            let e = r.unwrap_err().to_string();
            assert!(e.contains("ray quer"), "{e}");
        }
    }
    // What the WGSL kernel does not do is refused up front, not traced wrong.
    for q in [
        Query {
            backend: Backend::Wgsl,
            method: Method::NextHit,
            ..Query::default()
        },
        Query {
            backend: Backend::Wgsl,
            barycentrics: true,
            ..Query::default()
        },
    ] {
        assert!(q.validate().is_err());
    }
}

/// Two planes crossing along the line x = 0 at z = 0.5: geometry 0 gently
/// tilted (its box starts at z = 0.375), geometry 1 steep (box from z = 0).
/// Front-to-back traversal meets geometry 1 first, so culling commits it and
/// the driver then drops geometry 0 at the same t: the tie probe must find it.
fn crossing_scene() -> Scene {
    use multihit::scene::{Geometry, Instance, Mesh};
    let plane = |slope: f32| {
        let z = |x: f32| 0.5 + slope * x;
        Geometry::new(
            &[
                [-1.0, -1.0, z(-1.0)],
                [1.0, -1.0, z(1.0)],
                [1.0, 1.0, z(1.0)],
                [-1.0, 1.0, z(-1.0)],
            ],
            &[[0, 1, 2], [0, 2, 3]],
        )
        .unwrap()
    };
    let mesh = Mesh {
        name: "crossing".into(),
        geometries: vec![plane(0.125), plane(-0.5)],
    };
    let inst = Instance {
        name: "crossing".into(),
        mesh: 0,
        transform: glam::DAffine3::IDENTITY,
    };
    Scene::new("crossing", vec![mesh], vec![inst]).unwrap()
}

#[test]
fn culling_finds_the_tie_the_driver_drops() {
    let scene = crossing_scene();
    let rays: Vec<Ray> = (1..16)
        .flat_map(|k| [k as f32 / 32.0, -(k as f32) / 32.0])
        .map(|y| Ray::new([0.0, y, -1.0], [0.0, 0.0, 1.0]))
        .collect();
    let rays = Rays::from_list(rays).unwrap();
    let ctx = ctx();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let reference = multihit::reference::Reference::new(&scene).trace(&rays);
    for backend in backends() {
        for (method, sort) in [
            (Method::Cull, SortMode::Progressive),
            (Method::Cull, SortMode::None),
            (Method::NextHit, SortMode::Progressive),
        ] {
            let q = Query {
                backend,
                sort,
                method,
                max_hits: MaxHits::N(1),
                ..Query::default()
            };
            if q.validate().is_err() {
                continue;
            }
            let hits = tracer.trace(&rays, &q).unwrap();
            assert_exact(
                &format!("crossing {}", q.label()),
                &compare(&hits, &reference, options(&q)),
            );
            for i in 0..hits.len() {
                assert_eq!(hits.ray(i).len(), 1);
                assert_eq!(
                    (hits.ray(i)[0].t, hits.ray(i)[0].geom),
                    (1.5, 0),
                    "ray {i} {}",
                    q.label()
                );
            }
        }
    }
    assert_validation_silent(&ctx);
}

#[test]
fn epsilon_retrace_fails_where_the_paper_says() {
    // Shells: nested spheres, hits far apart along a ray. A small epsilon
    // finds them all; an epsilon larger than the shell spacing skips some.
    let scene = Scene::load("builtin:shells").unwrap();
    let rays = Rays::camera(&scene.camera, 16, 16).unwrap();
    let small = Query {
        method: Method::EpsRetrace,
        retrace_eps: Some(1e-3),
        ..Query::default()
    };
    let c = gpu_vs_reference(&scene, &rays, &small);
    assert!(c.exact_percent() > 90.0, "{:.1}% exact", c.exact_percent());
    let large = Query {
        method: Method::EpsRetrace,
        retrace_eps: Some(0.1),
        ..Query::default()
    };
    let c = gpu_vs_reference(&scene, &rays, &large);
    assert!(c.missed > 0 && !c.exact(), "epsilon 0.1 skipped nothing");
    assert_eq!(c.extra, 0);
    // At shared edges a tiny epsilon re-finds the neighbour triangle of the
    // same surface: the duplicate the exact methods merge.
    let grid = Scene::load("builtin:grid").unwrap();
    let stress = Rays::from_list(grid_stress_rays()).unwrap();
    let tiny = Query {
        method: Method::EpsRetrace,
        retrace_eps: Some(1e-7),
        ..Query::default()
    };
    let c = gpu_vs_reference(&grid, &stress, &tiny);
    assert!(!c.exact(), "epsilon 1e-7 on shared edges was exact");
}
