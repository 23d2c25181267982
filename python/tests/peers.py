"""Helpers for comparing with other engines: their hits in multihit's ids
and order, and classifying the rays where they differ."""

from types import SimpleNamespace

import numpy as np


def csr(n_rays, ray_ids, t, inst, geom, prim):
    """Per-ray sorted CSR (by t, then ids) from unordered hit lists."""
    order = np.lexsort((prim, geom, inst, t, ray_ids))
    ray_ids, t, inst, geom, prim = (a[order] for a in (ray_ids, t, inst, geom, prim))
    splits = np.zeros(n_rays + 1, np.int64)
    np.add.at(splits, ray_ids.astype(np.int64) + 1, 1)
    return SimpleNamespace(
        ray_splits=np.cumsum(splits),
        t_hit=np.ascontiguousarray(t, np.float32),
        instance_ids=np.ascontiguousarray(inst, np.uint32),
        geometry_ids=np.ascontiguousarray(geom, np.uint32),
        primitive_ids=np.ascontiguousarray(prim, np.uint32),
    )


def subset(h, rays):
    """The hits of the rays at indices `rays`."""
    parts = [np.arange(h.ray_splits[r], h.ray_splits[r + 1]) for r in rays]
    ix = np.concatenate(parts) if parts else np.zeros(0, np.int64)
    counts = np.array([len(p) for p in parts], np.int64)
    return SimpleNamespace(
        ray_splits=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        t_hit=np.ascontiguousarray(h.t_hit[ix]),
        instance_ids=np.ascontiguousarray(h.instance_ids[ix]),
        geometry_ids=np.ascontiguousarray(h.geometry_ids[ix]),
        primitive_ids=np.ascontiguousarray(h.primitive_ids[ix]),
    )


def ids(h, r):
    s = slice(h.ray_splits[r], h.ray_splits[r + 1])
    return sorted(zip(h.instance_ids[s].tolist(), h.geometry_ids[s].tolist(), h.primitive_ids[s].tolist()))


def classify(tracer, rays, ours, theirs):
    """Rays where the two hit sets differ, by class: the peer's doubles
    (an extra hit: a crossing reported twice, both triangles at a shared
    edge) and misses (a crossing the reference requires), f32-uncertain
    (both agree with the reference: a crossing f32 may decide either way),
    and multihit errors (ours disagrees with the reference)."""
    rays = np.asarray(rays, np.float32).reshape(-1, 6)
    differ = [r for r in range(len(rays)) if ids(ours, r) != ids(theirs, r)]
    out = {"rays": len(rays), "same": len(rays) - len(differ), "peer_double": 0, "peer_miss": 0,
           "f32_uncertain": 0, "multihit_error": 0, "examples": []}
    if not differ:
        return out
    sub = np.ascontiguousarray(rays[differ])
    for k, r in enumerate(differ):
        one = sub[k : k + 1]
        a = tracer.verify(one, subset(ours, [r]))
        b = tracer.verify(one, subset(theirs, [r]))
        if a["exact_rays"] != 1:
            out["multihit_error"] += 1
            out["examples"].append((r, a["examples"]))
        elif b["exact_rays"] == 1:
            out["f32_uncertain"] += 1
        elif b["extra"] > 0:
            out["peer_double"] += 1
        else:
            out["peer_miss"] += 1
    return out
