"""multihit's list_intersections against Open3D's, from Python, on the same
triangles and rays: the BRL-CAD scenes, 512x512 camera rays (``make
bench-python``; ``--res`` and ``--scene`` to change them; ``--no-open3d``
times multihit alone).

Per scene, wall-clock ms per call, median of ``--repeat`` warm calls (with
the minor page faults per warm call; the JSON rows add CPU ms per call).
The warm calls of the two libraries alternate, one of each per round, so a
machine whose speed drifts over seconds (a shared one) slows both alike;
``ratio`` is the median of the rounds' own ratios:
multihit ``Tracer.list_intersections`` (hits sorted per ray) and Open3D
``RaycastingScene.list_intersections`` as it comes (unsorted) and followed by
the per-ray sort a user needs (numpy ``lexsort`` by ray, then t); and each
one's first call with the
build (multihit: ``Tracer(scene)``, device upload and BVH; Open3D:
``add_triangles``, whose BVH is built on the first query).
"""

import argparse
import json
import statistics
import sys
import time

try:
    import resource
except ImportError:  # pragma: no cover - not on Windows
    resource = None

import numpy as np

import multihit

o3d = None  # Open3D, imported in main unless --no-open3d


def open3d_scene(scene):
    rc = o3d.t.geometry.RaycastingScene()
    for _, _, v, t in scene.world_meshes():
        rc.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t))
    return rc


def open3d_sorted(rc, rays_t):
    li = rc.list_intersections(rays_t)
    ray_ids = li["ray_ids"].numpy()
    t = li["t_hit"].numpy()
    order = np.lexsort((t, ray_ids))
    return {k: v.numpy()[order] for k, v in li.items() if k != "ray_splits"} | {
        "ray_splits": li["ray_splits"].numpy()
    }


def fmt(v):
    return "-" if v is None else f"{v:.0f}"


def usage():
    if resource is None:
        return None
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_minflt, (u.ru_utime + u.ru_stime) * 1e3


def rounds(fs, repeat, drop=False):
    """Per function of ``fs``, what ``timed`` returns, the calls made in
    rounds of one call of each in turn; and each function's wall ms per
    round (for ratios within a round)."""
    last = [None] * len(fs)
    stats = [([], [], []) for _ in fs]
    for _ in range(repeat):
        for k, f in enumerate(fs):
            if drop:
                last[k] = None
            u0 = usage()
            t0 = time.perf_counter()
            last[k] = f()
            ms = (time.perf_counter() - t0) * 1e3
            u1 = usage()
            stats[k][0].append(ms)
            if u0 is not None:
                stats[k][1].append(u1[0] - u0[0])
                stats[k][2].append(u1[1] - u0[1])
    med = statistics.median
    out = [(med(w), last[k], med(fl) if fl else None, med(c) if c else None)
           for k, (w, fl, c) in enumerate(stats)]
    return out, [w for w, _, _ in stats]


