#!/usr/bin/env bash
# Installs every Debian 12 package the project needs (host build, tests, reference oracle).
# Idempotent: does nothing when all packages are present. Must run as root (it calls apt-get).
# Usage: toolchain/install-deps.sh [--cross] [--check]
#   --cross  also installs the aarch64 cross toolchain (install-cross.sh)
#   --check  installs nothing: verifies that every package below is installed and that every Python module and
#            program the tests use comes from a package an install script names (toolchain/check-deps.py)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

pkgs=(
  build-essential cmake ninja-build pkg-config git
  libeigen3-dev libopencv-dev nlohmann-json3-dev libegl-dev libgles-dev
  libegl-mesa0 libgl1-mesa-dri  # the GLES backend's tests without a GPU: Mesa's EGL and its llvmpipe (software GLES 3.2)
  libgtest-dev libgmock-dev libbenchmark-dev
  clang libclang-rt-14-dev  # preset fuzz: clang++ and its libFuzzer/ASan/UBSan runtimes (only recommended by clang)
  python3 python3-torch python3-numpy python3-pil
  python3-dev pybind11-dev python3-pytest  # the lewam Python module (runtime/python) and its pytest suite
  iproute2
)

if [[ " $* " == *" --check "* ]]; then
  exec /usr/bin/python3 "$here/check-deps.py"
fi

missing=()
for p in "${pkgs[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then missing+=("$p"); fi
done
if ((${#missing[@]})); then
  if [[ $(id -u) -ne 0 ]]; then
    echo "install-deps: missing packages (${missing[*]}); run as root" >&2; exit 1
  fi
  echo "install-deps: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "install-deps: all host packages present"
fi

if [[ " $* " == *" --cross "* && -x "$here/install-cross.sh" ]]; then
  "$here/install-cross.sh"
fi
