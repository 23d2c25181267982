//! What counts as one crossing (README, "Hit semantics"), on scenes built
//! so the answer is known in closed form: a knife-edge wedge whose entry
//! and exit faces share a vertex and lie closer in t than merge_eps (two
//! crossings, never merged), rays through a cube's edges and corners (one
//! crossing where the ray goes in there; a silhouette touch, 0 or 2 hits,
//! where it only grazes), and an open sheet folded over (a fold: both
//! hits, in the library's order). Every backend and method, against the
//! reference and the parity oracle.

mod common;

use common::*;
use multihit::reference::{compare, compare_ray, CompareOptions, ParityOracle, Reference};
use multihit::scene::{box_geometry, Geometry, Instance, Mesh};
use multihit::{
    Backend, BuildOptions, Hit, HitList, MaxHits, Method, Query, Ray, Rays, Scene, SortMode, Tracer,
};

fn scene(name: &str, g: Geometry) -> Scene {
    Scene::new(
        name,
        vec![Mesh {
            name: name.into(),
            geometries: vec![g],
        }],
        vec![Instance {
            name: name.into(),
            mesh: 0,
            transform: glam::DAffine3::IDENTITY,
        }],
    )
    .unwrap()
}

/// A closed knife-edge wedge: the edge x = 0 (z = 0), the back at x = 1,
/// z in [-h/2, h/2], y in [0, 1]. Its top and bottom faces share the knife
/// edge's vertices.
fn wedge(h: f32) -> Scene {
    let p = [
        [0.0, 0.0, 0.0],      // 0 knife edge
        [0.0, 1.0, 0.0],      // 1
        [1.0, 0.0, h / 2.0],  // 2 back top
        [1.0, 1.0, h / 2.0],  // 3
        [1.0, 0.0, -h / 2.0], // 4 back bottom
        [1.0, 1.0, -h / 2.0], // 5
    ];
    // Counter-clockwise from outside.
    let t = [
        [0, 2, 3],
        [0, 3, 1], // top (+z)
        [0, 5, 4],
        [0, 1, 5], // bottom (-z)
        [2, 4, 5],
        [2, 5, 3], // back (+x)
        [0, 4, 2], // y = 0 end
        [1, 3, 5], // y = 1 end
    ];
    scene("wedge", Geometry::new(&p, &t).unwrap())
}

/// Every configuration the crossing rule touches: each backend the device
/// has, gathering (progressive, unsorted + post-pass), culling and next-hit.
fn queries(ctx: &multihit::Context) -> Vec<Query> {
    let mut backends = backends(ctx, true);
    backends.push(Backend::Compute);
    let mut out = Vec::new();
    for backend in backends {
        for (method, sort, max_hits) in [
            (Method::Gather, SortMode::Progressive, MaxHits::All),
            (Method::Gather, SortMode::PostPass, MaxHits::All),
            (Method::Gather, SortMode::None, MaxHits::All),
            (Method::Cull, SortMode::Progressive, MaxHits::N(2)),
            (Method::NextHit, SortMode::Progressive, MaxHits::N(4)),
        ] {
            let q = Query {
                backend,
                method,
                sort,
                max_hits,
                ..Query::default()
            };
            if q.validate().is_ok() {
                out.push(q);
            }
        }
    }
    out
}

fn tracer(scene: &Scene) -> Tracer {
    let options = BuildOptions {
        own_bvh: true,
        ..Default::default()
    };
    Tracer::with_options(&ctx(), scene, options).expect("upload")
}

/// Traces every query and checks it against the reference (hit by hit)
/// and the parity oracle; `each(query, ray, hits)` checks the rest.
fn check(scene: &Scene, rays: &Rays, mut each: impl FnMut(&Query, usize, &[Hit])) {
    let ctx = ctx();
    let tracer = tracer(scene);
    let r = Reference::new(scene);
    let reference = r.trace(rays);
    let oracle = ParityOracle::new(scene, r.eps_pos, r.merge_eps);
    for q in queries(&ctx) {
        let hits = tracer.trace(rays, &q).expect("trace");
        let what = format!("{} {}", scene.name, q.label());
        assert_exact_list(&what, &hits, &reference, &q);
        let mut sorted = hits.clone();
        if q.sort == SortMode::None {
            sort_rays(&mut sorted);
        }
        if q.max_hits == MaxHits::All {
            let p = oracle.check(rays, &sorted, Some(&reference));
            assert_eq!(p.failures, 0, "{what}: {:?}", p.examples);
        }
        for i in 0..rays.len() {
            each(&q, i, sorted.ray(i));
        }
    }
    assert_validation_silent(&ctx);
}

fn sort_rays(h: &mut HitList) {
    let rays: Vec<Vec<Hit>> = (0..h.len())
        .map(|i| {
            let mut v = h.ray(i).to_vec();
            v.sort_by(|a, b| a.key().partial_cmp(&b.key()).unwrap());
            v
        })
        .collect();
    *h = HitList::from_rays(rays, h.capacity, h.max_hits);
}

