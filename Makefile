# Two entry points; both set up lavapipe (or use the GPU present) first.
#   make test   - every test, with the Khronos validation layer on
#   make bench  - the main job: multihit bench (quick profile) on every built-in
#                 scene; results in bench-results/<UTC time>/
SHELL := /bin/bash
CARGO ?= cargo

.PHONY: setup test bench verify lint

setup:
	bash scripts/setup.sh

test: setup
	$(CARGO) test --release
	$(CARGO) run --release --quiet --example xray -- out/xray.png
	$(CARGO) run --release --quiet -- verify --res 64x64

bench: setup
	$(CARGO) run --release --quiet -- bench

verify: setup
	$(CARGO) run --release --quiet -- verify

lint:
	$(CARGO) fmt --check
	$(CARGO) clippy --all-targets -- -D warnings
