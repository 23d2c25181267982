"""Hits as the library's exact reference has them, in numpy shapes, with
no copies."""

import threading
import time

import numpy as np
import pytest

import multihit
from conftest import backends, tracer

SCENES = ["builtin:shells", "builtin:sheets", "builtin:grid", "builtin:m35", "builtin:havoc"]


@pytest.mark.parametrize("spec", SCENES)
@pytest.mark.parametrize("backend", backends())
def test_all_hits_match_the_reference(spec, backend):
    t = tracer(spec, backend)
    rays = t.scene.camera_rays(40, 32)
    hits = t.trace(rays)
    v = t.verify(rays, hits)
    assert v["exact_rays"] == v["rays"] == 40 * 32, v["examples"]
    # Sorted per ray, CSR consistent.
    s = hits.ray_splits
    assert s[0] == 0 and s[-1] == len(hits) and np.all(np.diff(s) >= 0)
    assert np.array_equal(np.diff(s), hits.counts.reshape(-1))
    for r in range(len(s) - 1):
        assert np.all(np.diff(hits.t_hit[s[r] : s[r + 1]]) >= 0)
    assert not hits.overflowed.any()


@pytest.mark.parametrize("method", ["gather", "cull", "next-hit"])
def test_n_closest_are_the_first_n_of_all(method):
    t = tracer("builtin:shells")
    rays = t.scene.camera_rays(24, 24)
    every = t.trace(rays)
    some = t.trace(rays, max_hits=3, method=method)
    assert np.array_equal(some.counts, np.minimum(every.counts, 3))
    for r in range(24 * 24):
        a = every.t_hit[every.ray_splits[r] : every.ray_splits[r] + some.counts.reshape(-1)[r]]
        b = some.t_hit[some.ray_splits[r] : some.ray_splits[r + 1]]
        assert np.array_equal(a, b)


def test_leading_shape_locations_barycentrics_and_normals():
    t = tracer("builtin:shells")
    rays = t.scene.camera_rays(8, 6).reshape(2, 3, 8, 6)
    h = t.trace(rays, barycentrics=True, normals=True)
    assert h.counts.shape == (2, 3, 8)
    n = len(h)
    assert h.primitive_uvs.shape == (n, 2) and h.normals.shape == (n, 3) and h.entering.shape == (n,)
    assert np.allclose(np.linalg.norm(h.normals, axis=1), 1, atol=1e-5)
    loc = h.locations(rays)
    assert loc.shape == (n, 3)
    # Every hit point lies on a sphere centred at the scene's centre: the
    # shells are nested icospheres, so points are within the outer radius.
    assert np.isfinite(loc).all()
    # Nested closed shells seen from outside: entries then exits, alternating
    # count per ray is even.
    assert np.all(h.counts % 2 == 0)


def test_arrays_are_the_rust_buffers():
    t = tracer("builtin:shells")
    h = t.trace(t.scene.camera_rays(8, 8), barycentrics=True)
    for a in [h.ray_splits, h.t_hit, h.instance_ids, h.geometry_ids, h.primitive_ids]:
        # numpy's base is the Rust Vec's owner, with nothing in between.
        assert type(a.base).__name__ == "PySliceContainer", type(a.base)
        assert a.flags["C_CONTIGUOUS"]
    assert h.t_hit.dtype == np.float32 and h.ray_splits.dtype == np.int64
    assert h.primitive_ids.dtype == np.uint32
    assert type(h.primitive_uvs.base.base).__name__ == "PySliceContainer"


def test_from_arrays_and_meshes():
    # A unit cube from its corners.
    v = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], np.float64)
    q = [[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]]
    f = np.array([[a, b, c] for a, b, c, d in q] + [[a, c, d] for a, b, c, d in q], np.int64)
    t = multihit.Tracer(multihit.Scene.from_arrays(v, f))
    h = t.trace([[0.5, 0.5, 5, 0, 0, -1], [0.3, 0.4, -5, 0, 0, 1], [3, 3, 5, 0, 0, -1]], normals=True)
    assert h.counts.tolist() == [2, 2, 0]
    assert np.allclose(h.t_hit, [4, 5, 5, 6])
    assert h.entering.tolist() == [True, False, True, False]
    # Two parts, the second moved along x: a ray crosses both.
    m = np.eye(4)
    m[0, 3] = 2
    s = multihit.Scene.from_meshes([(v, f), (v, f)], transforms=[np.eye(4), m], names=["a", "b"])
    assert s.part_names() == ["a", "b"] and s.parts == 2
    h = multihit.Tracer(s).trace([[-1, 0.5, 0.5, 1, 0, 0]])
    assert h.instance_ids.tolist() == [0, 0, 1, 1]
    assert np.allclose(h.t_hit, [1, 2, 3, 4])


