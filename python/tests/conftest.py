"""Shared fixtures: one tracer per (scene, backend) for the whole run."""

import functools
import importlib
import os

import pytest

import multihit


@functools.lru_cache(maxsize=None)
def tracer(spec: str, backend: str = "auto") -> multihit.Tracer:
    return multihit.Tracer(multihit.Scene.load(spec), backend=backend)


def backends():
    """The backends to test: the own BVH (auto), and the driver's pipeline
    and ray queries where the device has them."""
    out = ["auto", "pipeline"]
    try:
        multihit.Tracer(multihit.Scene.load("builtin:grid"), backend="query").trace(
            [[0, 0, 5, 0, 0, -1]]
        )
        out.append("query")
    except RuntimeError:
        pass
    return out


@pytest.fixture(scope="session")
def all_backends():
    return backends()


def peer(name: str):
    """Another engine's module: required where MULTIHIT_REQUIRE_PEERS=1
    (make test, CI), else the test is skipped when it is not installed."""
    if os.environ.get("MULTIHIT_REQUIRE_PEERS") == "1":
        return importlib.import_module(name)
    return pytest.importorskip(name)