def timed(f, repeat, drop=False):
    """Median wall ms of ``repeat`` calls, the last result, and the median
    minor page faults and CPU ms (all threads) per call. ``drop``: each
    result is freed before the next call (a loop that uses a result and
    lets it go), else when the next one has returned (``r = f()`` in a
    loop): the allocator sees different heaps."""
    return rounds([f], repeat, drop)[0][0]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", action="append", help="builtin:NAME or a .glb (repeatable)")
    ap.add_argument("--res", type=int, default=512, help="camera rays per side (default 512)")
    ap.add_argument("--repeat", type=int, default=5, help="warm calls timed (median)")
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--json", help="also write the rows here")
    ap.add_argument("--bvh-cache", action="store_true",
                    help="Tracer(bvh_cache=True): the first call loads a cached BVH where one is")
    ap.add_argument("--no-open3d", action="store_true",
                    help="time multihit alone (a process without Open3D, whose own "
                         "allocations change the allocator's state)")
    ap.add_argument("--drop-results", action="store_true",
                    help="free each warm call's result before the next call (default: when the "
                         "next has returned, as `r = f()` in a loop)")
    a = ap.parse_args()
    if not a.no_open3d:
        global o3d
        try:
            import open3d as o3d
        except ImportError:  # pragma: no cover - the benchmark needs its peer
            sys.exit("bench: Open3D is not installed (pip install open3d, or open3d-cpu), or pass --no-open3d")
    specs = a.scene or [f"builtin:{n}" for n in ["m35", "ktank", "truck", "tank_car", "havoc"]]
    rows = []
    print(f"{a.res}x{a.res} camera rays, wall-clock ms per call (median of {a.repeat} warm calls; "
          "faults: minor page faults per warm call)")
    print(f"{'scene':<10} {'hits':>8} {'multihit':>9} {'open3d':>8} {'ratio':>6} {'open3d+sort':>12} "
          f"{'ratio':>6} {'mh first':>9} {'o3d first':>10} {'mh faults':>9} {'o3d faults':>10}")
    for spec in specs:
        scene = multihit.Scene.load(spec)
        rays = scene.camera_rays(a.res, a.res)  # (height, width, 6), as Open3D's pinhole rays
        t0 = time.perf_counter()
        tracer = multihit.Tracer(scene, backend=a.backend, bvh_cache=a.bvh_cache)
        first = tracer.list_intersections(rays)
        mh_first = (time.perf_counter() - t0) * 1e3
        if a.no_open3d:
            mh_warm, li, mh_faults, mh_cpu = timed(lambda: tracer.list_intersections(rays),
                                                   a.repeat, a.drop_results)
            assert len(first["t_hit"]) == len(li["t_hit"])
            rows.append({
                "scene": spec,
                "rays": int(np.prod(rays.shape[:-1])),
                "hits": int(len(li["t_hit"])),
                "multihit_ms": mh_warm,
                "multihit_first_ms": mh_first,
                "multihit_faults": mh_faults,
                "multihit_cpu_ms": mh_cpu,
                "device": tracer.device,
                "backend": tracer.backend,
            })
            print(f"{spec.split(':')[-1]:<10} {len(li['t_hit']):>8} {mh_warm:>9.1f} {'-':>8} {'-':>6} "
                  f"{'-':>12} {'-':>6} {mh_first:>9.1f} {'-':>10} {fmt(mh_faults):>9} {'-':>10}")
            continue
        rays_t = o3d.core.Tensor(rays)
        t0 = time.perf_counter()
        rc = open3d_scene(scene)
        open3d_sorted(rc, rays_t)
        o3d_first = (time.perf_counter() - t0) * 1e3
        (mh, o3u, o3s), per_round = rounds(
            [lambda: tracer.list_intersections(rays), lambda: rc.list_intersections(rays_t),
             lambda: open3d_sorted(rc, rays_t)], a.repeat, a.drop_results)
        mh_warm, li, mh_faults, mh_cpu = mh
        o3d_unsorted, _, o3d_faults, o3d_cpu = o3u
        o3d_warm, oli, _, _ = o3s
        assert len(first["t_hit"]) == len(li["t_hit"])
        ratio = statistics.median(o / m for m, o in zip(per_round[0], per_round[1]))
        ratio_sort = statistics.median(o / m for m, o in zip(per_round[0], per_round[2]))
        row = {
            "scene": spec,
            "rays": int(np.prod(rays.shape[:-1])),
            "hits": int(len(li["t_hit"])),
            "open3d_hits": int(len(oli["t_hit"])),
            "multihit_ms": mh_warm,
            "open3d_ms": o3d_unsorted,
            "open3d_sort_ms": o3d_warm,
            # Medians of each round's Open3D / multihit (> 1: multihit is faster).
            "open3d_over_multihit": ratio,
            "open3d_sort_over_multihit": ratio_sort,
            "multihit_first_ms": mh_first,
            "open3d_first_ms": o3d_first,
            # Per warm call (median): minor page faults, CPU ms of all threads.
            "multihit_faults": mh_faults,
            "multihit_cpu_ms": mh_cpu,
            "open3d_faults": o3d_faults,
            "open3d_cpu_ms": o3d_cpu,
            "device": tracer.device,
            "backend": tracer.backend,
        }
        rows.append(row)
        print(f"{spec.split(':')[-1]:<10} {row['hits']:>8} {mh_warm:>9.1f} {o3d_unsorted:>8.1f} "
              f"{ratio:>5.2f}x {o3d_warm:>12.1f} {ratio_sort:>5.2f}x "
              f"{mh_first:>9.1f} {o3d_first:>10.1f} {fmt(mh_faults):>9} {fmt(o3d_faults):>10}")
    print(f"device: {rows[0]['device']}, backend {rows[0]['backend']}; ratio > 1: multihit is faster")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
