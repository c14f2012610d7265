#!/usr/bin/env bash
# Installs what the aarch64 cross build needs: the Debian cross compiler and qemu-user on the host, and an arm64
# sysroot made of Debian 12's own arm64 packages (the -dev packages of our dependencies and their libraries).
# Idempotent: a stamp in the sysroot records the package list; nothing is downloaded when it matches.
# Must run as root (apt-get, mmdebstrap). Called by `toolchain/install-deps.sh --cross`.
#
# Why a sysroot and not `dpkg --add-architecture arm64` (multiarch) on the host: on Debian 12, measured with
# `apt-get install -s`, libopencv-dev:arm64 is not co-installable with the host's libopencv-dev (it is not
# Multi-Arch: same, and libopencv-imgcodecs406:arm64 pulls libgdal32:arm64, which conflicts with libgdal32:amd64);
# installing it would REMOVE the host's libopencv-dev, libtorch1.13 and python3-torch (the parity oracle).
# Multiarch libc6:arm64 also forces an upgrade of the host's libc6 (both arches must carry the same version).
# gtest, gmock, benchmark, EGL/GLES would co-install, but one sysroot for everything is simpler and leaves the
# host's packages untouched. The sysroot is unpacked with `mmdebstrap --variant=extract` (no maintainer scripts
# run, so no qemu-binfmt is needed); the few things those scripts would have done are fixed up below.
#
# Environment: LEWAM_ARM64_SYSROOT (default /opt/lewam/sysroot-arm64; the toolchain file reads the same variable).
set -euo pipefail

sysroot="${LEWAM_ARM64_SYSROOT:-/opt/lewam/sysroot-arm64}"
host_pkgs=(crossbuild-essential-arm64 qemu-user mmdebstrap dpkg-dev file binutils-aarch64-linux-gnu)
# arm64 packages unpacked into the sysroot (their dependencies come along). OpenCV: only the four modules the
# project uses; libopencv-dev itself (CMake config) would drag in every module (1.1 GB instead of 0.66 GB, +50 s),
# so toolchain/cmake/arm64-opencv/OpenCVConfig.cmake describes the four modules instead. Python: the headers and
# pybind11 for the arm64 lewam module, the arm64 interpreter with NumPy and pytest for its tests under qemu.
sysroot_pkgs=(
  libc6-dev libstdc++-12-dev
  libeigen3-dev nlohmann-json3-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  libegl-dev libgles-dev
  libopencv-core-dev libopencv-imgproc-dev libopencv-imgcodecs-dev libopencv-videoio-dev
  libpython3.11-dev pybind11-dev python3.11 python3-numpy python3-pytest
)
# qemu-user-binfmt is deliberately NOT installed: binfmt_misc registrations are machine-wide (not per container),
# and every arm64 program we run goes through CMAKE_CROSSCOMPILING_EMULATOR explicitly.

t0=$SECONDS
need_root() { if [[ $(id -u) -ne 0 ]]; then echo "install-cross: $1; run as root" >&2; exit 1; fi; }

missing=()
for p in "${host_pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  need_root "missing host packages (${missing[*]})"
  echo "install-cross: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
  echo "install-cross: host cross packages present"
fi

stamp="$sysroot/.lewam-sysroot"
want="bookworm arm64 ${sysroot_pkgs[*]}"
if [[ -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
  echo "install-cross: arm64 sysroot up to date at $sysroot"
else
  need_root "arm64 sysroot missing or stale at $sysroot"
  # Same mirrors (and keyrings) as the host's apt.
  sources=()
  for f in /etc/apt/sources.list.d/debian.sources /etc/apt/sources.list; do
    [[ -s "$f" ]] && grep -q '^[^#]*deb' "$f" && sources+=("$f")
  done
  ((${#sources[@]})) || sources=("http://deb.debian.org/debian")
  tmp="${sysroot}.tmp.$$"
  rm -rf "$tmp"
  mkdir -p "$(dirname "$sysroot")"
  echo "install-cross: unpacking arm64 sysroot into $sysroot (about 300 MB download)"
  pkglist=$(IFS=,; echo "${sysroot_pkgs[*]}")
  mmdebstrap --quiet --variant=extract --architectures=arm64 --include="$pkglist" \
    bookworm "$tmp" "${sources[@]}"
  # 1. Absolute symlinks (libz.so -> /lib/aarch64-linux-gnu/libz.so.1, ...) would point into the host: make them
  #    relative so the cross linker and qemu resolve them inside the sysroot.
  while IFS= read -r -d '' link; do
    target=$(readlink "$link")
    rel=$(realpath -m --relative-to="$(dirname "$link")" "$tmp$target")
    ln -sfn "$rel" "$link"
  done < <(find "$tmp/usr" "$tmp/lib" "$tmp/etc" -type l -lname '/*' -print0 2>/dev/null)
  # 2. update-alternatives (a maintainer-script step) would have provided libblas.so.3 / liblapack.so.3, which
  #    libopencv_core needs; point them at the reference BLAS/LAPACK that came with it.
  multi="$tmp/usr/lib/aarch64-linux-gnu"
  for lib in blas/libblas.so.3 lapack/liblapack.so.3; do
    if [[ -e "$multi/$lib" && ! -e "$multi/$(basename "$lib")" ]]; then ln -s "$lib" "$multi/$(basename "$lib")"; fi
  done
  # 3. py3compile (python3's maintainer script) would have byte-compiled the arm64 Python packages; without it every
  #    interpreter start under qemu compiles NumPy and pytest again (5 s). The host's Python 3.11 writes the same
  #    bytecode (the .pyc depends on the version, not the machine).
  python3.11 -m compileall -q -j 0 "$tmp/usr/lib/python3.11" "$tmp/usr/lib/python3/dist-packages" >/dev/null || true
  # Prove it is usable before we swap it in: the dynamic loader and libstdc++ must be there.
  for f in lib/ld-linux-aarch64.so.1 usr/lib/aarch64-linux-gnu/libstdc++.so.6 usr/include/opencv4/opencv2/core.hpp \
           usr/include/python3.11/Python.h usr/bin/python3.11; do
    [[ -e "$tmp/$f" ]] || { echo "install-cross: sysroot incomplete, $f missing" >&2; exit 1; }
  done
  echo "$want" > "$tmp/.lewam-sysroot"
  rm -rf "$sysroot"
  mv "$tmp" "$sysroot"
  echo "install-cross: sysroot ready ($(du -sh "$sysroot" | cut -f1))"
fi
echo "install-cross: done in $((SECONDS - t0)) s"
