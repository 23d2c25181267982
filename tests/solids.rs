//! Entry/exit pairing, X-ray images, shotlines and inside/outside tests on
//! scenes whose answers are known by construction.

mod common;

use common::{assert_validation_silent, ctx, segments};
use glam::{DAffine3, DVec3};
use multihit::scene::{box_geometry, torus_geometry, Geometry, Instance, Mesh};
use multihit::solid::inside::{classify, InsideRule};
use multihit::solid::xray::{beam, xray, View};
use multihit::solid::{Pairer, Pairing};
use multihit::{Ray, Scene, Tracer};

fn scene_of(parts: Vec<Geometry>) -> Scene {
    let meshes: Vec<Mesh> = parts
        .into_iter()
        .enumerate()
        .map(|(k, g)| Mesh {
            name: format!("mesh{k}"),
            geometries: vec![g],
        })
        .collect();
    let instances = (0..meshes.len())
        .map(|k| Instance {
            name: format!("part{k}"),
            mesh: k,
            transform: DAffine3::IDENTITY,
        })
        .collect();
    Scene::new("parts", meshes, instances).unwrap()
}

fn along_x(y: f32, z: f32) -> Ray {
    Ray::new([-1.0, y, z], [1.0, 0.0, 0.0])
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-5
}

#[test]
fn a_unit_cube_along_an_axis_is_one_segment_of_length_one() {
    let scene = scene_of(vec![box_geometry([0.0; 3], [1.0; 3]).unwrap()]);
    let s = &segments(&scene, &[along_x(0.3, 0.4)], Pairing::Normals)[0];
    assert_eq!(s.segments.len(), 1, "{s:?}");
    let g = s.segments[0];
    assert!(
        close(g.t_in, 1.0) && close(g.t_out, 2.0) && close(g.length, 1.0),
        "{g:?}"
    );
    assert!(g.obliquity_in_deg.abs() < 1e-6 && g.obliquity_out_deg.abs() < 1e-6);
    assert_eq!(s.warnings(), 0);
    assert!(close(s.material_length, 1.0));
    // A ray through a face diagonal (an edge of two triangles) too.
    let s = &segments(&scene, &[along_x(0.5, 0.5)], Pairing::Normals)[0];
    assert_eq!(s.segments.len(), 1, "{s:?}");
    assert!(close(s.segments[0].length, 1.0));
}

#[test]
fn nested_cubes_give_both_parts_and_count_the_overlap_once() {
    let scene = scene_of(vec![
        box_geometry([0.0; 3], [3.0; 3]).unwrap(),
        box_geometry([1.0; 3], [2.0; 3]).unwrap(),
    ]);
    let s = &segments(&scene, &[along_x(1.5, 1.4)], Pairing::Normals)[0];
    assert_eq!(s.segments.len(), 2, "{s:?}");
    let (outer, inner) = (s.segments[0], s.segments[1]);
    assert_eq!((outer.part, inner.part), (0, 1));
    assert!(
        close(outer.t_in, 1.0) && close(outer.t_out, 4.0),
        "{outer:?}"
    );
    assert!(
        close(inner.t_in, 2.0) && close(inner.t_out, 3.0),
        "{inner:?}"
    );
    assert_eq!(s.overlaps, 1);
    assert!(close(s.material_length, 3.0));
    assert_eq!(s.warnings(), 0);
}

#[test]
fn touching_cubes_give_adjacent_segments_without_gap_or_overlap() {
    let scene = scene_of(vec![
        box_geometry([0.0; 3], [1.0; 3]).unwrap(),
        box_geometry([1.0, 0.0, 0.0], [2.0, 1.0, 1.0]).unwrap(),
    ]);
    let s = &segments(&scene, &[along_x(0.3, 0.4)], Pairing::Normals)[0];
    assert_eq!(s.segments.len(), 2, "{s:?}");
    let (a, b) = (s.segments[0], s.segments[1]);
    assert_eq!((a.part, b.part), (0, 1));
    assert_eq!(a.t_out, b.t_in, "the shared face is one t for both");
    assert!(close(a.length, 1.0) && close(b.length, 1.0));
    assert_eq!(s.overlaps, 0);
    assert_eq!(s.warnings(), 0);
    assert!(close(s.material_length, 2.0));
}

