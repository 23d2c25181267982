//! The builders' invariants: every triangle in a leaf inside every box
//! above it, spatial splits keeping every triangle, the walk.
use super::build::{down, up, LEAF};
use super::spatial::SPATIAL_BUDGET;
use super::*;

#[test]
fn every_triangle_is_in_one_leaf_inside_its_boxes() {
    for name in ["soup", "m35", "grid"] {
        let scene = crate::scene::builtin_scene(name).unwrap();
        let bvh = Bvh::new(&scene, Splits::Object);
        assert_eq!(bvh.tris.len(), scene.instance_triangle_count());
        let mut seen = vec![0u32; bvh.tris.len()];
        // Every vertex of a leaf's triangles lies inside every box above it.
        for (node, path) in leaves(&bvh, name) {
            for t in node.first..node.first + node.count {
                seen[t as usize] += 1;
                let tri = bvh.tris[t as usize];
                for v in [tri.v0, tri.v1, tri.v2] {
                    for &a in &path {
                        let b = bvh.nodes[a];
                        for ((lo, hi), c) in b.lo.iter().zip(&b.hi).zip(&v) {
                            assert!(lo <= c && c <= hi, "{name}: node {a}");
                        }
                    }
                }
            }
        }
        assert!(seen.iter().all(|&c| c == 1), "{name}");
        assert!(depth(&bvh) <= 62, "{name}: depth {}", depth(&bvh));
    }
}

#[test]
fn spatial_splits_cover_every_triangle_with_its_leaves_boxes() {
    for name in ["m35", "soup", "grid"] {
        let scene = crate::scene::builtin_scene(name).unwrap();
        let bvh = Bvh::new(&scene, Splits::Spatial);
        let n = scene.instance_triangle_count();
        assert_eq!(bvh.triangles, n);
        assert!(
            bvh.tris.len() as f64 <= 2.0 * n as f64 * (1.0 + SPATIAL_BUDGET),
            "{name}"
        );
        if name == "m35" {
            // CAD slivers: the case spatial splits are for.
            assert!(bvh.repeats(), "{name}: no spatial split");
        }
        // Every reference of each triangle, as the boxes on the path
        // from the root to its leaf.
        let mut paths: HashMap<[u32; 3], Vec<Vec<usize>>> = HashMap::new();
        for (node, path) in leaves(&bvh, name) {
            for t in &bvh.tris[node.first as usize..(node.first + node.count) as usize] {
                paths
                    .entry([t.inst, t.geom, t.prim])
                    .or_default()
                    .push(path.clone());
            }
        }
        assert_eq!(paths.len(), n, "{name}: triangles in no leaf");
        // Points all over each triangle (vertices, edges, inside): each
        // lies in every box above one of the triangle's leaves, so any
        // ray that hits the triangle reaches a leaf that tests it.
        let inside = |p: DVec3, slack: DVec3, path: &[usize]| {
            path.iter().all(|&i| {
                let b = bvh.nodes[i];
                (0..3)
                    .all(|a| b.lo[a] as f64 - slack[a] <= p[a] && p[a] <= b.hi[a] as f64 + slack[a])
            })
        };
        for t in &bvh.tris {
            let v = [t.v0, t.v1, t.v2].map(|v| DVec3::from(v.map(f64::from)));
            let ps = &paths[&[t.inst, t.geom, t.prim]];
            for i in 0..=4 {
                for j in 0..=4 - i {
                    let (a, b) = (i as f64 / 4.0, j as f64 / 4.0);
                    let p = v[0] + (v[1] - v[0]) * a + (v[2] - v[0]) * b;
                    // Interpolation in f64 may round outside an
                    // exact f32 bound: vertices exactly, others loosely.
                    let p = match (i, j) {
                        (0, 0) => v[0],
                        (4, 0) => v[1],
                        (0, 4) => v[2],
                        _ => p,
                    };
                    let slack = p.abs() * 1e-13;
                    let ok = ps.iter().any(|path| inside(p, slack, path));
                    assert!(ok, "{name}: a point of {t:?} outside its leaves");
                }
            }
        }
    }
}