/// Entering (d.n < 0) for each hit, from the scene's geometry.
fn entering(scene: &Scene, ray: &Ray, hits: &[Hit]) -> Vec<bool> {
    let d = glam::DVec3::from(ray.dir.map(f64::from));
    hits.iter()
        .map(|h| {
            scene
                .geometric_normal(h.inst, h.geom, h.prim)
                .unwrap()
                .dot(d)
                < 0.0
        })
        .collect()
}

/// A thin wall's two faces share a vertex and lie 1e-5 apart in t, under
/// merge_eps: an entry and an exit, two crossings, never one.
#[test]
fn a_thin_wall_is_entered_and_left() {
    let s = wedge(1e-3);
    let r = Reference::new(&s);
    let mut rays = Vec::new();
    for x in [0.01f32, 0.013, 0.017] {
        for y in [0.3f32, 0.5, 0.71] {
            rays.push(Ray::new([x, y, 1.0], [0.0, 0.0, -1.0]));
        }
    }
    // The case the issue found: the faces are closer than merge_eps.
    let dt = 0.01 * 1e-3;
    assert!(dt < r.merge_eps, "{dt} {}", r.merge_eps);
    for ray in &rays {
        let c = r.trace_ray(ray);
        assert_eq!(c.len(), 2, "{c:?}");
        assert!(c.iter().all(|c| c.required));
        assert_eq!((c[0].entering, c[1].entering), (true, false));
    }
    let rays = Rays::from_list(rays).unwrap();
    check(&s, &rays, |q, i, hits| {
        let n = if q.max_hits == MaxHits::N(2) || q.max_hits == MaxHits::All {
            2
        } else {
            hits.len()
        };
        assert_eq!(hits.len(), n, "{} ray {i}: {hits:?}", q.label());
        assert_eq!(
            entering(&s, &rays.rays[i], hits),
            vec![true, false],
            "{} ray {i}",
            q.label()
        );
    });
}

/// Rays through an edge and a corner of a cube, from outside. Going in
/// there, the faces at the feature all face the ray: one crossing, then
/// the exit. Grazing it (the ray sees one face's front and another's
/// back), it is a silhouette touch: both hits or none, never one.
#[test]
fn edges_and_corners_of_a_cube() {
    let s = scene("cube", box_geometry([0.0; 3], [1.0; 3]).unwrap());
    let r = Reference::new(&s);
    let enter = [
        // Through the edge x = 1, z = 1 at y = 0.5, going in.
        Ray::new([1.5, 0.5, 1.5], [-1.0, 0.0, -1.0]),
        // Through the corner (1, 1, 1), going in along the diagonal.
        Ray::new([2.0, 2.0, 2.0], [-1.0, -1.0, -1.0]),
    ];
    let touch = [
        // Through the same edge, tangent: in through the top, out through
        // the side at once.
        Ray::new([0.0, 0.5, 2.0], [1.0, 0.0, -1.0]),
        // Through the corner, tangent.
        Ray::new([0.0, 0.0, 2.0], [1.0, 1.0, -1.0]),
    ];
    for ray in &enter {
        let c = r.trace_ray(ray);
        assert_eq!(c.len(), 2, "{c:?}");
        assert!(c.iter().all(|c| c.required && c.touch.is_none()), "{c:?}");
        assert_eq!((c[0].entering, c[1].entering), (true, false));
    }
    for ray in &touch {
        let c = r.trace_ray(ray);
        assert_eq!(c.len(), 2, "{c:?}");
        assert!(c.iter().all(|c| !c.required), "{c:?}");
        assert!(c[0].touch.is_some() && c[0].touch == c[1].touch, "{c:?}");
        assert_ne!(c[0].entering, c[1].entering);
        // One of the pair alone is an error.
        let one = Hit {
            t: c[0].t as f32,
            prim: c[0].prim,
            geom: 0,
            inst: 0,
            bary: [0.0; 2],
        };
        let opts = CompareOptions {
            merge: true,
            sorted: true,
        };
        assert_eq!(compare_ray(&[one], &c, false, opts).missed, 1);
        assert!(compare_ray(&[], &c, false, opts).exact());
    }
    let all: Vec<Ray> = enter.iter().chain(&touch).copied().collect();
    let rays = Rays::from_list(all).unwrap();
    check(&s, &rays, |q, i, hits| {
        if q.max_hits != MaxHits::All {
            return;
        }
        let e = entering(&s, &rays.rays[i], hits);
        if i < enter.len() {
            assert_eq!(e, vec![true, false], "{} ray {i}: {hits:?}", q.label());
        } else {
            assert!(
                hits.is_empty() || hits.len() == 2,
                "{} ray {i}: {hits:?}",
                q.label()
            );
        }
    });
}