/// A ray grazing a cube's edge (a silhouette touch) gets the entry and the
/// exit at one t, whichever the library's order puts first: a segment of
/// length 0, nothing unmatched, and no overlap with the part it runs
/// through.
#[test]
fn a_touch_is_a_segment_of_length_zero() {
    let scene = scene_of(vec![
        box_geometry([0.0; 3], [1.0; 3]).unwrap(),
        // A slab the ray runs through, around the touch.
        box_geometry([0.5, -1.0, -1.0], [1.5, 2.0, 0.9]).unwrap(),
    ]);
    // In the plane y = 0.5, through the edge x = 1, z = 1, tangent to it.
    let ray = Ray::new([0.0, 0.5, 2.0], [1.0, 0.0, -1.0]);
    // The device may report the touch as both hits or neither.
    let s = &segments(&scene, &[ray], Pairing::Normals)[0];
    assert_eq!(s.warnings(), 0, "{s:?}");
    let touch: Vec<_> = s.segments.iter().filter(|g| g.part == 0).collect();
    assert!(touch.len() <= 1, "{s:?}");
    assert!(
        touch
            .iter()
            .all(|g| close(g.t_in, 1.0) && g.length.abs() < 1e-5),
        "{s:?}"
    );
    assert_eq!(s.overlaps, 0, "{s:?}");
    // Both hits, in either order at their common t: the same pairing.
    let crossings = multihit::reference::Reference::new(&scene).trace_ray(&ray);
    let hits: Vec<multihit::Hit> = crossings
        .iter()
        .map(|c| multihit::Hit {
            t: c.t as f32,
            prim: c.prim,
            geom: c.geom,
            inst: c.inst,
            bary: [0.0; 2],
        })
        .collect();
    let pairer = Pairer::new(&scene, Pairing::Normals);
    for order in [false, true] {
        let mut h = hits.clone();
        h.sort_by(|a, b| {
            let ids = (a.inst, a.prim).cmp(&(b.inst, b.prim));
            a.t.total_cmp(&b.t)
                .then(if order { ids.reverse() } else { ids })
        });
        let p = pairer.pair(&ray, &h);
        assert_eq!(p.warnings(), 0, "{h:?}: {p:?}");
        let touch: Vec<_> = p.segments.iter().filter(|g| g.part == 0).collect();
        assert_eq!(touch.len(), 1, "{h:?}: {p:?}");
        assert!(touch[0].length.abs() < 1e-5 && p.overlaps == 0, "{p:?}");
    }
    // An exit whose f32 t falls a hair before the entry's at a touch: the
    // segment still has length 0, never a negative one.
    let mut skewed = hits.clone();
    let exit = skewed
        .iter()
        .position(|h| {
            let n = scene.geometric_normal(h.inst, h.geom, h.prim).unwrap();
            n.dot(glam::DVec3::from(ray.dir.map(f64::from))) > 0.0
        })
        .unwrap();
    skewed[exit].t -= 1e-6;
    skewed.sort_by(|a, b| a.t.total_cmp(&b.t));
    let p = pairer.pair(&ray, &skewed);
    assert_eq!(p.warnings(), 0, "{p:?}");
    assert!(
        p.segments
            .iter()
            .all(|g| g.length >= 0.0 && g.t_out >= g.t_in),
        "{p:?}"
    );
}

#[test]
fn rays_starting_inside_and_open_parts_are_reported_not_guessed() {
    let quad = Geometry::new(
        &[
            [5.0, 0.0, 0.0],
            [5.0, 1.0, 0.0],
            [5.0, 0.0, 1.0],
            [5.0, 1.0, 1.0],
        ],
        &[[0, 2, 1], [1, 2, 3]],
    )
    .unwrap();
    // An open quad at x = 5 facing -x.
    let scene = scene_of(vec![box_geometry([0.0; 3], [1.0; 3]).unwrap(), quad]);
    let from_inside = Ray::new([0.5, 0.3, 0.4], [1.0, 0.0, 0.0]);
    let s = &segments(&scene, &[from_inside], Pairing::Normals)[0];
    // The cube from the origin; the open quad one unmatched crossing.
    assert_eq!(s.segments.len(), 1, "{s:?}");
    let g = s.segments[0];
    assert!(g.from_origin && g.part == 0 && close(g.t_in, 0.0) && close(g.t_out, 0.5));
    assert_eq!(s.started_inside, 1);
    assert_eq!((s.unmatched_entries, s.unmatched_exits), (1, 0));
    // From outside the scene's bounds a first exit cannot be a start inside.
    let back = Ray::new([10.0, 0.3, 0.4], [-1.0, 0.0, 0.0]);
    let s = &segments(&scene, &[back], Pairing::Normals)[0];
    assert_eq!(s.segments.len(), 1, "{s:?}");
    assert_eq!(s.started_inside, 0);
    assert_eq!((s.unmatched_entries, s.unmatched_exits), (0, 1));
}

