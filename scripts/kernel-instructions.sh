#!/usr/bin/env bash
# Instructions a trace runs in the JIT'd compute kernels alone, for judging
# a kernel change on a CPU device (lavapipe): valgrind's callgrind on
# `multihit trace --backend compute ARGS`, split by object. The kernels are
# code valgrind cannot name (object "???"); lavapipe's own code is stripped
# too, and cachegrind's `???:???` line lumps the two together (311 M of a
# 456 M probe on m35 were lavapipe's, whatever the kernel did). The count is
# the same from run to run, where GPU times on a shared machine spread by
# 10-40 %; a load's wait for memory is not in it, so judge memory-bound
# changes by time as well. Needs valgrind; a 256x256 trace takes a minute
# or two under it. The binary is target/release/multihit unless MULTIHIT
# names another (build it with `cargo build --release -p multihit-cli`).
#
#   scripts/kernel-instructions.sh --scene builtin:m35 --res 256x256 \
#       --traversal packet --max-hits all --capacity 64
set -euo pipefail

bin=${MULTIHIT:-target/release/multihit}
command -v valgrind >/dev/null || { echo "kernel-instructions: needs valgrind (apt-get install valgrind)" >&2; exit 1; }
[ -x "$bin" ] || { echo "kernel-instructions: no $bin (cargo build --release -p multihit-cli)" >&2; exit 1; }
out=$(mktemp)
log=$(mktemp)
trap 'rm -f "$out" "$log"' EXIT

if ! valgrind --tool=callgrind --callgrind-out-file="$out" "$bin" trace --backend compute \
    --out /dev/null --format bin "$@" >"$log" 2>&1; then
  grep -v '^==' "$log" >&2
  exit 1
fi
callgrind_annotate --inclusive=no --threshold=100 "$out" 2>/dev/null | awk '
  /PROGRAM TOTALS/ { gsub(",", "", $1); total = $1; next }
  /\[\?\?\?\]$/ { gsub(",", "", $1); jit += $1; next }
  /libvulkan_lvp/ { gsub(",", "", $1); lvp += $1; next }
  END {
    printf "kernels (JIT code)   %9.2f M instructions\n", jit / 1e6
    printf "lavapipe             %9.2f M\n", lvp / 1e6
    printf "the whole process    %9.2f M\n", total / 1e6
  }'
