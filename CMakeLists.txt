cmake_minimum_required(VERSION 3.25)
project(lewam VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
# Every executable lands in <build>/bin and data (demo weights) in <build>/share/lewam, mirroring the install tree,
# so a tool finds its defaults at <exe_dir>/../share/lewam both in the build tree and when installed.
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(LEWAM_SHARE_DIR ${CMAKE_BINARY_DIR}/share/lewam)

option(LEWAM_BUILD_TESTS "Build the unit, parity and HIL tests" ON)
option(LEWAM_BUILD_BENCH "Build the Google Benchmark targets and lewam-bench" ON)
option(LEWAM_BUILD_FUZZ "Build the libFuzzer targets in tests/fuzz (clang; preset fuzz)" OFF)
option(LEWAM_STATIC_CLIS "Link the command-line tools statically (flashable build)" OFF)
option(LEWAM_NATIVE "Tune for the build machine (-march=native); off for packages and cross builds" OFF)
set(LEWAM_SANITIZE "" CACHE STRING "Sanitizers: empty, 'address;undefined' or 'thread'")

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/toolchain/cmake)
include(LewamDefaults)     # lewam_target_defaults(), sanitizer flags
include(GNUInstallDirs)

find_package(Threads REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs videoio)
find_package(nlohmann_json 3 REQUIRED)
if(LEWAM_BUILD_TESTS OR LEWAM_BUILD_FUZZ)
  enable_testing()
endif()
if(LEWAM_BUILD_TESTS)
  find_package(GTest REQUIRED)
endif()
if(LEWAM_BUILD_BENCH)
  find_package(benchmark REQUIRED)
endif()

# Each component owns its CMakeLists. They are added in dependency order, each after everything it links
# (docs/architecture.md, "Targets and dependencies"): common → format → kernels → model → {image, geometry, exporter,
# hal (core → driver → sim → tools)} → control → the CLIs (which may use everything) → the demo weights. Then the
# package (lewam:: targets, install rules, the .deb), then the tests, which check all of it.
add_subdirectory(runtime/common)
add_subdirectory(runtime/format)
add_subdirectory(runtime/kernels)
add_subdirectory(runtime/model)
add_subdirectory(runtime/image)
add_subdirectory(runtime/geometry)
add_subdirectory(exporter)
add_subdirectory(hal)
add_subdirectory(runtime/control)
add_subdirectory(runtime/tools)
add_subdirectory(runtime/python)  # the lewam Python package (docs/python.md)
add_subdirectory(weights)

include(LewamInstall)      # the lewam CMake package: lewam:: targets, headers, lewamConfig.cmake
include(LewamPackaging)    # install layout of the CLIs, LEWAM_STATIC_CLIS, the .deb

add_subdirectory(tests)

# No library may link one of its own or a higher layer (toolchain/cmake/LewamLayers.cmake).
lewam_check_layers()