#[test]
fn xray_of_sheets_has_the_analytic_path_length_at_its_centre() {
    let ctx = ctx();
    let scene = Scene::load("builtin:sheets").unwrap();
    for tracer in [Tracer::new(&ctx, &scene).unwrap(), compute_only(&scene)] {
        xray_of_sheets(&tracer, &scene);
    }
    assert_validation_silent(&ctx);
}

/// A tracer with only the own BVH: the applications trace with the
/// compute backend (`Tracer::default_backend`).
fn compute_only(scene: &Scene) -> Tracer {
    let options = multihit::BuildOptions {
        compute_only: true,
        ..Default::default()
    };
    let t = Tracer::with_options(&ctx(), scene, options).unwrap();
    assert_eq!(t.default_backend(), multihit::Backend::Compute);
    t
}

fn xray_of_sheets(tracer: &Tracer, scene: &Scene) {
    // Looking down -z, the centre ray runs along the z axis, where every
    // sheet (z = z_k + 0.03 sin 3x cos 2y, turned about z) sits at z_k =
    // -0.75 + 0.1 k: parity pairs them into 8 gaps of 0.1.
    let rays = beam(scene, View::Along(-DVec3::Z), (65, 65)).unwrap();
    let centre = 32 * 65 + 32;
    let o = rays.rays[centre].origin;
    assert!(o[0].abs() < 1e-6 && o[1].abs() < 1e-6, "{o:?}");
    let x = xray(tracer, scene, rays.clone(), Pairing::Parity, None).unwrap();
    assert!(
        (x.path_length[centre] - 0.8).abs() < 1e-5,
        "{}",
        x.path_length[centre]
    );
    let s = x.pixel(scene, 32, 32).unwrap();
    assert_eq!(s.segments.len(), 8);
    // The sheets are open and all face +z: by normals, 16 unmatched entries.
    let x = xray(tracer, scene, rays, Pairing::Normals, None).unwrap();
    assert_eq!(x.path_length[centre], 0.0);
    assert_eq!(x.pixel(scene, 32, 32).unwrap().unmatched_entries, 16);
}

#[test]
fn points_inside_and_outside_a_torus_classify_correctly() {
    let ctx = ctx();
    let scene = scene_of(vec![torus_geometry(1.0, 0.4, 64, 32).unwrap()]);
    for tracer in [Tracer::new(&ctx, &scene).unwrap(), compute_only(&scene)] {
        torus_points(&tracer, &scene);
    }
    assert_validation_silent(&ctx);
}

fn torus_points(tracer: &Tracer, scene: &Scene) {
    let at = |a: f64, r: f64, z: f64| DVec3::new(r * a.cos(), r * a.sin(), z);
    let cases = [
        (at(0.0, 1.0, 0.0), true),  // on the tube's centre circle
        (at(2.0, 1.2, 0.1), true),  // in the tube
        (at(4.0, 0.7, -0.2), true), // in the tube, near its inner side
        (at(0.3, 1.35, 0.0), true), // near the outer surface
        (DVec3::ZERO, false),       // in the hole
        (at(1.0, 1.45, 0.0), false),
        (DVec3::new(0.0, 0.0, 0.5), false),
        (DVec3::new(2.0, 2.0, 2.0), false),
        (at(5.0, 1.0, 0.45), false), // above the tube
    ];
    let points: Vec<DVec3> = cases.iter().map(|c| c.0).collect();
    for rule in [InsideRule::Parity, InsideRule::Winding] {
        let classes = classify(tracer, scene, &points, 7, rule).unwrap();
        for ((p, expected), c) in cases.iter().zip(&classes) {
            assert_eq!(!c.inside.is_empty(), *expected, "{rule:?} {p}: {c:?}");
            assert!(!c.disagree, "{rule:?} {p}: {c:?}");
        }
    }
    assert!(
        classify(tracer, scene, &points, 4, InsideRule::Parity).is_err(),
        "an even vote can tie"
    );
}
