"""Tracing a ray set too big for one machine (or one device) with Dask.

    import dask.array as da, multihit.dask
    rays = da.from_array(big_rays, chunks=(1_000_000, 6))
    hits = multihit.dask.trace("builtin:m35", rays)        # one multihit.Hits

Each chunk of rays (along the first axis) is traced by a worker, which
builds its ``Tracer`` once per scene and keeps it; the chunks' CSR hits are
joined into one ``Hits`` over the whole ray set, in the global ray order.
On a machine with several GPUs run one worker per device, each with its own
``MULTIHIT_DEVICE`` (e.g. ``MULTIHIT_DEVICE=1 dask worker ...``). Needs
``pip install ./python[dask]``.
"""

from __future__ import annotations

import threading
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from . import Hits, Scene, Tracer

_lock = threading.Lock()
_tracers: Dict[Tuple[str, str, Optional[str]], Tracer] = {}


def worker_tracer(scene_spec: str, backend: str = "auto", device: Optional[str] = None) -> Tracer:
    """This process's tracer for a scene, built on first use and kept."""
    key = (scene_spec, backend, device)
    with _lock:
        t = _tracers.get(key)
        if t is None:
            t = Tracer(Scene.load(scene_spec), backend=backend, device=device)
            _tracers[key] = t
        return t


_FIELDS = ("t_hit", "instance_ids", "geometry_ids", "primitive_ids", "primitive_uvs", "normals", "entering")


def _trace_chunk(chunk: np.ndarray, scene_spec: str, backend: str, device: Optional[str], query: Dict[str, Any]) -> Dict[str, np.ndarray]:
    h = worker_tracer(scene_spec, backend, device).trace(np.asarray(chunk).reshape(-1, 6), **query)
    out = {"ray_splits": h.ray_splits, "counts": h.counts.reshape(-1), "overflowed": h.overflowed}
    for f in _FIELDS:
        v = getattr(h, f)
        if v is not None:
            out[f] = v.reshape(-1)
    return out


def _join(parts: List[Dict[str, np.ndarray]], lead: Tuple[int, ...]) -> Hits:
    """One Hits from the chunks' CSR, offsets shifted into the global order."""
    splits = [np.zeros(1, np.int64)]
    base = 0
    for p in parts:
        splits.append(p["ray_splits"][1:] + base)
        base += int(p["ray_splits"][-1])
    d = {"ray_splits": np.concatenate(splits)}
    for f in ("counts", "overflowed") + _FIELDS:
        if f in parts[0]:
            d[f] = np.concatenate([p[f] for p in parts])
    return Hits(d, lead)


def trace(
    scene_spec: str,
    rays: Any,
    compute: bool = True,
    backend: str = "auto",
    device: Optional[str] = None,
    **query: Any,
):
    """Traces a ``dask.array`` of rays ``(..., 6)`` (chunked along the first
    axis) on the current Dask scheduler (a ``distributed.Client`` if one is
    active). ``query``: ``Tracer.trace``'s keywords. Returns one ``Hits``,
    or with ``compute=False`` a ``dask.delayed`` of it."""
    import dask
    import dask.array as da

    arr = da.asarray(rays)
    if arr.ndim < 1 or arr.shape[-1] != 6:
        raise ValueError(f"rays must have shape (..., 6), not {arr.shape}")
    lead = tuple(arr.shape[:-1])
    flat = arr.reshape(-1, 6).rechunk({1: 6})
    chunks = [
        dask.delayed(_trace_chunk)(c, scene_spec, backend, device, dict(query))
        for c in flat.to_delayed().ravel()
    ]
    joined = dask.delayed(_join)(chunks, lead)
    return joined.compute() if compute else joined
