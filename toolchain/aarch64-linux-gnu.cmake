# CMake toolchain file: cross-compile for aarch64-linux-gnu (e.g. a Jetson-class robot controller) on a Debian 12
# x86-64 host with Debian's cross compiler; ctest runs the arm64 binaries under qemu-aarch64.
#
# Libraries come from an arm64 sysroot made of Debian's own arm64 packages (toolchain/install-cross.sh explains why
# not multiarch). Location: LEWAM_ARM64_SYSROOT (cache or environment), default /opt/lewam/sysroot-arm64.
# If that folder does not exist, the file falls back to plain Debian multiarch (/usr/lib/aarch64-linux-gnu and
# /usr/aarch64-linux-gnu), for hosts where the arm64 -dev packages were installed with dpkg instead.
#
#   cmake --preset aarch64            (see CMakePresets.json)
#   ctest --preset aarch64            (tests labelled "arm64", run under qemu-aarch64; timings are NOT real)
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(CMAKE_LIBRARY_ARCHITECTURE aarch64-linux-gnu)

set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
set(CMAKE_CXX_COMPILER aarch64-linux-gnu-g++)
set(CMAKE_AR aarch64-linux-gnu-ar CACHE FILEPATH "")
set(CMAKE_RANLIB aarch64-linux-gnu-ranlib CACHE FILEPATH "")
set(CMAKE_STRIP aarch64-linux-gnu-strip CACHE FILEPATH "")

if(NOT DEFINED LEWAM_ARM64_SYSROOT)
  if(DEFINED ENV{LEWAM_ARM64_SYSROOT})
    set(LEWAM_ARM64_SYSROOT "$ENV{LEWAM_ARM64_SYSROOT}")
  else()
    set(LEWAM_ARM64_SYSROOT "/opt/lewam/sysroot-arm64")
  endif()
endif()
set(LEWAM_ARM64_SYSROOT "${LEWAM_ARM64_SYSROOT}" CACHE PATH "arm64 sysroot made by toolchain/install-cross.sh")
# try_compile projects re-read this file; hand them the same sysroot.
list(APPEND CMAKE_TRY_COMPILE_PLATFORM_VARIABLES LEWAM_ARM64_SYSROOT LEWAM_ARM64_MARCH LEWAM_QEMU_CPU)

# Baseline ISA: ARMv8.0-A with CRC and Advanced SIMD (NEON is mandatory in AArch64). Anything newer (dotprod,
# fp16, bf16, SVE) must be detected at run time by the kernels, never assumed by the package.
set(LEWAM_ARM64_MARCH "armv8-a+crc+simd" CACHE STRING "-march for the aarch64 build")
set(CMAKE_C_FLAGS_INIT "-march=${LEWAM_ARM64_MARCH}")
set(CMAKE_CXX_FLAGS_INIT "-march=${LEWAM_ARM64_MARCH}")

if(EXISTS "${LEWAM_ARM64_SYSROOT}/lib/ld-linux-aarch64.so.1")
  set(CMAKE_SYSROOT "${LEWAM_ARM64_SYSROOT}")
  set(CMAKE_FIND_ROOT_PATH "${LEWAM_ARM64_SYSROOT}")
  set(_lewam_qemu_prefix "${LEWAM_ARM64_SYSROOT}")
  # Debian's libopencv-dev (the CMake package) would pull every OpenCV module into the sysroot; this folder holds
  # a small OpenCVConfig.cmake for the modules that install-cross.sh unpacks.
  set(OpenCV_DIR "${CMAKE_CURRENT_LIST_DIR}/cmake/arm64-opencv" CACHE PATH "OpenCV package config for the sysroot")
  set(ENV{PKG_CONFIG_SYSROOT_DIR} "${LEWAM_ARM64_SYSROOT}")
  set(ENV{PKG_CONFIG_LIBDIR}
      "${LEWAM_ARM64_SYSROOT}/usr/lib/aarch64-linux-gnu/pkgconfig:${LEWAM_ARM64_SYSROOT}/usr/share/pkgconfig")
else()
  # Multiarch fallback: arm64 libraries installed on the host by dpkg.
  set(CMAKE_FIND_ROOT_PATH /usr/aarch64-linux-gnu /)
  set(_lewam_qemu_prefix /usr/aarch64-linux-gnu)
  set(ENV{PKG_CONFIG_LIBDIR} "/usr/lib/aarch64-linux-gnu/pkgconfig:/usr/share/pkgconfig")
endif()
set(ENV{PKG_CONFIG_PATH} "")
# The host's pkg-config reads the sysroot's .pc files (PKG_CONFIG_LIBDIR / PKG_CONFIG_SYSROOT_DIR above). Searched
# on the host only: the sysroot's own aarch64-linux-gnu-pkg-config is an arm64 binary the host cannot run.
find_program(PKG_CONFIG_EXECUTABLE NAMES aarch64-linux-gnu-pkg-config pkg-config NO_CMAKE_FIND_ROOT_PATH)

# Headers, libraries and CMake packages only from the target side; programs (python3, dpkg-deb, ...) from the host.
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)

# ctest (add_test, gtest_discover_tests), add_custom_command(COMMAND <exe target>) and try_run go through qemu.
# -L makes the arm64 dynamic loader and libraries resolve inside the sysroot. The CPU model defaults to qemu's
# "max" (every optional feature on, so run-time-dispatched NEON/dotprod/bf16 paths are exercised); set
# LEWAM_QEMU_CPU=cortex-a57 to check that the baseline path alone is correct.
set(LEWAM_QEMU_CPU "max" CACHE STRING "qemu-aarch64 -cpu model for emulated tests")
find_program(LEWAM_QEMU_AARCH64 NAMES qemu-aarch64 qemu-aarch64-static REQUIRED)
set(CMAKE_CROSSCOMPILING_EMULATOR "${LEWAM_QEMU_AARCH64};-L;${_lewam_qemu_prefix};-cpu;${LEWAM_QEMU_CPU}")