#[test]
fn the_walk_tests_every_crossing_and_spatial_splits_lower_it() {
    // Independent of the walk: the CPU reference's crossings. An
    // all-hit traversal must test a triangle of each one it must find.
    for (name, instancing) in [
        ("m35", Instancing::Flatten),
        ("sheets", Instancing::TwoLevel),
    ] {
        let scene = crate::scene::builtin_scene(name).unwrap();
        let rays = crate::Rays::camera(&scene.camera, 48, 36).unwrap();
        let reference = crate::reference::Reference::new(&scene).trace(&rays);
        let mut work = Vec::new();
        for splits in [Splits::Object, Splits::Spatial] {
            let bvh = Bvh::build(&scene, instancing, splits);
            assert_eq!(bvh.instances.is_empty(), instancing == Instancing::Flatten);
            for (r, crossings) in rays.rays.iter().zip(&reference) {
                let mut tested = std::collections::HashSet::new();
                for (n, inst) in bvh.walk_ray(r) {
                    let node = bvh.nodes[n as usize];
                    if node.count == 0 || node.count == INSTANCE_LEAF {
                        continue;
                    }
                    for t in &bvh.tris[node.first as usize..(node.first + node.count) as usize] {
                        let i = if t.inst == CURRENT_INSTANCE {
                            bvh.instances[inst as usize].inst
                        } else {
                            t.inst
                        };
                        tested.insert((i, t.geom, t.prim));
                    }
                }
                for c in crossings.iter().filter(|c| c.required) {
                    assert!(
                        c.members
                            .iter()
                            .any(|&p| tested.contains(&(c.inst, c.geom, p))),
                        "{name} {splits:?}: crossing {c:?} never tested"
                    );
                }
            }
            let w = bvh.walk(&rays.rays, 48);
            assert_eq!(w.rays, 48 * 36);
            assert!(w.lane_group_steps >= w.steps_per_ray, "{name}: {w:?}");
            work.push(w);
        }
        if name == "m35" {
            // The slivers spatial splits are for: fewer steps and tests.
            let (o, s) = (work[0], work[1]);
            assert!(s.lane_group_steps < o.lane_group_steps, "{o:?} {s:?}");
            assert!(s.tests_per_ray < o.tests_per_ray, "{o:?} {s:?}");
        }
    }
}

/// Every leaf with the nodes from the root down to it; leaves hold at
/// most 2 x LEAF triangles.
fn leaves(bvh: &Bvh, name: &str) -> Vec<(BvhNode, Vec<usize>)> {
    let mut out = Vec::new();
    let mut stack = vec![(0usize, Vec::<usize>::new())];
    while let Some((i, mut path)) = stack.pop() {
        let node = bvh.nodes[i];
        path.push(i);
        if node.count == 0 {
            stack.push((node.first as usize, path.clone()));
            stack.push((node.first as usize + 1, path));
            continue;
        }
        assert!(
            node.count as usize <= 2 * LEAF,
            "{name}: leaf of {}",
            node.count
        );
        out.push((node, path));
    }
    out
}

fn depth(bvh: &Bvh) -> usize {
    let mut deepest = 0;
    let mut stack = vec![(0usize, 1usize)];
    while let Some((n, d)) = stack.pop() {
        deepest = deepest.max(d);
        let node = bvh.nodes[n];
        if node.count == 0 {
            stack.push((node.first as usize, d + 1));
            stack.push((node.first as usize + 1, d + 1));
        }
    }
    deepest
}

#[test]
fn deep_scenes_stay_within_the_traversal_stack() {
    // 10,000 parallel layers (stress-deep): SAH alone would peel them
    // off one by one.
    let case = crate::scene::stress_case("stress-deep").unwrap();
    for splits in [Splits::Object, Splits::Spatial] {
        let bvh = Bvh::new(&case.scene, splits);
        assert!(depth(&bvh) <= 62, "{splits:?}: depth {}", depth(&bvh));
    }
}

#[test]
fn two_levels_hold_each_instance_once_over_its_mesh_tree() {
    for name in ["sheets", "grid", "m35"] {
        let scene = crate::scene::builtin_scene(name).unwrap();
        let bvh = Bvh::two_level(&scene, Splits::Object);
        assert_eq!(bvh.instances.len(), scene.instances.len());
        assert_eq!(bvh.tris.len(), scene.unique_triangle_count(), "{name}");
        assert!(bvh.tris.iter().all(|t| t.inst == CURRENT_INSTANCE));
        // The top tree: instance leaves only, each instance once, and
        // its box holds the instance's world-space vertices.
        let mut seen = vec![0; scene.instances.len()];
        let mut stack = vec![0usize];
        while let Some(n) = stack.pop() {
            let node = bvh.nodes[n];
            if node.count == 0 {
                stack.extend([node.first as usize, node.first as usize + 1]);
                continue;
            }
            assert_eq!(node.count, INSTANCE_LEAF, "{name}: a triangle leaf on top");
            let rec = bvh.instances[node.first as usize];
            seen[rec.inst as usize] += 1;
            let inst = &scene.instances[rec.inst as usize];
            for g in &scene.meshes[inst.mesh].geometries {
                for p in &g.positions {
                    let w = inst
                        .transform
                        .transform_point3(DVec3::from(p.map(f64::from)));
                    for a in 0..3 {
                        let (lo, hi) = (node.lo[a] as f64, node.hi[a] as f64);
                        assert!(
                            lo <= w[a] + 1e-9 * w[a].abs() && w[a] <= hi + 1e-9 * w[a].abs(),
                            "{name}"
                        );
                    }
                }
            }
            // The mesh tree below holds triangles of that mesh only.
            let mut below = vec![rec.root as usize];
            while let Some(m) = below.pop() {
                let mn = bvh.nodes[m];
                if mn.count == 0 {
                    below.extend([mn.first as usize, mn.first as usize + 1]);
                } else {
                    let geoms = &scene.meshes[inst.mesh].geometries;
                    for t in &bvh.tris[mn.first as usize..(mn.first + mn.count) as usize] {
                        assert!((t.prim as usize) < geoms[t.geom as usize].triangles.len());
                    }
                }
            }
        }
        assert!(seen.iter().all(|&c| c == 1), "{name}: {seen:?}");
    }
}

