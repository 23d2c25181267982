# Two entry points; both set up lavapipe (or use the GPU present) first.
#   make test   - every test, with the Khronos validation layer on, and the
#                 Embree 3 peer (libembree-dev, installed by the set-up)
#   make bench  - the main job: multihit bench (quick profile) on every built-in
#                 scene; results in bench-results/<UTC time>/
SHELL := /bin/bash
CARGO ?= cargo

.PHONY: setup test bench verify lint

setup:
	bash scripts/setup.sh

# Tests link the Embree 3 peer (feature `embree`); one set of features for
# every step, so the library is built once.
FEATURES ?= --features embree

test: setup
	$(CARGO) test --release $(FEATURES)
	$(CARGO) run --release --quiet $(FEATURES) --example xray -- out/xray.png
	$(CARGO) run --release --quiet $(FEATURES) -- verify --res 64x64 --peer embree

bench: setup
	$(CARGO) run --release --quiet -- bench

verify: setup
	$(CARGO) run --release --quiet -- verify

lint:
	$(CARGO) fmt --check
	$(CARGO) clippy --all-targets -- -D warnings
	$(CARGO) clippy --all-targets $(FEATURES) -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --no-deps --workspace
