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
