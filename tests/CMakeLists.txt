# Test labels pick which presets run a test: "sanitize" (asan preset), "tsan" (tsan preset), "arm64" (qemu preset).
# Plain tests run in the release preset. Tests needing more than a few seconds belong in bench/soak targets instead.
include(GoogleTest)

# First test of the suite (highest COST, so ctest starts it first): every Python module and program the tests use
# comes from a Debian package that toolchain/install-deps.sh / install-cross.sh name (toolchain/check-deps.py).
# deps.check_can_fail runs the same check as if python3-pil were not named and must report it.
find_program(LEWAM_CHECK_PYTHON NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH NO_CMAKE_FIND_ROOT_PATH)
if(LEWAM_CHECK_PYTHON AND NOT CMAKE_CROSSCOMPILING)
  add_test(NAME deps.check COMMAND ${LEWAM_CHECK_PYTHON} ${PROJECT_SOURCE_DIR}/toolchain/check-deps.py)
  set_tests_properties(deps.check PROPERTIES LABELS "quick" COST 100000 TIMEOUT 60)
  add_test(NAME deps.check_can_fail
           COMMAND ${LEWAM_CHECK_PYTHON} ${PROJECT_SOURCE_DIR}/toolchain/check-deps.py --without python3-pil)
  set_tests_properties(deps.check_can_fail PROPERTIES LABELS "quick" COST 99999 TIMEOUT 60
    PASS_REGULAR_EXPRESSION "python module 'PIL' \\(tests/reference/[a-z_]+\\.py:[0-9]+\\) comes from Debian package 'python3-pil', which no install script of the project names: add python3-pil to pkgs in toolchain/install-deps.sh")
endif()

# lewam_gtest(<target> <prefix> "<label;label>"): discover a GoogleTest binary's tests and give each the full label
# list. gtest_discover_tests(... PROPERTIES LABELS "a;b") keeps only the first label on CMake 3.25, so the labels are
# attached after discovery by a TEST_INCLUDE_FILES script that reads the generated <target>_TESTS list. Discovery runs
# before the tests (PRE_TEST), so cross builds list their tests under the emulator at ctest time, not at build time.
function(lewam_gtest target prefix labels)
  gtest_discover_tests(${target} TEST_PREFIX "${prefix}" DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60 ${ARGN})
  set(script ${CMAKE_CURRENT_BINARY_DIR}/${target}_labels.cmake)
  file(WRITE ${script}
       "if(DEFINED ${target}_TESTS)\n  set_tests_properties(\${${target}_TESTS} PROPERTIES LABELS \"${labels}\")\nendif()\n")
  set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES ${script})
endfunction()
# libFuzzer targets (preset fuzz, label "fuzz"): tests/fuzz/CMakeLists.txt. That preset builds no unit tests.
if(LEWAM_BUILD_FUZZ)
  add_subdirectory(fuzz)
endif()
if(NOT LEWAM_BUILD_TESTS)
  return()
endif()
add_subdirectory(common)   # test helpers (the allocation counter)
add_subdirectory(format)
add_subdirectory(geometry)
add_subdirectory(exporter)
add_subdirectory(kernels)
add_subdirectory(model)
add_subdirectory(image)
add_subdirectory(parity)   # the PyTorch oracle in tests/reference, and the parity cases
add_subdirectory(hal)
add_subdirectory(hal_driver)
add_subdirectory(control)
add_subdirectory(hil)
add_subdirectory(arm64)
add_subdirectory(gles)     # the GLES backend on EGL (llvmpipe without a GPU), label gles
add_subdirectory(layers)   # the layer check (toolchain/cmake/LewamLayers.cmake) on a fixture project
add_subdirectory(install)  # the lewam CMake package: install, then build and run a consumer project against it
add_subdirectory(python)   # the lewam Python package (pytest)
