"""multihit: the N closest ray/triangle intersections of every ray, in ray
order, on Vulkan (lavapipe or any GPU with ray tracing).

numpy rays in, sorted CSR hits out::

    import numpy as np, multihit
    scene = multihit.Scene.load("builtin:shells")
    tracer = multihit.Tracer(scene)
    rays = scene.camera_rays(64, 64)             # (64, 64, 6) float32
    hits = tracer.trace(rays)                    # every hit of every ray
    hits.counts.shape                            # (64, 64)
    hits.t_hit[hits.ray_splits[0]:hits.ray_splits[1]]   # ray 0's t, ascending

Rays are ``(..., 6)`` arrays of origin and direction, as Open3D takes them;
hits are CSR: ray ``r`` owns ``ray_splits[r]:ray_splits[r + 1]`` of every
per-hit array, in ray order. At a shared edge or vertex one surface is
reported once; an entry and an exit never merge (docs/crossings.md).

Drop-ins: ``Tracer.list_intersections``, ``count_intersections`` and
``cast_rays`` return Open3D's dicts; ``multihit.trimesh.intersects_location``
trimesh's tuple. ``multihit.dask`` spreads a ray set over a cluster.
"""

from __future__ import annotations

import math
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple, Union

import numpy as np

from . import _multihit

__all__ = ["Scene", "Tracer", "Hits", "INVALID_ID"]

#: Open3D's id of "no geometry" in ``cast_rays``.
INVALID_ID = 0xFFFFFFFF


def _real(a: Any, what: str, dtype) -> np.ndarray:
    """``a`` as a C-contiguous array of ``dtype``, or ValueError."""
    arr = np.asarray(a)
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise ValueError(f"{what} must be a real-valued numeric array, not dtype {arr.dtype}")
    # C-contiguous and aligned (arrays that came through pickling, as Dask
    # sends chunks, may be neither).
    return np.require(arr, dtype=dtype, requirements=["C", "A"])


def _rays(rays: Any) -> Tuple[np.ndarray, Tuple[int, ...]]:
    """(R, 6) float32 rays and the leading shape they came in."""
    arr = _real(rays, "rays", np.float32)
    if arr.ndim < 1 or arr.shape[-1] != 6:
        raise ValueError(f"rays must have shape (..., 6) (origin, direction), not {arr.shape}")
    lead = arr.shape[:-1]
    if arr.size == 0:
        raise ValueError("invalid rays: no rays (an empty array)")
    return arr.reshape(-1, 6), lead


