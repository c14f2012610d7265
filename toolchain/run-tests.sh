#!/usr/bin/env bash
# Set-up plus every test that CI runs: host release build + ctest, ASan+UBSan and TSan builds on the tests that
# matter, and the aarch64 cross build with its tests under qemu. This is the README's test command and all of .ci/run.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
jobs="${LEWAM_JOBS:-$(nproc)}"
want_cross=1; [[ -x toolchain/install-cross.sh ]] || want_cross=0
toolchain/install-deps.sh $([[ $want_cross == 1 ]] && echo --cross)

run_preset() {
  local p="$1"; local t0=$SECONDS
  echo "=== preset $p ==="
  cmake --preset "$p" >/dev/null
  cmake --build --preset "$p" -j "$jobs"
  ctest --preset "$p" -j "$jobs"
  echo "=== preset $p done in $((SECONDS - t0)) s ==="
}
run_preset release
run_preset asan
run_preset tsan
if [[ $want_cross == 1 ]]; then run_preset aarch64; fi
echo "all presets passed"