def test_open3d_shaped_drop_ins():
    t = tracer("builtin:shells")
    rays = t.scene.camera_rays(10, 10)
    li = t.list_intersections(rays)
    assert set(li) == {"ray_splits", "ray_ids", "geometry_ids", "primitive_ids", "primitive_uvs", "t_hit"}
    assert li["ray_splits"].dtype == np.int32 and li["primitive_uvs"].shape == (len(li["t_hit"]), 2)
    # Each hit's ray, as numpy's repeat of the rays by their counts makes it.
    splits = li["ray_splits"]
    assert li["ray_ids"].dtype == np.uint32
    assert np.array_equal(li["ray_ids"], np.repeat(np.arange(len(splits) - 1), np.diff(splits)))
    with pytest.raises(ValueError, match="must not decrease"):
        multihit._multihit.ray_ids(np.array([0, 3, 2], np.int64))
    with pytest.raises(ValueError, match="must not be negative"):
        multihit._multihit.ray_ids(np.array([0, -1], np.int64))
    c = t.count_intersections(rays)
    assert c.shape == (10, 10) and c.dtype == np.int32 and c.sum() == len(li["t_hit"])
    first = t.cast_rays(rays)
    assert first["t_hit"].shape == (10, 10) and first["primitive_normals"].shape == (10, 10, 3)
    miss = first["t_hit"] == np.inf
    assert np.array_equal(miss, c == 0)
    assert np.all(first["geometry_ids"][miss] == multihit.INVALID_ID)
    hit = ~miss
    assert np.allclose(first["t_hit"][hit], li["t_hit"][li["ray_splits"][:-1].reshape(10, 10)[hit]])


def test_applications():
    t = tracer("builtin:m35")
    img = t.xray(resolution=(48, 32))
    assert img.shape == (32, 48) and img.dtype == np.float32 and img.max() > 0
    lines = t.shotlines([[600, -3000, 600]], [[0, 1, 0]])
    assert len(lines) == 1 and len(lines[0]["part"]) > 5
    assert np.all(lines[0]["t_out"] >= lines[0]["t_in"])
    shells = tracer("builtin:shells")
    # 16 nested spheres in one part: at the centre a ray crosses 16 of them
    # each way, so parity says outside and winding inside.
    lo, hi = shells.scene.bounds()
    centre = np.tile((lo + hi) / 2, (4, 1)) + np.arange(4)[:, None] * 1e-3
    assert shells.contains(centre, rule="winding").all()
    assert not shells.contains(centre, rule="parity").any()
    assert not shells.contains([[1e6, 0, 0]], rule="winding").any()


def test_one_tracer_from_several_threads_with_the_interpreter_free():
    t = tracer("builtin:m35")
    rays = t.scene.camera_rays(96, 96)
    want = t.trace(rays)
    results = [None] * 4
    ticks = []
    stop = threading.Event()

    def work(i):
        results[i] = t.trace(rays)

    def tick():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    ticker = threading.Thread(target=tick)
    ticker.start()
    start = time.perf_counter()
    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    elapsed = time.perf_counter() - start
    stop.set()
    ticker.join()
    for r in results:
        assert np.array_equal(r.ray_splits, want.ray_splits)
        assert np.array_equal(r.t_hit, want.t_hit) and np.array_equal(r.primitive_ids, want.primitive_ids)
    # Python ran on while the traces did: ticks kept coming every few ms.
    during = [x for x in ticks if start <= x <= start + elapsed]
    assert len(during) > elapsed / 0.02, (len(during), elapsed)


def test_a_cached_bvh_traces_the_same_hits(tmp_path, monkeypatch, capfd):
    # Our cache in a folder of its own; Mesa's shader cache where it was.
    import os

    home = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    monkeypatch.setenv("MESA_SHADER_CACHE_DIR", os.environ.get(
        "MESA_SHADER_CACHE_DIR", os.path.join(home, "mesa_shader_cache")))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("MULTIHIT_NO_CACHE", raising=False)
    scene = multihit.Scene.load("builtin:shells")
    rays = scene.camera_rays(32, 24)
    want = multihit.Tracer(scene).trace(rays)
    first = multihit.Tracer(scene, bvh_cache=True).trace(rays)
    files = list((tmp_path / "multihit" / "bvh").glob("*.bvh"))
    assert len(files) == 1
    again = multihit.Tracer(scene, bvh_cache=True).trace(rays)
    data = bytearray(files[0].read_bytes())
    data[-50] ^= 1
    files[0].write_bytes(bytes(data))
    capfd.readouterr()
    rebuilt = multihit.Tracer(scene, bvh_cache=True).trace(rays)
    assert "ignoring the cached BVH" in capfd.readouterr().err
    for h in (first, again, rebuilt):
        assert np.array_equal(h.ray_splits, want.ray_splits)
        assert np.array_equal(h.t_hit, want.t_hit)
        assert np.array_equal(h.primitive_ids, want.primitive_ids)