#[test]
fn the_tree_does_not_depend_on_the_thread_count() {
    let scene = crate::scene::builtin_scene("soup").unwrap();
    let with = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        (
            pool.install(|| Bvh::new(&scene, Splits::Object)),
            pool.install(|| Bvh::new(&scene, Splits::Spatial)),
        )
    };
    let (one, four) = (with(1), with(4));
    for (a, b) in [(&one.0, &four.0), (&one.1, &four.1)] {
        assert!(a.tris.len() > 10_000);
        assert_same_records(a, b);
    }
}

/// The same device records, byte for byte: nodes, triangles, instances.
pub(super) fn assert_same_records(a: &Bvh, b: &Bvh) {
    let bytes = |x: &Bvh| {
        (
            bytemuck::cast_slice::<_, u8>(&x.nodes).to_vec(),
            bytemuck::cast_slice::<_, u8>(&x.tris).to_vec(),
            bytemuck::cast_slice::<_, u8>(&x.instances).to_vec(),
        )
    };
    assert!(bytes(a) == bytes(b), "the BVHs' records differ");
}

#[test]
fn rounding_goes_outwards() {
    for x in [0.1f64, -0.1, 1e-40, 3.0, -7.25, 1e30] {
        assert!((down(x) as f64) <= x && (up(x) as f64) >= x, "{x}");
    }
}

/// The wide groups hold every triangle reference of the BVH2 exactly once,
/// each inside the boxes above it, at most 8 children per group, and each
/// instance's root where its mesh tree is; no deeper than the BVH2.
#[test]
fn wide_groups_hold_every_reference_once_inside_their_boxes() {
    use crate::layout::BVH_WIDE_EMPTY;
    for (name, instancing) in [
        ("m35", Instancing::Flatten),
        ("soup", Instancing::Flatten),
        ("grid", Instancing::Flatten),
        ("tank_car", Instancing::TwoLevel),
    ] {
        let scene = crate::scene::builtin_scene(name).unwrap();
        let bvh = Bvh::build(&scene, instancing, Splits::Spatial);
        let wide = WideBvh::new(&bvh);
        let mut seen = vec![0u32; bvh.tris.len()];
        let mut mesh_roots: Vec<u32> = wide.instances.iter().map(|b| b.root).collect();
        mesh_roots.sort();
        mesh_roots.dedup();
        // (group, boxes above it, depth) from the world's group and each mesh root.
        let mut stack: Vec<(u32, Vec<BvhNode>, usize)> = vec![(0, Vec::new(), 1)];
        for &r in &mesh_roots {
            let rec = wide.nodes[r as usize];
            assert_eq!(rec.count, 0, "{name}: instance root {r}");
            stack.push((rec.first, vec![rec], 1));
        }
        let mut max_depth = 0;
        while let Some((g, path, d)) = stack.pop() {
            max_depth = max_depth.max(d);
            for slot in 0..WIDE {
                let c = wide.nodes[g as usize * WIDE + slot];
                if c.count == BVH_WIDE_EMPTY {
                    continue;
                }
                for p in &path {
                    for k in 0..3 {
                        assert!(
                            p.lo[k] <= c.lo[k] && c.hi[k] <= p.hi[k],
                            "{name}: group {g}"
                        );
                    }
                }
                match c.count {
                    0 => {
                        let mut below = path.clone();
                        below.push(c);
                        stack.push((c.first, below, d + 1));
                    }
                    INSTANCE_LEAF => {}
                    n => (c.first..c.first + n).for_each(|t| seen[t as usize] += 1),
                }
            }
        }
        assert!(seen.iter().all(|&c| c == 1), "{name}");
        assert!(
            max_depth <= depth(&bvh),
            "{name}: {max_depth} > {}",
            depth(&bvh)
        );
    }
}
