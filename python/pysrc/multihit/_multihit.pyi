"""Type stubs of the native module (python/src/lib.rs). Use the wrappers in
``multihit`` (``Scene``, ``Tracer``, ``Hits``), which check shapes and
dtypes and document each argument."""

from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

class Scene:
    @staticmethod
    def load(spec: str) -> "Scene": ...
    @staticmethod
    def from_meshes(
        meshes: Sequence[Tuple[np.ndarray, np.ndarray]],
        transforms: Sequence[np.ndarray],
        names: Sequence[str],
    ) -> "Scene": ...
    def world_meshes(self) -> List[Tuple[int, int, np.ndarray, np.ndarray]]: ...
    def bounds(self) -> Tuple[List[float], List[float]]: ...
    @property
    def parts(self) -> int: ...
    @property
    def triangles(self) -> int: ...
    def part_names(self) -> List[str]: ...
    def camera_rays(self, width: int, height: int) -> np.ndarray: ...

class Tracer:
    def __init__(self, scene: Scene, backend: str = "auto", device: Optional[str] = None) -> None: ...
    @property
    def device(self) -> str: ...
    @property
    def backend(self) -> str: ...
    def trace(
        self,
        rays: np.ndarray,
        max_hits: Optional[int],
        method: str,
        tmin: float,
        tmax: float,
        barycentrics: bool,
        normals: bool,
        capacity: int,
        image: Optional[Tuple[int, int]] = None,
    ) -> Dict[str, np.ndarray]: ...
    def verify(
        self,
        rays: np.ndarray,
        ray_splits: np.ndarray,
        t_hit: np.ndarray,
        instance_ids: np.ndarray,
        geometry_ids: np.ndarray,
        primitive_ids: np.ndarray,
        sorted: bool = True,
        merged: bool = True,
    ) -> Dict[str, Any]: ...
    def shotlines(self, rays: np.ndarray) -> List[Dict[str, Any]]: ...
    def xray(self, view: Optional[List[float]], width: int, height: int, mu: Optional[str] = None) -> np.ndarray: ...
    def contains(self, points: np.ndarray, directions: int = 7, rule: str = "parity") -> np.ndarray: ...

def ray_ids(splits: np.ndarray) -> np.ndarray: ...
