#!/usr/bin/env bash
# Idempotent set-up: make sure a Vulkan device with ray tracing pipelines exists.
# On Debian 12 that means Mesa >= 24.1 lavapipe from bookworm-backports; on newer
# distributions the distribution's own Mesa is recent enough.
set -euo pipefail

have_rt_device() {
  command -v vulkaninfo >/dev/null 2>&1 || return 1
  # Any ICD: a real GPU is fine, lavapipe is the fallback.
  # Capture first: `grep -q` closing the pipe early would fail under pipefail.
  local info
  info=$(vulkaninfo 2>/dev/null || true)
  grep -q VK_KHR_ray_tracing_pipeline <<<"$info"
}

have_validation_layer() {
  ls /usr/share/vulkan/explicit_layer.d/VkLayer_khronos_validation.json >/dev/null 2>&1
}

have_embree() {
  [ -f /usr/include/embree3/rtcore.h ] || [ -n "${EMBREE_DIR:-}" ]
}

# Embree 3 is the peer `make test` compares with (the `embree` feature):
# a test-only dependency, from Debian's libembree-dev.
ensure_embree() {
  if have_embree; then return 0; fi
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "setup: installing Embree 3 (libembree-dev) for the peer tests"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libembree-dev || {
      apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libembree-dev
    }
  fi
  if ! have_embree; then
    echo "setup: Embree 3 not found: install libembree-dev (or set EMBREE_DIR); make test needs it" >&2
    return 1
  fi
}

# Open3D's wheel (a peer of the Python tests) links libusb-1.0.
ensure_python_peers_libs() {
  if ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then return 0; fi
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 || {
      apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0
    }
  else
    echo "setup: libusb-1.0 not found (Open3D, a Python test peer, needs it)" >&2
  fi
}

if have_rt_device && have_validation_layer; then
  echo "setup: Vulkan ray tracing device present"
  ensure_embree
  ensure_python_peers_libs
  exit 0
fi

if ! command -v apt-get >/dev/null 2>&1 || [ "$(id -u)" != 0 ]; then
  if have_rt_device; then ensure_embree; exit $?; fi
  echo "setup: no Vulkan device with VK_KHR_ray_tracing_pipeline, and cannot install one" >&2
  echo "setup: install Mesa >= 24.1 (mesa-vulkan-drivers) and the Vulkan loader, or run as root on Debian" >&2
  exit 1
fi

export DEBIAN_FRONTEND=noninteractive
. /etc/os-release
extra=()
if [ "${ID:-}" = debian ] && [ "${VERSION_CODENAME:-}" = bookworm ]; then
  if ! grep -rqs 'bookworm-backports' /etc/apt/sources.list /etc/apt/sources.list.d/; then
    echo "setup: adding bookworm-backports to apt sources"
    cat > /etc/apt/sources.list.d/bookworm-backports.sources <<'SRC'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
  fi
  extra=(-t bookworm-backports)
fi
apt-get update -qq
# Mesa from backports; the loader, tools and validation layer from the base suite.
apt-get install -y -qq "${extra[@]}" mesa-vulkan-drivers
apt-get install -y -qq libvulkan1 vulkan-tools vulkan-validationlayers

ensure_embree
ensure_python_peers_libs
if have_rt_device; then
  echo "setup: Vulkan ray tracing device ready"
else
  echo "setup: installed Mesa but still no VK_KHR_ray_tracing_pipeline (Mesa too old?)" >&2
  vulkaninfo --summary >&2 || true
  exit 1
fi
