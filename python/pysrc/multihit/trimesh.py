"""trimesh's ``ray.intersects_location``, on multihit: every hit of every
ray (or the first), sorted by ray and then by distance, with no duplicate
at shared edges and none missed."""

from __future__ import annotations

import weakref
from typing import Any, Tuple

import numpy as np

from . import Scene, Tracer

# One tracer per mesh object, made on first use.
_tracers: "weakref.WeakKeyDictionary[Any, Tracer]" = weakref.WeakKeyDictionary()


def intersects_location(
    mesh: Any,
    ray_origins: Any,
    ray_directions: Any,
    multiple_hits: bool = True,
    backend: str = "auto",
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(locations (n, 3), index_ray (n,), index_tri (n,))`` as trimesh's
    ``mesh.ray.intersects_location`` returns them, sorted by ray, then t."""
    o = np.asarray(ray_origins, dtype=np.float32).reshape(-1, 3)
    d = np.asarray(ray_directions, dtype=np.float32).reshape(-1, 3)
    if o.shape != d.shape:
        raise ValueError(f"ray_origins {o.shape} and ray_directions {d.shape} differ")
    rays = np.hstack([o, d])
    t = _tracers.get(mesh)
    if t is None:
        t = Tracer(Scene.from_trimesh(mesh), backend)
        _tracers[mesh] = t
    h = t.trace(rays, max_hits=None if multiple_hits else 1)
    return h.locations(rays).astype(np.float64), h.ray_ids.astype(np.int64), h.primitive_ids.astype(np.int64)