/// An open sheet folded over along a shared edge, the ray through the
/// fold: the ray meets one face's front and the other's back at one t. Both
/// hits or neither, in (t, primitive) order, never merged into one.
#[test]
fn a_fold_keeps_both_hits_in_order() {
    // Two triangles sharing the edge (0,0,0)-(0,1,0), both reaching to
    // x = 1 at z = +-0.1: a V lying on its side, open at x = 1.
    let p = [
        [0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [1.0, 0.5, 0.1],
        [1.0, 0.5, -0.1],
    ];
    let s = scene("fold", Geometry::new(&p, &[[0, 1, 2], [0, 3, 1]]).unwrap());
    // Along z through the fold edge at y = 0.5.
    let ray = Ray::new([0.0, 0.5, 1.0], [0.0, 0.0, -1.0]);
    let c = Reference::new(&s).trace_ray(&ray);
    assert_eq!(c.len(), 2, "{c:?}");
    assert!(c[0].touch.is_some() && c[0].touch == c[1].touch, "{c:?}");
    let rays = Rays::from_list(vec![ray]).unwrap();
    check(&s, &rays, |q, i, hits| {
        if q.max_hits != MaxHits::All {
            return;
        }
        assert!(
            hits.is_empty() || hits.len() == 2,
            "{} ray {i}: {hits:?}",
            q.label()
        );
        if hits.len() == 2 && q.sort != SortMode::None {
            assert!(hits[0].less(&hits[1]), "{}: {hits:?}", q.label());
        }
    });
}

/// The oracles catch what the old rule did: an entry merged into the
/// exit next to it.
#[test]
fn merging_an_entry_into_an_exit_is_caught() {
    let s = wedge(1e-3);
    let r = Reference::new(&s);
    let ray = Ray::new([0.01, 0.5, 1.0], [0.0, 0.0, -1.0]);
    let c = r.trace_ray(&ray);
    let hit = |x: &multihit::reference::Crossing| Hit {
        t: x.t as f32,
        prim: x.prim,
        geom: 0,
        inst: 0,
        bary: [0.0; 2],
    };
    let both = vec![hit(&c[0]), hit(&c[1])];
    // Keep the lower primitive only, as merging by distance did.
    let lower = if c[0].prim < c[1].prim { 0 } else { 1 };
    let merged = vec![hit(&c[lower])];
    let opts = CompareOptions {
        merge: true,
        sorted: true,
    };
    assert!(compare_ray(&both, &c, false, opts).exact());
    assert_eq!(compare_ray(&merged, &c, false, opts).missed, 1);
    let oracle = ParityOracle::new(&s, r.eps_pos, r.merge_eps);
    assert!(!oracle.check_ray(&ray, &both, true, Some(&c)).failed);
    let p = oracle.check_ray(&ray, &merged, true, Some(&c));
    assert!(p.checked && p.failed, "{p:?}");
    // The whole list, through `compare` and `check`.
    let rays = Rays::from_list(vec![ray]).unwrap();
    let list = HitList::from_rays(vec![merged], 128, Some(MaxHits::All));
    assert_eq!(compare(&list, std::slice::from_ref(&c), opts).missed, 1);
    assert_eq!(oracle.check(&rays, &list, Some(&[c])).failures, 1);
}

/// A mirrored instance winds its shell inward in world space: entries
/// are then the hits whose front the ray meets from inside, and parity
/// still holds.
#[test]
fn parity_follows_a_mirrored_instance() {
    let b = box_geometry([0.0; 3], [1.0; 3]).unwrap();
    let s = Scene::new(
        "mirrored",
        vec![Mesh {
            name: "box".into(),
            geometries: vec![b],
        }],
        vec![Instance {
            name: "mirror".into(),
            mesh: 0,
            transform: glam::DAffine3::from_scale(glam::DVec3::new(-1.0, 1.0, 1.0)),
        }],
    )
    .unwrap();
    let r = Reference::new(&s);
    let oracle = ParityOracle::new(&s, r.eps_pos, r.merge_eps);
    assert_eq!(oracle.summary().closed_shells, 1);
    let ray = Ray::new([-0.5, 0.5, 2.0], [0.0, 0.0, -1.0]);
    let c = r.trace_ray(&ray);
    let hits: Vec<Hit> = c
        .iter()
        .map(|x| Hit {
            t: x.t as f32,
            prim: x.prim,
            geom: 0,
            inst: 0,
            bary: [0.0; 2],
        })
        .collect();
    assert_eq!(hits.len(), 2);
    let p = oracle.check_ray(&ray, &hits, true, Some(&c));
    assert!(p.checked && !p.failed, "{p:?}");
    assert!(oracle.check_ray(&ray, &hits[..1], true, Some(&c)).failed);
}
