# Two entry points; both set up lavapipe (or use the GPU present) first.
#   make test   - every test, with the Khronos validation layer on, and the
#                 Embree 3 peer (libembree-dev, installed by the set-up)
#   make bench  - the main job: multihit bench (quick profile) on every built-in
#                 scene; results in bench-results/<UTC time>/
SHELL := /bin/bash
CARGO ?= cargo

.PHONY: setup test bench verify lint python-test bench-python

setup:
	bash scripts/setup.sh

# Tests link the Embree 3 peer (feature `embree`); one set of features for
# every step, so the library is built once.
FEATURES ?= --features embree

test: setup
	$(CARGO) test --release $(FEATURES)
	$(CARGO) run --release --quiet $(FEATURES) --example xray -- out/xray.png
	$(CARGO) run --release --quiet $(FEATURES) -- verify --res 64x64 --peer embree
	$(MAKE) python-test

# The Python package: built into a virtual environment by pip (maturin as
# the PEP 517 backend) with the test peers (Open3D, trimesh, Dask), then
# pytest. The peers are required here (MULTIHIT_REQUIRE_PEERS=1). Open3D's
# CPU-only wheel (open3d-cpu, the same module and Embree 4) and no pip cache
# keep the environment near 0.6 GB instead of 1.3 GB, plus a copy in the
# cache: a CI machine's free disk is not guaranteed.
PYTHON ?= python3
VENV := target/pyenv

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --no-cache-dir --upgrade pip

python-test: $(VENV)/bin/python
	$(VENV)/bin/pip install -q --no-cache-dir "./python[test]"
	cd python && MULTIHIT_REQUIRE_PEERS=1 ../$(VENV)/bin/python -m pytest -q -p no:logging tests

# Warm multihit.Tracer.list_intersections against Open3D's list_intersections
# plus the per-ray sort a user needs, on the BRL-CAD scenes.
bench-python: setup $(VENV)/bin/python
	$(VENV)/bin/pip install -q --no-cache-dir "./python[test]"
	$(VENV)/bin/python benches/python_vs_open3d.py

# The main job, with Embree on the same rays beside the compute backend.
bench: setup
	$(CARGO) run --release --quiet $(FEATURES) -- bench --peer embree

verify: setup
	$(CARGO) run --release --quiet -- verify

lint:
	$(CARGO) fmt --check
	$(CARGO) clippy --all-targets -- -D warnings
	$(CARGO) clippy --all-targets $(FEATURES) -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --no-deps --workspace
