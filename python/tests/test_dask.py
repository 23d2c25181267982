"""multihit.dask on a two-worker LocalCluster: bit for bit the hits of a
single-process trace of the same rays."""

import time

import numpy as np
import pytest

import multihit

from conftest import peer

da = peer("dask.array")
distributed = peer("distributed")


def test_two_workers_give_the_hits_of_one_process():
    import multihit.dask as md

    scene = multihit.Scene.load("builtin:m35")
    rays = scene.camera_rays(128, 128)
    t0 = time.perf_counter()
    single = multihit.Tracer(scene).trace(rays, normals=True)
    one = time.perf_counter() - t0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster):
        arr = da.from_array(rays, chunks=(32, 128, 6))
        lazy = md.trace("builtin:m35", arr, compute=False, normals=True)
        t0 = time.perf_counter()
        hits = lazy.compute()
        two = time.perf_counter() - t0
    print(f"1 process {one:.2f} s (build included), 2 workers {two:.2f} s (builds included)")
    assert isinstance(hits, multihit.Hits)
    assert hits.counts.shape == (128, 128)
    for f in ["ray_splits", "t_hit", "instance_ids", "geometry_ids", "primitive_ids", "normals", "entering", "overflowed"]:
        a, b = getattr(hits, f), getattr(single, f)
        assert a.dtype == b.dtype and np.array_equal(a, b), f
    assert np.array_equal(hits.counts, single.counts)
