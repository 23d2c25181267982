//! The comparison must catch what it exists to catch: plant a missing, an
//! extra, a misordered and a wrong hit in copies of a correct GPU result.

mod common;

use common::*;
use multihit::reference::{compare, Reference};
use multihit::{HitList, Query, Rays, Scene, Tracer};

fn rebuilt(h: &HitList, edit: impl Fn(usize, &mut Vec<multihit::Hit>)) -> HitList {
    let rays = (0..h.len())
        .map(|i| {
            let mut v = h.ray(i).to_vec();
            edit(i, &mut v);
            v
        })
        .collect();
    HitList::from_rays(rays, h.capacity, h.max_hits)
}

#[test]
fn planted_errors_are_caught() {
    let scene = Scene::load("builtin:shells").unwrap();
    let rays = Rays::camera(&scene.camera, 16, 16).unwrap();
    let ctx = ctx();
    let q = Query::default();
    let hits = Tracer::new(&ctx, &scene).unwrap().trace(&rays, &q).unwrap();
    let reference = Reference::new(&scene).trace(&rays);
    let opts = options(&q);
    let good = compare(&hits, &reference, opts);
    assert_exact("untouched", &good);
    // A ray through several shells: the centre pixel.
    let r = (0..hits.len()).max_by_key(|&i| hits.ray(i).len()).unwrap();
    assert!(hits.ray(r).len() >= 4);
    let at = |i: usize| i == r;

    let missing = rebuilt(&hits, |i, v| {
        if at(i) {
            v.remove(1);
        }
    });
    let c = compare(&missing, &reference, opts);
    assert_eq!(
        (c.missed, c.extra, c.order_errors, c.exact_rays),
        (1, 0, 0, good.rays - 1)
    );

    let extra = rebuilt(&hits, |i, v| {
        if at(i) {
            let h = v[2];
            v.insert(2, h);
        }
    });
    let c = compare(&extra, &reference, opts);
    assert_eq!((c.missed, c.extra), (0, 1));
    assert!(!c.exact());

    let swapped = rebuilt(&hits, |i, v| {
        if at(i) {
            v.swap(0, 3);
        }
    });
    let c = compare(&swapped, &reference, opts);
    assert_eq!((c.missed, c.extra), (0, 0));
    assert!(c.order_errors > 0 && !c.exact());

    let wrong_prim = rebuilt(&hits, |i, v| {
        if at(i) {
            v[1].prim ^= 0x40;
        }
    });
    let c = compare(&wrong_prim, &reference, opts);
    assert_eq!((c.missed, c.extra), (1, 1));

    let wrong_t = rebuilt(&hits, |i, v| {
        if at(i) {
            v[1].t += 1e-3;
        }
    });
    let c = compare(&wrong_t, &reference, opts);
    assert_eq!((c.missed, c.extra), (1, 1));

    // Unsorted results are compared as sets: the swap is then fine.
    let mut unsorted = opts;
    unsorted.sorted = false;
    assert!(compare(&swapped, &reference, unsorted).exact());
    assert_validation_silent(&ctx);
}

/// Two triangles of one geometry meeting at a vertex the ray passes through:
/// one crossing. Seen head-on, a second hit for it is an error; where the ray
/// grazes one member, f32 may put that member's t past merge_eps from the
/// other's, so both may be kept (`Crossing::merge_certain`).
#[test]
fn grazed_member_may_keep_apart_when_merging() {
    use multihit::reference::{compare_ray, CompareOptions};
    use multihit::scene::{Geometry, Instance, Mesh};
    let crossing = |b2: [f32; 3]| {
        let g = Geometry::new(
            &[
                [0.0; 3],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [-1.0, 0.0, 0.0],
                b2,
            ],
            &[[0, 1, 2], [0, 3, 4]],
        )
        .unwrap();
        let mesh = Mesh {
            name: "m".into(),
            geometries: vec![g],
        };
        let inst = Instance {
            name: "i".into(),
            mesh: 0,
            transform: glam::DAffine3::IDENTITY,
        };
        let scene = Scene::new("vertex", vec![mesh], vec![inst]).unwrap();
        let ray = multihit::Ray::new([0.0, 0.0, 5.0], [0.0, 0.0, -1.0]);
        Reference::new(&scene).trace_ray(&ray)
    };
    let hit = |prim| multihit::Hit {
        t: 5.0,
        prim,
        geom: 0,
        inst: 0,
        bary: [0.0; 2],
    };
    let both = [hit(0), hit(1)];
    let opts = CompareOptions {
        merge: true,
        sorted: true,
    };

    // Second member in the plane z = 0 too: seen head-on.
    let flat = crossing([0.0, -1.0, 0.0]);
    assert_eq!(flat.len(), 1, "{flat:?}");
    assert_eq!(flat[0].members, vec![0, 1]);
    assert!(flat[0].merge_certain);
    assert_eq!(compare_ray(&both, &flat, false, opts).extra, 1);
    assert!(compare_ray(&both[..1], &flat, false, opts).exact());

    // Second member nearly along the ray (|cos| = 1e-3).
    let grazed = crossing([0.0, -1.0, 1000.0]);
    assert_eq!(grazed.len(), 1, "{grazed:?}");
    assert!(!grazed[0].merge_certain);
    assert!(compare_ray(&both, &grazed, false, opts).exact());
    assert!(compare_ray(&both[..1], &grazed, false, opts).exact());
    // Still one hit per member.
    assert_eq!(
        compare_ray(&[hit(0), hit(0)], &grazed, false, opts).extra,
        1
    );
}
