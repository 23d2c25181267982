"""list_intersections against Open3D's on the same triangles and rays:
the same hits per ray, apart from counted classes: Open3D reporting a
crossing twice (both triangles at a shared edge), Open3D missing a
crossing the reference requires (seen: the second of two faces of one part
a few ulps apart in t), and crossings f32 may decide either way."""

import numpy as np
import pytest

from conftest import tracer
from conftest import peer
from peers import classify, csr

o3d = peer("open3d")


def open3d_hits(scene, rays):
    """Open3D's list_intersections in multihit's ids, sorted per ray."""
    rc = o3d.t.geometry.RaycastingScene()
    table = []
    for inst, geom, v, t in scene.world_meshes():
        rc.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t))
        table.append((inst, geom))
    table = np.array(table, np.uint32).reshape(-1, 2)
    r = np.asarray(rays, np.float32).reshape(-1, 6)
    li = rc.list_intersections(o3d.core.Tensor(r))
    gid = li["geometry_ids"].numpy().astype(np.int64)
    return csr(
        len(r),
        li["ray_ids"].numpy(),
        li["t_hit"].numpy(),
        table[gid, 0],
        table[gid, 1],
        li["primitive_ids"].numpy(),
    )


@pytest.mark.parametrize("spec", ["builtin:shells", "builtin:m35", "builtin:havoc", "builtin:truck"])
def test_list_intersections_matches_open3d_but_where_explained(spec):
    t = tracer(spec)
    rays = t.scene.camera_rays(64, 64)
    ours = t.trace(rays)
    li = t.list_intersections(rays)
    assert np.array_equal(li["t_hit"], ours.t_hit)
    c = classify(t, rays, ours, open3d_hits(t.scene, rays))
    print(spec, {k: v for k, v in c.items() if k != "examples"})
    # Every difference is explained, and none is multihit's.
    assert c["multihit_error"] == 0, c["examples"]
    assert c["same"] + c["peer_double"] + c["peer_miss"] + c["f32_uncertain"] == c["rays"]


def test_open3d_doubles_at_shared_edges():
    """Rays aimed exactly at a grid's shared edges and vertices: Open3D
    reports several triangles of one crossing; multihit one."""
    t = tracer("builtin:grid")
    lo, hi = t.scene.bounds()
    # Straight down through grid vertices of the flat grids (their edges
    # lie on a regular lattice; vertices at multiples of the cell size).
    xs = np.linspace(lo[0], hi[0], 9)[1:-1]
    ys = np.linspace(lo[1], hi[1], 9)[1:-1]
    o = np.array([[x, y, hi[2] + 1] for x in xs for y in ys], np.float32)
    rays = np.hstack([o, np.tile([0, 0, -1], (len(o), 1))]).astype(np.float32)
    ours = t.trace(rays)
    c = classify(t, rays, ours, open3d_hits(t.scene, rays))
    print("grid", {k: v for k, v in c.items() if k != "examples"})
    assert c["multihit_error"] == 0, c["examples"]