class Scene:
    """Triangle meshes placed by instances (parts)."""

    def __init__(self, inner: "_multihit.Scene"):
        self._inner = inner

    @staticmethod
    def load(path_or_builtin: str) -> "Scene":
        """A ``.glb``/``.gltf`` file, or ``builtin:NAME`` (shells, sheets, soup,
        grid, m35, ktank, truck, tank_car, havoc, stress-*). Raises
        FileNotFoundError for a missing file and ValueError for a malformed
        one."""
        return Scene(_multihit.Scene.load(str(path_or_builtin)))

    @staticmethod
    def from_arrays(vertices: Any, triangles: Any) -> "Scene":
        """One mesh: vertices ``(V, 3)`` float32/float64, triangles ``(T, 3)``
        integer indices."""
        return Scene.from_meshes([(vertices, triangles)])

    @staticmethod
    def from_meshes(
        meshes: Sequence[Tuple[Any, Any]],
        transforms: Optional[Sequence[Any]] = None,
        names: Optional[Sequence[str]] = None,
    ) -> "Scene":
        """Several parts: ``[(vertices, triangles), ...]``, each placed by a
        ``4x4`` transform (default: identity) and named (default ``part{i}``)."""
        ms = []
        for i, (v, t) in enumerate(meshes):
            v = _real(v, f"vertices of mesh {i}", np.float32)
            tri = np.asarray(t)
            if not np.issubdtype(tri.dtype, np.integer):
                raise ValueError(f"triangles of mesh {i} must be integer indices, not {tri.dtype}")
            if v.ndim != 2 or v.shape[1] != 3:
                raise ValueError(f"vertices of mesh {i} must have shape (V, 3), not {v.shape}")
            if tri.ndim != 2 or tri.shape[1] != 3:
                raise ValueError(f"triangles of mesh {i} must have shape (T, 3), not {tri.shape}")
            if tri.size and (tri.min() < 0 or tri.max() >= len(v)):
                raise ValueError(
                    f"triangles of mesh {i} index vertices 0..{len(v) - 1}: found {tri.min()}..{tri.max()}"
                )
            ms.append((v, np.ascontiguousarray(tri, dtype=np.uint32)))
        n = len(ms)
        ts = [np.eye(4) for _ in range(n)] if transforms is None else list(transforms)
        if len(ts) != n:
            raise ValueError(f"{len(ts)} transforms for {n} meshes")
        ts = [_real(t, "transform", np.float64) for t in ts]
        for t in ts:
            if t.shape != (4, 4):
                raise ValueError(f"transforms must be 4x4, not {t.shape}")
        ns = [f"part{i}" for i in range(n)] if names is None else [str(x) for x in names]
        return Scene(_multihit.Scene.from_meshes(ms, ts, ns))

    @staticmethod
    def from_trimesh(obj: Any) -> "Scene":
        """A ``trimesh.Trimesh`` (one part) or ``trimesh.Scene`` (a part per
        node with geometry, named by the node)."""
        import trimesh  # only needed here

        if isinstance(obj, trimesh.Trimesh):
            return Scene.from_meshes([(obj.vertices, obj.faces)], names=["mesh"])
        if isinstance(obj, trimesh.Scene):
            meshes, transforms, names = [], [], []
            for node in obj.graph.nodes_geometry:
                transform, geom_name = obj.graph[node]
                g = obj.geometry[geom_name]
                if not isinstance(g, trimesh.Trimesh) or len(g.faces) == 0:
                    continue
                meshes.append((g.vertices, g.faces))
                transforms.append(transform)
                names.append(str(node))
            return Scene.from_meshes(meshes, transforms, names)
        raise ValueError(f"from_trimesh takes a trimesh.Trimesh or trimesh.Scene, not {type(obj)}")

    @property
    def parts(self) -> int:
        """Scene instances (parts)."""
        return self._inner.parts

    @property
    def triangles(self) -> int:
        """Triangles as traced."""
        return self._inner.triangles

    def bounds(self) -> Tuple[np.ndarray, np.ndarray]:
        """The world-space bounding box ``(lo, hi)``, float64 ``(3,)`` each."""
        lo, hi = self._inner.bounds()
        return np.array(lo), np.array(hi)

    def part_names(self) -> List[str]:
        """Each part's name (glTF node, else mesh, else ``#i``)."""
        return self._inner.part_names()

    def world_meshes(self) -> List[Tuple[int, int, np.ndarray, np.ndarray]]:
        """Every (instance, geometry) as traced: ``(instance, geometry,
        vertices (V, 3) float32 in world space, triangles (T, 3) uint32)``,
        to hand the same triangles to another engine."""
        return [
            (i, g, v.reshape(-1, 3), t.reshape(-1, 3)) for i, g, v, t in self._inner.world_meshes()
        ]

    def camera_rays(self, width: int, height: int) -> np.ndarray:
        """The scene's default camera: one ray per pixel centre, ``(height,
        width, 6)`` float32, row 0 at the top."""
        return self._inner.camera_rays(int(width), int(height)).reshape(height, width, 6)


class Hits:
    """One trace's hits, CSR: ray ``r`` owns ``ray_splits[r]:ray_splits[r+1]``
    of ``t_hit``, ``instance_ids``, ``geometry_ids``, ``primitive_ids``
    (and ``primitive_uvs``, ``normals``, ``entering`` when asked), in ray
    order (t, then instance, geometry, primitive). The arrays own the
    buffers the library filled; nothing is copied."""

    def __init__(self, d: Dict[str, np.ndarray], lead: Tuple[int, ...]):
        #: ``(R+1,)`` int64 offsets of each ray's hits.
        self.ray_splits: np.ndarray = d["ray_splits"]
        #: ``(H,)`` float32 ray parameter of each hit, in units of ``|dir|``.
        self.t_hit: np.ndarray = d["t_hit"]
        #: ``(H,)`` uint32 scene instance (part) of each hit.
        self.instance_ids: np.ndarray = d["instance_ids"]
        #: ``(H,)`` uint32 geometry (glTF primitive) within the part's mesh.
        self.geometry_ids: np.ndarray = d["geometry_ids"]
        #: ``(H,)`` uint32 triangle index within that geometry.
        self.primitive_ids: np.ndarray = d["primitive_ids"]
        #: ``(H, 2)`` float32 barycentrics of vertices 1 and 2 (``barycentrics=True``).
        self.primitive_uvs: Optional[np.ndarray] = (
            d["primitive_uvs"].reshape(-1, 2) if "primitive_uvs" in d else None
        )
        #: ``(H, 3)`` float32 unit geometric normals, world space (``normals=True``).
        self.normals: Optional[np.ndarray] = d["normals"].reshape(-1, 3) if "normals" in d else None
        #: ``(H,)`` bool: the ray meets the triangle's front (``normals=True``).
        self.entering: Optional[np.ndarray] = d.get("entering")
        #: Hits per ray, in the rays' leading shape.
        self.counts: np.ndarray = d["counts"].reshape(lead)
        #: ``(R,)`` bool: the ray had more hits than it kept (N-limited queries never).
        self.overflowed: np.ndarray = d["overflowed"]

    def __len__(self) -> int:
        return len(self.t_hit)

    @property
    def ray_ids(self) -> np.ndarray:
        """``(H,)`` uint32: the ray of each hit."""
        return _multihit.ray_ids(self.ray_splits)

    def locations(self, rays: Any) -> np.ndarray:
        """``(H, 3)`` float32 hit points ``origin + t * dir`` of these rays."""
        r, _ = _rays(rays)
        ids = self.ray_ids
        return (r[ids, :3] + self.t_hit[:, None] * r[ids, 3:]).astype(np.float32)

    def __repr__(self) -> str:
        return f"Hits({len(self.ray_splits) - 1} rays, {len(self.t_hit)} hits)"


