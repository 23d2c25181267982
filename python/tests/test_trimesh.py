"""multihit.trimesh.intersects_location against trimesh's own, on the
same mesh and rays."""

import numpy as np
import pytest

import multihit
import multihit.trimesh as mt
from conftest import peer
from peers import classify, csr

trimesh = peer("trimesh")


def rays_at(mesh, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = mesh.bounds
    c = (lo + hi) / 2
    r = np.linalg.norm(hi - lo)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    o = c - 2 * r * d + rng.uniform(-0.3, 0.3, size=(n, 3)) * r
    return o, d


@pytest.mark.parametrize("make", [lambda: trimesh.creation.icosphere(subdivisions=3),
                                  lambda: trimesh.creation.torus(1.0, 0.3),
                                  lambda: trimesh.creation.box(extents=(1, 2, 3))])
def test_intersects_location_matches_trimesh(make):
    mesh = make()
    o, d = rays_at(mesh, 400, 7)
    loc, ray, tri = mt.intersects_location(mesh, o, d)
    # Sorted by ray, then distance along it.
    t = np.einsum("ij,ij->i", loc - o[ray], d[ray])
    order = np.lexsort((t, ray))
    assert np.array_equal(order, np.arange(len(order)))
    their_loc, their_ray, their_tri = mesh.ray.intersects_location(o, d, multiple_hits=True)
    their_t = np.einsum("ij,ij->i", their_loc - o[their_ray], d[their_ray])
    tracer = mt._tracers[mesh]
    rays = np.hstack([o, d]).astype(np.float32)
    ours = csr(len(o), ray, t.astype(np.float32), np.zeros_like(ray), np.zeros_like(ray), tri)
    theirs = csr(len(o), their_ray, their_t.astype(np.float32), np.zeros_like(their_ray),
                 np.zeros_like(their_ray), their_tri)
    c = classify(tracer, rays, ours, theirs)
    print({k: v for k, v in c.items() if k != "examples"})
    assert c["multihit_error"] == 0, c["examples"]
    assert c["same"] + c["peer_double"] + c["peer_miss"] + c["f32_uncertain"] == c["rays"]
    # A closed mesh from outside: an even number of hits per ray.
    assert np.all(np.bincount(ray, minlength=len(o)) % 2 == 0)


def test_first_hit_only_and_from_trimesh_scene():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    o, d = rays_at(mesh, 50, 3)
    loc, ray, _ = mt.intersects_location(mesh, o, d, multiple_hits=False)
    assert len(np.unique(ray)) == len(ray)
    scene = trimesh.Scene()
    scene.add_geometry(mesh, node_name="ball")
    shifted = mesh.copy()
    scene.add_geometry(shifted, node_name="ball2", transform=trimesh.transformations.translation_matrix([5, 0, 0]))
    s = multihit.Scene.from_trimesh(scene)
    assert sorted(s.part_names()) == ["ball", "ball2"]
    h = multihit.Tracer(s).trace([[-5, 0, 0, 1, 0, 0]])
    assert h.counts.tolist() == [4]
