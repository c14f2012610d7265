#!/usr/bin/env bash
# The GLES backend on a machine with a GPU (docs/gles.md, "On a real GPU"): configures and builds a release tree,
# prints the GLES device and its limits, runs every test labelled gles (op-by-op parity with the CPU backend, the
# error cases, zero allocations, and the PyTorch-oracle parity runs through lewam-infer --backend gles), then
# lewam-bench --backend gles on the full-size synthetic bf16 model: its per-stage table (host clock, the graph
# synchronises after every stage) followed by the per-stage GPU times of the timer queries (Policy::gpu_stage_timings).
# Exits non-zero when a step fails, or (without --allow-software) when the only GLES device is a software renderer.
#
# Usage: toolchain/gpu-check.sh [--build DIR] [--iterations N] [--weights FILE] [--allow-software] [--skip-tests]
#   --build DIR        build tree (default build/gpu-check)
#   --iterations N     timed lewam-bench chunks (default 10, after 2 warm-up chunks)
#   --weights FILE     the .lwm to benchmark; default: `lewam-export --synthetic full --seed 1 --dtype bf16` into
#                      DIR/gpu-check-full-bf16.lwm (about 2 GB, kept for the next run)
#   --allow-software   go on when the device is llvmpipe/softpipe (checks the script; its times are not
#                      performance numbers)
#   --skip-tests       only the device report and the benchmark
# Environment: LEWAM_GLES_DEVICE=N picks EGL device N (eglQueryDevicesEXT order) on a machine with several.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

usage() { sed -n '9,17p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2; exit 2; }
die() { echo "gpu-check: $*" >&2; exit 1; }

build="$root/build/gpu-check"; iterations=10; weights=""; allow_software=0; skip_tests=0
while (($#)); do
  case "$1" in
    --build|--iterations|--weights)
      (($# >= 2)) || { echo "gpu-check: $1 needs a value" >&2; usage; }
      case "$1" in
        --build) build="$2" ;;
        --iterations)
          [[ "$2" =~ ^[1-9][0-9]{0,4}$ ]] || { echo "gpu-check: --iterations expects a positive integer, got '$2'" >&2; exit 2; }
          iterations="$2" ;;
        --weights) weights="$2" ;;
      esac
      shift 2 ;;
    --allow-software) allow_software=1; shift ;;
    --skip-tests) skip_tests=1; shift ;;
    -h|--help) sed -n '9,17p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "gpu-check: unknown argument '$1'" >&2; usage ;;
  esac
done
jobs="$(nproc)"

echo "=== configure + build (release) in $build"
cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$build" -j "$jobs" --target lewam_gles_test lewam_gles_alloc_test lewam-export lewam-infer lewam-bench \
  lewam-run

echo "=== GLES device"
report="$("$build/bin/lewam_gles_test" --gtest_filter=GlesErrors.CapabilitiesAreCheckedAndReported 2>&1)" ||
  { echo "$report"; die "no usable GLES 3.1 device (the error above says why)"; }
device="$(grep -E ' \| OpenGL ES ' <<<"$report" | head -n 1)"
[[ -n "$device" ]] || { echo "$report"; die "the device report is missing"; }
echo "$device"
if grep -qiE 'llvmpipe|softpipe|swrast|SwiftShader' <<<"$device"; then
  if ((allow_software)); then
    echo "gpu-check: software renderer: the times below are NOT performance numbers"
  else
    die "the GLES device is a software renderer, not a GPU (--allow-software to run anyway)"
  fi
fi

if ((!skip_tests)); then
  echo "=== ctest -L gles"
  (cd "$build" && ctest -L gles -j "$jobs" --timeout 600 --output-on-failure)
fi

if [[ -z "$weights" ]]; then
  weights="$build/gpu-check-full-bf16.lwm"
  if [[ ! -f "$weights" ]]; then
    echo "=== export the full-size synthetic model (bf16) to $weights"
    "$build/bin/lewam-export" --synthetic full --seed 1 --dtype bf16 -o "$weights"
  fi
fi
[[ -f "$weights" ]] || die "no weight file '$weights'"

echo "=== lewam-bench --backend gles ($iterations chunks)"
out="$("$build/bin/lewam-bench" --backend gles --weights "$weights" --iterations "$iterations" \
  --warmup 2)" || { echo "$out"; die "lewam-bench failed"; }
echo "$out"
grep -q '^GPU time per stage' <<<"$out" ||
  echo "gpu-check: no GPU time per stage (the driver has no GL_EXT_disjoint_timer_query; LEWAM_GLES_TIMING=finish times with glFinish)"