class Tracer:
    """A scene on a Vulkan device, ready to trace from any thread.

    ``backend``: ``"auto"`` (the library's own BVH in a compute shader: it
    runs wherever compute runs, and is the fastest measured on lavapipe),
    ``"pipeline"`` (ray tracing pipeline), ``"query"`` or ``"wgsl"`` (inline
    ray queries), ``"compute"``. ``device``: an index or a name substring,
    as ``MULTIHIT_DEVICE``. ``bvh_cache``: keep the compute backend's BVH on
    disk (``$XDG_CACHE_HOME/multihit/bvh``) and load it when the same scene is
    traced again with the same options, instead of building it (a file that
    does not check out is rebuilt; ``MULTIHIT_NO_CACHE=1`` turns it off)."""

    def __init__(
        self,
        scene: Scene,
        backend: str = "auto",
        device: Union[int, str, None] = None,
        bvh_cache: bool = False,
    ):
        self.scene = scene
        self._inner = _multihit.Tracer(
            scene._inner, backend, None if device is None else str(device), bool(bvh_cache)
        )

    @property
    def device(self) -> str:
        """The device's name and driver."""
        return self._inner.device

    @property
    def backend(self) -> str:
        """The backend traced with."""
        return self._inner.backend

    def trace(
        self,
        rays: Any,
        max_hits: Optional[int] = None,
        method: str = "gather",
        tmin: float = 0.0,
        tmax: float = math.inf,
        barycentrics: bool = False,
        normals: bool = False,
        capacity: Optional[int] = None,
    ) -> Hits:
        """The hits of ``(..., 6)`` rays (origin, direction), sorted per ray.

        ``max_hits``: the N closest, or None for every hit: each ray gets
        ``capacity`` slots (None: what the deepest of a sample of the rays
        needs, at most twice what 99.5 % of them need)
        and rays with more are traced again with room for all of theirs. Rays shaped
        ``(height, width, 6)`` are traced as an image: 8x8 blocks of
        neighbours together, which the compute backend's packets exploit.
        ``method``: ``"gather"`` (record every candidate, keep the N closest),
        ``"cull"`` (the same with node culling), ``"next-hit"`` (one closest
        hit after another), ``"eps-retrace"`` (inexact, for comparison),
        ``"first-hit"``. ``normals`` also gives ``normals`` and ``entering``.
        Raises ValueError for bad input (NaN, zero directions, ``max_hits=0``)."""
        r, lead = _rays(rays)
        if max_hits is not None and int(max_hits) < 1:
            raise ValueError("invalid query: max_hits must be at least 1, or None for all hits")
        d = self._inner.trace(
            r,
            None if max_hits is None else int(max_hits),
            method,
            float(tmin),
            float(tmax),
            bool(barycentrics),
            bool(normals),
            None if capacity is None else int(capacity),
            (int(lead[1]), int(lead[0])) if len(lead) == 2 else None,
        )
        return Hits(d, lead)

    # -- Open3D drop-ins --------------------------------------------------

    def list_intersections(self, rays: Any) -> Dict[str, np.ndarray]:
        """Open3D's ``RaycastingScene.list_intersections``: every hit,
        ``ray_splits`` (R+1,) int32, ``ray_ids``, ``geometry_ids`` (the part,
        as Open3D numbers its added meshes), ``primitive_ids`` uint32,
        ``primitive_uvs`` (H, 2) and ``t_hit`` float32, sorted per ray."""
        h = self.trace(rays, barycentrics=True)
        return {
            "ray_splits": h.ray_splits.astype(np.int32),
            "ray_ids": h.ray_ids,
            "geometry_ids": h.instance_ids,
            "primitive_ids": h.primitive_ids,
            "primitive_uvs": h.primitive_uvs,
            "t_hit": h.t_hit,
        }

    def count_intersections(self, rays: Any) -> np.ndarray:
        """Open3D's ``count_intersections``: hits per ray, int32, in the rays'
        leading shape."""
        return self.trace(rays).counts.astype(np.int32)

    def cast_rays(self, rays: Any) -> Dict[str, np.ndarray]:
        """Open3D's ``cast_rays``: the first hit of each ray, in the rays'
        leading shape: ``t_hit`` (inf on a miss), ``geometry_ids`` (the part;
        ``INVALID_ID`` on a miss), ``primitive_ids``, ``primitive_uvs``,
        ``primitive_normals``."""
        r, lead = _rays(rays)
        h = self.trace(r.reshape(lead + (6,)), max_hits=1, barycentrics=True, normals=True)
        n = len(r)
        hit = h.counts.reshape(-1) > 0
        first = h.ray_splits[:-1][hit]
        t = np.full(n, np.inf, np.float32)
        g = np.full(n, INVALID_ID, np.uint32)
        p = np.full(n, INVALID_ID, np.uint32)
        uv = np.zeros((n, 2), np.float32)
        nrm = np.zeros((n, 3), np.float32)
        t[hit] = h.t_hit[first]
        g[hit] = h.instance_ids[first]
        p[hit] = h.primitive_ids[first]
        uv[hit] = h.primitive_uvs[first]
        nrm[hit] = h.normals[first]
        return {
            "t_hit": t.reshape(lead),
            "geometry_ids": g.reshape(lead),
            "primitive_ids": p.reshape(lead),
            "primitive_uvs": uv.reshape(lead + (2,)),
            "primitive_normals": nrm.reshape(lead + (3,)),
        }

    # -- Applications -----------------------------------------------------

    def shotlines(self, origins: Any, directions: Any) -> List[Dict[str, Any]]:
        """Per ray, the parts crossed in order: ``part``, ``t_in``, ``t_out``,
        ``thickness``, ``obliquity_in_deg``, ``obliquity_out_deg`` arrays, and
        ``material_length``, ``unmatched_entries``, ``unmatched_exits``,
        ``overlaps``."""
        o = _real(origins, "origins", np.float32).reshape(-1, 3)
        d = _real(directions, "directions", np.float32).reshape(-1, 3)
        if o.shape != d.shape:
            raise ValueError(f"origins {o.shape} and directions {d.shape} differ")
        return self._inner.shotlines(np.ascontiguousarray(np.hstack([o, d])))

    def xray(
        self,
        view: Union[str, Sequence[float]] = "camera",
        resolution: Tuple[int, int] = (256, 256),
        mu: Optional[str] = None,
    ) -> np.ndarray:
        """An X-ray image ``(height, width)`` float32: per pixel of a parallel
        beam along ``view`` (``"camera"`` or a direction), the path length
        through material, or with ``mu`` (a JSON file ``{"default": MU,
        "parts": {NAME: MU}}``) the absorbed fraction."""
        w, h = (int(resolution[0]), int(resolution[1]))
        if isinstance(view, str):
            if view != "camera":
                raise ValueError(f"view must be 'camera' or a direction (x, y, z), not {view!r}")
            v = None
        else:
            v = [float(x) for x in view]
            if len(v) != 3:
                raise ValueError(f"view must be a direction (x, y, z), not {view!r}")
        return self._inner.xray(v, w, h, mu).reshape(h, w)

    def contains(self, points: Any, directions: int = 7, rule: str = "parity") -> np.ndarray:
        """Whether each point ``(..., 3)`` is inside a part, along
        ``directions`` (odd) fixed directions, majority vote: ``"parity"``
        (an odd number of the part's crossings) or ``"winding"`` (more exits
        than entries by the triangles' normals, so nested shells of one part
        are their union)."""
        p = _real(points, "points", np.float64)
        lead = p.shape[:-1]
        if p.shape[-1:] != (3,):
            raise ValueError(f"points must have shape (..., 3), not {p.shape}")
        return self._inner.contains(p.reshape(-1, 3), int(directions), rule).reshape(lead)

    def verify(self, rays: Any, hits: Hits, sorted: bool = True) -> Dict[str, Any]:
        """``hits`` (of these rays, all hits) against the library's exact CPU
        reference: rays, exact_rays, missed, extra, order_errors, max_dt."""
        r, _ = _rays(rays)
        return self._inner.verify(
            r,
            hits.ray_splits,
            hits.t_hit,
            hits.instance_ids,
            hits.geometry_ids,
            hits.primitive_ids,
            sorted,
            True,
        )

    def __repr__(self) -> str:
        return f"Tracer({self.scene.triangles} triangles, {self.backend} on {self.device})"
