"""Bad input is a Python exception with the library's message: never a
crash, a hang or a lost device."""

import os
import tempfile

import numpy as np
import pytest

import multihit
from conftest import tracer


def test_bad_rays():
    t = tracer("builtin:grid")
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        t.trace(np.zeros((4, 5), np.float32))
    with pytest.raises(ValueError, match="real-valued"):
        t.trace(np.array([["a"] * 6]))
    with pytest.raises(ValueError, match="real-valued"):
        t.trace(np.zeros((2, 6), complex))
    with pytest.raises(ValueError, match="not finite|finite"):
        t.trace([[0, 0, np.nan, 0, 0, -1]])
    with pytest.raises(ValueError, match="finite"):
        t.trace([[0, 0, np.inf, 0, 0, -1]])
    with pytest.raises(ValueError, match="zero"):
        t.trace([[0, 0, 5, 0, 0, 0]])
    with pytest.raises(ValueError, match="no rays"):
        t.trace(np.zeros((0, 6), np.float32))
    with pytest.raises(ValueError, match="max_hits"):
        t.trace([[0, 0, 5, 0, 0, -1]], max_hits=0)
    with pytest.raises(ValueError, match="method"):
        t.trace([[0, 0, 5, 0, 0, -1]], method="fastest")
    with pytest.raises(ValueError, match="tmax"):
        t.trace([[0, 0, 5, 0, 0, -1]], tmin=2, tmax=1)
    # Past 4096 rays an all-hit trace samples 8x8 tiles of them first (at
    # 128x128 the one at pixels 16..23 x 16..23 among them): the error
    # still names the bad ray by its index in the caller's rays.
    rays = t.scene.camera_rays(128, 128).copy()
    rays[17, 18, 2] = np.nan
    with pytest.raises(ValueError, match=r"ray 2194 is not finite"):
        t.trace(rays)


def test_bad_scenes():
    with pytest.raises(FileNotFoundError):
        multihit.Scene.load("/nonexistent/scene.glb")
    with pytest.raises(ValueError, match="built-in"):
        multihit.Scene.load("builtin:nope")
    with tempfile.NamedTemporaryFile(suffix=".glb", delete=False) as f:
        f.write(b"glTF not really")
    try:
        with pytest.raises(ValueError, match="malformed"):
            multihit.Scene.load(f.name)
    finally:
        os.unlink(f.name)
    v = np.zeros((3, 3))
    with pytest.raises(ValueError, match="shape"):
        multihit.Scene.from_arrays(np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(ValueError, match="integer"):
        multihit.Scene.from_arrays(v, np.zeros((1, 3)))
    with pytest.raises(ValueError, match="index vertices"):
        multihit.Scene.from_arrays(v, [[0, 1, 3]])
    with pytest.raises(ValueError, match="no triangles"):
        multihit.Scene.from_arrays(v, np.zeros((0, 3), np.int64))
    with pytest.raises(ValueError, match="finite"):
        multihit.Scene.from_arrays([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(ValueError, match="4x4"):
        multihit.Scene.from_meshes([(v, [[0, 1, 2]])], transforms=[np.eye(3)])
    with pytest.raises(ValueError, match="no meshes"):
        multihit.Scene.from_meshes([])


def test_bad_tracer_arguments():
    s = multihit.Scene.load("builtin:grid")
    with pytest.raises(ValueError, match="backend"):
        multihit.Tracer(s, backend="fastest")
    with pytest.raises(RuntimeError, match="device"):
        multihit.Tracer(s, device="no such device anywhere")
    t = tracer("builtin:grid")
    with pytest.raises(ValueError, match="view"):
        t.xray(view="sideways")
    with pytest.raises(ValueError, match="shape"):
        t.contains(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="differ"):
        t.shotlines(np.zeros((2, 3)), np.ones((3, 3)))
